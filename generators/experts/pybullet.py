"""One pick-and-place expert for every PyBullet arm: Cartesian waypoints, pinocchio forward kinematics.

Above the cube, descend, close, lift (pick-cube ends here), carry over the target, lower, release,
retreat. The TCP comes from the arm's own URDF through the env's `ArmKinematics`, and the env's IK
follows the waypoints, so an arm added as data (`envs.pybullet.register_arm`) needs no expert code.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.pybullet import tcp_yaw, wrap_angle
from generators.experts.base import ExpertPolicy, register_expert

HOVER = 0.10  # metres above the cube before descending onto it
CARRY_HEIGHT = 0.15  # cube centre height while carrying (above pick-cube's lift threshold)
REACHED = 0.008  # metres: a waypoint counts as reached this close
YAW_REACHED = 0.05  # radians
GRIP_STEPS = 6  # control steps to let the fingers close or open
OPEN, CLOSE = -1.0, 1.0


@dataclass(frozen=True)
class Waypoint:
    """Where the TCP should go, with the gripper held at `gripper` on the way."""

    name: str
    position: np.ndarray
    gripper: float
    hold_steps: int = 0  # stay this many steps after reaching (to let the gripper act)


@register_expert("pybullet/*/*")
class PyBulletPickPlaceExpert(ExpertPolicy):
    """Scripted grasp-and-place for `pybullet/<arm>/pick-cube` and `pybullet/<arm>/place-cube`."""

    name = "pybullet-pick-place"
    version = "1"

    def __init__(self, env_id: str = "", gain: float = 1.0):
        self.env_id = env_id
        self.gain = gain  # fraction of the remaining distance to ask for per step (clipped to the limits)

    def reset(self, env, seed: int) -> None:
        base = env.unwrapped
        scene = base.scene()
        cube, target = scene["cube"], scene["target"]
        self._grasp_yaw = scene["cube_yaw"]
        above = cube + (0.0, 0.0, HOVER)
        lifted = np.array([cube[0], cube[1], CARRY_HEIGHT])
        plan = [
            Waypoint("above", above, OPEN),
            Waypoint("descend", cube.copy(), OPEN),
            Waypoint("close", cube.copy(), CLOSE, GRIP_STEPS),
            Waypoint("lift", lifted, CLOSE),
        ]
        if base.goal == "place":
            over = np.array([target[0], target[1], CARRY_HEIGHT])
            down = np.array([target[0], target[1], cube[2] + 0.004])  # let it drop the last few mm
            plan += [
                Waypoint("carry", over, CLOSE),
                Waypoint("lower", down, CLOSE),
                Waypoint("release", down, OPEN, GRIP_STEPS),
                Waypoint("retreat", down + (0.0, 0.0, HOVER), OPEN),
            ]
        else:
            plan.append(Waypoint("hold", lifted, CLOSE, 10**6))
        self._plan, self._step, self._held = plan, 0, 0

    @property
    def phase(self) -> str:
        """Name of the waypoint the expert is heading to."""
        return self._plan[min(self._step, len(self._plan) - 1)].name

    def act(self, obs, env) -> np.ndarray:
        base = env.unwrapped
        q_arm = obs["state"][: len(base.arm.arm_joints)].astype(np.float64)
        tcp, rotation = base.kinematics.fk(q_arm)
        yaw_error = self._yaw_error(rotation)
        waypoint = self._plan[min(self._step, len(self._plan) - 1)]
        error = waypoint.position - tcp
        if np.linalg.norm(error) < REACHED and abs(yaw_error) < YAW_REACHED:
            self._held += 1
            if self._held > waypoint.hold_steps and self._step < len(self._plan) - 1:
                self._step, self._held = self._step + 1, 0
        low, high = env.action_space.low, env.action_space.high
        action = np.concatenate([self.gain * error, [yaw_error, waypoint.gripper]])
        return np.clip(action, low, high).astype(np.float32)

    def _yaw_error(self, rotation: np.ndarray) -> float:
        """Turn toward the nearest yaw at which the fingers close on two opposite faces of the cube."""
        current = tcp_yaw(rotation)
        error = float(wrap_angle(self._grasp_yaw - current))
        return float((error + np.pi / 4) % (np.pi / 2) - np.pi / 4)  # the cube looks the same every 90 degrees
