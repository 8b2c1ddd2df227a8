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

import dataclasses
import json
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
    FarmDataset,
    ShardFile,
    demo_keys,
    git_sha,
    read_episode,
    sha256_file,
    utc_now,
    write_json_atomic,
)
from generators.replay import STATE_ATOL, StateCheck, render_config, rerender_steps

# Finished episodes held while an earlier one still renders, per worker: bounds the driver's memory.
BUFFERED_PER_WORKER = 4
MAX_DEATHS = 3  # worker deaths one episode may cause before the run stops, naming it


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
    from generators.verify import verify_dataset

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
                    pool=None) -> list[RenderSummary]:
    """Render each plan in turn on one pool of `pool_size` workers, made when the first episode needs
    it (none when every output is already complete) and closed at the end, unless `pool`, an
    existing WorkerPool, is given: it is used and kept open. One pool for all: a worker costs
    seconds to start (it imports every simulator family), and keeps the last envs it used open.
    `on_done(plan, summary)` runs as each dataset is finished."""
    from generators.scheduling import WorkerPool

    owned = pool is None
    summaries = []
    try:
        for plan in plans:
            manifest = _open_output(plan)
            done = {s["file"] for s in manifest["shards"]}
            todo = [s for s in plan.source.manifest["shards"] if s["file"] not in done]
            if todo and pool is None:
                pool = WorkerPool(pool_size)
                if on_pool is not None:
                    on_pool(pool)
            rendered = _render_shards(plan, manifest, todo, pool, progress, on_commit)
            _finish(plan, manifest)
            summaries.append(RenderSummary(plan.out, rendered, len(plan.source.manifest["shards"]) - len(todo)))
            if on_done is not None:
                on_done(plan, summaries[-1])
    except KeyboardInterrupt:
        if owned and pool is not None:
            pool.close(graceful=False)  # nobody waits for the episodes in flight
            pool = None
        raise
    finally:
        if owned and pool is not None:
            pool.close()
    return summaries


def _render_shards(plan: RenderPlan, manifest: dict[str, Any], todo: list[dict[str, Any]], pool, progress: bool,
                   on_commit: Callable[[int], None] | None) -> int:
    """Render the source shards `todo` of one dataset; the number of episodes rendered."""
    from tqdm import tqdm

    total = sum(s["episodes"] for s in todo)
    bar = tqdm(total=total, desc=f"render {plan.source.env_id}", unit="ep", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()), dynamic_ncols=True)
    rendered, start, log = 0, time.perf_counter(), progress and not sys.stderr.isatty()
    try:
        for shard in todo:
            renderer = _Renderer(pool, plan.source.env_id, plan.config)
            _render_shard(plan, manifest, shard, renderer, bar, on_commit)
            rendered += shard["episodes"]
            if log:  # a log file gets a line per shard instead of a cursor-moving bar
                rate = rendered / max(time.perf_counter() - start, 1e-9)
                print(f"render {plan.source.env_id}: {rendered}/{total} episodes, {rate:.2f} episodes/s, "
                      f"ETA {(total - rendered) / max(rate, 1e-9):.0f} s", file=sys.stderr, flush=True)
    finally:
        bar.close()
    return rendered


def _open_output(plan: RenderPlan) -> dict[str, Any]:
    """The output manifest: a resumed one (its good shards kept), or a new one from the source's."""
    source = plan.source.manifest
    origin = {"dataset": str(plan.source.directory.resolve()), "git_sha": source.get("git_sha"),
              "env_config": source["env_config"], "shards": [s["sha256"] for s in source["shards"]]}
    path = plan.out / MANIFEST
    if path.exists():
        manifest = json.loads(path.read_text())
        if manifest.get("rendered_from") != origin or manifest.get("env_config") != plan.config:
            raise DatasetError(f"{plan.out}: holds a render of another dataset or with other settings; "
                               "use another --out or delete the directory")
        good = []
        for shard in manifest["shards"]:  # in order: the first bad one and all after it are redone
            file = plan.out / shard["file"]
            if not file.exists() or sha256_file(file) != shard["sha256"]:
                break
            good.append(shard)
        manifest["shards"] = good
    else:
        plan.out.mkdir(parents=True, exist_ok=True)
        manifest = {**source, "env_config": plan.config, "cameras": list(plan.config["cameras"]),
                    "rendered_from": origin, "git_sha": git_sha(), "created": utc_now(), "shards": []}
    for stale in plan.out.glob("*.tmp"):
        stale.unlink()
    (plan.out / STATS).unlink(missing_ok=True)
    _update_counts(manifest, status="in_progress")
    write_json_atomic(path, manifest)
    return manifest


def _update_counts(manifest: dict[str, Any], status: str) -> None:
    shards = manifest["shards"]
    manifest["counts"] = {"attempted": shards[-1]["attempts"][1] if shards else 0,
                          "kept": sum(s["episodes"] for s in shards),
                          "failed": sum(s["failed"] for s in shards)}
    manifest["next_attempt"] = manifest["counts"]["attempted"]
    manifest["status"] = status
    manifest.pop("status_reason", None)
    manifest["updated"] = utc_now()


def _render_shard(plan: RenderPlan, manifest: dict[str, Any], shard: dict[str, Any], renderer: _Renderer,
                  bar, on_commit=None) -> None:
    """Render one source shard's episodes, one per worker at a time (the next starts as soon as a
    worker is free), and write them, in the source's order, as one shard."""
    env_args = {"env_name": plan.source.env_id, "type": manifest["format"], "env_kwargs": plan.config}
    out = ShardFile(plan.out / shard["file"], env_args)
    with h5py.File(plan.source.directory / shard["file"], "r") as f:  # (an error leaves only a .tmp file)
        data = f["data"]
        order = [int(key.split("_", 1)[1]) for key in demo_keys(data)]
        waiting = deque(order)
        finished: dict[int, tuple] = {}  # demo index -> (episode, result), until its turn
        room = len(renderer.pool) * BUFFERED_PER_WORKER
        for k in order:
            while k not in finished:
                while waiting and renderer.free_slots() and len(finished) < room:
                    i = waiting.popleft()
                    episode = read_episode(data[f"demo_{i}"], images=False)
                    renderer.submit(renderer.free_slots()[0], i, episode)
                done = renderer.wait_one()
                if done is not None:
                    finished[done[0]] = done[1:]
            _commit(out, k, *finished.pop(k), bar)
            if on_commit is not None:
                on_commit(k)
    digest = out.close()
    manifest["shards"].append({**shard, "sha256": digest})
    _update_counts(manifest, status="in_progress")
    write_json_atomic(plan.out / MANIFEST, manifest)


class _Renderer:
    """Episodes to the pool's workers, one call per worker at a time. A worker that dies (OOM,
    segfault) is replaced and its episode re-rendered (the frames depend only on the states), at most
    MAX_DEATHS times per episode."""

    def __init__(self, pool, env_id: str, config: dict[str, Any]):
        self.pool, self.env_id, self.config = pool, env_id, config
        self.running: dict[Any, tuple] = {}  # ref -> (slot, generation, demo index, episode)
        self.deaths: dict[int, int] = {}

    def free_slots(self) -> list[int]:
        busy = {slot for slot, *_ in self.running.values()}
        return [slot for slot in range(len(self.pool)) if slot not in busy]

    def submit(self, slot: int, k: int, episode) -> None:
        ref = self.pool.actors[slot].render_states.remote(self.env_id, self.config, episode.seed,
                                                           episode.sim_states, episode.states)
        self.running[ref] = (slot, self.pool.generations[slot], k, episode)

    def wait_one(self) -> tuple | None:
        """The next finished episode as (index, episode, result), or None when its worker died (it is
        re-rendered on a fresh one)."""
        import ray
        from ray.exceptions import RayActorError, RayTaskError

        (ref,), _ = ray.wait(list(self.running), num_returns=1)
        slot, generation, k, episode = self.running.pop(ref)
        try:
            return k, episode, ray.get(ref)
        except RayActorError as exc:
            deaths = self.deaths[k] = self.deaths.get(k, 0) + 1
            if deaths > MAX_DEATHS:
                raise DatasetError(f"demo_{k} (seed {episode.seed}): its worker died {deaths} times "
                                   f"re-rendering it (last: {type(exc).__name__}); see the Ray worker logs "
                                   "under /tmp/ray/session_latest/logs") from exc
            if generation == self.pool.generations[slot]:
                print(f"worker {slot} died; replacing it and re-rendering demo_{k}", file=sys.stderr)
                self.pool.replace(slot)
            self.submit(slot, k, episode)
            return None
        except RayTaskError as exc:  # the env raised on the worker: name the episode and the cause
            cause = exc.cause if isinstance(exc.cause, BaseException) else exc
            first = (str(cause).strip().splitlines() or [""])[0]
            raise DatasetError(f"demo_{k} (seed {episode.seed}): re-rendering failed on a worker: "
                               f"{type(cause).__name__}: {first}") from exc


def _commit(out: ShardFile, k: int, episode, result: tuple, bar) -> None:
    images, error, first_bad = result
    if first_bad is not None:
        raise DatasetError(
            f"demo_{k} (seed {episode.seed}): from step {first_bad} its simulator states give "
            f"proprioception {error:.3g} away from the recorded obs/state (> {STATE_ATOL:g}); the frames "
            "would not show what was recorded. Check the env's set_sim_state and that its code matches "
            "the source's git_sha")
    out.add(k, dataclasses.replace(episode, images=images))
    bar.update(1)


def _finish(plan: RenderPlan, manifest: dict[str, Any]) -> None:
    """Stats are the source's (same states and actions); the status is the source's once all is written."""
    shutil.copyfile(plan.source.directory / STATS, plan.out / STATS)
    _update_counts(manifest, status=plan.source.manifest["status"])
    if "status_reason" in plan.source.manifest:
        manifest["status_reason"] = plan.source.manifest["status_reason"]
    write_json_atomic(plan.out / MANIFEST, manifest)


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
