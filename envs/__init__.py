"""Simulated embodiments behind one Gymnasium contract.

    import envs
    env = envs.make("metaworld/sawyer/pick-place-v3", image_size=64)
    envs.check(env)

`farm envs` lists every registered id.
"""
from envs.rendering import configure_headless

configure_headless()  # before any simulator imports mujoco

from envs.base import FarmEnv  # noqa: E402
from envs.check import EnvContractError, check  # noqa: E402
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
    "load_all",
    "make",
    "match",
    "register",
    "resolve_config",
    "spec",
]
