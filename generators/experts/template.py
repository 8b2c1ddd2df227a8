"""Expert for the template embodiment (`template/planar2/reach`): analytic IK, then joint PD torques.

Small and fast on purpose: the farm's own tests drive it through Ray in a fraction of a second per
episode. It reads the target from privileged simulator state (the mocap body), as real experts do.
"""
from __future__ import annotations

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

LINK = 0.2  # both links of the planar arm (envs/_template/template.py)
KP, KD = 6.0, 0.6  # joint PD gains, tuned for the template's 0.5 torque gear and 0.05 damping


def planar_ik(x: float, y: float, elbow_sign: float) -> np.ndarray:
    """Joint angles that put the fingertip of a 2-link planar arm at (x, y)."""
    r2 = x * x + y * y
    cos_q1 = np.clip((r2 - 2 * LINK * LINK) / (2 * LINK * LINK), -1.0, 1.0)
    q1 = elbow_sign * np.arccos(cos_q1)
    q0 = np.arctan2(y, x) - np.arctan2(LINK * np.sin(q1), LINK + LINK * np.cos(q1))
    return np.array([q0, q1])


@register_expert("template/planar2/*")
class Planar2ReachExpert(ExpertPolicy):
    """Drive the joints to the IK solution on the elbow side the arm starts on."""

    name = "template-planar2-ik-pd"
    version = "1"

    def __init__(self, env_id: str):
        self.env_id = env_id
        self._goal = np.zeros(2)

    def reset(self, env, seed: int) -> None:
        sim = env.unwrapped
        x, y = sim.data.mocap_pos[0][:2]
        elbow = 1.0 if sim.data.qpos[1] >= 0 else -1.0
        goal = planar_ik(float(x), float(y), elbow)
        # Unwrap the base angle to the nearest turn so the arm takes the short way round.
        goal[0] = sim.data.qpos[0] + (goal[0] - sim.data.qpos[0] + np.pi) % (2 * np.pi) - np.pi
        self._goal = goal

    def act(self, obs, env) -> np.ndarray:
        q, qd = obs["state"][0:2], obs["state"][2:4]
        torque = KP * (self._goal - q) - KD * qd
        return np.clip(torque, -1.0, 1.0).astype(np.float32)
