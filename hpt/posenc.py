"""Sinusoidal position encodings, the table the official code builds (`get_sinusoid_encoding_table`)."""
from __future__ import annotations

import functools

import numpy as np
import torch


@functools.lru_cache(maxsize=256)
def _table(length: int, dim: int) -> torch.Tensor:
    position = np.arange(length, dtype=np.float64)[:, None]
    exponent = 2 * (np.arange(dim) // 2) / dim
    angles = position / np.power(10000, exponent)[None, :]
    angles[:, 0::2] = np.sin(angles[:, 0::2])
    angles[:, 1::2] = np.cos(angles[:, 1::2])
    return torch.tensor(angles, dtype=torch.float32)


def sinusoid_table(length: int, dim: int, like: torch.Tensor | None = None) -> torch.Tensor:
    """(length, dim) table: sin on even channels, cos on odd, wavelengths 10000^(2i/dim)."""
    table = _table(int(length), int(dim))
    if like is not None:
        table = table.to(device=like.device, dtype=like.dtype)
    return table
