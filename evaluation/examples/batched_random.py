"""A policy written against the entry-point interface: `farm eval --policy evaluation.examples.batched_random:make_policy`.

It draws uniform actions in each env's bounds from an RNG seeded by the episode seed, as the built-in
`random` policy does, but batched: one `act` call answers every episode of an embodiment that is
waiting for an action. Its records therefore equal `random`'s, seed for seed. Copy it as the start
of your own policy: keep per-episode state by `slot`, return one action row per episode.
"""
from __future__ import annotations

from typing import Any

import numpy as np


class BatchedRandom:
    """Uniform random actions, reproducible per episode seed."""

    cameras: list[str] = []  # the views `act` receives (none: state only); e.g. ["front"]
    image_size = None  # their size in pixels (None: farm eval --image-size)

    def __init__(self):
        self._episodes: dict[int, tuple[np.random.Generator, np.ndarray, np.ndarray]] = {}

    def check(self, env_spec) -> None:
        """Raise ValueError when this policy cannot act in `env_spec` (called before any rollout)."""
        if env_spec.embodiment.action_dim < 1:
            raise ValueError("it needs at least one action dimension")

    def reset(self, episodes: list[dict[str, Any]]) -> None:
        """Episodes starting: each dict has slot, env, domain, seed, action_low and action_high."""
        for e in episodes:
            rng = np.random.default_rng([e["seed"], 0x5EED])
            self._episodes[e["slot"]] = (rng, np.asarray(e["action_low"]), np.asarray(e["action_high"]))

    def act(self, obs: dict[str, Any], episodes: list[dict[str, Any]]) -> np.ndarray:
        """One action per row: obs["state"] is (B, S) float32, obs["images"][camera] (B, H, W, 3) uint8."""
        rows = []
        for e in episodes:
            rng, low, high = self._episodes[e["slot"]]
            rows.append(rng.uniform(low, high).astype(np.float32))
        return np.stack(rows)


def make_policy() -> BatchedRandom:
    """The factory `farm eval` calls (once in the driver to check it, once in its policy server)."""
    return BatchedRandom()
