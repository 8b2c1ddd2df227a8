"""The on-disk dataset: one directory per env id, robomimic-style HDF5 shards, a manifest.

    <out>/<sim>__<robot>__<task>/
      manifest.json     env, config, generator, git SHA/dirty, seeds, shards {file, episodes, sha256}, counts
      stats.json        per-dim min/max/mean/std/q01/q99 of state and action (normalisation source)
      shard-00000.hdf5  data.attrs{total, env_args}; data/demo_<k>{obs/state, obs/<cam>_image,
                        actions, rewards, dones, states}, attrs{num_samples, seed, success}

Shards are written under a temporary name and renamed when complete; the manifest is replaced
atomically after each shard, so an interrupted run never leaves a partial file that looks complete.
Episode k of a run is attempt `base_seed + attempt_index`; results are committed in attempt order,
so a resumed run produces the same arrays as an uninterrupted one.
"""
from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

FORMAT = "hpt-farm-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
STATS = "stats.json"
SHARD_PATTERN = "shard-{:05d}.hdf5"
# stats.json is computed from the state and action rows the writer committed itself while they take
# at most this many bytes (float32, per writer, freed when it finishes), instead of opening every
# episode of every shard again after the last one. A resumed dataset (its earlier rows are on disk
# only) or a bigger one is read back; the statistics are the same either way (the rows are the
# float32 arrays the shards hold).
STATS_ROWS_BYTES = 16 * 2**20
IMAGE_SUFFIX = "_image"


class DatasetError(ValueError):
    """A dataset directory is missing, corrupt or does not match what the command expects."""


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


def git_sha() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def git_dirty() -> bool | None:
    """Whether the project's working tree has uncommitted changes (untracked files too): then git_sha
    alone does not say which code wrote the data. None where git cannot tell."""
    try:
        out = subprocess.run(["git", "status", "--porcelain"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(out.stdout.strip()) if out.returncode == 0 else None


def utc_now() -> str:
    """The current UTC time as manifests record it (ISO 8601, seconds)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_json_atomic(path: Path, obj: Any) -> None:
    """Replace `path` with `obj` as JSON, all or nothing (a failed write leaves the old file and no .tmp)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise no_space_error(path, exc) or exc
    os.replace(tmp, path)


# What a manifest must hold for the readers (verify, training, export, render) to use it.
_MANIFEST_FIELDS = {"env_id": str, "env_config": dict, "embodiment": dict, "shards": list, "counts": dict}
_SHARD_FIELDS = {"file": str, "episodes": int, "sha256": str}


def read_manifest(directory: str | os.PathLike) -> dict[str, Any]:
    """A dataset's manifest, or a DatasetError naming the file and the fix (missing, not JSON, not a
    farm manifest, fields missing or of the wrong type)."""
    path = Path(directory) / MANIFEST
    if not path.exists():
        raise DatasetError(f"{directory}: no {MANIFEST}; is this a dataset directory made by `farm generate`?")
    rebuild = f"move {directory} away and re-run its `farm generate` command to regenerate it"
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not text (corrupt, or not a manifest); {rebuild}") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc}); {rebuild}") from None
    if not isinstance(manifest, dict):
        kind = type(manifest).__name__
        raise DatasetError(f"{path}: holds a JSON {kind}, not a manifest object; {rebuild}")
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"{path}: format {manifest.get('format')!r} is not {FORMAT!r}")
    problem = _manifest_problem(manifest)
    if problem:
        raise DatasetError(f"{path}: {problem} (corrupt or edited); {rebuild}")
    return manifest


def _manifest_problem(manifest: dict[str, Any]) -> str | None:
    for key, kind in _MANIFEST_FIELDS.items():
        if not isinstance(manifest.get(key), kind):
            return f"{key!r} is {type(manifest.get(key)).__name__}, not {kind.__name__}"
    for i, shard in enumerate(manifest["shards"]):
        bad = [k for k, kind in _SHARD_FIELDS.items()
               if not isinstance(shard, dict) or not isinstance(shard.get(k), kind)]
        if bad:
            return f"shards[{i}] lacks a valid {bad[0]!r}"
    if not isinstance(manifest["counts"].get("kept"), int):
        return "counts has no integer 'kept'"
    return None


def read_json_file(path: Path, what: str, fix: str) -> dict[str, Any]:
    """A JSON object from `path`, or a DatasetError naming the file, what it should be, and `fix`."""
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except ValueError:  # not UTF-8 or not JSON
        value = None
    if not isinstance(value, dict):
        raise DatasetError(f"{path}: not a JSON object of {what} (corrupt); {fix}")
    return value


# ---- disk space ------------------------------------------------------------------------------
# A shard's file space is reserved (posix_fallocate) before each episode is written into it, so
# HDF5 itself never meets a full disk: after a failed write its objects cannot be closed safely
# (the close is retried when they are freed, and h5py crashed the process doing so). A reservation
# that fails is the "disk full" error, raised before any byte of the episode is written.
RESERVE_BYTES = 256 * 2**10  # headroom for the metadata HDF5 writes when a shard is closed
RESERVE_AHEAD_BYTES = 2**20  # reserved at a time when the disk has room (see _Reservation.reserve)
EPISODE_OVERHEAD_BYTES = 16 * 2**10  # object headers and index nodes of one demo group (~10 objects)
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


def episode_bytes(ep: "Episode") -> int:
    """An upper bound of the file space one episode takes in a shard (its arrays uncompressed)."""
    arrays = [ep.states, ep.actions, ep.rewards, ep.dones, ep.sim_states, *ep.images.values()]
    if ep.executed_actions is not None:
        arrays.append(ep.executed_actions)
    return sum(np.asarray(a).nbytes for a in arrays) + EPISODE_OVERHEAD_BYTES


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
        self._space = _Reservation(self._tmp)
        try:
            self._space.reserve(RESERVE_BYTES)
        except BaseException:
            self.abandon()
            raise
        self._data = self._file.create_group("data")
        self._data.attrs["total"] = 0  # the sum of num_samples, set on close
        self._data.attrs["env_args"] = json.dumps(env_args)
        self._total = 0
        self._digest: str | None = None
        self._closing = False

    def add(self, k: int, ep: Episode) -> None:
        """Write `ep` as demo_<k>; on any error (Ctrl-C included) no part of it stays in the file.
        DiskFullError, before anything is written, when the disk cannot take it."""
        # get_filesize(): the end of the space HDF5 has allocated in the file (not the reserved size)
        self._space.reserve(self._file.id.get_filesize() + episode_bytes(ep) + RESERVE_BYTES)
        try:
            _write_demo(self._data, k, ep)
        except BaseException:
            if f"demo_{k}" in self._data:
                del self._data[f"demo_{k}"]
            raise
        self._total += ep.num_samples

    def close(self) -> str:
        """Complete the file under its final name; returns its sha256. Safe to call again after an
        interruption (Ctrl-C during the fsync): it goes on from the step that did not finish."""
        if self._file is not None:
            if self._closing:  # interrupted inside HDF5's close: the file may be incomplete
                raise DatasetError(f"{self._tmp}: its writing was interrupted; resume re-runs its episodes")
            self._closing = True
            self._data.attrs.modify("total", self._total)
            self._file.close()
            self._space.release()
            self._file = None
        if self._digest is None:
            with open(self._tmp, "rb+") as f:
                os.fsync(f.fileno())
            self._digest = sha256_file(self._tmp)
        if self._tmp.exists():
            os.replace(self._tmp, self.path)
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


class _Reservation:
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


def _write_demo(data: h5py.Group, k: int, ep: Episode) -> None:
    g = _group(data.id, f"demo_{k}")
    _attr(g, "num_samples", ep.num_samples)
    _attr(g, "seed", int(ep.seed))
    _attr(g, "success", bool(ep.success))
    _attr(g, "info", json.dumps(ep.info))
    obs = _group(g, "obs")
    _dataset(obs, "state", np.asarray(ep.states, np.float32))
    for cam, frames in ep.images.items():
        frames = np.asarray(frames, np.uint8)
        h5py.Group(obs).create_dataset(cam + IMAGE_SUFFIX, data=frames, chunks=(1,) + frames.shape[1:],
                                       compression="lzf")
    _dataset(g, "actions", np.asarray(ep.actions, np.float32))
    if ep.executed_actions is not None:
        _dataset(g, "executed_actions", np.asarray(ep.executed_actions, np.float32))
    _dataset(g, "rewards", np.asarray(ep.rewards, np.float32))
    _dataset(g, "dones", np.asarray(ep.dones, np.uint8))
    _dataset(g, "states", np.asarray(ep.sim_states, np.float64))


# An episode's groups, attributes and small datasets through h5py's low-level API, with the
# property lists h5py's high-level calls use (no timestamps, intermediate groups, ASCII names): the
# file is byte-for-byte what `create_group`/`attrs[...]`/`create_dataset` write (tests/test_dataset_writer.py
# checks), at a third of the cost, which the driver pays for every episode of a fast env.
def _property_lists():
    lcpl = h5py.h5p.create(h5py.h5p.LINK_CREATE)
    lcpl.set_create_intermediate_group(True)
    lcpl.set_char_encoding(h5py.h5t.CSET_ASCII)
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)
    return lcpl, gcpl, dcpl


_LCPL, _GCPL, _DCPL = _property_lists()
_STR = h5py.string_dtype("utf-8")
_TYPES: dict[np.dtype, tuple[Any, Any]] = {}


def _types(dtype: np.dtype) -> tuple[Any, Any]:
    """(file type, memory type) of `dtype`, as h5py makes them."""
    pair = _TYPES.get(dtype)
    if pair is None:
        pair = _TYPES[dtype] = (h5py.h5t.py_create(dtype, logical=True), h5py.h5t.py_create(dtype))
    return pair


def _group(parent, name: str):
    return h5py.h5g.create(parent, name.encode("ascii"), lcpl=_LCPL, gcpl=_GCPL)


def _dataset(parent, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    space = h5py.h5s.create_simple(array.shape)
    dset = h5py.h5d.create(parent, name.encode("ascii"), _types(array.dtype)[0], space, dcpl=_DCPL)
    dset.write(h5py.h5s.ALL, h5py.h5s.ALL, array)


def _attr(obj, name: str, value: Any) -> None:
    """A scalar attribute (a str becomes a variable-length UTF-8 string, as h5py stores it)."""
    data = np.array(value, dtype=_STR) if isinstance(value, str) else np.asarray(value)
    file_type, memory_type = _types(data.dtype)
    attr = h5py.h5a.create(obj, name.encode("ascii"), file_type, h5py.h5s.create_simple(()))
    try:
        attr.write(data, mtype=memory_type)
    finally:
        attr.close()


def _read(group: h5py.Group, name: str) -> np.ndarray:
    """A whole dataset, through the low-level API (a fifth of `group[name][()]`'s cost)."""
    dset = h5py.h5d.open(group.id, name.encode("ascii"))
    out = np.empty(dset.shape, dset.dtype)
    dset.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return out


def read_episode(group: h5py.Group, images: bool = True) -> Episode:
    obs = group["obs"]
    cams = {k[: -len(IMAGE_SUFFIX)]: obs[k][()] for k in obs if k.endswith(IMAGE_SUFFIX)} if images else {}
    return Episode(
        seed=int(group.attrs["seed"]),
        success=bool(group.attrs["success"]),
        states=obs["state"][()],
        actions=group["actions"][()],
        rewards=group["rewards"][()],
        dones=group["dones"][()],
        sim_states=group["states"][()],
        images=cams,
        executed_actions=group["executed_actions"][()] if "executed_actions" in group else None,
        info=json.loads(group.attrs.get("info", "{}")),
    )


def demo_keys(data: h5py.Group) -> list[str]:
    """`demo_<k>` keys in numeric order."""
    return sorted((k for k in data if k.startswith("demo_")), key=lambda k: int(k.split("_", 1)[1]))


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
                    yield _read(data, f"{key}/obs/state"), _read(data, f"{key}/actions")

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


class DatasetWriter:
    """Commits episode results of one env, in attempt order, to shards under `directory`.

    `add(attempt_index, episode_or_None)` may be called in any order (results arrive from parallel
    workers); results are committed once every earlier attempt is in, so the dataset depends only
    on the seeds, not on timing. A shard is flushed every `episodes_per_shard` kept episodes.
    Re-opening a directory resumes after its last complete shard; shards whose sha256 does not match
    the manifest are removed (and their attempts re-run), never silently kept.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        *,
        env_id: str,
        env_config: dict[str, Any],
        embodiment: dict[str, Any],
        instruction: str,
        cameras: list[str],
        generator: dict[str, Any],
        base_seed: int,
        target_episodes: int,
        max_attempts: int,
        keep_failed: bool = False,
        episodes_per_shard: int = 50,
    ):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.episodes_per_shard = episodes_per_shard
        self.keep_failed = keep_failed
        self._pending: dict[int, Episode | None] = {}
        self._buffer: list[tuple[int, int]] = []  # (seed, num_samples) of the episodes in the open shard
        self._shard: ShardFile | None = None  # written as episodes are committed, completed by flush
        self._buffer_failed = 0
        self.repaired: list[str] = []  # shard files dropped on open (corrupt or missing)
        settings = {
            "env_id": env_id,
            "env_config": env_config,
            "generator": generator,
            "base_seed": base_seed,
            "keep_failed": keep_failed,
            "cameras": list(cameras),
        }
        self.manifest = self._open(settings, embodiment, instruction, target_episodes, max_attempts)
        self._next_commit = self.manifest["next_attempt"]
        # (obs/state, actions) of every kept episode, in order, for stats.json; None once they are not
        # all here (a resumed dataset, or more than STATS_ROWS_BYTES): then finish() reads them back.
        self._rows: list[tuple[np.ndarray, np.ndarray]] | None = None
        if self.manifest["counts"]["kept"] == 0:
            self._rows = []
        self._rows_bytes = 0
        self.env_args = {"env_name": env_id, "type": FORMAT, "env_kwargs": env_config}

    # ---- opening / resuming ----------------------------------------------------------------------
    def _open(self, settings, embodiment, instruction, target, max_attempts) -> dict[str, Any]:
        for tmp in self.directory.glob("*.tmp"):
            tmp.unlink()
        path = self.directory / MANIFEST
        if path.exists():
            manifest = read_manifest(self.directory)
            for key, value in settings.items():
                if manifest.get(key) != value:
                    raise DatasetError(
                        f"{self.directory}: exists with {key}={manifest.get(key)!r}, this run asks for "
                        f"{value!r}; use another --out or delete the directory"
                    )
            self._drop_bad_shards(manifest)
        else:
            manifest = {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                **settings,
                "embodiment": embodiment,
                "instruction": instruction,
                "git_sha": git_sha(),
                "git_dirty": git_dirty(),
                "shards": [],
                "counts": {"attempted": 0, "kept": 0, "failed": 0},
                "next_attempt": 0,
                "created": utc_now(),
            }
        manifest["target_episodes"] = target
        manifest["max_attempts"] = max_attempts
        manifest["status"] = "complete" if self._is_done(manifest) else "in_progress"
        manifest["updated"] = utc_now()
        write_json_atomic(path, manifest)
        return manifest

    def _drop_bad_shards(self, manifest: dict[str, Any]) -> None:
        good = []
        for shard in manifest["shards"]:
            file = self.directory / shard["file"]
            if file.exists() and sha256_file(file) == shard["sha256"]:
                good.append(shard)
                continue
            # Everything from the first bad shard on is re-generated, keeping attempt order intact.
            self.repaired.append(shard["file"])
            break
        dropped = manifest["shards"][len(good):]
        for shard in dropped:
            if shard["file"] not in self.repaired:
                self.repaired.append(shard["file"])
            (self.directory / shard["file"]).unlink(missing_ok=True)
        if dropped:
            manifest["shards"] = good
            manifest["next_attempt"] = good[-1]["attempts"][1] if good else 0
            manifest["counts"] = {
                "attempted": sum(s["attempts"][1] - s["attempts"][0] for s in good),
                "kept": sum(s["episodes"] for s in good),
                "failed": sum(s["failed"] for s in good),
            }
            (self.directory / STATS).unlink(missing_ok=True)

    # ---- progress ------------------------------------------------------------------------------
    @staticmethod
    def _is_done(manifest: dict[str, Any]) -> bool:
        return manifest["counts"]["kept"] >= manifest["target_episodes"]

    @property
    def kept(self) -> int:
        return self.manifest["counts"]["kept"] + len(self._buffer)

    @property
    def attempted(self) -> int:
        return self._next_commit

    @property
    def failed(self) -> int:
        return self.manifest["counts"]["failed"] + self._buffer_failed

    @property
    def done(self) -> bool:
        return self.kept >= self.manifest["target_episodes"] or self.exhausted

    @property
    def exhausted(self) -> bool:
        return self._next_commit >= self.manifest["max_attempts"] and self.kept < self.manifest["target_episodes"]

    def seed_of(self, attempt_index: int) -> int:
        return self.manifest["base_seed"] + attempt_index

    @property
    def next_attempt(self) -> int:
        """First attempt index with no committed result (where a resumed run starts)."""
        return self._next_commit

    # ---- committing --------------------------------------------------------------------------
    def add(self, attempt_index: int, episode: Episode | None) -> None:
        """Record the result of one attempt: an Episode, or None when it failed and is not kept."""
        if attempt_index < self._next_commit or attempt_index in self._pending:
            raise DatasetError(f"attempt {attempt_index} was already recorded")
        self._pending[attempt_index] = episode
        while self._next_commit in self._pending and not self.done:
            ep = self._pending.pop(self._next_commit)
            if ep is not None and (ep.success or self.keep_failed):
                self._keep(ep)
            else:
                self._buffer_failed += 1
            self._next_commit += 1
            if len(self._buffer) >= self.episodes_per_shard:
                self.flush()
        if self.done:
            self._pending.clear()

    def _keep(self, ep: Episode) -> None:
        if self._shard is None:
            file = SHARD_PATTERN.format(len(self.manifest["shards"]))
            self._shard = ShardFile(self.directory / file, self.env_args)
        rows, self._rows = self._rows, None  # until the episode is in both (an interruption: read back)
        self._shard.add(self.manifest["counts"]["kept"] + len(self._buffer), ep)
        self._buffer.append((int(ep.seed), ep.num_samples))
        if rows is not None:
            # Copies, as the shard stores them: a view would keep a whole batch's reply buffer alive.
            pair = np.array(ep.states, np.float32), np.array(ep.actions, np.float32)
            self._rows_bytes += pair[0].nbytes + pair[1].nbytes
            if self._rows_bytes <= STATS_ROWS_BYTES:
                rows.append(pair)
                self._rows = rows

    def flush(self) -> None:
        """Complete the open shard (episodes kept since the last one); update the manifest atomically."""
        if not self._buffer and not self._buffer_failed:
            return
        m = self.manifest
        first = m["next_attempt"]
        if self._buffer:
            file = self._shard.path.name
            digest = self._shard.close()
            self._shard = None
            m["shards"].append(
                {
                    "file": file,
                    "episodes": len(self._buffer),
                    "samples": int(sum(n for _, n in self._buffer)),
                    "sha256": digest,
                    "seeds": [seed for seed, _ in self._buffer],
                    "attempts": [first, self._next_commit],
                    "failed": self._buffer_failed,
                }
            )
        elif m["shards"]:
            # Failures after the last shard: extend its attempt range so resume skips them.
            m["shards"][-1]["attempts"][1] = self._next_commit
            m["shards"][-1]["failed"] += self._buffer_failed
        else:
            return  # failures before any shard are simply re-attempted on resume
        m["counts"]["kept"] += len(self._buffer)
        m["counts"]["failed"] += self._buffer_failed
        m["counts"]["attempted"] = self._next_commit
        m["next_attempt"] = self._next_commit
        m["updated"] = utc_now()
        self._buffer, self._buffer_failed = [], 0
        write_json_atomic(self.directory / MANIFEST, m)

    def finish(self) -> dict[str, Any]:
        """Flush, write stats.json and set the final status (complete only if the target was met)."""
        self.flush()
        m = self.manifest
        if m["counts"]["kept"] > 0:
            rows = iter(self._rows) if self._rows is not None else FarmDataset(self.directory).state_actions()
            write_json_atomic(self.directory / STATS, compute_stats(rows))
            self._rows = None  # the memory goes; a second finish() reads the shards
        if m["counts"]["kept"] >= m["target_episodes"]:
            m["status"] = "complete"
        elif self.exhausted:
            m["status"] = "incomplete"
            m["status_reason"] = (
                f"only {m['counts']['kept']} of {m['target_episodes']} episodes succeeded in "
                f"{m['max_attempts']} attempts; raise --max-attempts or use --keep-failed"
            )
        else:
            m["status"] = "in_progress"
        m["updated"] = utc_now()
        write_json_atomic(self.directory / MANIFEST, m)
        return m
