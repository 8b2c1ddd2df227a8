"""One demonstration as every part of the farm holds it in memory."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from generators.dataset.errors import DatasetError


@dataclass
class Episode:
    """One demonstration. Row t of every array is the step taken from observation t."""

    seed: int
    success: bool
    states: np.ndarray  # (T, S) float32 proprioception, obs["state"]
    actions: np.ndarray  # (T, A) float32 label (the clean expert action)
    rewards: np.ndarray  # (T,) float32
    dones: np.ndarray  # (T,) uint8, 1 on the last step
    sim_states: np.ndarray  # (T, D) float64 simulator state, for replay/re-rendering
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (T, H, W, 3) uint8
    executed_actions: np.ndarray | None = None  # (T, A) when noise was added to what was executed
    info: dict[str, Any] = field(default_factory=dict)  # small JSON-serialisable extras

    def __post_init__(self) -> None:
        t = len(self.actions)
        if t == 0:
            raise DatasetError(f"episode seed={self.seed} has no steps")
        arrays = {"states": self.states, "rewards": self.rewards, "dones": self.dones, "sim_states": self.sim_states}
        arrays.update({f"images[{k}]": v for k, v in self.images.items()})
        if self.executed_actions is not None:
            arrays["executed_actions"] = self.executed_actions
        for name, arr in arrays.items():
            if len(arr) != t:
                raise DatasetError(f"episode seed={self.seed}: {name} has {len(arr)} rows, actions has {t}")
        for name in ("states", "actions", "rewards"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise DatasetError(f"episode seed={self.seed}: {name} has non-finite values")

    @property
    def num_samples(self) -> int:
        return len(self.actions)
