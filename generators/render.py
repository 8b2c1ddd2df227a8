"""Give a dataset images (or other ones) from its simulator states, on Ray workers.

What robomimic's `dataset_states_to_obs.py` does for its datasets: generation can run state-only,
without the rendering that is most of an image run's cost, and the cameras and resolution a
training run needs are chosen afterwards. Each episode is re-rendered on a worker as
`farm replay --rerender` does (reset with its seed, restore each step's recorded state, observe),
and the driver writes shards that mirror the source's one for one (same episodes, seeds and attempt
ranges), so the result is the dataset that a run with cameras on and the same seeds would have
written: on the shipped families the re-rendered pixels equal the stored ones. An episode whose
states do not reproduce its recorded proprioception stops the run, naming it, and the output stays
marked unfinished. A run resumes: an output shard counts once its file matches the sha256 its
manifest lists.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import h5py
import numpy as np

from generators.dataset import (
    MANIFEST,
    STATS,
    DatasetError,
    Episode,
    FarmDataset,
    ShardFile,
    clear_unfinished,
    code_version,
    demo_keys,
    read_episode,
    read_manifest,
    recount,
    save_manifest,
    utc_now,
    verified_shards,
)
from generators.dataset.lock import lock_outputs
from generators.env_args import robomimic_env_args
from generators.experts.base import ExpertResult
from generators.replay import STATE_ATOL, StateCheck, render_config, rerender_steps
from generators.worker import ERROR_PREFIX, EpisodeSource, JobOutcome

# Finished episodes held while an earlier one still renders, per worker: bounds the driver's memory.
BUFFERED_PER_WORKER = 4
MAX_DEATHS = 3  # re-renders after worker deaths one episode may cause before the run stops, naming it


@dataclass(frozen=True)
class RenderJob:
    """One recorded episode to re-render on a generation worker: reset with its seed, restore each
    step's state, observe every camera of the env made with `config`."""

    env_id: str
    config: dict[str, Any]
    episode: Episode  # as recorded, without images
    tag: Any = None  # the driver's own bookkeeping; returned untouched

    @property
    def seed(self) -> int:
        return int(self.episode.seed)

    @property
    def env_key(self) -> str:
        from cluster.worker import env_key

        return env_key(self.env_id, self.config)

    def run(self, worker) -> tuple[Episode, ExpertResult, dict[str, Any]]:
        """The episode with its new images; success when its states reproduce its proprioception."""
        start = time.perf_counter()
        ep = self.episode
        env = worker.envs.get(self.env_id, self.config)
        images, error, first_bad = rerender_episode(env, self.seed, ep.sim_states, ep.states)
        reason = "" if first_bad is None else (
            f"from step {first_bad} its simulator states give proprioception {error:.3g} away from the "
            f"recorded obs/state (> {STATE_ATOL:g})")
        result = ExpertResult(self.seed, first_bad is None, len(ep.actions), reason, time.perf_counter() - start)
        return dataclasses.replace(ep, images=images), result, {}


@dataclass
class RenderPlan:
    """One dataset to render: where from, where to, with which env config (checked before Ray starts)."""

    source: FarmDataset
    out: Path
    config: dict[str, Any]


@dataclass
class RenderSummary:
    out: Path
    episodes: int  # rendered in this run
    shards_kept: int  # output shards a previous run had completed


def plan_render(source: str | os.PathLike, out: str | os.PathLike, *, image_size: int | None = None,
                cameras: list[str] | None = None, allow_incomplete: bool = False) -> RenderPlan:
    """Check the source (it must pass `farm verify`; with `allow_incomplete`, an unfinished one may)
    and the render settings."""
    from generators.dataset.verify import verify_dataset

    source, out = Path(source), Path(out)
    if out.resolve() == source.resolve():
        raise ValueError(f"--out {out} is the source dataset itself; render into a new directory")
    problems = verify_dataset(source, allow_incomplete).problems
    if problems:
        raise DatasetError(f"{source} fails `farm verify`: {problems[0]}")
    dataset = FarmDataset(source)
    return RenderPlan(dataset, out, render_config(dataset, image_size, cameras))


def render_dataset(plan: RenderPlan, pool_size: int, *, progress: bool = True,
                   on_pool: Callable[[Any], None] | None = None,
                   on_commit: Callable[[int], None] | None = None, pool=None) -> RenderSummary:
    """Render every episode of `plan.source` into `plan.out` on `pool_size` simulator workers (Ray
    actors, connected by the caller); see `render_datasets`. For tests: `on_pool(pool)` runs once
    the workers exist, `on_commit(demo_index)` after each written episode."""
    return render_datasets([plan], pool_size, progress=progress, on_pool=on_pool, on_commit=on_commit,
                           pool=pool)[0]


def render_datasets(plans: list[RenderPlan], pool_size: int, *, progress: bool = True,
                    on_pool: Callable[[Any], None] | None = None,
                    on_commit: Callable[[int], None] | None = None,
                    on_done: Callable[[RenderPlan, RenderSummary], None] | None = None,
                    pool=None, address: str | None = None) -> list[RenderSummary]:
    """Render the plans on one pool of `pool_size` workers, made when the first episode needs it
    (none when every output is already complete: then Ray is not even started) on a local Ray (or
    the cluster at `address`) and closed at the end, unless `pool`, an existing generation pool
    (generators.worker.generation_pool), is given:
    it is used and kept open. One pool for all: a worker costs seconds to start (it imports every
    simulator family) and keeps the last envs it used open; and the next dataset's first episodes
    start while the last ones of the one before still render. Every output directory is locked
    first (a second run into one is refused before anything is touched).
    `on_done(plan, summary)` runs as each dataset is finished."""
    import cluster
    from generators.worker import generation_pool

    owned = pool is None
    source = _RenderSource(progress, on_commit, on_done)
    with contextlib.ExitStack() as session:
        session.enter_context(lock_outputs([plan.out for plan in plans], "farm render"))
        try:
            for plan in plans:
                source.add(plan, _open_output(plan))
            if source.jobs_left():
                if pool is None:
                    session.enter_context(cluster.ray_session(address, pool_size))
                    pool = generation_pool(pool_size)
                if on_pool is not None:
                    on_pool(pool)
                source.room = len(pool) * BUFFERED_PER_WORKER
                # One episode per call (an image episode is seconds of work); a second one queued on each
                # worker, so that it starts while the driver writes the first one's frames.
                pool.run(source, in_flight=2, max_retries=MAX_DEATHS, batch_size=1)
        except KeyboardInterrupt:
            if owned and pool is not None:
                pool.close(graceful=False)  # nobody waits for the episodes in flight
                pool = None
            raise
        finally:
            source.close()
            if owned and pool is not None:
                pool.close()
    return [ds.summary for ds in source.datasets]


@dataclass
class _Output:
    """One dataset of a render run: its plan, its output manifest, the source shards still to render."""

    plan: RenderPlan
    manifest: dict[str, Any]
    todo: list[dict[str, Any]]
    kept: int  # output shards a previous run completed
    left: int  # episodes still to write
    rendered: int = 0
    start: float | None = None  # when its first episode was sent to a worker
    summary: RenderSummary | None = None  # once it is finished


class _RenderSource(EpisodeSource):
    """The pool's source for `render_datasets`: every episode still to render, in order (dataset,
    shard, demo), read from its source shard when a worker is free; finished episodes are written in
    that order, each output shard mirroring its source shard, at most `room` of them held waiting for
    an earlier one. A dataset is finished (stats, final status) once its last episode is written, one
    with nothing left to render at once. A failed episode (its states do not reproduce the recorded
    proprioception, the env raised, or its worker died more than MAX_DEATHS times) stops the run with
    an error naming it."""

    def __init__(self, progress: bool, on_commit, on_done):
        self.progress, self.on_commit, self.on_done = progress, on_commit, on_done
        self.room = BUFFERED_PER_WORKER
        self.datasets: list[_Output] = []
        self.order: deque[tuple[int, int, int]] = deque()  # (dataset, shard, demo index) to submit
        self.pending: deque[tuple[int, int, int]] = deque()  # submitted, not yet written, in order
        self.finished: dict[tuple[int, int, int], Any] = {}  # finished episodes waiting for their turn
        self._reading: tuple[Path, h5py.File] | None = None
        self._writing: list | None = None  # [output ShardFile, episodes written into it]
        self._bar = None

    def add(self, plan: RenderPlan, manifest: dict[str, Any]) -> None:
        done = {s["file"] for s in manifest["shards"]}
        todo = [s for s in plan.source.manifest["shards"] if s["file"] not in done]
        d = len(self.datasets)
        ds = _Output(plan, manifest, todo, kept=len(plan.source.manifest["shards"]) - len(todo),
                     left=sum(s["episodes"] for s in todo))
        self.datasets.append(ds)
        for i, shard in enumerate(todo):
            with h5py.File(plan.source.directory / shard["file"], "r") as f:
                keys = demo_keys(f["data"])
            self.order.extend((d, i, int(key.split("_", 1)[1])) for key in keys)
        if not ds.left:
            self._complete(ds)

    def jobs_left(self) -> int:
        return len(self.order)

    def next_job(self, slot: int, like: Any = None) -> RenderJob | None:
        if not self.order or len(self.pending) >= self.room:
            return None
        d, i, k = item = self.order.popleft()
        self.pending.append(item)
        ds = self.datasets[d]
        plan = ds.plan
        if ds.start is None:
            ds.start = time.perf_counter()  # its rate counts from its first episode's start
        episode = read_episode(self._source_shard(d, i)["data"][f"demo_{k}"], images=False)
        return RenderJob(plan.source.env_id, plan.config, episode, tag=item)

    def on_outcome(self, outcome: JobOutcome) -> None:
        item = outcome.job.tag  # (dataset, shard, demo index)
        k, seed = item[2], outcome.job.seed
        if outcome.failed_with_error:
            cause = (outcome.result.reason[len(ERROR_PREFIX):].strip().splitlines() or [""])[0]
            raise DatasetError(f"demo_{k} (seed {seed}): re-rendering failed on a worker: {cause}")
        if not outcome.result.success:
            raise DatasetError(f"demo_{k} (seed {seed}): {outcome.result.reason}; the frames would not show "
                               "what was recorded. Check the env's set_sim_state and that its code matches "
                               "the source's git_sha")
        self.finished[item] = outcome.episode
        while self.pending and self.pending[0] in self.finished:  # written in order
            ready = self.pending.popleft()
            self._write(ready, self.finished.pop(ready))

    def _source_shard(self, d: int, i: int) -> h5py.File:
        ds = self.datasets[d]
        path = ds.plan.source.directory / ds.todo[i]["file"]
        if self._reading is None or self._reading[0] != path:
            if self._reading is not None:
                self._reading[1].close()
            self._reading = (path, h5py.File(path, "r"))
        return self._reading[1]

    def _write(self, item: tuple[int, int, int], episode) -> None:
        d, i, k = item
        ds = self.datasets[d]
        plan, shard = ds.plan, ds.todo[i]
        if self._writing is None:
            env_args = robomimic_env_args(plan.source.env_id, plan.config, list(plan.config["cameras"]))
            self._writing = [ShardFile(plan.out / shard["file"], env_args), 0]
            if self._bar is None:
                self._open_bar(ds)
        self._writing[0].add(k, episode)
        self._writing[1] += 1
        ds.rendered += 1
        ds.left -= 1
        self._bar.update(1)
        if self.on_commit is not None:
            self.on_commit(k)
        if self._writing[1] < shard["episodes"]:
            return
        digest = self._writing[0].close()  # the shard's last episode: complete it
        self._writing = None
        ds.manifest["shards"].append({**shard, "sha256": digest})
        _update_counts(ds.manifest, status="in_progress")
        save_manifest(plan.out, ds.manifest)
        total = ds.rendered + ds.left
        if self.progress and not sys.stderr.isatty():  # a log gets a line per shard, not a bar
            rate = ds.rendered / max(time.perf_counter() - ds.start, 1e-9)
            print(f"render {plan.source.env_id}: {ds.rendered}/{total} episodes, {rate:.2f} episodes/s, "
                  f"ETA {ds.left / max(rate, 1e-9):.0f} s", file=sys.stderr, flush=True)
        if not ds.left:
            self._complete(ds)

    def _open_bar(self, ds: _Output) -> None:
        from tqdm import tqdm

        self._bar = tqdm(total=ds.left, desc=f"render {ds.plan.source.env_id}", unit="ep",
                         file=sys.stderr, disable=not (self.progress and sys.stderr.isatty()),
                         dynamic_ncols=True)

    def _complete(self, ds: _Output) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        _finish(ds.plan, ds.manifest)
        ds.summary = RenderSummary(ds.plan.out, ds.rendered, ds.kept)
        if self.on_done is not None:
            self.on_done(ds.plan, ds.summary)

    def close(self) -> None:
        """Close the files in use; an output shard left unfinished (Ctrl-C, a full disk, an error) is
        deleted: the output's manifest lists only complete shards, and a resumed run renders it again."""
        if self._writing is not None:
            self._writing[0].abandon()
            self._writing = None
        if self._reading is not None:
            self._reading[1].close()
            self._reading = None
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _open_output(plan: RenderPlan) -> dict[str, Any]:
    """The output manifest: a resumed one (its good shards kept), or a new one from the source's."""
    source = plan.source.manifest
    origin = {"dataset": str(plan.source.directory.resolve()), "git_sha": source.get("git_sha"),
              "env_config": source["env_config"], "shards": [s["sha256"] for s in source["shards"]]}
    path = plan.out / MANIFEST
    if path.exists():
        manifest = read_manifest(plan.out)
        if manifest.get("rendered_from") != origin or manifest.get("env_config") != plan.config:
            raise DatasetError(f"{plan.out}: holds a render of another dataset or with other settings; "
                               "use another --out or delete the directory")
        manifest["shards"] = verified_shards(plan.out, manifest["shards"])
    else:
        plan.out.mkdir(parents=True, exist_ok=True)
        manifest = {**source, "env_config": plan.config, "cameras": list(plan.config["cameras"]),
                    "rendered_from": origin, **code_version(), "created": utc_now(), "shards": []}
    clear_unfinished(plan.out)
    (plan.out / STATS).unlink(missing_ok=True)
    _update_counts(manifest, status="in_progress")
    save_manifest(plan.out, manifest)
    return manifest


def _update_counts(manifest: dict[str, Any], status: str) -> None:
    recount(manifest)
    manifest["status"] = status
    manifest.pop("status_reason", None)


def _finish(plan: RenderPlan, manifest: dict[str, Any]) -> None:
    """Stats are the source's (same states and actions); the status is the source's once all is written."""
    shutil.copyfile(plan.source.directory / STATS, plan.out / STATS)
    _update_counts(manifest, status=plan.source.manifest["status"])
    if "status_reason" in plan.source.manifest:
        manifest["status_reason"] = plan.source.manifest["status_reason"]
    save_manifest(plan.out, manifest)


def rerender_episode(env, seed: int, sim_states: np.ndarray, states: np.ndarray
                     ) -> tuple[dict[str, np.ndarray], float, int | None]:
    """Frames of every camera of `env` at every recorded step, the largest proprioception error and
    the first step beyond STATE_ATOL (None: the states reproduce the episode)."""
    frames: dict[str, list[np.ndarray]] = {c: [] for c in env.cameras}
    check = StateCheck()
    for t, obs in enumerate(rerender_steps(env, seed, sim_states)):
        check.add(t, obs["state"], states[t])
        for cam, frame in obs["images"].items():
            frames[cam].append(frame)
    return {c: np.stack(v) for c, v in frames.items()}, check.error, check.first_bad_step
