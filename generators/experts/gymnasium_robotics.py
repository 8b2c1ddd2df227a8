"""Scripted experts for the Gymnasium-Robotics Fetch tasks (reach, push, pick-and-place, slide) and
gym-pusht's Push-T.

The Fetch experts read privileged positions from the env (`gripper_position`, `object_position`,
`goal_position`) and steer the gripper's mocap target with the 4-D action (1.0 = 5 cm). Each is a
closed-loop state machine whose phase is recomputed from the scene every step, so a slipped block is
approached again instead of being chased blindly. The Push-T expert reads the block's and the
goal's poses (`block_pose`, `goal_pose`) and commands the disk's target position.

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
    short is struck again. 38/50 seeds before, 45/50 after (117/150 and 132/150 on seeds 150-299).
    """

    name = "fetch-slide-scripted"
    version = "3"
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


# ---- Push-T -----------------------------------------------------------------------------------
DISK_RADIUS = 15.0  # gym-pusht's agent
ARENA = (5.0, 506.0)  # the walls' lines (pixels)
# The T's outline in its body frame (gym-pusht's add_tee at scale 30), counter-clockwise, and its
# centre of mass: the bar's and the stem's centroids averaged.
T_OUTLINE = ((-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30))
T_CENTRE = np.array([0.0, 45.0])


def _t_contacts(spacing: float = 6.0, corner_margin: float = 4.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Points along the T's edges (body frame), each with its outward normal."""
    contacts = []
    for i, a in enumerate(T_OUTLINE):
        a, b = np.array(a, float), np.array(T_OUTLINE[(i + 1) % len(T_OUTLINE)], float)
        length = float(np.linalg.norm(b - a))
        tangent = (b - a) / length
        normal = np.array([tangent[1], -tangent[0]])  # outward: the outline runs counter-clockwise
        for s in np.arange(corner_margin, length - corner_margin + 1e-6, spacing):
            contacts.append((a + tangent * s, normal))
    return contacts


T_CONTACTS = _t_contacts()


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _wrap(angle: float) -> float:
    return (angle + np.pi) % (2 * np.pi) - np.pi


@register_expert("gymnasium/pusht/push-t")
class PushTExpert(ExpertPolicy):
    """Push the T where a push best reduces its pose error, going around it to get there.

    The block has no inertia to speak of (gym-pusht damps all velocity every step), so a push at
    an edge point p along the edge's inward normal u moves the T's centre along u and turns it by
    m (r x u) / I, r = p - centre. Every step scores each reachable edge point by how much such a
    push reduces |position error|^2 + (60 px x angle error)^2, keeps pushing where it pushed last
    while that still helps (a change of contact costs a trip around the block), and otherwise moves
    the disk there along the shortest path around the T (its outline grown by the disk's radius).
    Pushes shrink with the error. Success needs the T over 95% of the target.
    """

    name = "pusht-scripted"
    version = "1"
    angle_weight = 60.0  # px of position error worth one radian of angle error (the T's half-size)
    keep_bonus = 3.0  # score factor of the contact pushed last
    max_push, min_push = 30.0, 1.5  # px per step
    max_routes = 10  # contacts tried per step before stepping back
    move_step = 80.0  # px per step while travelling

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id
        self._contact: int | None = None

    def reset(self, env, seed: int) -> None:
        self._contact = None

    def act(self, obs: dict[str, Any], env) -> np.ndarray:
        from shapely.geometry import Polygon

        scene = env.unwrapped
        disk = np.asarray(obs["state"][:2], np.float64)
        pose, goal = scene.block_pose(), scene.goal_pose()
        turn = _rotation(pose[2])
        centre = pose[:2] + turn @ T_CENTRE
        position_error = goal[:2] + _rotation(goal[2]) @ T_CENTRE - centre
        angle_error = _wrap(goal[2] - pose[2])
        block = Polygon([tuple(pose[:2] + turn @ np.array(p, float)) for p in T_OUTLINE])
        body = scene.sim_env.block
        pushes = self._ranked_pushes(pose, turn, centre, position_error, angle_error, body.mass / body.moment, block)
        target = self._next_target(disk, pushes, position_error, angle_error, block, centre)
        return np.clip(target, 0.0, 512.0).astype(np.float32)

    def _ranked_pushes(self, pose, turn, centre, position_error, angle_error, mass_per_inertia, block):
        """(index, contact point, push direction, disk start) for every reachable edge point, best first."""
        from shapely.geometry import Point

        scored = []
        for index, (local_point, local_normal) in enumerate(T_CONTACTS):
            point, normal = pose[:2] + turn @ local_point, turn @ local_normal
            push = -normal
            start = point + normal * (DISK_RADIUS + 1.5)
            if not _inside_arena(start, DISK_RADIUS + 2.0) or block.distance(Point(*start)) < DISK_RADIUS + 0.5:
                continue  # against a wall, or in the T's inner corner where the disk cannot touch
            r = point - centre
            turn_rate = mass_per_inertia * (r[0] * push[1] - r[1] * push[0])
            by_position = float(position_error @ push)
            by_angle = self.angle_weight**2 * angle_error * turn_rate
            bonus = self.keep_bonus if index == self._contact else 1.0
            # When no push helps both, one that fixes either error at the other's expense.
            scored.append((bonus * (by_position + by_angle), bonus * 0.5 * max(by_position, by_angle),
                           (index, point, push, start)))
        if not scored:
            return []
        key = 0 if max(s[0] for s in scored) > 0 else 1
        return [s[2] for s in sorted(scored, key=lambda s: -s[key])]

    def _next_target(self, disk, pushes, position_error, angle_error, block, centre) -> np.ndarray:
        unreachable: list[np.ndarray] = []
        tried = 0
        for index, point, push, start in pushes:
            if any(np.linalg.norm(start - u) < 25.0 for u in unreachable):
                continue  # beside a start already found unreachable
            tried += 1
            if tried > self.max_routes:
                break
            rel = disk - start
            along = float(rel @ push)
            if np.linalg.norm(rel - along * push) < 3.0 and -4.0 < along < 15.0:  # at the contact: push
                self._contact = index
                error = np.hypot(np.linalg.norm(position_error), self.angle_weight * angle_error)
                return disk + push * (np.clip(0.5 * error, self.min_push, self.max_push) + max(0.0, -along))
            waypoint = self._route(disk, start, block)
            if waypoint is not None:
                self._contact = index
                return waypoint
            unreachable.append(start)
        self._contact = None
        away = _unit(disk - centre)  # boxed in between the T and a wall: back off and look again
        return _clip_to_arena(disk + away * 15.0)

    def _route(self, disk, start, block) -> np.ndarray | None:
        """The next waypoint of the shortest path from the disk to `start` that keeps the disk off
        the T (a visibility graph over the T's corners grown by the disk's radius), or None."""
        from shapely.geometry import LineString

        def clear(p, q) -> bool:
            if p is disk:  # the disk may be touching the T already: ignore its first 4 px
                p = p + (q - p) * min(1.0, 4.0 / max(float(np.linalg.norm(q - p)), 1e-9))
                return LineString([tuple(p), tuple(q)]).distance(block) > DISK_RADIUS - 1.0
            return LineString([tuple(p), tuple(q)]).distance(block) > DISK_RADIUS + 0.5

        if clear(disk, start):
            return self._toward(disk, start)
        grown = block.buffer(DISK_RADIUS + 6.0, join_style=2)  # mitred: one node per corner
        corners = [_clip_to_arena(np.array(c)) for c in list(grown.exterior.coords)[:-1]]
        nodes = [disk, *corners, start]
        first_hop = _shortest_first_hop(nodes, clear)
        return None if first_hop is None else self._toward(disk, nodes[first_hop])

    def _toward(self, disk, point) -> np.ndarray:
        step = point - disk
        return disk + step * min(1.0, self.move_step / max(float(np.linalg.norm(step)), 1e-9))


def _shortest_first_hop(nodes: list[np.ndarray], clear) -> int | None:
    """Dijkstra from nodes[0] to nodes[-1] over the edges `clear` allows; the first node after
    nodes[0] on the shortest path, or None when nodes[-1] cannot be reached."""
    n = len(nodes)
    dist, previous, done = [np.inf] * n, [-1] * n, [False] * n
    dist[0] = 0.0
    for _ in range(n):
        i = min((k for k in range(n) if not done[k]), key=lambda k: dist[k])
        if dist[i] == np.inf or i == n - 1:
            break
        done[i] = True
        for j in range(n):
            if not done[j] and clear(nodes[i], nodes[j]):
                d = dist[i] + float(np.linalg.norm(nodes[j] - nodes[i]))
                if d < dist[j]:
                    dist[j], previous[j] = d, i
    if dist[-1] == np.inf:
        return None
    j = n - 1
    while previous[j] != 0:
        j = previous[j]
    return j


def _inside_arena(point: np.ndarray, margin: float) -> bool:
    return bool(np.all(point > ARENA[0] + margin) and np.all(point < ARENA[1] - margin))


def _clip_to_arena(point: np.ndarray) -> np.ndarray:
    return np.clip(point, ARENA[0] + DISK_RADIUS + 1.0, ARENA[1] - DISK_RADIUS - 1.0)
