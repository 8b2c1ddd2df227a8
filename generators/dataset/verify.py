"""`farm verify`: check datasets against their manifests without trusting either.

For each dataset directory: every listed shard exists and matches its sha256; episode counts agree
(shards, manifest counts, demo groups); arrays have the shapes the embodiment and env config say;
states, actions, rewards and simulator states are finite; the run finished (status complete) and
has its stats.json. Returns the problems found, each naming the file and what to do.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from generators.dataset.errors import DatasetError
from generators.dataset.hdf5 import demo_keys
from generators.dataset.layout import IMAGE_SUFFIX, MANIFEST, SHARD_PATTERN, STATS
from generators.dataset.manifest import read_manifest, sha256_file

FINITE_ARRAYS = ("obs/state", "actions", "rewards", "states")
REGENERATE = "re-run the same `farm generate` command to regenerate it"


@dataclass
class DatasetReport:
    """What `verify_dataset` found in one directory."""

    directory: Path
    episodes: int = 0
    shards: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def find_datasets(root: str | Path) -> list[Path]:
    """`root` itself if it is a dataset, else every dataset directory below it."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"{root} does not exist")
    if (root / MANIFEST).exists():
        return [root]
    found = sorted(p.parent for p in root.rglob(MANIFEST))
    if not found:
        raise FileNotFoundError(f"{root}: no {MANIFEST} in it or below it; is this the --out of `farm generate`?")
    return found


def verify_dataset(directory: str | Path, allow_incomplete: bool = False) -> DatasetReport:
    """Every check of the module docstring on one dataset directory (with `allow_incomplete`, all
    but that the run finished: for commands that may read an unfinished dataset)."""
    report = DatasetReport(Path(directory))
    try:
        manifest = read_manifest(directory)
    except DatasetError as exc:
        report.problems.append(str(exc))
        return report
    report.shards = len(manifest["shards"])
    _check_status(report, manifest, allow_incomplete)
    _check_unlisted_shards(report, manifest)
    for shard in manifest["shards"]:
        report.episodes += _check_shard(report, manifest, shard)
    kept = manifest["counts"]["kept"]
    listed = sum(s["episodes"] for s in manifest["shards"])
    if not (listed == kept == report.episodes) and not report.problems:
        report.problems.append(f"{report.directory}: manifest counts kept={kept}, shards list {listed}, "
                               f"shards hold {report.episodes} episodes; {REGENERATE}")
    return report


def _check_status(report: DatasetReport, m: dict[str, Any], allow_incomplete: bool) -> None:
    d = report.directory
    if m.get("status") != "complete" and not allow_incomplete:
        reason = m.get("status_reason") or f"{m['counts']['kept']} of {m.get('target_episodes')} episodes kept"
        report.problems.append(f"{d}: status is {m.get('status')!r}, not 'complete' ({reason}); "
                               "run the same `farm generate` command to finish it")
    if m["counts"]["kept"] and not (d / STATS).exists():
        report.problems.append(f"{d / STATS}: missing; {REGENERATE}")


def _check_unlisted_shards(report: DatasetReport, m: dict[str, Any]) -> None:
    listed = {s["file"] for s in m["shards"]}
    for path in sorted(report.directory.glob(SHARD_PATTERN.replace("{:05d}", "*"))):
        if path.name not in listed:
            report.problems.append(f"{path}: not listed in the manifest; delete it or {REGENERATE}")


def _check_shard(report: DatasetReport, m: dict[str, Any], shard: dict[str, Any]) -> int:
    path = report.directory / shard["file"]
    if not path.exists():
        report.problems.append(f"{path}: listed in the manifest but missing; {REGENERATE}")
        return 0
    if sha256_file(path) != shard["sha256"]:
        report.problems.append(f"{path}: sha256 differs from the manifest (corrupt or modified); {REGENERATE}")
        return 0
    try:
        with h5py.File(path, "r") as f:
            keys = demo_keys(f["data"])
            if len(keys) != shard["episodes"]:
                report.problems.append(f"{path}: holds {len(keys)} episodes, the manifest says {shard['episodes']}")
            seeds = [int(f["data"][k].attrs["seed"]) for k in keys]
            if seeds != list(shard.get("seeds", seeds)):
                report.problems.append(f"{path}: episode seeds {seeds} differ from the manifest's {shard['seeds']}")
            for key in keys:
                report.problems.extend(f"{path}:{key}: {p}" for p in episode_problems(f["data"][key], m))
            return len(keys)
    except (OSError, KeyError) as exc:
        report.problems.append(f"{path}: unreadable ({exc}); {REGENERATE}")
        return 0


def episode_problems(group: h5py.Group, m: dict[str, Any]) -> list[str]:
    """Shape, dtype and finiteness problems of one `data/demo_k` group, given its manifest."""
    emb, config = m["embodiment"], m["env_config"]
    t = int(group.attrs["num_samples"])
    expected = {
        "obs/state": ((t, len(emb["state_names"])), np.float32),
        "actions": ((t, len(emb["action_names"])), np.float32),
        "rewards": ((t,), np.float32),
        "dones": ((t,), np.uint8),
    }
    size = config["image_size"]
    for cam in m.get("cameras", []):
        expected[f"obs/{cam}{IMAGE_SUFFIX}"] = ((t, size, size, 3), np.uint8)
    problems = []
    for name, (shape, dtype) in expected.items():
        if name not in group:
            problems.append(f"{name} missing")
            continue
        arr = group[name]
        if arr.shape != shape or arr.dtype != dtype:
            problems.append(f"{name} is {arr.dtype}{arr.shape}, expected {np.dtype(dtype)}{shape}")
    if "states" not in group or group["states"].ndim != 2 or len(group["states"]) != t:
        problems.append(f"states (simulator state) must be ({t}, D)")
    for name in FINITE_ARRAYS:
        if name in group and not np.all(np.isfinite(group[name][()])):
            problems.append(f"{name} has non-finite values")
    if t > 0 and "dones" in group and group["dones"][-1] != 1:
        problems.append("dones[-1] is not 1")
    return problems


def verify_tree(root: str | Path) -> list[DatasetReport]:
    """Reports for every dataset at or below `root`: one that cannot even be checked (a manifest
    malformed in a way no check foresaw) is reported as failed, and the others are still checked."""
    reports = []
    for d in find_datasets(root):
        try:
            reports.append(verify_dataset(d))
        except (ValueError, KeyError, TypeError, AttributeError, OSError) as exc:
            problem = f"{d / MANIFEST}: cannot be checked ({type(exc).__name__}: {exc}); {REGENERATE}"
            reports.append(DatasetReport(d, problems=[problem]))
    return reports
