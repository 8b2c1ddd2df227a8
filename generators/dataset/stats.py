"""stats.json: per-dimension statistics of state and action, the normalisation source of training."""
from __future__ import annotations

from typing import Any, Iterator

import numpy as np

from generators.dataset.errors import DatasetError


def compute_stats(pairs: Iterator[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """Per-dimension statistics of state and action over every step of every episode, from
    (states, actions) pairs, one per episode (see FarmDataset.state_actions)."""
    states, actions, lengths = [], [], []
    for ep_states, ep_actions in pairs:
        states.append(np.asarray(ep_states, np.float64))
        actions.append(np.asarray(ep_actions, np.float64))
        lengths.append(len(ep_actions))
    if not states:
        raise DatasetError("no episodes to compute statistics from")

    def describe(x: np.ndarray) -> dict[str, list[float]]:
        return {
            "min": x.min(0).tolist(),
            "max": x.max(0).tolist(),
            "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(),
            "q01": np.quantile(x, 0.01, axis=0).tolist(),
            "q99": np.quantile(x, 0.99, axis=0).tolist(),
        }

    return {
        "state": describe(np.concatenate(states)),
        "action": describe(np.concatenate(actions)),
        "episodes": len(lengths),
        "samples": int(sum(lengths)),
        "episode_length": {"mean": float(np.mean(lengths)), "min": int(min(lengths)), "max": int(max(lengths))},
    }
