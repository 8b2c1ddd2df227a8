"""Waypoint experts for the robosuite family, driving robosuite's OSC_POSE delta controller.

robosuite ships no scripted experts; these are the project's. Each task is a list of phases
(approach, descend, grasp, lift, carry, place, release, door-open, nut-over-peg), each a live
end-effector target recomputed every step from privileged object poses, so a phase follows an
object that moves.
Per-arm differences are measured from the simulator at reset instead of tabulated: where the finger
pads sit relative to the end-effector site, which eef axis the fingers close along, and how fast the
gripper closes (Jaco's fingers are ~20x slower than the parallel grippers).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

POS_SCALE = 0.05  # m per unit action: robosuite's OSC_POSE output_max for position
ROT_SCALE = 0.5  # rad per unit action: its output_max for orientation
DOWN = np.array([0.0, 0.0, -1.0])
OPEN, CLOSE = -1.0, 1.0
HOLD = 0.0  # Jaco's fingers integrate the command's sign: zero keeps them where they are


@dataclass
class Phase:
    """Drive the eef site to `target()` (world) with the gripper command held at `gripper`."""

    name: str
    target: Callable[[], np.ndarray]
    gripper: float
    tol: float = 0.01  # m; the phase ends when the eef is this close (and aligned)
    max_steps: int = 80  # then the phase ends anyway, so a stuck phase cannot eat the episode
    settle_gripper: bool = False  # end when the fingers stop moving instead of on reaching
    min_steps: int = 0
    speed: float = 1.0  # largest position action; carrying slower keeps the object in the fingers
    done: Callable[[], bool] | None = None  # a task condition that ends the phase instead of reaching
    rotation: Callable[[], np.ndarray] | None = None  # eef orientation goal; None holds the grasp's
    tilt_weight: float | None = None  # None: the expert's default
    keep_integral: bool = False  # start with the integral action the previous phase ended with


class ArmGeometry:
    """What differs between arms, measured from the live simulator after reset."""

    def __init__(self, env) -> None:
        self.env = env
        self.sim = env.rs.sim
        self.site = env._eef_site
        self.base_rot = np.asarray(env.robot.base_ori).reshape(3, 3)
        geoms = env.gripper.important_geoms
        self._pads = [
            [self.sim.model.geom_name2id(n) for n in geoms[side]]
            for side in ("left_fingerpad", "right_fingerpad")
        ]
        rot = self.rot()
        left, right = self.pad_positions()
        self.pad_offset = rot.T @ (self.pad_centre() - self.pos())  # pad centre in the eef frame
        axis = rot.T @ (left - right)
        axis[2] = 0.0  # the closing axis lies in the eef's x-y plane (Jaco's is ~1 degree off)
        self.closing_axis = axis / np.linalg.norm(axis)
        # A parallel gripper has one pad a side; Jaco's thumb faces two finger pads.
        self.opposed_pads = len(self._pads[0]) == len(self._pads[1])
        self._fingers = [self.sim.model.geom_name2id(n) for side in ("left_finger", "right_finger")
                         for n in geoms[side]]
        self.hand_points = (self._rigid_collision_points() - self.pad_centre()) @ rot

    def _rigid_collision_points(self) -> np.ndarray:
        """World vertices of every collision geom fixed to the eef site: the hand without its fingers,
        and the arm's last link (posture-independent, unlike the rest of the arm)."""
        model, data = self.sim.model._model, self.sim.data._data
        root = model.site_bodyid[self.site]
        while model.body_jntnum[root] == 0 and root != 0:
            root = model.body_parentid[root]

        def fixed(body: int) -> bool:
            while body != root:
                if body == 0 or model.body_jntnum[body] > 0:
                    return False
                body = model.body_parentid[body]
            return True

        points = [geom_vertices(model, data, g) for g in range(model.ngeom)
                  if (model.geom_contype[g] or model.geom_conaffinity[g]) and fixed(model.geom_bodyid[g])]
        return np.concatenate(points)

    def pos(self) -> np.ndarray:
        return self.sim.data.site_xpos[self.site].copy()

    def rot(self) -> np.ndarray:
        return self.sim.data.site_xmat[self.site].reshape(3, 3).copy()

    def pad_positions(self) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.mean([self.sim.data.geom_xpos[g] for g in ids], axis=0) for ids in self._pads)

    def pad_centre(self) -> np.ndarray:
        """World position of the point midway between the finger pads, now."""
        left, right = self.pad_positions()
        return (left + right) / 2

    def finger_depth_below_pads(self) -> float:
        """How far (m) the fingers' lowest collision point hangs below the pad centre, now.

        From each finger geom's bounding box: IIWA's Robotiq 140 fingertips reach 4 cm below the pad
        centre, Jaco's curled fingers 3 cm, the parallel grippers about 2 cm.
        """
        return self._finger_depth(self.sim.data._data)

    def _finger_depth(self, data) -> float:
        model = self.sim.model._model
        lowest = np.inf
        for g in self._fingers:
            rot = data.geom_xmat[g].reshape(3, 3)
            centre = data.geom_xpos[g] + rot @ model.geom_aabb[g, :3]
            lowest = min(lowest, centre[2] - np.abs(rot[2]) @ model.geom_aabb[g, 3:])
        pads = np.mean([np.mean([data.geom_xpos[g] for g in ids], axis=0) for ids in self._pads], axis=0)
        return float(pads[2] - lowest)

    def _pad_gap(self, data) -> float:
        left, right = (np.mean([data.geom_xpos[g] for g in ids], axis=0) for ids in self._pads)
        return float(np.linalg.norm(left - right))

    def closing_stroke_depth(self, steps: int = 400) -> float:
        """Deepest (m) the fingers' lowest point hangs below the pad centre while they close from
        where they are to shut, measured in a scratch copy of the sim with the arm held still.

        A linkage's fingertips swing down as it closes: Robotiq 140's hang 3.6 cm below the pads
        fully open and 4.25 cm closed on a 3.2 cm handle (Robotiq 85's 3.5-3.9 mm further, Jaco's
        1 mm, the sliding parallel fingers not at all). Each finger actuator is driven to either
        end of its range; the ends that bring the pads closest together close the gripper.
        """
        import itertools

        import mujoco

        model, live = self.sim.model._model, self.sim.data._data
        actuators = [self.sim.model.actuator_name2id(n) for n in self.env.gripper.actuators]
        robot = self.env.robot
        arm_qpos, arm_dofs = list(robot._ref_joint_pos_indexes), list(robot._ref_joint_vel_indexes)
        best = (np.inf, 0.0)
        for ends in itertools.product((0, 1), repeat=len(actuators)):
            data = mujoco.MjData(model)
            data.qpos[:], data.qvel[:] = live.qpos, 0.0
            data.ctrl[:] = 0.0
            held = data.qpos[arm_qpos].copy()
            deepest = 0.0
            for _ in range(steps):
                data.ctrl[actuators] = model.actuator_ctrlrange[actuators, list(ends)]
                mujoco.mj_step(model, data)
                data.qpos[arm_qpos], data.qvel[arm_dofs] = held, 0.0
                deepest = max(deepest, self._finger_depth(data))
            gap = self._pad_gap(data)
            if gap < best[0]:
                best = (gap, deepest)
        return float(best[1])

    def closing_direction(self) -> np.ndarray:
        """The world direction the fingers close along, now."""
        return self.rot() @ self.closing_axis

    def top_down_rotation(self, closing_world: np.ndarray) -> np.ndarray:
        """eef rotation pointing straight down with the fingers closing along `closing_world`."""
        d = np.array([closing_world[0], closing_world[1], 0.0])
        d /= np.linalg.norm(d)
        ez = np.array([0.0, 0.0, 1.0])
        eef_frame = np.column_stack([self.closing_axis, np.cross(ez, self.closing_axis), ez])
        world_frame = np.column_stack([d, np.cross(DOWN, d), DOWN])
        return world_frame @ eef_frame.T

    def site_target_for_pads(self, pad_point: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Where the eef site must go for the finger-pad centre to be at `pad_point`."""
        return pad_point - rot @ self.pad_offset


def geom_vertices(model, data, geom: int) -> np.ndarray:
    """World points bounding a geom, now: a mesh's vertices, else its bounding box's corners."""
    if model.geom_type[geom] == 7:  # mjGEOM_MESH
        mesh = model.geom_dataid[geom]
        start = model.mesh_vertadr[mesh]
        local = model.mesh_vert[start:start + model.mesh_vertnum[mesh]]
    else:
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
        local = model.geom_aabb[geom, :3] + signs * model.geom_aabb[geom, 3:]
    return data.geom_xpos[geom] + local @ data.geom_xmat[geom].reshape(3, 3).T


def yaw_aligned_axis(
    current: np.ndarray, object_rot: np.ndarray, avoid: np.ndarray | None = None
) -> np.ndarray:
    """Of a box's four horizontal face normals, the one closest to the current closing direction.

    With `avoid` (a horizontal direction), only the face pair most across it is considered, so
    the fingers do not open and close toward a neighbouring object.
    """
    pairs = [object_rot[:, 0], object_rot[:, 1]]
    flat = [np.array([c[0], c[1], 0.0]) / (np.linalg.norm(c[:2]) + 1e-9) for c in pairs]
    if avoid is not None:
        flat = [min(flat, key=lambda c: abs(float(np.dot(c, avoid))))]
    candidates = flat + [-c for c in flat]
    return max(candidates, key=lambda c: float(np.dot(c, current)))


def latched(target: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
    """`target` evaluated once, when the phase first asks, and held there."""
    value: list[np.ndarray] = []

    def fixed():
        if not value:
            value.append(target())
        return value[0]

    return fixed


class RobosuiteWaypointExpert(ExpertPolicy):
    """Phase-by-phase OSC waypoints for one robosuite task; subclasses list the phases."""

    name = "robosuite-waypoint-osc"
    version = "1"
    pos_gain = 1.5
    rot_gain = 1.0
    # Integral action removes the steady offset an arm holds against an OSC goal (gravity, friction,
    # the nullspace pull toward the reset posture): up to ~1 cm near the edge of the reach.
    pos_integral_gain = 0.3
    # Tilt (roll/pitch) is corrected more gently than yaw: a grasp needs the yaw, and a hard
    # orientation hold fights the position goal where an arm is stretched.
    tilt_weight = 0.3
    stall_steps = 10
    integral_limit = 0.8

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id
        self.phases: list[Phase] = []

    def reset(self, env, seed: int) -> None:
        self.env = env.unwrapped
        self.arm = ArmGeometry(self.env)
        self.grasp_rot = self.arm.rot()
        # Fingers barely move in the first steps of a slow gripper; don't mistake that for settled.
        self.close_min_steps = max(6, int(0.4 / self.env.gripper.speed))
        self.phases = self.build_phases()
        self.index = 0
        self.steps_in_phase = 0
        self._last_gap = None
        self._still = 0
        self._integral = np.zeros(3)
        self._best, self._since_best = np.inf, 0

    def build_phases(self) -> list[Phase]:
        raise NotImplementedError

    @property
    def phase(self) -> str:
        return self.phases[min(self.index, len(self.phases) - 1)].name

    def act(self, obs, env) -> np.ndarray:
        phase = self.phases[min(self.index, len(self.phases) - 1)]
        target = phase.target()
        rot = self.grasp_rot if phase.rotation is None else phase.rotation()
        action = self.action_towards(target, rot, phase.gripper, phase.speed, phase.tilt_weight)
        self.steps_in_phase += 1
        if self.index < len(self.phases) - 1 and self.phase_done(phase, target):
            self.index += 1
            self.steps_in_phase = 0
            self._still = 0
            if not self.phases[min(self.index, len(self.phases) - 1)].keep_integral:
                self._integral[:] = 0.0
            self._best, self._since_best = np.inf, 0
        return action

    def action_towards(
        self, target: np.ndarray, rot: np.ndarray, gripper: float, speed: float = 1.0,
        tilt_weight: float | None = None,
    ) -> np.ndarray:
        """OSC delta action moving the eef site toward `target` with orientation `rot`."""
        from scipy.spatial.transform import Rotation

        base_t = self.arm.base_rot.T
        error = base_t @ (target - self.arm.pos()) / POS_SCALE
        self._integral = np.clip(self._integral + self.pos_integral_gain * error, -self.integral_limit,
                                 self.integral_limit)
        d_pos = error * self.pos_gain + self._integral
        d_pos *= min(1.0, speed / (np.abs(d_pos).max() + 1e-9))  # scale, not clip: keep the direction
        rot_error = Rotation.from_matrix(rot @ self.arm.rot().T).as_rotvec()
        tilt = self.tilt_weight if tilt_weight is None else tilt_weight
        rot_error *= [tilt, tilt, 1.0]
        d_rot = base_t @ rot_error / ROT_SCALE * self.rot_gain
        return np.clip(np.concatenate([d_pos, d_rot, [gripper]]), -1.0, 1.0).astype(np.float32)

    def phase_done(self, phase: Phase, target: np.ndarray) -> bool:
        if self.steps_in_phase >= phase.max_steps:
            return True
        if self.steps_in_phase < phase.min_steps:
            return False
        if phase.settle_gripper:
            return self._fingers_settled()
        if phase.done is not None:
            return phase.done()
        distance = float(np.linalg.norm(target - self.arm.pos()))
        return distance < phase.tol or self._stalled(distance)

    def _stalled(self, distance: float, steps: int | None = None) -> bool:
        # Some arms hold a steady offset near the edge of their reach, or rest on what they carry;
        # no progress for a while means this is as close as this phase gets.
        if distance < self._best - 1e-3:
            self._best, self._since_best = distance, 0
        else:
            self._since_best += 1
        return self._since_best >= (self.stall_steps if steps is None else steps)

    def _fingers_settled(self) -> bool:
        # The pad gap, not the joints: Robotiq's six-joint linkage keeps jiggling once closed.
        left, right = self.arm.pad_positions()
        gap = float(np.linalg.norm(left - right))
        moved = np.inf if self._last_gap is None else abs(gap - self._last_gap)
        self._last_gap = gap
        self._still = self._still + 1 if moved < 2e-4 else 0
        return self._still >= 3

    # ---- shared phase builders -----------------------------------------------------------------
    def hold(self, dz: float = 0.0, pad_z: float | None = None) -> Callable[[], np.ndarray]:
        """A target fixed where the eef is when the phase starts, raised by `dz`, or straight up (or
        down) to where the pads' centre is at world height `pad_z`."""
        latched: list[np.ndarray] = []

        def target():
            if not latched:
                rise = dz if pad_z is None else pad_z - self.arm.pad_centre()[2]
                latched.append(self.arm.pos() + [0.0, 0.0, rise])
            return latched[0]

        return target

    def body_pos(self, body_id: int) -> np.ndarray:
        return self.env.rs.sim.data.body_xpos[body_id].copy()

    def body_rot(self, body_id: int) -> np.ndarray:
        return self.env.rs.sim.data.body_xmat[body_id].reshape(3, 3).copy()

    def grasp_phases(
        self, body_id: int, pad_dz: float, hover: float = 0.08, lift: float = 0.12, lift_steps: int = 50
    ) -> list[Phase]:
        """Approach from above, descend, close, lift: the pick every task starts with."""

        def at(dz):
            def target():
                pads = self.body_pos(body_id) + [0, 0, pad_dz + dz]
                return self.arm.site_target_for_pads(pads, self.grasp_rot)

            return target

        return [
            Phase("approach", at(hover), OPEN, tol=0.015),
            # Line up over the object before going down, or a finger lands on it and pushes it away.
            Phase("align", at(hover * 0.5), OPEN, tol=0.005, max_steps=30),
            Phase("descend", at(0.0), OPEN, tol=0.006, max_steps=50),
            # Keep following the object while closing: Jaco's thumb and fingers close unevenly and
            # push it; a hand that follows ends with the object centred between them.
            Phase("grasp", at(0.0), CLOSE, settle_gripper=True, min_steps=self.close_min_steps, max_steps=90),
            Phase("lift", self.hold(dz=lift), CLOSE, tol=0.02, max_steps=lift_steps),
        ]

    def grasp_rotation_for_box(self, body_id: int, avoid: np.ndarray | None = None) -> np.ndarray:
        axis = yaw_aligned_axis(self.arm.closing_direction(), self.body_rot(body_id), avoid)
        return self.arm.top_down_rotation(axis)


@register_expert("robosuite/*/Lift")
class LiftExpert(RobosuiteWaypointExpert):
    """Grasp the cube across two faces and lift it."""

    def build_phases(self) -> list[Phase]:
        cube = self.env.rs.cube_body_id
        self.grasp_rot = self.grasp_rotation_for_box(cube)
        return self.grasp_phases(cube, pad_dz=0.0, lift=0.15)


@register_expert("robosuite/*/Stack")
class StackExpert(RobosuiteWaypointExpert):
    """Pick cube A, carry it above cube B, lower until it rests there, let go and rise."""

    def build_phases(self) -> list[Phase]:
        rs = self.env.rs
        a, b = rs.cubeA_body_id, rs.cubeB_body_id
        to_b = self.body_pos(b) - self.body_pos(a)
        self.grasp_rot = self.grasp_rotation_for_box(a, avoid=to_b / np.linalg.norm(to_b))
        rest_height = rs.cubeA.size[2] + rs.cubeB.size[2]

        def over_b(dz):
            def target():
                # Move the held cube, not the hand: offset the eef by where cube A sits in it.
                return self.arm.pos() + self.body_pos(b) + [0, 0, rest_height + dz] - self.body_pos(a)

            return target

        # Pads 1 cm above the cube's centre: Jaco's three fingers then hold it through the carry
        # (19/20 seeds, 0.5 to 2 cm all alike) where at the centre it slides out in a third of them.
        return self.grasp_phases(a, pad_dz=0.01, lift=0.1, lift_steps=20) + [
            Phase("carry", over_b(0.05), CLOSE, tol=0.01, max_steps=80, speed=0.5),
            Phase("place", over_b(0.003), CLOSE, tol=0.005, max_steps=40),
            Phase("release", self.hold(), OPEN, settle_gripper=True, min_steps=4, max_steps=60),
            self.retreat_phase(),
        ]

    def retreat_phase(self) -> Phase:
        return Phase("retreat", self.hold(dz=0.1), OPEN, tol=0.01, max_steps=60)


@register_expert("robosuite/*/PickPlaceCan")
class PickPlaceCanExpert(StackExpert):
    """Pick the can from the left bin, carry it high over the bin wall, drop it in the right bin."""

    carry_height = 1.05  # m (world z) clears the bins' walls with the can hanging below the fingers

    def build_phases(self) -> list[Phase]:
        rs = self.env.rs
        can = rs.obj_body_id["Can"]
        goal = np.asarray(rs.target_bin_placements[rs.object_to_id["can"]], dtype=float)
        # A cylinder: keep the current yaw, only straighten the hand to point down.
        self.grasp_rot = self.arm.top_down_rotation(self.arm.closing_direction())

        def over_goal(z):
            def target():
                offset = self.arm.pos() - self.body_pos(can)
                return np.array([goal[0], goal[1], z]) + [offset[0], offset[1], 0.0]

            return target

        return self.grasp_phases(can, pad_dz=0.01, lift=0.2, lift_steps=25) + [
            Phase("carry", over_goal(self.carry_height), CLOSE, tol=0.02, max_steps=100, speed=0.8),
            Phase("lower", over_goal(goal[2] + 0.15), CLOSE, tol=0.015, max_steps=60),
            Phase("release", self.hold(), OPEN, settle_gripper=True, min_steps=4, max_steps=60),
            self.retreat_phase(),
        ]


@register_expert("robosuite/*/NutAssemblySquare")
class NutAssemblySquareExpert(StackExpert):
    """Pinch the square nut's handle (Jaco: a bar of its frame), lift it above the peg, square it up,
    lower it over, let go."""

    # 2: grasp height clears the table for long fingertips, Jaco holds still while closing, the nut
    # is levelled and turned to the quarter turn nearest the base, and lowered only while centred.
    # 3: Jaco (a thumb facing two fingers) grips the frame's far bar, half opened, instead of the
    # handle, and lowers keeping its integral push; the two-pad grippers are unchanged.
    # 4: fingertips that swing down while closing (the Robotiq linkages) are cleared from the table
    # for their closed depth, measured by closing them in a scratch copy of the sim; every arm lowers
    # the nut keeping the integral push that held it over the peg (reset, IIWA's hand sagged 1.5 cm
    # toward its base and set the nut on the peg's top).
    # 5: Jaco grips a side bar of the frame, across from the nut's centre of mass, where every quarter
    # turn within 90 degrees would leave the far bar, and the hand, beyond the peg's centre from the
    # base (2 of those 16 seeds fitted, 14 now), and its carry ends on a longer stall (seeds 28, 33).
    version = "5"

    clearance = 0.03  # m between the nut's underside and the peg's top while carrying
    slide_depth = 0.04  # m of peg inside the nut when it is let go; it slides the rest itself
    # Where the pads close on the 5 cm x 3.2 cm x 2 cm handle: 1.2 cm out from its centre (nearer the
    # nut the fingers touch the nut's frame) and 8 mm above it (lower, the fingertips drag on the table).
    grip_outward = 0.012
    grip_above = 0.008
    # Fingers whose tips hang further below the pads than the grip height allows are raised until
    # their lowest point is this far above the table: IIWA's and Jaco's would otherwise stub on it,
    # stop closing short of the handle and catch it by its edge.
    tip_clearance = 0.001
    # Tips that swing further down than this while closing are cleared for their closed depth.
    tip_swing_slack = 0.002
    # The nut goes down only while its centre is this close over the peg's (the 4.6 cm hole leaves the
    # 3.2 cm peg 7 mm a side when square, less when the nut is tilted or a little turned).
    lower_align_tol = 0.003
    frame_bar_x = -0.03325  # the frame's far bar (opposite the handle) on the nut's x axis, 8.75 cm long
    # A side bar is gripped across from the nut's centre of mass, 1.1 cm from its centre toward the
    # handle: at the bar's middle the nut's weight twisted it about the grip and it fell out early in
    # the carry (5 of the 16 side-bar seeds). Outcomes are chaotic in this offset: 8, 11, 12.5, 14 and
    # 17 mm fitted 10, 14, 10, 15 and 11 of those 16 seeds (the exact 10.96 mm, 11).
    side_grip_along = 0.011
    frame_opening = 0.06  # m between the pads when lowered over the 2.1 cm bar: the thumb over the hole
    # Lowering the nut held by the frame: at the peg the stretched Jaco arm holds its place with a
    # large integral push (kept by every arm); reset, and with the action capped at 0.3, it sagged
    # 1.2 cm back toward the base within 4 steps and set the nut on the peg's edge (13/50 fitted;
    # kept, and moving at up to 0.6, 28/50).
    frame_lower_speed = 0.6
    # The nut, turning about the hand while the carry starts, kept its distance to the peg from
    # shrinking for 10 steps (seeds 28 and 33): the carry ended 30 cm short and the nut was let go
    # beside the peg. A frame grip's carry ends on 40 such steps.
    frame_carry_stall_steps = 40

    def build_phases(self) -> list[Phase]:
        rs = self.env.rs
        nut = rs.obj_body_id["SquareNut"]
        handle = rs.object_site_ids[0]
        peg = rs.peg1_body_id
        peg_geom = rs.sim.model.body_geomadr[peg]
        peg_top = self.body_pos(peg)[2] + rs.sim.model.geom_size[peg_geom][2]
        nut_half_height = 0.01  # the nut's boxes are 2 cm thick (robosuite's square-nut.xml)
        table_z = float(rs.table_offset[2])
        self._nut_goal_rot = None
        self._frame_goal_yaw = None  # set where Jaco grips a side bar: the goal yaw chosen with it
        self._grip_local = self.grip_point(nut, handle)
        self.grasp_rot = self.grasp_rotation(nut)
        # The tips' depth once closed, not only now: IIWA's swing 7 mm further down while closing,
        # pressed on the table, and the fingers stalled open (5 of its 8 failures). A swing within
        # `tip_swing_slack` is left to the live depth (Jaco's 1 mm: counted, Jaco fitted 21/50, not 28).
        closed = self.arm.closing_stroke_depth()
        swings = closed - self.arm.finger_depth_below_pads() > self.tip_swing_slack
        self.closed_tip_depth = closed if swings else 0.0

        def grip_target(dz):
            def target():
                pads = self.body_pos(nut) + self.body_rot(nut) @ self._grip_local + [0, 0, self.grip_above]
                depth = max(self.arm.finger_depth_below_pads(), self.closed_tip_depth)
                clear = table_z + depth + self.tip_clearance
                pads[2] = max(pads[2], clear) + dz
                return self.arm.site_target_for_pads(pads, self.grasp_rot)

            return target

        def nut_over_peg(nut_z):
            def target():
                # Move the held nut's centre, not the hand: the handle sits 5.4 cm off the centre.
                goal = np.array([*self.body_pos(peg)[:2], nut_z])
                return self.arm.pos() + goal - self.body_pos(nut)

            return target

        def nut_down_peg(nut_z):
            def target():
                # Down only while the nut is over the peg: at the lowering speed cap the descent
                # would take the whole action and leave a stretched arm's sideways lag uncorrected.
                off = self.body_pos(peg)[:2] - self.body_pos(nut)[:2]
                aligned = np.abs(off).max() < self.lower_align_tol
                return nut_over_peg(nut_z if aligned else self.body_pos(nut)[2])()

            return target

        carry_z = peg_top + self.clearance + nut_half_height
        frame = self.grips_frame()
        # Fully open, Jaco's thumb spans the whole hole and lands on the frame; opened only this far
        # it goes down inside the hole while the fingers pass outside the bar.
        opening, preshape = (HOLD, [self.preshape_phase()]) if frame else (OPEN, [])
        return preshape + [
            Phase("approach", grip_target(0.08), opening, tol=0.015),
            Phase("align", grip_target(0.04), opening, tol=0.005, max_steps=30),
            Phase("descend", grip_target(0.0), opening, tol=0.006, max_steps=50),
            # A slow gripper closes with the hand held at the descent's goal, not where the hand got
            # to: within the descent's 6 mm it overshoots, and Jaco's tips then pressed on the table,
            # tilted the hand 12 degrees and slid off the bar.
            Phase("grasp", latched(grip_target(0.0)) if self.slow_gripper() else grip_target(0.0), CLOSE,
                  settle_gripper=True, min_steps=self.frame_close_steps() if frame else self.close_min_steps,
                  max_steps=90),
            Phase("lift", self.hold(dz=carry_z - self.body_pos(nut)[2] + 0.02), CLOSE, tol=0.02,
                  max_steps=40),
            Phase("carry", nut_over_peg(carry_z), CLOSE, tol=0.01, max_steps=100, speed=0.6,
                  rotation=lambda: self.squared_rotation(nut),
                  done=(lambda: self.carried(nut_over_peg(carry_z)())) if frame else None),
            Phase("settle", nut_over_peg(carry_z), CLOSE, tol=0.003, max_steps=30,
                  rotation=lambda: self.squared_rotation(nut)),
            Phase("lower", nut_down_peg(peg_top - self.slide_depth), CLOSE, max_steps=60,
                  speed=self.frame_lower_speed if frame else 0.3, keep_integral=True,
                  done=lambda: self.nut_down(nut, peg_top - self.slide_depth),
                  rotation=lambda: self.squared_rotation(nut)),
            Phase("release", self.hold(), OPEN, settle_gripper=True, min_steps=4, max_steps=60,
                  rotation=lambda: self.squared_rotation(nut)),
            self.retreat_phase(),
        ]

    def carried(self, target: np.ndarray) -> bool:
        """The carry's end for a frame grip: the hand at `target`, or no nearer for
        `frame_carry_stall_steps`."""
        distance = float(np.linalg.norm(target - self.arm.pos()))
        return distance < 0.01 or self._stalled(distance, steps=self.frame_carry_stall_steps)

    def nut_down(self, nut: int, nut_z: float) -> bool:
        """The nut is at `nut_z`, or has stopped going down (it rests on the peg or slides no further)."""
        z = float(self.body_pos(nut)[2])
        return z < nut_z + 0.005 or self._stalled(z - nut_z, steps=20)

    def slow_gripper(self) -> bool:
        """Jaco's fingers (robosuite speed 0.01, the others 0.2) close over ~90 steps.

        Following the light nut that long, its fingers push it ahead and the hand chases it across
        the table; a hand held still lets the fingers centre the handle between them.
        """
        return self.env.gripper.speed < 0.05

    def frame_close_steps(self) -> int:
        """Steps Jaco's fingers close on the frame's bar before they may count as settled.

        They pause against the bar at a 3.8 cm pad gap after ~45 steps, short of the 3 cm squeeze
        that holds the nut, and the nut then slipped out in the carry.
        """
        return max(self.close_min_steps, int(0.7 / self.env.gripper.speed))

    def preshape_phase(self) -> Phase:
        """Open the fingers, where the hand is, until the pads are `frame_opening` apart."""

        def gap() -> float:
            left, right = self.arm.pad_positions()
            return float(np.linalg.norm(left - right))

        return Phase("preshape", self.hold(), OPEN, max_steps=60, done=lambda: gap() >= self.frame_opening)

    def grips_frame(self) -> bool:
        """Whether the fingers close on the nut's frame instead of its handle.

        Jaco's two finger pads sit 4.6 cm apart beside its thumb, wider than the handle's 3.5 cm
        free length: on the handle the thumb lands on the frame's corner and one finger closes on
        air. The frame's far bar is 8.75 cm long; the thumb goes into the nut's hole.
        """
        return not self.arm.opposed_pads

    def grip_point(self, nut: int, handle: int) -> np.ndarray:
        """Where (in the nut's frame) the pad centre closes: on a bar of the frame, or on the handle."""
        if self.grips_frame():
            return self.frame_bar(nut)
        # Toward the handle's free end: near the nut the fingers touch its frame's corners.
        site = self.env.rs.sim.data.site_xpos[handle] - self.body_pos(nut)
        return self.body_rot(nut).T @ site + [self.grip_outward, 0.0, 0.0]

    def grasp_rotation(self, nut: int) -> np.ndarray:
        """Across the handle's width (the nut's y axis) from whichever side is nearer; on the frame,
        closing from the thumb in the hole out to the fingers along the line from the nut's centre
        through the grip point: across the far bar, 18 degrees off square to a side bar (gripped
        1.1 cm off its middle; closing square to it fitted 9 of the 16 side-bar seeds, not 14)."""
        if self.grips_frame():
            outward = self._grip_local / np.linalg.norm(self._grip_local)
            return self.arm.top_down_rotation(self.body_rot(nut) @ outward)
        return self.grasp_rotation_for_handle(nut)

    def frame_bar(self, nut: int) -> np.ndarray:
        """Which of the frame's three free bars (in the nut's frame) Jaco grips: the far one, unless
        every quarter turn within 90 degrees of the nut's yaw leaves it, and so the hand, on the peg's
        far side from the robot's base; then the side bar that a turn within 90 degrees brings nearest
        the base (its goal yaw is kept in `_frame_goal_yaw`).

        On the far side (the far bar turned to -90 degrees, the hand 3.3 cm beyond the peg's centre)
        the stretched arm lost the nut in the carry or jammed it on the peg: 2 of those 16 seeds
        fitted, against 26 of the other 34.
        """
        x = self.body_rot(nut)[:, 0]
        yaw = float(np.arctan2(x[1], x[0]))
        nearest = np.round(yaw / (np.pi / 2)) * (np.pi / 2)
        peg = self.body_pos(self.env.rs.peg1_body_id)[:2]
        base = np.asarray(self.env.robot.base_pos, dtype=float)[:2]
        d = -self.frame_bar_x
        far = np.array([-d, 0.0, 0.0])

        def reach(bar, goal):
            c, s_ = np.cos(goal), np.sin(goal)
            return float(np.linalg.norm(peg + np.array([[c, -s_], [s_, c]]) @ bar[:2] - base))

        turns = [nearest + k * np.pi / 2 for k in (-2, -1, 0, 1, 2)]
        turns = [g for g in turns if abs(g - yaw) <= np.pi / 2 + 1e-9]
        if min(reach(far, g) for g in turns) <= float(np.linalg.norm(peg - base)):
            return far
        a = self.side_grip_along
        sides = [np.array([a, d, 0.0]), np.array([a, -d, 0.0])]
        _, _, side, goal = min((round(reach(sides[i], g), 4), abs(g - yaw), i, g)
                               for i in (0, 1) for g in turns)
        self._frame_goal_yaw = float(goal)
        return sides[side]

    def grasp_rotation_for_handle(self, nut: int) -> np.ndarray:
        across = self.body_rot(nut)[:, 1]
        flat = np.array([across[0], across[1], 0.0]) / (np.linalg.norm(across[:2]) + 1e-9)
        axis = max((flat, -flat), key=lambda c: float(np.dot(c, self.arm.closing_direction())))
        return self.arm.top_down_rotation(axis)

    def goal_yaw(self, nut: int, yaw: float) -> float:
        """The nut's yaw on the peg: of the quarter turns within 90 degrees of `yaw`, the one that
        puts the grip (the handle, or the frame's bar Jaco holds), and so the hand, nearest the
        robot's base."""
        nearest = np.round(yaw / (np.pi / 2)) * (np.pi / 2)
        rs = self.env.rs
        grip = self._grip_local
        peg = self.body_pos(rs.peg1_body_id)
        base = np.asarray(self.env.robot.base_pos, dtype=float)

        def reach(goal):
            c, s_ = np.cos(goal), np.sin(goal)
            hand = peg[:2] + np.array([[c, -s_], [s_, c]]) @ grip[:2]
            return float(np.linalg.norm(hand - base[:2]))

        turns = [nearest + k * np.pi / 2 for k in (-2, -1, 0, 1, 2)]
        return min((g for g in turns if abs(g - yaw) <= np.pi / 2 + 1e-9), key=reach)

    def squared_rotation(self, nut: int) -> np.ndarray:
        """The hand orientation that holds the nut level with its sides along the peg's (world axes).

        The nut's goal yaw (`goal_yaw`) is fixed at the first call; the hand goal is
        recomputed from where the nut now sits in the hand, so a nut that has pivoted about the
        handle (it hangs 5 cm out from the fingers) is levelled by tilting the hand, not left to
        land on the peg's edge.
        """
        from scipy.spatial.transform import Rotation

        nut_rot = self.body_rot(nut)
        if self._nut_goal_rot is None:
            x = nut_rot[:, 0]
            yaw = np.arctan2(x[1], x[0])
            goal_yaw = self.goal_yaw(nut, yaw) if self._frame_goal_yaw is None else self._frame_goal_yaw
            self._nut_goal_rot = Rotation.from_rotvec([0.0, 0.0, goal_yaw]).as_matrix()
        return self._nut_goal_rot @ nut_rot.T @ self.arm.rot()


def rotate_about(point: np.ndarray, anchor: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """`point` rotated by `angle` (rad, right-handed) about the line through `anchor` along `axis`."""
    from scipy.spatial.transform import Rotation

    return anchor + Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).apply(point - anchor)


@register_expert("robosuite/*/Door")
class DoorExpert(RobosuiteWaypointExpert):
    """Pinch the handle lever across its thickness, turn it down to free the latch, pull the door open.

    The fingers close along the latch axis, so the lever pivots between the pads while the hand
    follows its tip down an arc; then the hand follows the door's arc about the hinge. Where the
    door does not follow (the latch still drags on the frame, or the wrist sits on the handle's base
    cylinder), the hand turns with the lever to the latch's end stop and pulls again.
    """

    # 2: two-pad grippers rise before lining up over the lever, hover just above it, close in the
    # sense nearer the hand's and lean away from the door.
    # 3: a hand whose palm would press on the panel at that lean (Panda's) leans further, as far as
    # its measured rigid geometry needs to clear the panel; the other arms are unchanged.
    # 4: up to the grasp, two-pad hands aim at the lever turned back to at most `aim_turn`: a lever
    # a fingertip pushes down springs back instead of being chased down; Jaco is unchanged.
    version = "4"

    turn_step = 0.25  # rad ahead on the lever's arc per step
    pull_step = 0.08  # rad ahead on the door's arc per step
    # Handle turn held while pulling. At 1.0 rad the latch still drags on the frame (a 3 N m pull
    # opens the door 0.03 rad, measured with the handle clamped), from 1.3 rad it is clear; turning
    # that far upright, though, brings most wrists down onto the handle's base, so 1.0 comes first.
    unlocked_at = 1.0
    latch_clear = 1.3
    # Lever turn (rad) the approach, descent and grasp follow. Aimed at the live handle, Sawyer's
    # leading fingertip (the pads 1.5 cm off the lever's centre across it) landed on the lever and
    # pushed it down, the hand chased it and the fingers closed on it turned 1.2-1.3 rad (seeds 13,
    # 27), where it slipped out of the pads at its 1.57 rad end stop. Panda's fingers turn it 0.14 rad
    # while closing on it: aimed at its rest (0) they closed on its top edge (4 of 44 opened). The
    # other two-pad hands turn it at most 0.18 rad before the turn (seeds 0-49), so they keep the
    # live aim; Jaco's closing fingers turn it up to -0.96 rad and it keeps the live aim too.
    aim_turn = 0.3
    stuck_steps = 30  # pull steps without the door opening further before turning on
    hover_margin = 0.015  # m between the fingertips and the lever's top while lining up over it
    curled_hover = 0.07  # m, pads over the lever for Jaco's curled fingers (version 1's approach)
    # Two-pad grippers pinch the lever with the hand leaned this far (rad) away from the door, about
    # the lever's length: upright, UR5e's forearm (6 cm radius, 22 cm above the pads at its wrist)
    # lands on the panel's top edge or rubs its face and the hand stops 4-5 cm above the lever. The
    # flat pads still close on the 3 cm lever 11 degrees off square.
    lean = 0.2
    # A hand wider than the lever's 8 cm off the door leans further, the least that keeps its rigid
    # part (palm and last link) this far off the panel's face: Panda's palm reaches 10 cm either side
    # of its pads; upright or at 0.2 rad it pressed on the panel in every seed, twisted the hand up to
    # 65 degrees before the grasp, and kept its wrist on the handle's base cylinder while turning.
    panel_margin = 0.01
    max_lean = 0.7

    def build_phases(self) -> list[Phase]:
        rs = self.env.rs
        model = rs.sim.model
        self._handle = rs.door_handle_site_id
        self._hinge = model.joint_name2id(rs.door.joints[0])
        self._latch = model.joint_name2id(rs.door.joints[1])
        self.grasp_rot = self.lever_grasp_rotation()
        self._turn_sign = self.turn_direction()
        self._latch_body = model.jnt_bodyid[self._latch]
        self._lever_grip = None
        self._door_best, self._door_since = -np.inf, 0

        hover = self.hover_height() if self.arm.opposed_pads else self.curled_hover

        def at_handle(dz):
            return lambda: self.arm.site_target_for_pads(self.lever_aim_pos() + [0, 0, dz], self.grasp_rot)

        def upright(turn, pull):
            return lambda: self.lever_pose(turn(), pull, follow=False)[0]

        def turned(turn, pull):
            def pose():
                return self.lever_pose(turn(), pull, follow=True)

            return {"target": lambda: pose()[0], "rotation": lambda: pose()[1], "tilt_weight": 1.0}

        # Every arm starts with its hand below the lever: the straight line to above it sweeps the
        # leading finger into the lever's end, so the pads first go straight up to the hover height.
        rise = [Phase("rise", self.hold(pad_z=self.handle_pos()[2] + hover), OPEN, tol=0.02, max_steps=30)]
        return (rise if self.arm.opposed_pads else []) + [
            Phase("approach", at_handle(hover), OPEN, tol=0.015),
            Phase("descend", at_handle(0.0), OPEN, tol=0.008, max_steps=50),
            Phase("grasp", at_handle(0.0), CLOSE, settle_gripper=True, min_steps=self.close_min_steps,
                  max_steps=90),
            Phase("turn", upright(self.turn_ahead, 0.0), CLOSE, max_steps=60,
                  done=lambda: self.lever_down(self.unlocked_at)),
            Phase("pull", upright(lambda: self.hold_ahead(self.unlocked_at), self.pull_step), CLOSE,
                  max_steps=300, done=self.door_stuck),
            Phase(name="turn-on", gripper=CLOSE, max_steps=40, done=lambda: self.lever_down(self.latch_clear),
                  **turned(self.turn_ahead, 0.0)),
            Phase(name="pull-on", gripper=CLOSE, tol=0.0, max_steps=300,
                  **turned(lambda: self.hold_ahead(self.latch_clear), self.pull_step)),
        ]

    def lever_grasp_rotation(self) -> np.ndarray:
        """Fingers closing across the lever (along the latch axis), leaned away from the door.

        Of the two closing senses, the one nearer the hand's: turning a half turn on the way costs
        steps and, on IIWA, ends 13 degrees short against its last joint's limit. Jaco's thumb and
        two fingers are not symmetric; its sense is already the near one at every reset, and it
        keeps the upright hand (leaned, its fingers catch the lever off-centre).
        """
        from scipy.spatial.transform import Rotation

        latch_axis = self.joint_axis(self._latch)
        if self.arm.opposed_pads and float(np.dot(latch_axis, self.arm.closing_direction())) < 0:
            latch_axis = -latch_axis
        rot = self.arm.top_down_rotation(latch_axis)
        if not self.arm.opposed_pads:
            return rot
        # The lever stands 10 cm off the door along the latch axis: that side is away from the door.
        axis = self.joint_axis(self._latch)
        away = axis * np.sign(np.dot(self.handle_pos() - self.joint_anchor(self._latch), axis))
        away[2] = 0.0
        # About this axis a positive turn tips the hand's top (its +z side) toward `away`.
        away /= np.linalg.norm(away)
        lean_axis = np.cross([0.0, 0.0, 1.0], away)

        def leaned(angle: float) -> np.ndarray:
            return Rotation.from_rotvec(lean_axis * angle).as_matrix() @ rot

        angles = np.arange(self.lean, self.max_lean + 1e-9, 0.01)
        clear = [a for a in angles if self.panel_clearance(leaned(a), away) >= self.panel_margin]
        self.lean_angle = float(clear[0] if clear else self.max_lean)
        return leaned(self.lean_angle)

    def panel_clearance(self, rot: np.ndarray, away: np.ndarray) -> float:
        """Gap (m) between the door panel's face and the nearest rigid point of the hand, with the
        pads on the handle and the eef at orientation `rot`; `away` points from the door to the lever."""
        model, data = self.env.rs.sim.model, self.env.rs.sim.data
        panel = model.geom_name2id(self.env.rs.door.naming_prefix + "panel")
        panel_rot = data.geom_xmat[panel].reshape(3, 3)
        half_thickness = np.abs(panel_rot.T @ away) @ model.geom_size[panel]
        face = float(np.dot(self.handle_pos() - data.geom_xpos[panel], away) - half_thickness)
        return face + float((self.arm.hand_points @ rot.T @ away).min())

    def hover_height(self) -> float:
        """Pad height (m) above the lever's centre at which the fingertips just clear its top."""
        model = self.env.rs.sim.model
        lever = model.geom_name2id(self.env.rs.door.naming_prefix + "handle")
        lever_half_height = float(model.geom_size[lever][2])
        return lever_half_height + self.arm.finger_depth_below_pads() + self.hover_margin

    def door_stuck(self) -> bool:
        """No new opening of the door for `stuck_steps` pull steps."""
        hinge = float(self.env.rs.sim.data.qpos[self.env.rs.hinge_qpos_addr])
        if hinge > self._door_best + 0.01:
            self._door_best, self._door_since = hinge, 0
        else:
            self._door_since += 1
        return self._door_since >= self.stuck_steps

    def handle_pos(self) -> np.ndarray:
        return self.env.rs.sim.data.site_xpos[self._handle].copy()

    def lever_aim_pos(self) -> np.ndarray:
        """Where the pads go before the turn: the handle site, for a two-pad hand with the lever turned
        back to at most `aim_turn` (its spring pulls it back to 0 once nothing presses it)."""
        turn = self.handle_turn()
        excess = np.sign(turn) * max(0.0, abs(turn) - self.aim_turn) if self.arm.opposed_pads else 0.0
        if excess == 0.0:
            return self.handle_pos()
        return self.about_joint(self.handle_pos(), self._latch, -excess)

    def joint_axis(self, joint: int) -> np.ndarray:
        return self.env.rs.sim.data.xaxis[joint].copy()

    def joint_anchor(self, joint: int) -> np.ndarray:
        return self.env.rs.sim.data.xanchor[joint].copy()

    def turn_direction(self) -> float:
        """+1 or -1: the way of turning the lever that moves its tip down."""
        down = self.about_joint(self.handle_pos(), self._latch, 0.3)
        return 1.0 if down[2] < self.handle_pos()[2] else -1.0

    def handle_turn(self) -> float:
        return float(self.env.rs.sim.data.qpos[self.env.rs.handle_qpos_addr])

    def lever_down(self, angle: float) -> bool:
        return abs(self.handle_turn()) >= angle

    def about_joint(self, point: np.ndarray, joint: int, angle: float) -> np.ndarray:
        """`point` turned by `angle` about a hinge joint's current axis."""
        return rotate_about(point, self.joint_anchor(joint), self.joint_axis(joint), angle)

    def lever_pose(self, turn_ahead: float, pull_ahead: float, follow: bool) -> tuple[np.ndarray, np.ndarray]:
        """eef site target and orientation for the lever tip turned and the door pulled ahead.

        `follow=False` keeps the hand upright; `follow=True` turns it with the lever from where it
        is at the first such call: upright, the wrist comes down onto the handle's base cylinder
        once the lever is well down.
        """
        from scipy.spatial.transform import Rotation

        rot = self.grasp_rot
        if follow:
            lever = self.env.rs.sim.data.xmat[self._latch_body].reshape(3, 3)
            if self._lever_grip is None:
                self._lever_grip = lever.T @ self.arm.rot()  # the hand's orientation in the lever's frame
            ahead = (Rotation.from_rotvec(self.joint_axis(self._hinge) * pull_ahead)
                     * Rotation.from_rotvec(self.joint_axis(self._latch) * turn_ahead))
            rot = ahead.as_matrix() @ lever @ self._lever_grip
        pads = self.about_joint(self.about_joint(self.handle_pos(), self._latch, turn_ahead), self._hinge,
                                pull_ahead)
        return self.arm.site_target_for_pads(pads, rot), rot

    def turn_ahead(self) -> float:
        return self._turn_sign * self.turn_step

    def hold_ahead(self, angle: float) -> float:
        # Keep the lever down while pulling, or the latch springs back into the frame.
        return self._turn_sign * max(0.0, angle - abs(self.handle_turn()))
