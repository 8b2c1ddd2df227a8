"""The robosuite NutAssemblySquare expert: the square nut carried onto its peg."""
from __future__ import annotations

import numpy as np

from generators.experts.base import register_expert
from generators.experts.robosuite.pick_place import StackExpert
from generators.experts.robosuite.waypoints import CLOSE, HOLD, OPEN, Phase, latched


@register_expert("robosuite/*/NutAssemblySquare")
class NutAssemblySquareExpert(StackExpert):
    """Pinch the square nut's handle (Jaco: a bar of its frame), lift it above the peg, square it up,
    lower it over, let go."""

    version = "5"  # what each version changed: docs/expert-history.md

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
    # handle: gripped at the bar's middle, the nut's weight twists it about the grip and it falls out
    # early in the carry. Success is chaotic in this offset, so it is the centre of mass's, not a
    # tuned value.
    side_grip_along = 0.011
    frame_opening = 0.06  # m between the pads when lowered over the 2.1 cm bar: the thumb over the hole
    # Lowering the nut held by the frame: at the peg the stretched Jaco arm holds its place with a
    # large integral push (kept by every arm, `keep_integral`); it needs up to 0.6 of the action to
    # follow the nut down without sagging back toward the base onto the peg's edge.
    frame_lower_speed = 0.6
    # A nut held by the frame turns about the hand while the carry starts, and its distance to the peg
    # can stop shrinking for 10 steps or more: the default stall would end the carry far short and
    # let the nut go beside the peg.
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
        # press on the table, and the fingers stall open. A swing within `tip_swing_slack` (Jaco's
        # 1 mm) is left to the live depth: cleared for it, Jaco's grip sits too high on the bar.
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
        1.1 cm off its middle, where closing square to the bar lets the nut twist out)."""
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
        the stretched arm loses the nut in the carry or jams it on the peg.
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
