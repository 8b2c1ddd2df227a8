"""Scripted experts for the Gymnasium-Robotics Fetch tasks (reach, push, pick-and-place, slide).

The Fetch experts read privileged positions from the env (`gripper_position`, `object_position`,
`goal_position`) and steer the gripper's mocap target with the 4-D action (1.0 = 5 cm). Each is a
closed-loop state machine whose phase is recomputed from the scene every step, so a slipped block is
approached again instead of being chased blindly. Push-T's expert is in `generators/experts/pusht.py`.

Adroit (`gymnasium/adroit/*`) has no expert: no scripted policy exists for the hand, and its human
demonstrations (D4RL/Minari) cannot be downloaded here.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

STEP = 0.05  # metres of mocap motion per unit action (FetchEnv._set_action)
OPEN, CLOSED = 1.0, -1.0
CONTROL_DT = 0.04  # seconds per env step (20 substeps of 2 ms)
BLOCK_HALF = 0.025  # half the block's edge (push.xml, pick_and_place.xml)


def move_toward(gripper: np.ndarray, target: np.ndarray, gripper_cmd: float, gain: float = 1.0) -> np.ndarray:
    """The action that moves the gripper toward `target` at most 5 cm per step."""
    delta = np.clip(gain * (np.asarray(target) - gripper) / STEP, -1.0, 1.0)
    return np.append(delta, gripper_cmd).astype(np.float32)


class FetchExpert(ExpertPolicy):
    """Reads the scene's privileged positions; each task's `plan` turns them into an action."""

    version = "1"

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id

    def act(self, obs: dict[str, Any], env) -> np.ndarray:
        scene = env.unwrapped
        return self.plan(scene.gripper_position(), scene.goal_position(), scene)

    def plan(self, gripper: np.ndarray, goal: np.ndarray, scene) -> np.ndarray:
        raise NotImplementedError


@register_expert("gymnasium/fetch/reach")
class FetchReachExpert(FetchExpert):
    """Straight to the goal."""

    name = "fetch-reach-scripted"

    def plan(self, gripper, goal, scene):
        return move_toward(gripper, goal, 0.0)


@register_expert("gymnasium/fetch/push")
class FetchPushExpert(FetchExpert):
    """Go behind the block (seen from the goal) above it, lower to its height, push it to the goal."""

    name = "fetch-push-scripted"
    approach_height = 0.06  # clearance over the block while moving behind it
    behind = BLOCK_HALF + 0.03  # gripper centre stays this far behind the block's centre
    on_line = 0.015  # how close (xy) to the start of the push before lowering

    def plan(self, gripper, goal, scene):
        block = scene.object_position()
        direction = _unit(goal[:2] - block[:2])
        aim = self.aim(block, direction)
        if self._pushing(gripper, aim, direction):
            return self.push(gripper, aim, goal, direction)
        return self.approach(gripper, aim, direction)

    def aim(self, block, direction) -> np.ndarray:
        """Where the gripper treats the block as being when it lines up and pushes."""
        return block

    def approach(self, gripper, block, direction) -> np.ndarray:
        """Up, over to the start of the push line, then down behind the block."""
        start = np.append(block[:2] - direction * self.behind, block[2])
        clear = block[2] + self.approach_height
        if np.linalg.norm(gripper[:2] - start[:2]) > self.on_line:
            if gripper[2] < clear - 0.015:
                return move_toward(gripper, np.append(gripper[:2], clear), 0.0)
            return move_toward(gripper, np.append(start[:2], clear), 0.0)
        return move_toward(gripper, start, 0.0)

    def push(self, gripper, block, goal, direction) -> np.ndarray:
        # The gripper's target is where it is when the block's centre reaches the goal.
        push_to = np.append(goal[:2] - direction * self.behind, block[2])
        return move_toward(gripper, push_to, 0.0, gain=0.6)

    def _pushing(self, gripper, block, direction) -> bool:
        """Gripper is low, behind the block and on the push line."""
        rel = block[:2] - gripper[:2]
        along = float(rel @ direction)
        across = abs(float(rel @ np.array([-direction[1], direction[0]])))
        return abs(gripper[2] - block[2]) < 0.02 and 0.0 < along < self.behind + 0.02 and across < 0.02


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-6)


@register_expert("gymnasium/fetch/pick-and-place")
class FetchPickAndPlaceExpert(FetchExpert):
    """Open above the block, descend, close, then carry it to the goal (on the table or in the air)."""

    name = "fetch-pick-and-place-scripted"
    hover = 0.08
    _closing_steps = 0  # steps since the fingers were told to close

    def reset(self, env, seed: int) -> None:
        self._closing_steps = 0

    def plan(self, gripper, goal, scene):
        block = scene.object_position()
        fingers = scene.finger_width()
        xy_error = np.linalg.norm(gripper[:2] - block[:2])
        grasped = self._closing_steps >= 3 and fingers > 0.02 and np.linalg.norm(gripper - block) < 0.03
        if grasped:
            return move_toward(gripper, goal, CLOSED)
        if self._closing_steps > 0 or (xy_error < 0.01 and abs(gripper[2] - block[2]) < 0.01):
            self._closing_steps += 1
            if self._closing_steps > 8:  # closed on nothing: open and try again
                self._closing_steps = 0
            return move_toward(gripper, block, CLOSED)
        if xy_error > 0.01:
            return move_toward(gripper, np.append(block[:2], block[2] + self.hover), OPEN)
        return move_toward(gripper, block, OPEN)


# The corner shift (metres, left of the push line) that sends a puck at rest along the push line,
# by the line's angle to x (degrees; mirrored for negative angles). Measured on this table by
# striking at full speed with shifts 2.5 mm apart and reading off where the launch angle equals the
# line's: between 5 and 40 degrees the fingers' corner leads, near 45 their front corner meets the
# puck square on, beyond 50 their side face pushes.
CORNER_SHIFTS = (
    (0, 0.0), (5, -0.0136), (10, -0.0122), (15, -0.0109), (20, -0.0091), (25, -0.0074),
    (30, -0.0060), (35, -0.0041), (40, -0.0021), (45, -0.0004), (50, 0.0055), (55, 0.0045),
    (60, 0.0044), (65, 0.0050), (70, 0.0052), (90, 0.0),
)
_DIAGONALS = np.array([[1.0, 1.0], [1.0, -1.0]]) / np.sqrt(2.0)  # xy <-> diagonal axes (its own inverse)


def slide_launch_velocity(displacement: np.ndarray, axis_deceleration: float) -> np.ndarray:
    """The puck velocity whose free slide on the Fetch table stops `displacement` (xy) away.

    MuJoCo's default pyramidal friction cone gives the table-puck contact a diamond of friction
    forces (|fx| + |fy| <= mu N): a puck sliding along x or y decelerates at mu g, one sliding along
    a diagonal at mu g / sqrt(2), and each diagonal component of the velocity decays on its own at
    that rate. So a puck struck toward the goal curves toward the nearer diagonal; launched with
    this velocity it ends where it should.
    """
    rate = axis_deceleration / np.sqrt(2.0)
    along = _DIAGONALS @ np.asarray(displacement, float)[:2]
    speed = np.sign(along) * np.sqrt(2.0 * rate * np.abs(along))
    return _DIAGONALS @ speed


def slide_path(velocity: np.ndarray, axis_deceleration: float, points: int = 60) -> np.ndarray:
    """Positions (relative to the start) of a puck sliding freely from `velocity` until it stops."""
    rate = axis_deceleration / np.sqrt(2.0)
    speed = _DIAGONALS @ np.asarray(velocity, float)
    stop = np.abs(speed) / rate  # each diagonal component stops on its own
    t = np.minimum(np.linspace(0.0, float(stop.max()), points)[:, None], stop[None, :])
    return (speed * t - np.sign(speed) * 0.5 * rate * t**2) @ _DIAGONALS


@register_expert("gymnasium/fetch/slide")
class FetchSlideExpert(FetchPushExpert):
    """Strike the puck so that its curved free slide passes over the goal; shove it closer first
    when the goal lies beyond one strike's reach.

    The table's friction is a diamond (see `slide_launch_velocity`): a struck puck curves toward the
    nearer diagonal, which made strikes aimed at the goal pass 5-8 cm beside the far ones. The
    expert strikes along the direction whose modelled path (`slide_path`) passes closest to the
    goal at the speed a full strike gives (goals past the strike's stop are met on the way, as
    success is checked every step). A flat face pushes the puck along the face's normal, so the
    gripper is shifted sideways by a measured amount (`CORNER_SHIFTS`) that makes the launch angle
    equal the strike's. The arm cannot move the gripper faster than ~0.75 m/s, and slows as it
    stretches, so a strike launches the puck at ~1 m/s at most, which slides ~0.55 m along x: a
    goal needing more is reached by a gentle first strike that parks the puck nearer (x ~1.12 m,
    where the arm still strikes at full speed) and a full strike from there. A puck that stopped
    short is struck again.
    """

    name = "fetch-slide-scripted"
    version = "3"  # what each version changed: docs/expert-history.md
    behind = 0.025 + 0.03  # puck radius + clearance
    run_ahead = 0.4  # metres the puck may slide ahead of the gripper and still count as pushed
    axis_deceleration = 0.85  # m/s^2 of a puck sliding along x (the measured 0.94, less the slow creep at the end)
    strike_speed = 1.15  # m/s the aim assumes a full strike launches the puck at
    strike_excess = 2.5  # near goals are struck this much harder than needed, so they are met on the way
    speed_gain, speed_offset = 1.13, 0.1  # launch speed (m/s) ~ 1.13 x command - 0.1, measured
    one_strike_speed = 1.05  # m/s: a goal needing a faster launch gets a shove first
    launch_x = 1.12  # where a shove parks the puck (m): beyond it the arm's strikes get slower
    rest = 0.004  # metres per step under which the puck counts as stopped

    def __init__(self, env_id: str) -> None:
        super().__init__(env_id)
        self.reset(None, 0)

    def reset(self, env, seed: int) -> None:
        self._last_puck: np.ndarray | None = None
        self._stage = "plan"  # plan -> (shove -> settle ->) strike
        self._waypoint: np.ndarray | None = None
        self._speed = 0.0

    def plan(self, gripper, goal, scene):
        puck = scene.object_position()
        moved = 0.0 if self._last_puck is None else float(np.linalg.norm(puck[:2] - self._last_puck[:2]))
        self._last_puck = puck
        if self._stage == "plan":
            self._stage = self._first_stage(puck, goal)
        if self._stage == "shove":
            if moved <= self.rest:
                velocity = slide_launch_velocity(self._waypoint - puck[:2], self.axis_deceleration)
                return self._strike(gripper, puck, velocity)
            self._stage = "settle"
        if self._stage == "settle":
            if moved > self.rest:  # wait behind the sliding puck for the strike at the goal
                direction = _unit(slide_launch_velocity(goal[:2] - puck[:2], self.axis_deceleration))
                return self.approach(gripper, self.aim(puck, direction), direction)
            self._stage = "strike"
        return self._strike(gripper, puck, self._strike_velocity(puck, goal))

    def _first_stage(self, puck, goal) -> str:
        """'shove' (and where to) when one strike cannot reach the goal, else 'strike'."""
        displacement = goal[:2] - puck[:2]
        if np.linalg.norm(slide_launch_velocity(displacement, self.axis_deceleration)) <= self.one_strike_speed:
            return "strike"
        toward = _unit(displacement)
        self._waypoint = puck[:2] + toward * max(0.03, (self.launch_x - puck[0]) / max(toward[0], 0.3))
        return "shove"

    def _strike_velocity(self, puck, goal) -> np.ndarray:
        """The launch velocity, at the speed a strike gives, whose modelled path passes closest to the goal."""
        displacement = goal[:2] - puck[:2]
        needed = slide_launch_velocity(displacement, self.axis_deceleration)
        speed = min(self.strike_speed, float(np.linalg.norm(needed)) * self.strike_excess)
        heading = float(np.arctan2(needed[1], needed[0]))
        best, best_miss = needed, np.inf
        for angle in heading + np.radians(np.arange(-30.0, 30.1, 1.0)):
            velocity = speed * np.array([np.cos(angle), np.sin(angle)])
            miss = float(np.min(np.linalg.norm(slide_path(velocity, self.axis_deceleration) - displacement, axis=1)))
            if miss < best_miss:
                best, best_miss = velocity, miss
        return best

    def _strike(self, gripper, puck, velocity) -> np.ndarray:
        """Line up behind the puck for `velocity` and strike, or keep pushing if already striking."""
        direction = _unit(velocity)
        self._speed = float(np.linalg.norm(velocity))
        aim = self.aim(puck, direction)
        if self._pushing(gripper, aim, direction):
            return self.push(gripper, aim, None, direction)
        return self.approach(gripper, aim, direction)

    def aim(self, puck, direction) -> np.ndarray:
        """The puck's centre shifted sideways, so the puck leaves along the push line."""
        aim = puck.copy()
        aim[:2] += np.array([-direction[1], direction[0]]) * self.corner_shift(direction)
        return aim

    def corner_shift(self, direction: np.ndarray) -> float:
        """Sideways offset (metres, left of the push line) of the gripper that makes a puck at rest
        leave along the push line (`CORNER_SHIFTS`)."""
        angle = float(np.degrees(np.arctan2(direction[1], direction[0])))
        angles, shifts = zip(*CORNER_SHIFTS)
        return float(np.sign(angle)) * float(np.interp(abs(angle), angles, shifts))

    def push(self, gripper, block, goal, direction) -> np.ndarray:
        """Move along the push line at the command that launches the puck at the planned speed."""
        command = min((self._speed + self.speed_offset) / self.speed_gain, 1.0)
        rel = block[:2] - gripper[:2]
        across = rel - direction * float(rel @ direction)  # steer back onto the push line
        xy = direction * command + across / STEP
        z = (block[2] - gripper[2]) / STEP
        return np.append(np.clip([*xy, z], -1.0, 1.0), 0.0).astype(np.float32)

    def _pushing(self, gripper, block, direction) -> bool:
        """Gripper is low and behind the puck on the push line; the puck may have run ahead."""
        rel = block[:2] - gripper[:2]
        along = float(rel @ direction)
        across = abs(float(rel @ np.array([-direction[1], direction[0]])))
        return abs(gripper[2] - block[2]) < 0.02 and 0.0 < along < self.run_ahead and across < 0.03
