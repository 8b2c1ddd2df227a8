"""The arm-specific geometry the robosuite experts need, measured from the live simulator after reset.

Where the finger pads sit relative to the end-effector site, which eef axis the fingers close along,
how far the fingertips hang below the pads, and the hand's rigid outline: measured, not tabulated, so
every robosuite arm and gripper gets them the same way.
"""
from __future__ import annotations

import numpy as np

DOWN = np.array([0.0, 0.0, -1.0])
# The roles of robosuite's `GripperModel.important_geoms` the experts use.
PAD_ROLES = ("left_fingerpad", "right_fingerpad")
FINGER_ROLES = ("left_finger", "right_finger")


class ArmGeometry:
    """What differs between arms, measured from the live simulator after reset."""

    def __init__(self, env) -> None:
        self.env = env
        self.sim = env.rs.sim
        self.site = env._eef_site
        self.base_rot = np.asarray(env.robot.base_ori).reshape(3, 3)
        self._pads = [role_geoms(self.sim.model._model, env.gripper, role) for role in PAD_ROLES]
        rot = self.rot()
        left, right = self.pad_positions()
        self.pad_offset = rot.T @ (self.pad_centre() - self.pos())  # pad centre in the eef frame
        axis = rot.T @ (left - right)
        axis[2] = 0.0  # the closing axis lies in the eef's x-y plane (Jaco's is ~1 degree off)
        self.closing_axis = axis / np.linalg.norm(axis)
        # A parallel gripper has as many pads a side (one, or xArm7's two); Jaco's thumb faces two
        # finger pads.
        self.opposed_pads = len(self._pads[0]) == len(self._pads[1])
        model = self.sim.model._model
        self._fingers = [g for role in FINGER_ROLES for g in role_geoms(model, env.gripper, role)]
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


def role_geoms(model, gripper, role: str) -> list[int]:
    """Geom ids of one role of a robosuite gripper (`PAD_ROLES`, `FINGER_ROLES`) in the MuJoCo `model`.

    The gripper model's `important_geoms[role]` names them where the model has those geoms. A model
    may name geoms its MJCF lacks (robosuite 1.5.2's xArm7 gripper lists `finger1_pad_collision`; its
    XML has `left_finger_pad_1` and `left_finger_pad_2`): then the role is read from the gripper's own
    collision geoms, those of the role's side (`left`/`right` in the geom's or its body's name, after
    the gripper's prefix), and for a pad role only those named as pads. ValueError if none fits.
    """
    import mujoco

    def name(kind, index) -> str:
        return mujoco.mj_id2name(model, kind, index) or ""

    geom_kind, body_kind = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY
    named = [mujoco.mj_name2id(model, geom_kind, n) for n in gripper.important_geoms.get(role, [])]
    if named and all(g >= 0 for g in named):
        return named
    prefix = gripper.naming_prefix
    side, part = role.split("_", 1)
    found = []
    for g in range(model.ngeom):
        body = name(body_kind, model.geom_bodyid[g])
        if not body.startswith(prefix) or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        geom, body = name(geom_kind, g).removeprefix(prefix), body.removeprefix(prefix)
        if side in geom or side in body:
            if part != "fingerpad" or "pad" in geom:
                found.append(g)
    if not found:
        what = "is named as a pad" if part == "fingerpad" else "exists"
        raise ValueError(f"gripper {type(gripper).__name__}: no geoms for its {role!r} (important_geoms "
                         f"names {gripper.important_geoms.get(role)}; no collision geom of its {side} side "
                         f"{what})")
    return found
