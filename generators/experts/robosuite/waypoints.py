"""The waypoint machinery every robosuite expert shares: phases, the OSC action toward a live target,
and the phase builders (grasp from above, hold, latch).

Each task is a list of phases (approach, descend, grasp, lift, carry, place, release, ...), each a live
end-effector target recomputed every step from privileged object poses, so a phase follows an object
that moves.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from generators.experts.base import ExpertPolicy
from generators.experts.robosuite.arm import ArmGeometry

POS_SCALE = 0.05  # m per unit action: robosuite's OSC_POSE output_max for position
ROT_SCALE = 0.5  # rad per unit action: its output_max for orientation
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
