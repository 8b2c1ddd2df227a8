"""robomimic's `env_args` of a farm env: how a shard names the env it was recorded in.

robomimic reads a file's `data.attrs["env_args"]` (FileUtils.get_env_metadata_from_dataset) as
`{"env_name", "type", "env_kwargs"}` and its EnvUtils build env class `type` (robomimic's EnvType:
1 robosuite, 2 gym, 3 iGibson) as `env_name` with `env_kwargs`. A robosuite env is recorded as
robomimic records its own robosuite datasets: type 1, robosuite's task name, and the keyword arguments
of `robosuite.make` that build the model the farm's env builds (robot, controller, control rate,
cameras, build seed). robomimic has no env class for the other families: they keep the farm's own
description (type "hpt-farm-dataset", the farm env id and config: `envs.make(env_name, **env_kwargs)`).
Every env_args also names the farm env (`farm_env_id`, `farm_env_config`).
"""
from __future__ import annotations

from typing import Any

from generators.dataset.shard import farm_env, shard_env_args

ROBOSUITE_TYPE = 1  # robomimic.envs.env_base.EnvType.ROBOSUITE_TYPE


def robomimic_env_args(env_id: str, env_config: dict[str, Any], cameras: list[str]) -> dict[str, Any]:
    """The env_args of shards of `env_id` made with `env_config`, recording `cameras`."""
    if env_id.split("/", 1)[0] == "robosuite":
        return {**_robosuite(env_id, env_config, cameras), **farm_env(env_id, env_config)}
    return shard_env_args(env_id, env_config)


def _robosuite(env_id: str, env_config: dict[str, Any], cameras: list[str]) -> dict[str, Any]:
    """robosuite.make's name and arguments for the model envs/robosuite.py builds (robomimic's
    EnvRobosuite sets the renderer, camera-obs and done flags itself, from how it is asked to run)."""
    from envs.robosuite import ARMS, BUILD_SEED, CONTROL_HZ, controller_config

    _, arm, task = env_id.split("/")
    robot = ARMS[arm][0]
    size = int(env_config["image_size"])
    kwargs: dict[str, Any] = {
        "robots": [robot], "control_freq": int(CONTROL_HZ), "has_renderer": False,
        "has_offscreen_renderer": bool(cameras), "use_camera_obs": bool(cameras), "use_object_obs": True,
        "ignore_done": True, "reward_shaping": False, "hard_reset": False, "seed": BUILD_SEED,
        "camera_names": list(cameras), "camera_heights": size, "camera_widths": size, "camera_depths": False,
    }
    try:
        kwargs["controller_configs"] = controller_config(robot)
    except ImportError:
        pass  # no robosuite where the shard is written: robosuite.make then uses the robot's default (BASIC) controller
    return {"env_name": task, "type": ROBOSUITE_TYPE, "env_kwargs": kwargs}
