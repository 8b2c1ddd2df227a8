"""`envs.check(env)`: conformance of one env to the farm's contract, as small named checks.

Gymnasium's own checker runs first; then the observation contract, seed determinism, action
validation, simulator-state replay and renderer release. Raises EnvContractError naming every
failed check; returns the names of the checks that passed.
"""
from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
from gymnasium.utils.env_checker import check_env as gymnasium_check_env


class EnvContractError(AssertionError):
    """An env breaks the observation/action contract; the message lists each failure."""


def _obs_contract(env, obs, info) -> None:
    emb = env.embodiment
    state = obs["state"]
    keys = {"state", "images"} if env.has_images else {"state"}
    assert set(obs) == keys, f"observation keys {sorted(obs)} != {sorted(keys)}"
    assert isinstance(state, np.ndarray) and state.dtype == np.float32, f"state dtype {getattr(state, 'dtype', None)}"
    assert state.shape == (emb.state_dim,), f"state shape {state.shape} != ({emb.state_dim},) = state_names"
    assert np.all(np.isfinite(state)), "state has non-finite values"
    images = obs.get("images", {})
    assert set(images) == set(env.cameras if env.has_images else ()), f"cameras {sorted(images)} != {env.cameras}"
    for cam, frame in images.items():
        size = (env.image_size, env.image_size, 3)
        assert frame.dtype == np.uint8 and frame.shape == size, f"{cam}: {frame.dtype}{frame.shape} != uint8{size}"
        assert frame.std() > 0, f"{cam}: blank frame (renderer produced a constant image)"
    assert isinstance(info.get("success"), bool), "info['success'] must be a bool"
    assert isinstance(info.get("task"), str) and info["task"], "info['task'] must be a non-empty instruction"


def _rollout(env, seed: int, steps: int):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states, frames = [obs["state"]], [obs.get("images", {})]
    for _ in range(steps):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        _obs_contract(env, obs, info)
        assert isinstance(reward, float) and np.isfinite(reward), f"reward {reward!r}"
        states.append(obs["state"])
        frames.append(obs.get("images", {}))
        if terminated or truncated:
            break
    return np.stack(states), frames


def check_observation_contract(env, steps: int) -> None:
    obs, info = env.reset(seed=0)
    _obs_contract(env, obs, info)
    assert env.observation_space.contains(obs), "reset observation outside observation_space"
    _rollout(env, 0, steps)


def check_seed_determinism(env, steps: int) -> None:
    a, fa = _rollout(env, 7, steps)
    b, fb = _rollout(env, 7, steps)
    assert a.shape == b.shape and np.allclose(a, b, atol=1e-6), "same seed and actions gave different states"
    for x, y in zip(fa, fb):
        for cam in x:
            assert np.array_equal(x[cam], y[cam]), f"same seed gave different {cam} frames"
    c, _ = _rollout(env, 8, 0)
    d, _ = _rollout(env, 7, 0)
    if np.allclose(c[0], d[0]):
        # Some tasks randomise only objects, not proprioception: compare full simulator states.
        env.reset(seed=8)
        s8 = env.get_sim_state()
        env.reset(seed=7)
        assert not np.allclose(s8, env.get_sim_state()), "seeds 7 and 8 gave the same initial simulator state"


def check_action_validation(env) -> None:
    env.reset(seed=1)
    shape = env.action_space.shape
    bad_actions = {
        "NaN": np.full(shape, np.nan, np.float32),
        "inf": np.full(shape, np.inf, np.float32),
        "short": np.zeros((shape[0] - 1,), np.float32),
        "long": np.zeros((shape[0] + 1,), np.float32),
        "2-D": np.zeros((1,) + shape, np.float32),
    }
    for name, action in bad_actions.items():
        try:
            env.step(action)
        except ValueError as exc:
            assert env.env_spec.id in str(exc), f"{name} action error does not name the env: {exc}"
        else:
            raise AssertionError(f"{name} action did not raise ValueError")
    # The env is still usable after rejected actions (nothing was stepped).
    assert env.elapsed_steps == 0, "a rejected action advanced the episode"
    env.step(np.zeros(shape, np.float32))


def check_sim_state_replay(env, steps: int) -> None:
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(max(1, steps // 2)):
        env.step(rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32))
    saved = np.array(env.get_sim_state(), dtype=np.float64)
    assert saved.ndim == 1 and np.all(np.isfinite(saved)), "get_sim_state must be a finite flat vector"
    state_then = env._get_state().copy()
    env.reset(seed=4)
    env.set_sim_state(saved)
    assert np.allclose(env._get_state(), state_then, atol=1e-5), "set_sim_state did not restore proprioception"
    assert np.allclose(env.get_sim_state(), saved, atol=1e-6), "get_sim_state after set_sim_state differs"


def check_close_releases_renderer(env) -> None:
    env.close()
    assert not env.renderer_open, "close() left a renderer open"
    env.close()  # closing twice is harmless


def check(env, steps: int = 5, gymnasium_checker: bool = True) -> list[str]:
    """Run every conformance check on `env` (a FarmEnv from envs.make); closes it at the end."""
    env = getattr(env, "unwrapped", env)
    checks: list[tuple[str, Callable[[], None]]] = []
    if gymnasium_checker:
        checks.append(("gymnasium", lambda: _gymnasium(env)))
    checks += [
        ("observation_contract", lambda: check_observation_contract(env, steps)),
        ("seed_determinism", lambda: check_seed_determinism(env, steps)),
        ("action_validation", lambda: check_action_validation(env)),
        ("sim_state_replay", lambda: check_sim_state_replay(env, steps)),
        ("close_releases_renderer", lambda: check_close_releases_renderer(env)),
    ]
    passed, failures = [], []
    for name, fn in checks:
        try:
            fn()
            passed.append(name)
        except Exception as exc:  # collect every failure, then report them together
            failures.append(f"{name}: {type(exc).__name__}: {exc}")
            if name == "close_releases_renderer":
                break
    if not env._closed:
        env.close()
    if failures:
        raise EnvContractError(f"{env.env_spec.id} fails {len(failures)} check(s):\n  " + "\n  ".join(failures))
    return passed


def _gymnasium(env) -> None:
    with warnings.catch_warnings():
        # Gymnasium warns about unbounded Box spaces; unbounded proprioception is intended.
        warnings.filterwarnings("ignore", message=".*A Box observation space m.*")
        # envs.make gives no Gymnasium spec to re-make other render modes from; rgb_array is the only one.
        warnings.filterwarnings("ignore", message=".*Not able to test alternative render modes.*")
        gymnasium_check_env(env, skip_render_check=not env.has_images)
