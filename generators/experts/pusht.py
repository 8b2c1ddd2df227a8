"""The scripted Push-T expert (gym-pusht ships none): it reads the block's and the goal's poses
(`block_pose`, `goal_pose`) and commands the disk's target position."""
from __future__ import annotations

from typing import Any

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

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


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-6)
