"""Manifest rules, for every command that writes or reads a dataset directory (`farm generate`,
`farm render`, verify, training, export): what a new manifest holds, how its counts follow from its
shard list, which listed shards a resumed run keeps, how it is saved, and how it is read and checked."""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from generators.dataset.atomic import write_json_atomic
from generators.dataset.errors import DatasetError
from generators.dataset.layout import FORMAT, FORMAT_VERSION, MANIFEST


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


def code_version() -> dict[str, Any]:
    """What a manifest records of the code that writes the data: its git SHA and whether the working
    tree had uncommitted changes."""
    return {"git_sha": git_sha(), "git_dirty": git_dirty()}


def new_manifest(**fields: Any) -> dict[str, Any]:
    """The manifest of a dataset with no shard yet: the format, `fields` (env, config, generator,
    seeds, ...), the code that writes it, zero counts."""
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, **fields, **code_version(),
                "shards": [], "counts": {}, "next_attempt": 0, "created": utc_now()}
    recount(manifest)
    return manifest


def recount(manifest: dict[str, Any]) -> None:
    """Set `counts` and `next_attempt` from the shard list: a shard lists the attempt range it
    covers (its kept episodes and its failures), and the ranges follow each other from attempt 0."""
    shards = manifest["shards"]
    manifest["counts"] = {"attempted": shards[-1]["attempts"][1] if shards else 0,
                          "kept": sum(s["episodes"] for s in shards),
                          "failed": sum(s["failed"] for s in shards)}
    manifest["next_attempt"] = manifest["counts"]["attempted"]


def verified_shards(directory: Path, shards: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The listed shards a resumed run keeps: those before the first one that is missing or whose
    sha256 differs from the manifest's (everything from there on is written again, in order)."""
    good = []
    for shard in shards:
        file = directory / shard["file"]
        if not file.exists() or sha256_file(file) != shard["sha256"]:
            break
        good.append(shard)
    return good


def clear_unfinished(directory: Path) -> None:
    """Delete the temporary files a run that was stopped left in `directory` (an open shard, a
    manifest being replaced): nothing listed in the manifest is ever one of them."""
    for tmp in directory.glob("*.tmp"):
        tmp.unlink()


def save_manifest(directory: Path, manifest: dict[str, Any]) -> None:
    """Stamp `updated` and replace `directory`/manifest.json atomically."""
    manifest["updated"] = utc_now()
    write_json_atomic(directory / MANIFEST, manifest)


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
