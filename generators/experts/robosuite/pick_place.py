"""Pick-and-place experts for robosuite: Lift, Stack and PickPlaceCan."""
from __future__ import annotations

import numpy as np

from generators.experts.base import register_expert
from generators.experts.robosuite.waypoints import CLOSE, OPEN, Phase, RobosuiteWaypointExpert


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
        # (anywhere from 0.5 to 2 cm holds alike), where at the centre it slides out.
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
