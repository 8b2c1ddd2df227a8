"""Per-embodiment linear normalisers (the official LinearNormalizer's "limits" and "gaussian" modes).

"limits" maps [min, max] of each dimension to [-1, 1]; dimensions whose range is below `range_eps`
are shifted to 0 instead of scaled. Fitted from a dataset's stats.json, stored in normalizers.json.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

RANGE_EPS = 1e-4
MODES = ("limits", "gaussian")


@dataclass
class Normalizer:
    """y = x * scale + offset, per dimension."""

    scale: np.ndarray
    offset: np.ndarray
    stats: dict[str, list[float]]

    @classmethod
    def fit(cls, stats: dict[str, list[float]], mode: str = "limits") -> "Normalizer":
        """From per-dim stats (min/max/mean/std as in stats.json)."""
        if mode not in MODES:
            raise ValueError(f"unknown normaliser mode {mode!r}; choose one of {', '.join(MODES)}")
        if mode == "limits":
            lo, hi = np.asarray(stats["min"], np.float64), np.asarray(stats["max"], np.float64)
            rng = hi - lo
            flat = rng < RANGE_EPS
            rng[flat] = 2.0
            scale = 2.0 / rng
            offset = -1.0 - scale * lo
            offset[flat] = -lo[flat]
        else:
            mean, std = np.asarray(stats["mean"], np.float64), np.asarray(stats["std"], np.float64)
            std = np.where(std < RANGE_EPS, 1.0, std)
            scale, offset = 1.0 / std, -mean / std
        keep = {k: list(map(float, stats[k])) for k in ("min", "max", "mean", "std") if k in stats}
        return cls(scale.astype(np.float32), offset.astype(np.float32), keep)

    @property
    def dim(self) -> int:
        return len(self.scale)

    def normalize(self, x):
        return x * self._like(self.scale, x) + self._like(self.offset, x)

    def unnormalize(self, y):
        return (y - self._like(self.offset, y)) / self._like(self.scale, y)

    @staticmethod
    def _like(a: np.ndarray, x):
        if isinstance(x, torch.Tensor):
            return torch.as_tensor(a, device=x.device, dtype=x.dtype)
        return a.astype(np.asarray(x).dtype, copy=False) if np.asarray(x).dtype.kind == "f" else a

    def to_json(self) -> dict[str, Any]:
        return {"scale": self.scale.tolist(), "offset": self.offset.tolist(), "stats": self.stats}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Normalizer":
        return cls(np.asarray(d["scale"], np.float32), np.asarray(d["offset"], np.float32), d.get("stats", {}))


def merge_stats(stats_list: list[dict[str, Any]], key: str) -> dict[str, list[float]]:
    """Combine per-dataset stats of one embodiment (several tasks): overall min/max, sample-weighted mean/std."""
    if len(stats_list) == 1:
        return stats_list[0][key]
    n = np.asarray([s.get("samples", 1) for s in stats_list], np.float64)
    mins = np.min([s[key]["min"] for s in stats_list], axis=0)
    maxs = np.max([s[key]["max"] for s in stats_list], axis=0)
    means = np.asarray([s[key]["mean"] for s in stats_list])
    stds = np.asarray([s[key]["std"] for s in stats_list])
    w = (n / n.sum())[:, None]
    mean = (w * means).sum(0)
    var = (w * (stds**2 + (means - mean) ** 2)).sum(0)
    return {"min": mins.tolist(), "max": maxs.tolist(), "mean": mean.tolist(), "std": np.sqrt(var).tolist()}
