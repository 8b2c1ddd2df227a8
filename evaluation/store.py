"""The results store: one append-only JSON line per finished episode, in the run directory.

    <out>/records.jsonl   one EpisodeRecord per line, appended (and fsync'ed) as episodes end
    <out>/run.json        the settings records depend on (seed, step limit, image size, policies)
    <out>/.lock           held while a `farm eval` writes here, so two runs cannot interleave
                          (generators.dataset.lock: the one lock of every output directory)

A re-run reads the records and skips their keys, so nothing is ever run or written twice. A line
torn by a crash mid-write is cut off when the store is next opened for writing. run.json is written
once the run has started (`begin`), so a start that fails (no Ray cluster at --address, a worker
that cannot make an env) leaves no settings behind that a corrected command would be held to.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator

from evaluation.records import EpisodeKey, EpisodeRecord
from generators.dataset.atomic import write_json_atomic
from generators.dataset.lock import OutputLock, OutputLockedError

RECORDS = "records.jsonl"
RUN = "run.json"


class StoreError(ValueError):
    """The run directory is locked, corrupt, or was made with incompatible settings."""


def read_records(out: str | Path) -> list[EpisodeRecord]:
    """Every complete record in `out` (first record per key wins; a torn last line is ignored)."""
    path = Path(out) / RECORDS
    if not path.exists():
        return []
    seen: dict[EpisodeKey, EpisodeRecord] = {}
    for number, line in _complete_lines(path):
        try:
            record = EpisodeRecord.from_json(json.loads(line))
        except (TypeError, ValueError, AttributeError) as exc:  # not JSON, not an object, not a record
            raise StoreError(f"{path}:{number}: not an episode record ({exc}); fix or remove that line") from None
        seen.setdefault(record.key, record)
    return list(seen.values())


def torn_last_line(out: str | Path) -> int | None:
    """The number of the last line of `out`'s records.jsonl if a crash cut it short (read_records
    ignores it and the next `farm eval` of `out` cuts it off), else None."""
    path = Path(out) / RECORDS
    if not path.exists():
        return None
    with path.open("rb") as f:
        data = f.read()
    if not data or data.endswith(b"\n"):
        return None
    return data.count(b"\n") + 1


def _complete_lines(path: Path) -> Iterator[tuple[int, str]]:
    with path.open("r", encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if line.endswith("\n") and line.strip():
                yield number, line


def read_run_settings(out: str | Path) -> dict[str, Any] | None:
    """The settings of `out`'s run (run.json), None if it has none."""
    path = Path(out) / RUN
    if not path.exists():
        return None
    try:
        settings = json.loads(path.read_bytes().decode("utf-8"))
    except ValueError:  # not UTF-8 or not JSON
        settings = None
    if not isinstance(settings, dict):
        raise StoreError(f"{path}: not a JSON object of run settings (corrupt); delete it if {out} holds no "
                         "records, or restore it from a backup")
    return settings


class ResultsStore:
    """Writer side of a run directory; use as a context manager (it holds the directory's lock)."""

    def __init__(self, out: str | Path, settings: dict[str, Any]):
        self.out = Path(out)
        self.settings = settings
        self._lock = OutputLock(self.out, "farm eval")
        self._records = None
        self._merged: dict[str, Any] | None = None
        self.done: dict[EpisodeKey, EpisodeRecord] = {}

    def __enter__(self) -> "ResultsStore":
        """Lock the directory, check the settings against its records and read them; writes nothing else."""
        try:
            self._lock.acquire()
        except OutputLockedError as exc:
            raise StoreError(str(exc)) from None
        try:
            self.done = {r.key: r for r in read_records(self.out)}
            self._merged = self._check_settings()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._records is not None:
            self._records.close()
            self._records = None
        self._lock.release()

    def begin(self) -> None:
        """The run has started: write its settings and open the records for appending (once)."""
        if self._records is not None:
            return
        write_json_atomic(self.out / RUN, self._merged, sort_keys=True)
        self._cut_torn_line()
        self._records = (self.out / RECORDS).open("a", encoding="utf-8")

    def append(self, record: EpisodeRecord) -> bool:
        """Write `record` unless its key is already stored; returns whether it was written."""
        return bool(self.append_group([record]))

    def append_group(self, records: list[EpisodeRecord]) -> list[EpisodeRecord]:
        """Write the records whose keys are not stored yet, with one fsync for all; returns those written.

        Episodes that finish together share one fsync (each costs milliseconds of disk latency). They
        count as stored only once it returned: a record on screen is a record on disk.
        """
        new: dict[EpisodeKey, EpisodeRecord] = {}
        for record in records:
            if record.key not in self.done:
                new.setdefault(record.key, record)
        if not new:
            return []
        self.begin()
        self._records.write("".join(json.dumps(r.to_json(), sort_keys=True) + "\n" for r in new.values()))
        self._records.flush()
        os.fsync(self._records.fileno())
        self.done.update(new)
        return list(new.values())

    def _check_settings(self) -> dict[str, Any]:
        """The settings to write: this run's, merged with those of the records already here."""
        old = read_run_settings(self.out) if self.done else None  # no records: nothing to be compatible with
        if old is None:
            return self.settings
        check_compatible(self.out, old, self.settings)
        policies = {**old.get("policies", {}), **self.settings.get("policies", {})}
        return {**old, **self.settings, "policies": policies}

    def _cut_torn_line(self) -> None:
        path = self.out / RECORDS
        if not path.exists():
            return
        data = path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end != len(data):
            with path.open("r+b") as f:
                f.truncate(end)


def check_compatible(out: Path, old: dict[str, Any], new: dict[str, Any]) -> None:
    """Records made with other episode settings or another checkpoint under the same name can't be mixed."""
    for key in ("base_seed", "max_steps", "image_size", "render_images", "env_options"):
        if old.get(key, new.get(key)) != new.get(key):
            raise StoreError(
                f"{out} holds episodes run with {key}={old.get(key)!r}, this run asks {key}={new.get(key)!r}; "
                f"use the same {key} to continue, or another --out"
            )
    for name, ident in new.get("policies", {}).items():
        before = old.get("policies", {}).get(name)
        if before is not None and before != ident:
            raise StoreError(
                f"{out}: policy name {name!r} was {before} and is now {ident}; "
                "give the new checkpoint a different directory name, or use another --out"
            )
