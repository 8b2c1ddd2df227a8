"""What a checkpoint was trained on: `trained_on` in its config.json.

    "trained_on": {
      "datasets": [{"env_id": "pybullet/kuka/pick-cube", "path": "/abs/out/data/pybullet__kuka__pick-cube",
                    "manifest_sha256": "...", "episodes": 16, "seeds": [[0, 14], [16, 16]]}],
      "init": {"checkpoint": "/abs/out/pre", "kind": "farm", "trained_on": {...}}    (with --init only)
    }

`seeds` are the seeds of the episodes training read (the kept episodes the manifest lists), as
inclusive runs [first, last]. A pre-trained trunk has seen its own data, so a checkpoint made with
`--init` carries the init checkpoint's record (`trained_on` null for an official checkpoint: its
training data is not known). `farm eval` refuses to score a checkpoint on the seeds of its training
episodes (evaluation/plan.py).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from generators.dataset import MANIFEST, DatasetError

TRAINED_ON = "trained_on"
SHOWN_RUNS = 4  # seed runs a message spells out before it only counts the rest


def seed_ranges(seeds: Iterable[int]) -> list[list[int]]:
    """Sorted, merged inclusive runs [first, last] of `seeds` (any order, duplicates allowed)."""
    runs: list[list[int]] = []
    for s in sorted(set(int(s) for s in seeds)):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return runs


def describe_seeds(seeds: Iterable[int]) -> str:
    """`0-15, 17, 20-22` (the first few runs, then how many seeds in all)."""
    runs = seed_ranges(seeds)
    count = sum(b - a + 1 for a, b in runs)
    text = ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs[:SHOWN_RUNS])
    if len(runs) > SHOWN_RUNS:
        text += f", ... ({count} seeds in {len(runs)} runs)"
    elif len(runs) > 1 or count > 1:
        text += f" ({count} seeds)"
    return text


def dataset_record(directory: str | os.PathLike) -> dict[str, Any]:
    """env id, path, manifest sha256 and episode seeds of one dataset, from its manifest.json alone."""
    path = Path(directory) / MANIFEST
    raw = path.read_bytes()  # hashed and parsed from the same bytes: a resumed generation may rewrite it
    try:
        manifest = json.loads(raw)
        seeds = [s for shard in manifest["shards"] for s in shard["seeds"]]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}: cannot read the episodes' seeds ({type(exc).__name__}: {exc}); "
                           "re-run the `farm generate` that wrote it") from None
    return {"env_id": manifest["env_id"], "path": str(Path(directory).resolve()),
            "manifest_sha256": hashlib.sha256(raw).hexdigest(), "episodes": len(seeds),
            "seeds": seed_ranges(seeds)}


def training_record(data: list[str], init: str | None = None,
                    previous: dict[str, Any] | None = None) -> dict[str, Any]:
    """The `trained_on` of a run on `data` (dataset directories), from `init` or continuing a
    checkpoint whose record was `previous` (--resume: what it was trained on before stays in)."""
    datasets = [dataset_record(d) for d in data]
    record: dict[str, Any] = {"datasets": datasets}
    if previous:
        mine = {(d["path"], d["manifest_sha256"]) for d in datasets}
        earlier = [d for d in previous.get("datasets", []) if (d["path"], d["manifest_sha256"]) not in mine]
        record["datasets"] = earlier + datasets
        if previous.get("init"):
            record["init"] = previous["init"]
    if init is not None:
        from hpt.transfer import init_kind

        kind = init_kind(init)
        record["init"] = {"checkpoint": str(Path(init).resolve()), "kind": kind,
                          TRAINED_ON: read_training_record(init) if kind == "farm" else None}
    return record


def read_training_record(directory: str | os.PathLike) -> dict[str, Any] | None:
    """The `trained_on` of checkpoint `directory`, or None when it has none (older, or not written by
    `farm train`)."""
    path = Path(directory) / "config.json"
    try:
        record = json.loads(path.read_text()).get(TRAINED_ON)
    except (OSError, json.JSONDecodeError, AttributeError):
        return None  # reading the checkpoint itself reports what is wrong with its config.json
    if record is not None and not isinstance(record, dict):
        raise ValueError(f"{path}: trained_on is {record!r}, not a record of datasets; re-run the "
                         "`farm train` that wrote it")
    return record


@dataclass
class TrainingSeeds:
    """Seeds a checkpoint has seen, per env id, through its datasets and those of its --init chain."""

    by_env: dict[str, list[list[int]]] = field(default_factory=dict)
    unknown: list[str] = field(default_factory=list)  # checkpoints in the chain with no record (official)

    def overlap(self, env_id: str, seeds: range) -> list[int]:
        """Those of `seeds` that are training seeds of `env_id`."""
        out: list[int] = []
        for a, b in self.by_env.get(env_id, []):
            out.extend(range(max(a, seeds.start), min(b + 1, seeds.stop)))
        return out


def training_seeds(directory: str | os.PathLike) -> TrainingSeeds | None:
    """What checkpoint `directory` was trained on, flattened; None when it records nothing."""
    record = read_training_record(directory)
    if record is None:
        return None
    out = TrainingSeeds()
    seen: dict[str, list[int]] = {}
    while record is not None:
        for d in record.get("datasets", []):
            seen.setdefault(d["env_id"], []).extend(s for a, b in d["seeds"] for s in range(a, b + 1))
        init = record.get("init")
        record = init.get(TRAINED_ON) if init else None
        if init and record is None:
            out.unknown.append(init["checkpoint"])
    out.by_env = {env: seed_ranges(seeds) for env, seeds in seen.items()}
    return out
