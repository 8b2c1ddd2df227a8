"""Disk space: what a shard's next episode needs, reserved before HDF5 writes it, and "disk full" errors.

A shard's file space is reserved (posix_fallocate) before each episode is written into it, so
HDF5 itself never meets a full disk: after a failed write its objects cannot be closed safely
(the close is retried when they are freed, and h5py crashed the process doing so). A reservation
that fails is the "disk full" error, raised before any byte of the episode is written.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

import h5py
import numpy as np

from generators.dataset.episode import Episode
from generators.dataset.errors import DatasetError

RESERVE_BYTES = 256 * 2**10  # headroom for the metadata HDF5 writes when a shard is closed
RESERVE_AHEAD_BYTES = 2**20  # reserved at a time when the disk has room (see SpaceReservation.reserve)
EPISODE_OVERHEAD_BYTES = 32 * 2**10  # object headers and index nodes of one demo group (~10 objects + next_obs)
NO_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # disk full, quota, file size limit


class DiskFullError(DatasetError):
    """The disk (or quota) of an output directory cannot take what the next write needs."""


def no_space_error(path: Path, exc: OSError) -> DiskFullError | None:
    """The DiskFullError for an OSError that means "no space" (ENOSPC, quota, file size limit), else None."""
    if exc.errno not in NO_SPACE_ERRNOS:
        return None
    return DiskFullError(f"no space left on {path.parent} ({exc.strerror} writing {path.name}; "
                         f"{_free_mb(path.parent)} free); free some space or use another output directory, "
                         "then run the same command again: everything committed before is kept")


def free_bytes(directory: Path) -> int:
    """Bytes an unprivileged writer may still use on the file system of `directory` (or of its
    nearest existing parent)."""
    existing = next(p for p in (directory, *directory.parents) if p.exists())
    st = os.statvfs(existing)
    return st.f_bavail * st.f_frsize


def _free_mb(directory: Path) -> str:
    try:
        return f"{free_bytes(directory) / 2**20:.1f} MB"
    except OSError:
        return "? MB"


def check_free_space(directory: Path, need: int, what: str) -> None:
    """Raise DiskFullError unless the file system of `directory` has `need` bytes free for `what`."""
    free = free_bytes(directory)
    if free < need:
        raise DiskFullError(f"no space left on {directory}: {free / 2**20:.1f} MB free, {what} needs at "
                            f"least {need / 2**20:.1f} MB; free some space or use another output directory")


def episode_bytes(ep: Episode) -> int:
    """An upper bound of the file space one episode takes in a shard (its arrays uncompressed)."""
    arrays = [ep.states, ep.actions, ep.rewards, ep.dones, ep.sim_states, *ep.images.values()]
    if ep.executed_actions is not None:
        arrays.append(ep.executed_actions)
    return sum(np.asarray(a).nbytes for a in arrays) + EPISODE_OVERHEAD_BYTES


class SpaceReservation:
    """File space reserved for a shard being written, ahead of HDF5's writes into it (see RESERVE_BYTES).

    The reservation grows the file beyond what HDF5 writes; `release` lets HDF5 cut it back to the
    end of its data (it truncates a file longer than its own end when it closes it for writing), so
    the finished shard is byte for byte the file an unreserved write gives. Where the file system
    cannot reserve (no fallocate), its free space is checked instead."""

    def __init__(self, path: Path):
        self.path = path
        self._fd: int | None = os.open(path, os.O_RDWR)
        self.end = 0  # bytes reserved from the start of the file
        self._fallocate = hasattr(os, "posix_fallocate")

    def reserve(self, end: int) -> None:
        if self._fd is None or end <= self.end:
            return
        if not self._fallocate:
            need = end - os.fstat(self._fd).st_size
            check_free_space(self.path.parent, need, f"the next episode of {self.path.name}")
            return
        # A step ahead when there is room, so that most episodes of a fast env need no system call;
        # exactly what this episode needs when there is not (the disk is full when that fails).
        for target in dict.fromkeys((max(end, self.end + RESERVE_AHEAD_BYTES), end)):
            try:
                os.posix_fallocate(self._fd, self.end, target - self.end)
            except OSError as exc:
                error = no_space_error(self.path, exc)
                if error is None:
                    self._fallocate = False  # this file system cannot reserve space: check what is free
                    return self.reserve(end)
                if target == end:
                    raise error from None
                continue
            self.end = target
            return

    def release(self, trim: bool = True) -> None:
        if self._fd is None:
            return
        os.close(self._fd)
        self._fd = None
        if trim and self.end and self.path.exists():
            h5py.File(self.path, "r+").close()
