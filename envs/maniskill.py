"""ManiSkill3 table-top tasks on CPU: PhysX CPU simulation, SAPIEN rendering through Vulkan.

One ManiSkill env (num_envs=1, `pd_joint_pos` control, the mode its shipped motion-planning
solutions use) behind the farm's contract. Torch tensors become numpy at this boundary.

SAPIEN needs a Vulkan device even for state-only simulation; on CPU machines that is the
project's Mesa lavapipe in .deps/mesa (scripts/install-system.sh), chosen by
`envs.rendering.vulkan_icd()` before sapien is imported. `render_backend="gpu"` uses a GPU
renderer instead (see docs/envs/maniskill.md).
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

TCP_POSE = ("tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz")
INSTALL_HINT = "pip install mani-skill (and run scripts/install-system.sh for the Vulkan lavapipe)"
# Metrics of ManiSkill's info that describe the episode bookkeeping, not the task.
_NOT_METRICS = {"elapsed_steps", "reconfigure"}
# What ManiSkill's parse_sim_and_render_backend accepts.
RENDER_BACKEND = re.compile(r"cpu|gpu|cuda(:\d+)?|sapien_cpu|sapien_cuda|pci:.+")


def proprioception(joints: tuple[str, ...]) -> tuple[str, ...]:
    """State names: joint positions, joint velocities, then the TCP pose (xyz, wxyz quaternion)."""
    return tuple(f"{j}_pos" for j in joints) + tuple(f"{j}_vel" for j in joints) + TCP_POSE


PANDA_ARM = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA = EmbodimentSpec(
    sim="maniskill",
    robot="panda",
    state_names=proprioception(PANDA_ARM + ("panda_finger_joint1", "panda_finger_joint2")),
    # pd_joint_pos: absolute arm joint targets (rad), gripper normalised (-1 closed, +1 open).
    action_names=tuple(f"{j}_target" for j in PANDA_ARM) + ("gripper",),
    action_space_kind="joint_pos+gripper",
    action_low=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973, -1.0),
    action_high=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973, 1.0),
    cameras=("base_camera", "hand_camera"),
    control_hz=20.0,
    robot_model="panda",
    description="Franka Panda with a wrist camera (ManiSkill3 panda_wristcam), pd_joint_pos control",
)

FETCH_ARM = ("shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint", "elbow_flex_joint",
             "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")
FETCH_JOINTS = ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint", "torso_lift_joint",
                "head_pan_joint", "shoulder_pan_joint", "head_tilt_joint", "shoulder_lift_joint",
                "upperarm_roll_joint", "elbow_flex_joint", "forearm_roll_joint", "wrist_flex_joint",
                "wrist_roll_joint", "r_gripper_finger_joint", "l_gripper_finger_joint")
_PI = 3.1416  # the roll joints are continuous; one turn either way covers every orientation
FETCH = EmbodimentSpec(
    sim="maniskill",
    robot="fetch",
    state_names=proprioception(FETCH_JOINTS),
    # pd_joint_pos: absolute arm targets (rad); gripper, body (head pan/tilt, torso) deltas and base
    # (forward, turn) velocities normalised to [-1, 1] by ManiSkill.
    action_names=tuple(f"{j}_target" for j in FETCH_ARM)
    + ("gripper", "head_pan_delta", "head_tilt_delta", "torso_lift_delta", "base_forward_vel", "base_turn_vel"),
    action_space_kind="joint_pos+gripper+body_delta+base_vel",
    action_low=(-1.6056, -1.221, -_PI, -2.251, -_PI, -2.16, -_PI) + (-1.0,) * 6,
    action_high=(1.6056, 1.518, _PI, 2.251, _PI, 2.16, _PI) + (1.0,) * 6,
    cameras=("base_camera", "fetch_hand", "fetch_head"),
    control_hz=20.0,
    robot_model="fetch",
    description="Fetch mobile manipulator (ManiSkill3 fetch), pd_joint_pos control",
)

PANDA_TASKS = (
    TaskSpec("PickCube-v1", "pick up the red cube and move it to the green goal", max_episode_steps=200),
    TaskSpec("StackCube-v1", "stack the red cube on top of the green cube", max_episode_steps=250),
    TaskSpec("PushCube-v1", "push the blue cube forward onto the red and white target", max_episode_steps=200),
    TaskSpec("PullCube-v1", "pull the blue cube back onto the red and white target", max_episode_steps=200),
)
FETCH_TASKS = (PANDA_TASKS[0],)


class ManiSkillEnv(FarmEnv):
    """A ManiSkill3 task (`env_spec.task.name` is its ManiSkill id) with robot `robot_uid`."""

    robot_uid: str = ""
    extra_config = {
        "render_backend": "cpu",  # "gpu" (or "cuda:N") renders on a GPU where one exists
        # PhysX keeps contact caches across ManiSkill's resets, so an episode would depend (~1e-5,
        # growing through contacts) on the episodes before it in the same process; rebuilding the
        # scene at each reset (~0.2 s CPU) makes an episode a function of its seed alone.
        "rebuild_scene_on_reset": True,
    }

    def _setup(self) -> None:
        backend = self.config["render_backend"]
        if not isinstance(backend, str) or not RENDER_BACKEND.fullmatch(backend):
            raise ValueError(
                f"{self.env_spec.id}: render_backend must be 'cpu' (Vulkan lavapipe), 'gpu', 'cuda:N' or "
                f"'pci:<bus id>', got {backend!r}"
            )
        self._ms = make_maniskill(
            self.env_spec.task.name,
            robot_uid=self.robot_uid,
            obs_mode="rgb" if self.render_images else "state",
            image_size=self.image_size,
            render_backend=self.config["render_backend"],
            rebuild_scene_on_reset=bool(self.config["rebuild_scene_on_reset"]),
            env_id=self.env_spec.id,
        )
        self._frames: dict[str, np.ndarray] | None = None  # camera frames of the current state
        self._metrics: dict[str, Any] | None = None  # ManiSkill's info of the current state

    @property
    def maniskill_env(self):
        """The wrapped ManiSkill BaseEnv (privileged: object poses, goals, the agent)."""
        self._check_open()
        return self._ms

    def _reset_sim(self, seed: int, options: dict[str, Any] | None) -> None:
        obs, info = self._ms.reset(seed=seed, options=dict(options or {}))
        self._remember(obs, info)

    def _apply_action(self, action: np.ndarray) -> float:
        obs, reward, _terminated, _truncated, info = self._ms.step(action)
        self._remember(obs, info)
        return float(reward.reshape(-1)[0])

    def _remember(self, obs, info) -> None:
        self._metrics = info
        self._frames = _rgb_frames(obs["sensor_data"], self.cameras) if self.render_images else None

    def _get_state(self) -> np.ndarray:
        robot = self._ms.agent.robot
        return np.concatenate([
            robot.get_qpos()[0].numpy(), robot.get_qvel()[0].numpy(), self._ms.agent.tcp_pose.raw_pose[0].numpy()
        ])

    def _render_camera(self, camera: str) -> np.ndarray:
        if self._frames is None:  # after set_sim_state, or state-only observations
            self._frames = _rgb_frames(self._ms._get_obs_sensor_data(), self.cameras)
        return self._frames[camera]

    def _evaluate(self) -> dict[str, Any]:
        info = self._metrics if self._metrics is not None else self._ms.evaluate()
        return {k: _scalar(v) for k, v in info.items() if k not in _NOT_METRICS and _is_scalar(v)}

    def get_sim_state(self) -> np.ndarray:
        return self._ms.get_state()[0].numpy().astype(np.float64)

    def set_sim_state(self, state) -> None:
        import torch

        flat = torch.as_tensor(np.asarray(state, dtype=np.float32)).reshape(1, -1)
        self._ms.set_state(flat)
        self._frames = self._metrics = None

    @property
    def renderer_open(self) -> bool:
        return getattr(self, "_ms", None) is not None and self._ms.scene is not None

    def _teardown(self) -> None:
        import gc

        self._ms.close()  # drops the SAPIEN scene, its cameras and render bodies
        self._ms = None
        gc.collect()  # SAPIEN frees Vulkan resources when the last reference goes


def make_maniskill(task: str, *, robot_uid: str, obs_mode: str, image_size: int, render_backend: str,
                   rebuild_scene_on_reset: bool, env_id: str):
    """The unwrapped ManiSkill env, or a RuntimeError naming `env_id` and the Vulkan fix."""
    from envs.rendering import vulkan_icd

    if render_backend in ("cpu", "sapien_cpu"):
        vulkan_icd()  # before sapien is imported: its Vulkan loader reads the ICD once
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the tasks with gymnasium)

    try:
        env = gym.make(
            task, robot_uids=robot_uid, obs_mode=obs_mode, control_mode="pd_joint_pos", num_envs=1,
            sim_backend="physx_cpu", render_backend=render_backend,
            sensor_configs=dict(width=image_size, height=image_size),
            reconfiguration_freq=1 if rebuild_scene_on_reset else 0,
        )
    except RuntimeError as exc:
        if "device" not in str(exc).lower() and "vulkan" not in str(exc).lower():
            raise
        raise RuntimeError(
            f"{env_id}: SAPIEN found no Vulkan device for render_backend={render_backend!r} ({exc}); "
            "on CPU run scripts/install-system.sh (Mesa lavapipe into .deps/mesa) or set VK_ICD_FILENAMES; "
            "on a GPU machine pass render_backend='gpu'"
        ) from None
    # The farm keeps its own time limit; ManiSkill's TimeLimit wrapper (50 steps) is bypassed.
    return env.unwrapped


def _rgb_frames(sensor_data: dict, cameras: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {c: np.ascontiguousarray(sensor_data[c]["rgb"][0].numpy(), dtype=np.uint8) for c in cameras}


def _is_scalar(value) -> bool:
    return getattr(value, "numel", lambda: 2)() == 1 or isinstance(value, (bool, int, float))


def _scalar(value):
    item = value.item() if hasattr(value, "item") else value
    return bool(item) if isinstance(item, bool) else float(item)


@register(PANDA, PANDA_TASKS, requires=("mani_skill", "sapien"), install_hint=INSTALL_HINT)
class ManiSkillPandaEnv(ManiSkillEnv):
    """Panda with a wrist camera on ManiSkill3's table-top tasks."""

    # panda_wristcam is panda plus a hand camera; ManiSkill warns it is not in PickCube's list.
    robot_uid = "panda_wristcam"


@register(FETCH, FETCH_TASKS, requires=("mani_skill", "sapien"), install_hint=INSTALL_HINT)
class ManiSkillFetchEnv(ManiSkillEnv):
    """Fetch (mobile base, torso, 7-DoF arm) on ManiSkill3's PickCube."""

    robot_uid = "fetch"
