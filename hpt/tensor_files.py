"""Reading tensor files safely and matching their keys: the ground floor of checkpoint loading.

Every reader of weights (farm checkpoints, official trunk.pth/model.pth, ResNet18 weights) goes
through `torch_load_safely` (torch's weights-only loader: tensors and plain containers, never other
objects) and compares what it read with the module it loads into through `check_keys`.
"""
from __future__ import annotations

import os
import pickle
from typing import Any

import torch


class CheckpointMismatch(ValueError):
    """A checkpoint's tensors do not match the module they are loaded into."""


def torch_load_safely(path: str | os.PathLike, fix: str) -> Any:
    """`path` read by torch's weights-only loader (tensors and plain containers, never other
    objects); a crafted, truncated or foreign file raises ValueError naming it and `fix`."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        lines = str(exc).splitlines()
        reason = next((line.strip() for line in lines if "nsupported" in line), "not a torch file")
        raise ValueError(f"{path}: refused, it holds more than tensors and plain data ({reason}); "
                         f"nothing in it was run; {fix}") from None
    except (RuntimeError, EOFError, OSError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        raise ValueError(f"{path}: unreadable (truncated or not a torch file: {first}); {fix}") from None


def check_keys(expected: dict[str, torch.Tensor], state: dict[str, torch.Tensor], source: str, what: str) -> None:
    """Raise CheckpointMismatch listing missing, unexpected and mis-shaped keys."""
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
              for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or shapes:
        parts = [f"{source} does not match {what}"]
        if missing:
            parts.append(f"missing {len(missing)} keys: {missing[:8]}")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys: {unexpected[:8]}")
        if shapes:
            parts.append(f"wrong shapes: {shapes[:8]}")
        raise CheckpointMismatch("; ".join(parts))
