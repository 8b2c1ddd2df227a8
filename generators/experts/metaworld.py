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
    radius (measured: 179/200 seeds before, 99/100 after).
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


# Tasks whose Meta-World policy misses the 90% target for a reason a small correction removes.
CORRECTED_POLICIES = {"stick-pull-v3": _stick_pull_v3}


@register_expert("metaworld/*")
class MetaWorldExpert(ExpertPolicy):
    """The task's `SawyerXxxV3Policy` from `metaworld.policies.ENV_POLICY_MAP` (or its correction)."""

    name = "metaworld-scripted"
    version = "1"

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
