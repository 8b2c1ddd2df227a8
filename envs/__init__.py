"""Simulated embodiments behind one Gymnasium contract.

    import envs
    env = envs.make("metaworld/sawyer/pick-place-v3", image_size=64)
    envs.check(env)
    env = gymnasium.make("farm/metaworld-sawyer-pick-place-v3", image_size=64)  # the same env

`farm envs` lists every registered id. Importing this package registers every env in Gymnasium's
registry too (envs.gym_ids: the id mapping); no simulator is imported until an env is made.
"""
from envs.rendering import configure_headless

configure_headless()  # before any simulator imports mujoco

from envs.base import FarmEnv  # noqa: E402
from envs.check import EnvContractError, check  # noqa: E402
from envs.gym_ids import farm_id, gym_id  # noqa: E402
from envs.registry import (  # noqa: E402
    SimulatorUnavailable,
    all_specs,
    load_all,
    make,
    match,
    register,
    resolve_config,
    spec,
)
from envs.spec import BASE_CONFIG, EmbodimentSpec, EnvSpec, TaskSpec  # noqa: E402

__all__ = [
    "BASE_CONFIG",
    "EmbodimentSpec",
    "EnvContractError",
    "EnvSpec",
    "FarmEnv",
    "SimulatorUnavailable",
    "TaskSpec",
    "all_specs",
    "check",
    "farm_id",
    "gym_id",
    "load_all",
    "make",
    "match",
    "register",
    "resolve_config",
    "spec",
]

load_all()  # registers every env in Gymnasium's registry as well; imports no simulator
