"""Reading a dataset directory: its manifest, statistics and episodes (no simulator needed)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from generators.dataset.episode import Episode
from generators.dataset.errors import DatasetError
from generators.dataset.hdf5 import demo_keys, read_array, read_episode
from generators.dataset.layout import STATS
from generators.dataset.manifest import read_json_file, read_manifest


class FarmDataset:
    """Read-only view of one dataset directory (no simulator needed)."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self._index: list[tuple[str, str]] = []  # (shard file, demo key)
        for shard in self.manifest["shards"]:
            path = self.directory / shard["file"]
            if not path.exists():
                raise DatasetError(f"{path}: listed in the manifest but missing; run `farm verify {self.directory}`")
            try:
                with h5py.File(path, "r") as f:
                    self._index.extend((shard["file"], k) for k in demo_keys(f["data"]))
            except (OSError, KeyError) as exc:  # truncated or not HDF5, or no data group
                raise DatasetError(f"{path}: unreadable ({exc}); `farm verify {self.directory}` checks every "
                                   "shard, and re-running its `farm generate` command regenerates it") from None

    @property
    def env_id(self) -> str:
        return self.manifest["env_id"]

    @property
    def embodiment(self) -> dict[str, Any]:
        return self.manifest["embodiment"]

    @property
    def complete(self) -> bool:
        return self.manifest.get("status") == "complete"

    @property
    def cameras(self) -> list[str]:
        return list(self.manifest.get("cameras", []))

    def stats(self) -> dict[str, Any]:
        path = self.directory / STATS
        if not path.exists():
            raise DatasetError(f"{path}: missing; it is written when generation finishes (re-run `farm generate`)")
        return read_json_file(path, "dataset statistics",
                              "re-run its `farm generate` command to write it again")

    def __len__(self) -> int:
        return len(self._index)

    def episode(self, i: int, images: bool = True) -> Episode:
        file, key = self._index[i]
        with h5py.File(self.directory / file, "r") as f:
            return read_episode(f["data"][key], images=images)

    def state_actions(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(obs/state, actions) of every episode in order, reading nothing else (cheap statistics)."""
        for file in dict.fromkeys(f for f, _ in self._index):
            with h5py.File(self.directory / file, "r") as f:
                data = f["data"]
                for key in demo_keys(data):
                    yield read_array(data, f"{key}/obs/state"), read_array(data, f"{key}/actions")

    def episodes(self, images: bool = True) -> Iterator[Episode]:
        current, handle = None, None
        try:
            for file, key in self._index:
                if file != current:
                    if handle is not None:
                        handle.close()
                    handle, current = h5py.File(self.directory / file, "r"), file
                yield read_episode(handle["data"][key], images=images)
        finally:
            if handle is not None:
                handle.close()
