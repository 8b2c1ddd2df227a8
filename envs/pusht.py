"""Push-T (gym-pusht, pymunk 2-D physics): a point-like disk pushing a T block onto a fixed target.

Id `gymnasium/pusht/push-t` wraps gym-pusht's `PushT-v0` (a Gymnasium env, not part of
Gymnasium-Robotics); its own coverage threshold is the success, and its pymunk bodies are the
simulator state for replay.
"""
from __future__ import annotations

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

PUSHT = EmbodimentSpec(
    sim="gymnasium",
    robot="pusht",
    state_names=("agent_x", "agent_y", "agent_vx", "agent_vy"),
    # Where the disk's PD controller drives it, in the 512 x 512 workspace's pixel units.
    action_names=("target_x", "target_y"),
    action_space_kind="pos_target_2d",
    action_low=(0.0, 0.0),
    action_high=(512.0, 512.0),
    cameras=("top",),
    control_hz=10.0,
    robot_model="pusht-disk",
    description="Push-T: a point-like disk pushing a T block onto a fixed target (gym-pusht, pymunk 2-D physics)",
)
PUSHT_TASKS = (
    TaskSpec("push-t", "push the grey T block onto the green T target", 300, {"gym_id": "gym_pusht/PushT-v0"}),
)


@register(PUSHT, PUSHT_TASKS, requires=("gym_pusht", "pymunk", "pygame", "shapely", "cv2"),
          install_hint="pip install gym-pusht")
class PushTEnv(FarmEnv):
    """gym-pusht's PushT-v0; success is its own coverage threshold (T over the target > 95%)."""

    def _setup(self) -> None:
        import os

        import gymnasium

        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)

        self.sim_env = gymnasium.make(
            self.env_spec.task.options["gym_id"], obs_type="state", render_mode="rgb_array",
            observation_width=self.image_size, observation_height=self.image_size, disable_env_checker=True,
        ).unwrapped
        self._coverage = 0.0

    def _reset_sim(self, seed, options) -> None:
        self.sim_env.reset(seed=seed)  # its np_random draws the disk and the block pose
        self._coverage = self.sim_env._get_coverage()

    def _apply_action(self, action) -> float:
        _, reward, _, _, info = self.sim_env.step(action.astype(np.float64))
        self._coverage = float(info["coverage"])  # the env just computed it; polygon overlap is not free
        return float(reward)

    def _get_state(self) -> np.ndarray:
        agent = self.sim_env.agent
        return np.array([*agent.position, *agent.velocity])

    def _render_camera(self, camera: str) -> np.ndarray:
        return np.ascontiguousarray(self.sim_env._render(), dtype=np.uint8)

    def _evaluate(self) -> dict:
        return {"success": self._coverage > self.sim_env.success_threshold, "coverage": self._coverage}

    # Privileged, for experts and analysis.
    def block_pose(self) -> np.ndarray:
        block = self.sim_env.block
        return np.array([*block.position, block.angle])

    def goal_pose(self) -> np.ndarray:
        return np.asarray(self.sim_env.goal_pose, dtype=np.float64).copy()

    def get_sim_state(self) -> np.ndarray:
        agent, block = self.sim_env.agent, self.sim_env.block
        return np.array([*agent.position, *agent.velocity, *block.position, block.angle, *block.velocity,
                         block.angular_velocity], dtype=np.float64)

    def set_sim_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (10,):
            raise ValueError(f"{self.env_spec.id}: sim state has shape {state.shape}, expected (10,)")
        env = self.sim_env
        env.agent.position, env.agent.velocity = tuple(state[0:2]), tuple(state[2:4])
        # Angle before position: pymunk rotates a body about its centre of gravity.
        env.block.angle, env.block.position = state[6], tuple(state[4:6])
        env.block.velocity, env.block.angular_velocity = tuple(state[7:9]), state[9]
        for body in (env.agent, env.block):
            env.space.reindex_shapes_for_body(body)
        self._coverage = env._get_coverage()
