"""Episodes over a pool of Ray simulator actors: bounded in-flight work, results as they finish.

The driver asks a `JobSource` for the next episode whenever a worker has a free slot, waits with
`ray.wait` for whichever episode finishes first, and hands each outcome back to the source (which
commits it). A worker that dies (`kill -9`, segfault, OOM) is detected by the `RayActorError` of its
episodes: it is replaced by a fresh actor and each of its unfinished episodes is re-run, same seed,
at most `max_retries` times; nothing is lost and, because Ray itself never retries
(`max_task_retries=0` in cluster.ACTOR_DEFAULTS), nothing runs twice to completion.
"""
from __future__ import annotations

import os
import sys
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

from generators.actors import EpisodeJob, EpisodeOutcome, SimulatorWorker


class JobSource(Protocol):
    """What the scheduler drives: it hands out jobs and receives their outcomes."""

    def next_job(self) -> EpisodeJob | None:
        """The next episode to run now, or None when nothing should start yet."""

    def on_outcome(self, outcome: EpisodeOutcome) -> None:
        """An episode finished."""

    def on_retry(self, job: EpisodeJob, error: str) -> None:
        """An episode's worker died; the episode will run again with the same seed."""


class EpisodeLost(RuntimeError):
    """An episode's worker died more than `max_retries` times."""


@dataclass
class SchedulerStats:
    """What happened in one `run_episodes` call."""

    completed: int = 0
    worker_deaths: int = 0
    retried: list[tuple[str, int]] = field(default_factory=list)  # (env id, seed) re-run after a death


@contextmanager
def ray_session(address: str | None, workers: int):
    """Connect to Ray (a local one with a CPU per worker, unless `address` or $RAY_ADDRESS names a
    cluster); shut down on exit only what this call started."""
    import ray

    import cluster

    owned = not ray.is_initialized()
    remote = address or os.environ.get("RAY_ADDRESS")
    cluster.connect(address, num_cpus=None if remote else max(workers, os.cpu_count() or 1))
    try:
        yield
    finally:
        if owned:
            cluster.shutdown()


class WorkerPool:
    """`size` SimulatorWorker actors, created once and reused; a dead one is replaced in its slot."""

    def __init__(self, size: int, *, cache_size: int = 2, **actor_overrides: Any):
        import ray

        import cluster

        if size < 1:
            raise ValueError(f"--workers must be >= 1, got {size}")
        options = cluster.actor_options(**actor_overrides)
        cpus = ray.cluster_resources().get("CPU", 0)
        if size * options["num_cpus"] > cpus:
            # Ray would queue the extra actors forever instead of failing.
            raise ValueError(f"{size} workers need {size * options['num_cpus']:g} CPUs but the Ray cluster has "
                             f"{cpus:g}; use --workers {int(cpus // max(options['num_cpus'], 1e-9))} or a bigger cluster")
        self._remote = ray.remote(SimulatorWorker).options(**options)
        self._cache_size = cache_size
        self.actors = [self._remote.remote(cache_size) for _ in range(size)]
        self.generations = [0] * size

    def __len__(self) -> int:
        return len(self.actors)

    def replace(self, slot: int) -> None:
        """Kill what is left of the actor in `slot` and start a fresh one there."""
        import ray

        try:
            ray.kill(self.actors[slot], no_restart=True)
        except Exception:  # already gone
            pass
        self.actors[slot] = self._remote.remote(self._cache_size)
        self.generations[slot] += 1

    def pids(self) -> list[int]:
        """Process ids of the workers (waits until each is up)."""
        import ray

        return ray.get([a.pid.remote() for a in self.actors])

    def close(self, graceful: bool = True) -> None:
        """Close the simulators (unless not `graceful`: after Ctrl-C nobody waits for episodes in
        flight to finish first), then end the actors."""
        import ray

        if graceful:
            try:
                ray.get([a.close.remote() for a in self.actors], timeout=30)
            except Exception:  # a dead or stuck worker is killed below regardless
                pass
        for actor in self.actors:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:
                pass
        self.actors = []


def run_episodes(
    pool: WorkerPool,
    source: JobSource,
    *,
    in_flight_per_worker: int = 2,
    max_retries: int = 3,
) -> SchedulerStats:
    """Run the source's episodes on the pool until it has none left; see the module docstring."""
    import ray
    from ray.exceptions import RayActorError

    stats = SchedulerStats()
    in_flight: dict[Any, tuple[int, int, EpisodeJob]] = {}  # ref -> (slot, generation, job)
    retry_queue: deque[EpisodeJob] = deque()
    retries: dict[tuple[str, int, Any], int] = {}
    load = [0] * len(pool)

    def take_job() -> EpisodeJob | None:
        return retry_queue.popleft() if retry_queue else source.next_job()

    def fill() -> None:
        for _ in range(in_flight_per_worker):
            for slot in range(len(pool)):
                if load[slot] >= in_flight_per_worker:
                    continue
                job = take_job()
                if job is None:
                    return
                ref = pool.actors[slot].run_episode.remote(job)
                in_flight[ref] = (slot, pool.generations[slot], job)
                load[slot] += 1

    fill()
    while in_flight:
        ready, _ = ray.wait(list(in_flight), num_returns=1)
        for ref in ready:
            slot, generation, job = in_flight.pop(ref)
            if generation == pool.generations[slot]:
                load[slot] -= 1
            try:
                outcome = ray.get(ref)
            except RayActorError as exc:
                _worker_died(pool, slot, generation, job, exc, stats, retries, max_retries, load)
                source.on_retry(job, _first_line(exc))
                retry_queue.append(job)
                continue
            stats.completed += 1
            source.on_outcome(outcome)
        fill()
    return stats


def _worker_died(pool, slot, generation, job, exc, stats, retries, max_retries, load) -> None:
    key = (job.env_id, job.seed, job.tag)
    retries[key] = retries.get(key, 0) + 1
    if retries[key] > max_retries:
        raise EpisodeLost(
            f"{job.env_id} seed {job.seed}: its worker died {retries[key]} times "
            f"(last: {_first_line(exc)}); see the Ray worker logs under /tmp/ray/session_latest/logs"
        )
    stats.retried.append((job.env_id, job.seed))
    if generation == pool.generations[slot]:  # the first sign of this death: replace the actor once
        stats.worker_deaths += 1
        print(f"worker {slot} died ({_first_line(exc)}); replacing it and re-running its episodes",
              file=sys.stderr)
        pool.replace(slot)
        load[slot] = 0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"
