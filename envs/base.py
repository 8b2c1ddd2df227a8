"""FarmEnv: the one observation/action contract every wrapped simulator follows.

Subclasses implement a handful of `_hooks`; the base class owns validation, observation assembly,
success/time-limit bookkeeping and seeding, so every family behaves the same way.
"""
from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.spec import EnvSpec

SEED_MAX = 2**31 - 1


class FarmEnv(gym.Env):
    """Base class of every registered env. See ../docs/add-embodiment.md for the hooks."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}
    extra_config: ClassVar[dict[str, Any]] = {}  # family-specific config keys and their defaults

    def __init__(self, env_spec: EnvSpec, **config: Any) -> None:
        super().__init__()
        self.env_spec = env_spec
        self.embodiment = env_spec.embodiment
        self.config = config
        self.image_size: int = config["image_size"]
        self.render_images: bool = bool(config["render_images"])
        self.cameras: tuple[str, ...] = tuple(config["cameras"] or self.embodiment.cameras)
        self.max_episode_steps: int = config["max_episode_steps"] or env_spec.task.max_episode_steps
        self.terminate_on_success: bool = bool(config["terminate_on_success"])
        # A state-only env has nothing to render: Gymnasium's render_mode None says so.
        self.render_mode = "rgb_array" if self.has_images else None
        self.metadata = {**self.metadata, "render_modes": ["rgb_array"] if self.has_images else [],
                         "render_fps": self.embodiment.control_hz}
        size = (self.image_size, self.image_size, 3)
        obs_spaces = {"state": spaces.Box(-np.inf, np.inf, (self.embodiment.state_dim,), np.float32)}
        if self.has_images:
            # State-only envs leave "images" out: Gymnasium rejects an empty Dict space.
            obs_spaces["images"] = spaces.Dict({c: spaces.Box(0, 255, size, np.uint8) for c in self.cameras})
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(
            np.asarray(self.embodiment.action_low, np.float32),
            np.asarray(self.embodiment.action_high, np.float32),
            dtype=np.float32,
        )
        self._elapsed = 0
        self._closed = False
        self._last_success = False
        self._setup()

    # ---- hooks a family implements -----------------------------------------------------------
    def _setup(self) -> None:
        """Create the simulator (and renderer if `self.render_images`)."""
        raise NotImplementedError

    def _reset_sim(self, seed: int, options: dict[str, Any] | None) -> None:
        """Reset to the initial state that `seed` determines."""
        raise NotImplementedError

    def _apply_action(self, action: np.ndarray) -> float:
        """Advance one control step; return the simulator's reward."""
        raise NotImplementedError

    def _get_state(self) -> np.ndarray:
        """Proprioception, in the order of `embodiment.state_names`."""
        raise NotImplementedError

    def _render_camera(self, camera: str) -> np.ndarray:
        """An upright uint8 (image_size, image_size, 3) frame from `camera`."""
        raise NotImplementedError

    def _evaluate(self) -> dict[str, Any]:
        """Task metrics of the current state; must hold a bool "success". The only success source."""
        raise NotImplementedError

    def _teardown(self) -> None:
        """Release the simulator and renderer."""

    def get_sim_state(self) -> np.ndarray:
        """Flat simulator state (float64) from which `set_sim_state` restores this exact step."""
        raise NotImplementedError

    def set_sim_state(self, state: np.ndarray) -> None:
        raise NotImplementedError

    @property
    def renderer_open(self) -> bool:
        """Whether a renderer (GL/Vulkan context) is held; False after close()."""
        return False

    # ---- the Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # Every reset gets an explicit seed drawn from the env's RNG, so a seeded first reset fixes the
        # whole sequence of episodes; simulators whose own reset ignores the seed are seeded by it.
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(SEED_MAX))
        self._check_open()
        self._reset_sim(episode_seed, options)
        self._elapsed = 0
        metrics = self._evaluate()
        self._last_success = bool(metrics["success"])
        return self._observe(), self._info(metrics)

    def step(self, action):
        self._check_open()
        action = self.validate_action(action)
        reward = float(self._apply_action(action))
        self._elapsed += 1
        metrics = self._evaluate()
        success = bool(metrics["success"])
        self._last_success = success
        terminated = success and self.terminate_on_success
        truncated = self._elapsed >= self.max_episode_steps and not terminated
        return self._observe(), reward, terminated, truncated, self._info(metrics)

    def render(self) -> np.ndarray | None:
        """The first camera's frame; None for a state-only env (render_mode None)."""
        self._check_open()
        return self._render_camera(self.cameras[0]) if self.has_images else None

    def observe(self) -> dict[str, Any]:
        """The observation of the simulator's current state, as reset/step return it: after
        `set_sim_state`, what the env showed at that step (how recorded states are re-rendered)."""
        self._check_open()
        return self._observe()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._teardown()
        super().close()

    # ---- shared machinery -----------------------------------------------------------------------
    def validate_action(self, action: Any) -> np.ndarray:
        """float32 copy of `action`, or ValueError naming the env and the expected shape."""
        try:
            arr = np.asarray(action, dtype=np.float32)
        except (TypeError, ValueError):
            raise ValueError(
                f"{self.env_spec.id}: action must be numeric with shape {self.action_space.shape}, "
                f"got {type(action).__name__}"
            ) from None
        if arr.shape != self.action_space.shape:
            raise ValueError(
                f"{self.env_spec.id}: action has shape {arr.shape}, expected {self.action_space.shape} "
                f"({', '.join(self.embodiment.action_names)})"
            )
        if not np.all(np.isfinite(arr)):
            bad = [n for n, v in zip(self.embodiment.action_names, arr) if not np.isfinite(v)]
            raise ValueError(f"{self.env_spec.id}: action has non-finite values in {bad}")
        return arr

    @property
    def has_images(self) -> bool:
        """Whether observations carry "images" (rendering on and at least one camera)."""
        return self.render_images and bool(self.cameras)

    @property
    def elapsed_steps(self) -> int:
        return self._elapsed

    @property
    def instruction(self) -> str:
        return self.env_spec.task.instruction

    def _observe(self) -> dict[str, Any]:
        state = np.asarray(self._get_state(), dtype=np.float32).reshape(-1)
        if not self.has_images:
            return {"state": state}
        return {"state": state, "images": {c: self._render_camera(c) for c in self.cameras}}

    def _info(self, metrics: dict[str, Any]) -> dict[str, Any]:
        info = dict(metrics)
        info["success"] = bool(metrics["success"])
        info["task"] = self.env_spec.task.instruction
        return info

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.env_spec.id}: env is closed; create a new one with envs.make")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.env_spec.id}>"
