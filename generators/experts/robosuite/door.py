"""The robosuite Door expert: turn the handle lever, pull the door open about its hinge."""
from __future__ import annotations

import numpy as np

from generators.experts.base import register_expert
from generators.experts.robosuite.waypoints import CLOSE, OPEN, Phase, RobosuiteWaypointExpert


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

    version = "4"  # what each version changed: docs/expert-history.md

    turn_step = 0.25  # rad ahead on the lever's arc per step
    pull_step = 0.08  # rad ahead on the door's arc per step
    # Handle turn held while pulling. At 1.0 rad the latch still drags on the frame (a 3 N m pull
    # opens the door 0.03 rad with the handle clamped), from 1.3 rad it is clear; turning
    # that far upright, though, brings most wrists down onto the handle's base, so 1.0 comes first.
    unlocked_at = 1.0
    latch_clear = 1.3
    # Most lever turn (rad) the approach, descent and grasp aim at. Aimed at the live handle, a
    # leading fingertip that lands on the lever pushes it down and the hand chases it to its 1.57 rad
    # end stop, where it slips out of the pads; aimed at its rest (0), fingers that turn it while
    # closing (Panda's, 0.14 rad) close on its top edge. The other two-pad hands turn it less than
    # this before the turn; Jaco's closing fingers turn it further, so Jaco keeps the live aim.
    aim_turn = 0.3
    stuck_steps = 30  # pull steps without the door opening further before turning on
    hover_margin = 0.015  # m between the fingertips and the lever's top while lining up over it
    curled_hover = 0.07  # m, pads over the lever for Jaco's curled fingers, which need no rise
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
