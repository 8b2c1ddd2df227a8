"""The expert interface, its registry, and the one rollout loop that records a demonstration."""
from __future__ import annotations

import fnmatch
import importlib
import pkgutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from generators.dataset import Episode

_PACKAGE_DIR = Path(__file__).resolve().parent  # the family modules' folder (generators/experts/)
_EXPERTS: list[tuple[str, Callable[..., "ExpertPolicy"]]] = []
_loaded = False


class ExpertPolicy:
    """A scripted expert. May read privileged simulator state through `env.unwrapped`.

    Subclasses set `name`/`version` (recorded in the dataset manifest) and implement `reset` and `act`.
    """

    name: str = "expert"
    version: str = "1"

    def reset(self, env, seed: int) -> None:
        """Called after `env.reset(seed=seed)`, before the first `act`."""

    def act(self, obs: dict[str, Any], env) -> np.ndarray:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version}


@dataclass(frozen=True)
class ExpertResult:
    """How one expert episode ended."""

    seed: int
    success: bool
    steps: int
    reason: str  # "success" | "time_limit" | "error: ..."
    wall_time_s: float


def register_expert(pattern: str):
    """Class (or factory) decorator: this expert covers env ids matching the glob `pattern`."""

    def decorate(factory):
        _EXPERTS.append((pattern, factory))
        return factory

    return decorate


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for info in pkgutil.iter_modules([str(_PACKAGE_DIR)]):
        if info.name != "base" and not info.name.startswith("_"):
            importlib.import_module(f"generators.experts.{info.name}")


def has_expert(env_id: str) -> bool:
    _load()
    return any(fnmatch.fnmatchcase(env_id, p) for p, _ in _EXPERTS)


def expert_factory(env_id: str) -> Callable[..., ExpertPolicy]:
    """The class (or factory) covering `env_id`, without creating an expert (which may start a simulator)."""
    _load()
    for pattern, factory in _EXPERTS:
        if fnmatch.fnmatchcase(env_id, pattern):
            return factory
    raise KeyError(
        f"no scripted expert covers {env_id!r}; experts exist for {sorted(p for p, _ in _EXPERTS)}"
    )


def expert_for(env_id: str, **kwargs: Any) -> ExpertPolicy:
    """A new expert for `env_id`, or KeyError saying which envs have experts."""
    _load()
    for pattern, factory in _EXPERTS:
        if fnmatch.fnmatchcase(env_id, pattern):
            return factory(env_id, **kwargs)
    raise KeyError(
        f"no scripted expert covers {env_id!r}; experts exist for {sorted(p for p, _ in _EXPERTS)}"
    )


def rollout(
    env,
    expert: ExpertPolicy,
    seed: int,
    *,
    action_noise: float = 0.0,
    record: bool = True,
) -> tuple[Episode | None, ExpertResult]:
    """Run one expert episode from `env.reset(seed=seed)` and record it.

    With `action_noise` > 0, Gaussian noise (std as a fraction of each action's half-range, from an
    RNG seeded by `seed`) is added to what is executed; the clean expert action stays the label.
    """
    start = time.perf_counter()
    base = env.unwrapped
    obs, info = env.reset(seed=seed)
    expert.reset(env, seed)
    rng = np.random.default_rng(seed + 7_919)  # noise stream independent of the env's own RNG
    half = (env.action_space.high - env.action_space.low) / 2.0
    states, actions, executed, rewards, sims = [], [], [], [], []
    images: dict[str, list[np.ndarray]] = {c: [] for c in obs.get("images", {})}  # none if state-only
    success, reason, steps = bool(info["success"]), "time_limit", 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.asarray(expert.act(obs, env), np.float32)
        do = action
        if action_noise > 0:
            do = np.clip(action + rng.normal(0.0, action_noise, action.shape) * half,
                         env.action_space.low, env.action_space.high).astype(np.float32)
        if record:
            states.append(obs["state"])
            sims.append(base.get_sim_state())
            for cam, frame in obs.get("images", {}).items():
                images[cam].append(frame)
            actions.append(np.clip(action, env.action_space.low, env.action_space.high))
            executed.append(do)
        obs, reward, terminated, truncated, info = env.step(do)
        rewards.append(reward)
        steps += 1
        success = success or bool(info["success"])
    if success:
        reason = "success"
    result = ExpertResult(seed, success, steps, reason, time.perf_counter() - start)
    if not record:
        return None, result
    dones = np.zeros(steps, np.uint8)
    dones[-1] = 1
    episode = Episode(
        seed=seed,
        success=success,
        states=np.stack(states),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, np.float32),
        dones=dones,
        sim_states=np.stack(sims),
        images={c: np.stack(v) for c, v in images.items()},
        executed_actions=np.stack(executed) if action_noise > 0 else None,
        info={"steps": steps, "reason": reason},
    )
    return episode, result
