"""A shard being written: episodes go into a temporary HDF5 file, renamed when the shard is complete."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py

from generators.dataset.atomic import fsync_file, publish
from generators.dataset.episode import Episode
from generators.dataset.errors import DatasetError
from generators.dataset.hdf5 import write_demo, write_masks
from generators.dataset.layout import FORMAT
from generators.dataset.manifest import sha256_file
from generators.dataset.space import RESERVE_BYTES, SpaceReservation, episode_bytes, no_space_error


def shard_env_args(env_id: str, env_config: dict[str, Any]) -> dict[str, Any]:
    """A shard's `data.attrs["env_args"]` (JSON), where robomimic's readers look for the env: the farm's
    own description, `envs.make(env_name, **env_kwargs)` (generators.env_args gives robosuite's)."""
    return {"env_name": env_id, "type": FORMAT, "env_kwargs": env_config, **farm_env(env_id, env_config)}


def farm_env(env_id: str, env_config: dict[str, Any]) -> dict[str, Any]:
    """The farm env every shard's env_args names, whatever robomimic env it describes."""
    return {"farm_env_id": env_id, "farm_env_config": env_config}


class ShardFile:
    """A shard being written: each episode goes into the temporary file when it is added, so a
    writer holds no episode arrays and completing the shard costs only the close, fsync and rename."""

    def __init__(self, path: Path, env_args: dict[str, Any]):
        self.path = path
        self._tmp = path.with_name(path.name + ".tmp")
        try:
            self._file = h5py.File(self._tmp, "w")
        except OSError as exc:  # HDF5 writes the superblock at once: a full disk fails here, cleanly
            self._tmp.unlink(missing_ok=True)
            raise no_space_error(self._tmp, exc) or exc
        self._space = SpaceReservation(self._tmp)
        try:
            self._space.reserve(RESERVE_BYTES)
        except BaseException:
            self.abandon()
            raise
        self._data = self._file.create_group("data")
        self._data.attrs["total"] = 0  # the sum of num_samples, set on close
        self._data.attrs["env_args"] = json.dumps(env_args)
        self._total = 0
        self._demos: list[int] = []  # k of every demo_<k> written
        self._digest: str | None = None
        self._closing = False

    def add(self, k: int, ep: Episode) -> None:
        """Write `ep` as demo_<k>; on any error (Ctrl-C included) no part of it stays in the file.
        DiskFullError, before anything is written, when the disk cannot take it."""
        # get_filesize(): the end of the space HDF5 has allocated in the file (not the reserved size)
        self._space.reserve(self._file.id.get_filesize() + episode_bytes(ep) + RESERVE_BYTES)
        try:
            write_demo(self._data, k, ep)
        except BaseException:
            if f"demo_{k}" in self._data:
                del self._data[f"demo_{k}"]
            raise
        self._total += ep.num_samples
        self._demos.append(k)

    def close(self) -> str:
        """Complete the file under its final name; returns its sha256. Safe to call again after an
        interruption (Ctrl-C during the fsync): it goes on from the step that did not finish."""
        if self._file is not None:
            if self._closing:  # interrupted inside HDF5's close: the file may be incomplete
                raise DatasetError(f"{self._tmp}: its writing was interrupted; resume re-runs its episodes")
            self._closing = True
            self._data.attrs.modify("total", self._total)
            write_masks(self._file, self._demos)
            self._file.close()
            self._space.release()
            self._file = None
        if self._digest is None:
            fsync_file(self._tmp)
            self._digest = sha256_file(self._tmp)
        if self._tmp.exists():
            publish(self._tmp, self.path)
        return self._digest

    def abandon(self) -> None:
        """Close and delete the unfinished file (its episodes were never committed: resume re-runs them)."""
        if self._file is not None:
            try:
                self._file.close()  # safe: HDF5 never met a failed write (the space was reserved)
            except (OSError, RuntimeError):
                pass  # what it holds is deleted below
            self._file = None
        self._space.release(trim=False)
        self._tmp.unlink(missing_ok=True)
