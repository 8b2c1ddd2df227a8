"""Every farm env in Gymnasium's registry: `gymnasium.make("farm/metaworld-sawyer-reach-v3")`.

Gymnasium ids are `[namespace/]name-vN` with one slash at most, so `<sim>/<robot>/<task>` is written as
`farm/<sim>-<robot>-<task>`, one-to-one and reversible by `farm_id` without a look-up:
- a dash inside the sim or robot name becomes a dot (those names may not contain dots), so the first two
  dashes of the name are always the separators;
- a task ending in `-vN` (N >= 1, no leading zero) gives its N as the Gymnasium version; every other task
  is kept whole and gets `-v0` (`robosuite/panda/Lift` -> `farm/robosuite-panda-Lift-v0`).
Gymnasium's entry point (`envs.registry.make_from_gymnasium`) builds through `envs.make`, so
registering imports no simulator.
"""
from __future__ import annotations

import re
from typing import Any, Callable

NAMESPACE = "farm"
_GYM_NAME_RE = re.compile(r"^[\w:.-]+$")  # the characters Gymnasium 1.x accepts in a name
_TASK_VERSION_RE = re.compile(r"^(?P<base>.+)-v(?P<version>[1-9][0-9]*)$")
_GYM_ID_RE = re.compile(rf"^{NAMESPACE}/(?P<sim>[^-/]+)-(?P<robot>[^-/]+)-(?P<task>[^/]+)"
                        r"-v(?P<version>[0-9]+)$")


def gym_id(env_id: str) -> str:
    """The Gymnasium id of a farm id (`<sim>/<robot>/<task>`); ValueError if it has none."""
    parts = env_id.split("/")
    if len(parts) != 3:
        raise ValueError(f"env id {env_id!r} is not <sim>/<robot>/<task>")
    sim, robot, task = parts
    for what, value in (("sim", sim), ("robot", robot), ("task", task)):
        if not _GYM_NAME_RE.match(value) or (what != "task" and "." in value):
            allowed = "letters, digits, '_', '-'" + (", '.', ':'" if what == "task" else ", ':'")
            raise ValueError(f"env {env_id!r}: {what} name {value!r} cannot be part of a Gymnasium id; "
                             f"use {allowed}")
    versioned = _TASK_VERSION_RE.match(task)
    base, version = (versioned["base"], int(versioned["version"])) if versioned else (task, 0)
    return f"{NAMESPACE}/{sim.replace('-', '.')}-{robot.replace('-', '.')}-{base}-v{version}"


def farm_id(gymnasium_id: str) -> str:
    """The farm id (`<sim>/<robot>/<task>`) of a `farm/...` Gymnasium id: the inverse of `gym_id`."""
    m = _GYM_ID_RE.match(gymnasium_id)
    if not m:
        raise ValueError(f"{gymnasium_id!r} is not a farm Gymnasium id ({NAMESPACE}/<sim>-<robot>-<task>-vN)")
    version = int(m["version"])
    task = m["task"] + (f"-v{version}" if version else "")
    return f"{m['sim'].replace('.', '-')}/{m['robot'].replace('.', '-')}/{task}"


def register_gymnasium(env_id: str, entry_point: Callable[..., Any]) -> str:
    """Add `env_id` to Gymnasium's registry under `gym_id(env_id)`, built by `entry_point(env_id=...)`;
    returns that id."""
    import gymnasium

    gid = gym_id(env_id)
    existing = gymnasium.registry.get(gid)
    if existing is not None:
        taken_by = existing.kwargs.get("env_id")
        if taken_by != env_id:
            raise ValueError(f"Gymnasium id {gid!r} of {env_id!r} is taken by {taken_by!r}")
        del gymnasium.registry[gid]  # the same env registered again: replace it without Gymnasium's warning
    gymnasium.register(gid, entry_point=entry_point, kwargs={"env_id": env_id})
    return gid
