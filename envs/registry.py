"""The environment registry: decorator registration where the class is defined, lazy families.

Each family module (`envs/<family>.py`) only imports its simulator inside the env class, so the
registry can list every environment without any simulator installed; a missing simulator makes
only its own environments unavailable, with a message saying what to install.
"""
from __future__ import annotations

import difflib
import fnmatch
import importlib
import os
import pkgutil
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

from envs.gym_ids import gym_id, register_gymnasium
from envs.spec import BASE_CONFIG, EmbodimentSpec, EnvSpec, TaskSpec, check_json_serialisable

_PACKAGE_DIR = Path(__file__).resolve().parent  # the family modules' folder (envs/)
_REGISTRY: dict[str, EnvSpec] = {}
_CORE_MODULES = {"spec", "registry", "base", "check", "rendering", "preview", "gym_ids", "catalog"}
_ENTRY_POINT_GROUP = "hpt_farm.envs"  # third-party packages can add embodiments here
_loaded = False
_SHIPPED: set[str] = set()  # ids the modules of the envs/ package register (what the docs describe)


class SimulatorUnavailable(ImportError):
    """The env is registered but its simulator cannot be imported on this machine."""


def register(
    embodiment: EmbodimentSpec,
    tasks: Iterable[TaskSpec],
    *,
    requires: Iterable[str] = (),
    install_hint: str = "",
    **defaults: Any,
):
    """Class decorator: register `cls` for every task of `embodiment`.

    `defaults` override BASE_CONFIG and the class's `extra_config`; unknown keys, duplicate ids and
    non-JSON values are rejected here, at import time, not when someone first calls `make`.
    """
    tasks = tuple(tasks)

    def decorate(cls: type) -> type:
        from envs.base import FarmEnv

        if not (isinstance(cls, type) and issubclass(cls, FarmEnv)):
            raise TypeError(f"@register needs a FarmEnv subclass, got {cls!r}")
        allowed = config_keys(cls)
        unknown = sorted(set(defaults) - allowed)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown config keys {unknown}; known: {sorted(allowed)}")
        merged = {**BASE_CONFIG, **cls.extra_config, **defaults}
        check_json_serialisable(f"defaults of {embodiment.name}", merged)
        for task in tasks:
            check_json_serialisable(f"options of task {task.name}", dict(task.options))
            spec = EnvSpec(
                embodiment=embodiment,
                task=task,
                entry_point=cls,
                defaults=merged,
                requires=tuple(requires),
                install_hint=install_hint,
            )
            existing = _REGISTRY.get(spec.id)
            if existing is not None and existing.entry_point.__qualname__ != cls.__qualname__:
                raise ValueError(f"env id {spec.id!r} is registered twice ({existing.entry_point} and {cls})")
            gym_id(spec.id)  # a name Gymnasium cannot take is refused before anything is registered
            _REGISTRY[spec.id] = spec
            register_gymnasium(spec.id, make_from_gymnasium)
        return cls

    return decorate


def config_keys(cls: type) -> set[str]:
    return set(BASE_CONFIG) | set(getattr(cls, "extra_config", {}))


def load_all() -> None:
    """Import every family module (and plugins) so their decorators have run. Idempotent."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for info in pkgutil.iter_modules([str(_PACKAGE_DIR)]):
        if info.name.startswith("_") or info.name in _CORE_MODULES:
            continue
        importlib.import_module(f"envs.{info.name}")
    _SHIPPED.update(_REGISTRY)
    for name in filter(None, os.environ.get("FARM_ENV_MODULES", "").split(",")):
        importlib.import_module(name.strip())
    for ep in metadata.entry_points(group=_ENTRY_POINT_GROUP):
        ep.load()


def all_specs() -> list[EnvSpec]:
    load_all()
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


def shipped_specs() -> list[EnvSpec]:
    """The envs that modules in the envs/ package register: not plugins (FARM_ENV_MODULES, entry points),
    not the template, not envs registered at run time."""
    return [s for s in all_specs() if s.id in _SHIPPED]


def spec(env_id: str) -> EnvSpec:
    """The registered spec of `env_id`, or a KeyError that suggests the closest ids."""
    load_all()
    try:
        return _REGISTRY[env_id]
    except KeyError:
        close = difflib.get_close_matches(env_id, list(_REGISTRY), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise KeyError(f"unknown env {env_id!r}{hint} (farm envs lists all)") from None


def match(patterns: Iterable[str]) -> list[str]:
    """Env ids matching ids or shell globs (`robosuite/*/Lift`); a pattern matching nothing is an error."""
    load_all()
    out: list[str] = []
    for pattern in patterns:
        if any(c in pattern for c in "*?["):
            hits = fnmatch.filter(sorted(_REGISTRY), pattern)
            if not hits:
                raise KeyError(f"no env matches {pattern!r} (farm envs lists all)")
        else:
            hits = [spec(pattern).id]
        out.extend(h for h in hits if h not in out)
    return out


def resolve_config(env_spec: EnvSpec, overrides: dict[str, Any]) -> dict[str, Any]:
    """Defaults + overrides, validated before any simulator starts."""
    allowed = config_keys(env_spec.entry_point)
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise ValueError(f"{env_spec.id}: unknown option(s) {unknown}; known: {sorted(allowed)}")
    config = {**env_spec.defaults, **overrides}
    size = config["image_size"]
    if not isinstance(size, int) or isinstance(size, bool) or not 8 <= size <= 1024:
        raise ValueError(f"{env_spec.id}: image_size must be an int in [8, 1024], got {size!r}")
    cams = config["cameras"]
    if cams is not None:
        if isinstance(cams, str):
            cams = [cams]
        bad = [c for c in cams if c not in env_spec.embodiment.cameras]
        if bad or not cams:
            raise ValueError(
                f"{env_spec.id}: unknown camera(s) {bad or cams}; this embodiment has "
                f"{list(env_spec.embodiment.cameras)}"
            )
        config["cameras"] = list(cams)
    steps = config["max_episode_steps"]
    if steps is not None and (not isinstance(steps, int) or steps <= 0):
        raise ValueError(f"{env_spec.id}: max_episode_steps must be a positive int, got {steps!r}")
    return config


def make(env_id: str, **overrides: Any):
    """Create the environment `env_id` (`<sim>/<robot>/<task>`) as a `gymnasium.Env`."""
    env_spec = spec(env_id)
    reason = env_spec.unavailable_reason()
    if reason:
        raise SimulatorUnavailable(reason)
    config = resolve_config(env_spec, overrides)
    return env_spec.entry_point(env_spec, **config)


def make_from_gymnasium(env_id: str, render_mode: str | None = None, **overrides: Any):
    """Gymnasium's entry point: `envs.make(env_id, **overrides)`, with Gymnasium's `render_mode`.

    `render_mode="rgb_array"` (frames of the first camera) needs images; None leaves the env's default.
    """
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"{env_id}: render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
    if render_mode == "rgb_array" and overrides.get("render_images") is False:
        raise ValueError(f"{env_id}: render_mode='rgb_array' needs images; drop render_images=False")
    return make(env_id, **overrides)
