"""Precomputed frozen-encoder features, cached next to the dataset so training never re-runs the encoder.

Cache: `<dataset>/features/<encoder>-<size>px.hdf5`, one (T, V, L, C) float16 array per episode,
keyed by the dataset's shard digests and cameras; a changed dataset or camera list recomputes it.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import torch

from generators.dataset.atomic import atomic_path

BATCH = 64


def cache_path(directory: Path, encoder_name: str, image_size: int) -> Path:
    return directory / "features" / f"{encoder_name}-{image_size}px.hdf5"


def _key(dataset, cameras: list[str]) -> str:
    return json.dumps({"shards": [s["sha256"] for s in dataset.manifest["shards"]], "cameras": cameras})


@torch.no_grad()
def encode_frames(encoder, frames: np.ndarray, device: torch.device) -> np.ndarray:
    """(T, V, H, W, 3) uint8 -> (T, V, L, C) float16."""
    t, v = frames.shape[:2]
    flat = frames.reshape(t * v, *frames.shape[2:])
    out = [encoder(torch.from_numpy(flat[i:i + BATCH]).to(device)).half().cpu().numpy() for i in range(0, len(flat), BATCH)]
    feats = np.concatenate(out)
    return feats.reshape(t, v, *feats.shape[1:])


def episode_features(dataset, cameras: list[str], image_size: int, encoder, device: torch.device,
                     frames_of) -> list[np.ndarray]:
    """Per-episode features of `dataset`, read from its cache or computed (and cached when writable)."""
    path = cache_path(dataset.directory, encoder.name, image_size)
    key = _key(dataset, cameras)
    if path.is_file():
        with h5py.File(path, "r") as f:
            if f.attrs.get("key") == key and len(f) == len(dataset):
                return [f[f"ep_{i}"][()] for i in range(len(dataset))]
    encoder = encoder.to(device).eval()
    feats = [encode_frames(encoder, frames_of(i), device) for i in range(len(dataset))]
    try:
        path.parent.mkdir(exist_ok=True)
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["key"] = key
            for i, x in enumerate(feats):
                f.create_dataset(f"ep_{i}", data=x)
    except OSError:
        pass  # read-only dataset: features stay in memory for this run
    return feats
