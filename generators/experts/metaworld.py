"""Meta-World's own scripted policies (metaworld.policies) as the experts of every metaworld env.

Each policy reads Meta-World's full 39-D observation (object and goal poses), which the env keeps
privileged: the expert gets it from `env.unwrapped.privileged_observation()`, the policy never
sees the farm's proprioception-only state.
"""
from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

ENV_PREFIX = "metaworld/sawyer/"

# The policies' proportional gains saturate on purpose (the env clips to [-1, 1]); Meta-World warns
# on every such step, which would flood a generation log.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", module=r"metaworld\.policies")


def _stick_pull_v3():
    """Meta-World's stick-pull policy, steering the thermos handle (not the hand) onto the goal's y.

    The original pulls the hand to the goal; the handle trails it by 2-3 cm in y, and with the arm
    at its reach limit in x that leaves about one episode in ten just outside the 12 cm success
    radius.
    """
    from metaworld.policies import SawyerStickPullV3Policy

    class StickPullV3Policy(SawyerStickPullV3Policy):
        @staticmethod
        def _desired_pos(o_d):
            target = np.array(SawyerStickPullV3Policy._desired_pos(o_d), dtype=np.float64)
            if abs(o_d["stick_pos"][0] - o_d["obj_pos"][0]) <= 0.04:  # the policy's pulling phase
                target[1] += o_d["hand_pos"][1] - o_d["obj_pos"][1]
            return target

    return StickPullV3Policy()


def _box_close_v3():
    """Meta-World's box-close policy, carrying the lid once it is lifted instead of re-centring on it.

    The original's first phase ("hand more than 1 cm from the lid in xy: go above it") also fires
    after the grasp: a lid held 1-2 cm off the fingers' centre makes the hand chase its own load, at
    half grip, off to the workspace edge (how all its failures go). Here a lifted lid near the
    hand is carried, gripped, with its offset from the hand taken out of the target.
    """
    from metaworld.policies import SawyerBoxCloseV3Policy

    class BoxCloseV3Policy(SawyerBoxCloseV3Policy):
        @staticmethod
        def _carrying(o_d) -> bool:
            hand, lid = o_d["hand_pos"], o_d["lid_pos"]
            lifted = lid[2] > LID_LIFTED_Z
            return bool(lifted and np.linalg.norm(hand[:2] - lid[:2]) < BOX_CLOSE_HOLD_RADIUS and 0.03 < hand[2] - lid[2] < BOX_CLOSE_HOLD_HEIGHT)

        @staticmethod
        def _desired_pos(o_d):
            if not BoxCloseV3Policy._carrying(o_d):
                return SawyerBoxCloseV3Policy._desired_pos(o_d)
            hand = o_d["hand_pos"]
            if abs(hand[2] - BOX_CLOSE_CARRY_Z) > 0.04:  # lift straight up first, clear of the box's rim
                return np.array([hand[0], hand[1], BOX_CLOSE_CARRY_Z])
            # The hand's target is where it is when the lid (not the hand) is above the box.
            offset = hand[:2] - o_d["lid_pos"][:2]
            return np.array([*(o_d["box_pos"] + offset), BOX_CLOSE_CARRY_Z])

        @staticmethod
        def _grab_effort(o_d) -> float:
            if BoxCloseV3Policy._carrying(o_d):
                return 1.0
            return SawyerBoxCloseV3Policy._grab_effort(o_d)

    return BoxCloseV3Policy()


LID_LIFTED_Z = 0.03  # the lid's centre rests at about 0.015 m on the table
BOX_CLOSE_CARRY_Z = 0.15  # the original's hand height over the box
BOX_CLOSE_HOLD_RADIUS = 0.04  # a lifted lid this near the hand (xy) is held; farther, the original regrasps it
BOX_CLOSE_HOLD_HEIGHT = 0.085  # hand over a held lid's centre: about 0.07 (a lid caught on the rim: 0.09+)


def _soccer_v3():
    """A soccer policy that cages the ball between the open fingers, drags it in front of the goal
    and pushes it in.

    Meta-World's policy lowers the hand wherever it happens to be, then pushes the ball from its
    side: a hand that comes down on or next to the ball knocks it off, often past the goal's x, and
    the policy pushes it on to the workspace edge (how all its failures go). A flat finger only
    pushes the ball along its own normal (+y from behind, +-x from the side), and the ball then rolls
    on almost without friction, so a diagonal push cannot aim it. This policy lowers the open
    fingers around the ball, closes them, drags the ball to a point straight in front of the goal,
    opens and pushes it in with the rear finger.
    """
    from metaworld.policies import SawyerSoccerV3Policy
    from metaworld.policies.action import Action
    from metaworld.policies.policy import move

    class SoccerV3Policy(SawyerSoccerV3Policy):
        def get_action(self, obs):
            o_d = self._parse_obs(obs)
            ball_velocity = o_d["ball_pos"] - obs[22:25]  # the observation's second half is the previous frame
            target, grab = _soccer_plan(o_d["hand_pos"], float(obs[3]), o_d["ball_pos"], ball_velocity, o_d["goal_pos"])
            action = Action({"delta_pos": np.arange(3), "grab_effort": 3})
            action["delta_pos"] = move(o_d["hand_pos"], to_xyz=target, p=SOCCER_GAIN)
            action["grab_effort"] = grab
            return action.array

    return SoccerV3Policy()


SOCCER_GAIN = 25.0  # Meta-World's own proportional gain
SOCCER_TRAVEL_Z = 0.12  # hand height at which the fingers' tips (4.5 cm below) clear the ball (top at 0.052)
SOCCER_LOW_Z = 0.05  # the hand's lower limit: the fingers then reach down past the ball's centre
SOCCER_AIM_TOLERANCE = 0.02  # a ball this close to the goal's x is pushed straight in (its posts: +-0.1 m)
SOCCER_RELEASE_TOLERANCE = 0.006  # a dragged ball is let go this close to the goal's x, at rest
SOCCER_KICK_TO = 0.09  # the hand stops this far in front of the goal's centre (the goal's roof)
SOCCER_PUSH_CONTACT = 0.044  # hand-to-ball centres when the closed fingers touch the ball
OPEN, CLOSE = -1.0, 1.0
SOCCER_LEAD_STEPS = 3
SOCCER_CLAMPED = 0.7  # finger opening (observation[3]) once closed on the ball


def _soccer_plan(hand, fingers, ball, ball_velocity, goal) -> tuple[np.ndarray, float]:
    """Hand target and grip for one step, from where the hand, the ball and the goal are now."""
    rel = ball[:2] - hand[:2]
    clamped = _soccer_caged(hand, rel) and fingers < SOCCER_CLAMPED
    settled = abs(ball[0] - goal[0]) < SOCCER_RELEASE_TOLERANCE and np.linalg.norm(ball_velocity[:2]) < 0.001
    if abs(ball[0] - goal[0]) < SOCCER_AIM_TOLERANCE and not (clamped and not settled):
        return _soccer_kick(hand, fingers, ball, goal)
    if not _soccer_caged(hand, rel):
        return _soccer_cage(hand, fingers, ball, ball_velocity)
    if fingers > SOCCER_CLAMPED:  # closing: stay until the fingers hold the ball
        return np.array([*ball[:2], SOCCER_LOW_Z - 0.02]), CLOSE
    # Clamped: drag the ball sideways, hand offset kept, until it is straight in front of the goal.
    return np.array([goal[0] - rel[0], hand[1], SOCCER_LOW_Z - 0.02]), CLOSE


def _soccer_caged(hand, rel) -> bool:
    """The ball stands between the hand's two fingers."""
    return bool(hand[2] < SOCCER_LOW_Z + 0.01 and abs(rel[0]) < 0.015 and abs(rel[1]) < 0.03)


def _soccer_cage(hand, fingers, ball, ball_velocity) -> tuple[np.ndarray, float]:
    """Over the ball with the fingers open, then down either side of it."""
    rel = ball[:2] - hand[:2]
    ahead = ball[:2] + ball_velocity[:2] * SOCCER_LEAD_STEPS  # a rolling ball is met where it will be
    if np.linalg.norm(rel) > 0.008:  # over the ball, high enough to pass above it
        if hand[2] < SOCCER_TRAVEL_Z - 0.02 and np.linalg.norm(rel) > 0.03:
            return np.array([*hand[:2], SOCCER_TRAVEL_Z]), OPEN
        return np.array([*ahead, max(hand[2], SOCCER_TRAVEL_Z)]), OPEN
    if fingers < 0.9:  # open fully before lowering the fingers either side of the ball
        return np.array([*ahead, hand[2]]), OPEN
    return np.array([*ahead, SOCCER_LOW_Z - 0.02]), OPEN


def _soccer_kick(hand, fingers, ball, goal) -> tuple[np.ndarray, float]:
    """Release the ball, go behind it and push it, fingers closed, straight into the goal."""
    rel = ball[:2] - hand[:2]
    low = hand[2] < SOCCER_LOW_Z + 0.01
    if low and abs(rel[0]) < 0.012 and SOCCER_PUSH_CONTACT - 0.02 < rel[1] < SOCCER_PUSH_CONTACT + 0.05:
        return np.array([goal[0], goal[1] - SOCCER_KICK_TO, SOCCER_LOW_Z - 0.02]), CLOSE
    if _soccer_caged(hand, rel) and fingers < 0.9:  # let go before rising
        return np.array([*hand[:2], SOCCER_LOW_Z - 0.02]), OPEN
    start = np.array([ball[0], ball[1] - SOCCER_PUSH_CONTACT - 0.01])
    if np.linalg.norm(hand[:2] - start) > 0.01:
        if hand[2] < SOCCER_TRAVEL_Z - 0.02:
            return np.array([*hand[:2], SOCCER_TRAVEL_Z]), CLOSE
        return np.array([*start, SOCCER_TRAVEL_Z]), CLOSE
    return np.array([*start, SOCCER_LOW_Z - 0.02]), CLOSE


# Tasks whose Meta-World policy misses the 90% target for a reason a small correction removes.
CORRECTED_POLICIES = {"stick-pull-v3": _stick_pull_v3, "box-close-v3": _box_close_v3, "soccer-v3": _soccer_v3}


@register_expert("metaworld/*")
class MetaWorldExpert(ExpertPolicy):
    """The task's `SawyerXxxV3Policy` from `metaworld.policies.ENV_POLICY_MAP` (or its correction)."""

    name = "metaworld-scripted"
    version = "2"  # what each version changed: docs/expert-history.md

    def __init__(self, env_id: str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        task = env_id.removeprefix(ENV_PREFIX)
        if task not in ENV_POLICY_MAP:
            raise KeyError(f"Meta-World has no scripted policy for {env_id!r}; known tasks: {sorted(ENV_POLICY_MAP)}")
        self.env_id = env_id
        self._policy = CORRECTED_POLICIES[task]() if task in CORRECTED_POLICIES else ENV_POLICY_MAP[task]()

    def act(self, obs: dict[str, Any], env) -> np.ndarray:
        privileged = env.unwrapped.privileged_observation()
        action = self._policy.get_action(privileged)
        return np.clip(np.asarray(action, np.float32), -1.0, 1.0)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "policy": type(self._policy).__name__}
