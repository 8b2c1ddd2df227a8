"""The resumable writer of one env's dataset directory: episode results in, shards and manifest out."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from generators.dataset.atomic import write_json_atomic
from generators.dataset.episode import Episode
from generators.dataset.errors import DatasetError
from generators.dataset.layout import MANIFEST, SHARD_PATTERN, STATS
from generators.dataset.manifest import (clear_unfinished, new_manifest, read_manifest, recount, save_manifest,
                                         verified_shards)
from generators.dataset.reader import FarmDataset
from generators.dataset.shard import ShardFile, shard_env_args
from generators.dataset.stats import compute_stats

# stats.json is computed from the state and action rows the writer committed itself while they take
# at most this many bytes (float32, per writer, freed when it finishes), instead of opening every
# episode of every shard again after the last one. A resumed dataset (its earlier rows are on disk
# only) or a bigger one is read back; the statistics are the same either way (the rows are the
# float32 arrays the shards hold).
STATS_ROWS_BYTES = 16 * 2**20


class DatasetWriter:
    """Commits episode results of one env, in attempt order, to shards under `directory`.

    `add(attempt_index, episode_or_None)` may be called in any order (results arrive from parallel
    workers); results are committed once every earlier attempt is in, so the dataset depends only
    on the seeds, not on timing. A shard is flushed every `episodes_per_shard` kept episodes.
    Re-opening a directory resumes after its last complete shard; shards whose sha256 does not match
    the manifest are removed (and their attempts re-run), never silently kept. `env_args` is what each
    shard records of its env for robomimic (generators.env_args); by default the farm id and config.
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
        env_args: dict[str, Any] | None = None,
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
        self.env_args = env_args if env_args is not None else shard_env_args(env_id, env_config)

    # ---- opening / resuming ----------------------------------------------------------------------
    def _open(self, settings, embodiment, instruction, target, max_attempts) -> dict[str, Any]:
        clear_unfinished(self.directory)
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
            manifest = new_manifest(**settings, embodiment=embodiment, instruction=instruction)
        manifest["target_episodes"] = target
        manifest["max_attempts"] = max_attempts
        manifest["status"] = "complete" if self._is_done(manifest) else "in_progress"
        save_manifest(self.directory, manifest)
        return manifest

    def _drop_bad_shards(self, manifest: dict[str, Any]) -> None:
        # Everything from the first bad shard on is re-generated, keeping attempt order intact.
        good = verified_shards(self.directory, manifest["shards"])
        dropped = manifest["shards"][len(good):]
        if not dropped:
            return
        self.repaired = [shard["file"] for shard in dropped]
        for shard in dropped:
            (self.directory / shard["file"]).unlink(missing_ok=True)
        manifest["shards"] = good
        recount(manifest)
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
        recount(m)
        self._buffer, self._buffer_failed = [], 0
        save_manifest(self.directory, m)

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
        save_manifest(self.directory, m)
        return m
