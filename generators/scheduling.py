"""Episodes over a pool of Ray simulator actors: bounded in-flight work, results as they finish.

The driver asks a `JobSource` for the next episodes whenever a worker has a free slot, waits with
`ray.wait` for whichever call finishes first, and hands each outcome back to the source (which
commits it). Expert episodes (`EpisodeJob`: generation, `farm experts`) and re-renders of recorded
ones (`RenderJob`: `farm render`, one per call) run through it alike. One call runs a small batch of
episodes: a Ray call costs the driver and the worker 1-2 ms of CPU, as much as a twentieth of a
short state-only episode, so `BatchSizer` groups episodes into calls of about `BATCH_SECONDS` (from
each env's measured episode time), while a long episode (images) still runs alone; batches shrink as
the source runs out of work, and the last ones are not queued behind a busy worker, so that no
worker idles at the end. A worker that dies (`kill -9`, segfault, OOM) is detected by the
`RayActorError` of its calls: it is replaced by a fresh actor and every episode of each of its
unfinished batches is re-run (alone, so that an episode which kills its worker takes no batch-mates
down with it again), same seed, at most `max_retries` times (only the episodes of the call it was
running count against that: an actor runs its calls in order, so those queued behind it never
started); nothing is lost and, because Ray itself never retries (`max_task_retries=0` in
cluster.ACTOR_DEFAULTS) and a batch's outcomes arrive together or not at all, nothing runs twice to
completion. An episode whose worker died more than `max_retries` times (a seed that crashes its
simulator every time) is handed back as a failed outcome whose reason says so, like an episode that
raised: the run goes on with the next seeds instead of stopping at the same seed on every resume.
"""
from __future__ import annotations

import itertools
import math
import os
import sys
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

from generators.actors import ERROR_PREFIX, EpisodeJob, EpisodeOutcome, SimulatorWorker
from generators.experts.base import ExpertResult


class JobSource(Protocol):
    """What the scheduler drives: it hands out jobs and receives their outcomes."""

    def next_job(self) -> EpisodeJob | None:
        """The next episode to run now, or None when nothing should start yet."""

    def on_outcome(self, outcome: EpisodeOutcome) -> None:
        """An episode finished."""

    def on_retry(self, job: EpisodeJob, error: str) -> None:
        """An episode's worker died; the episode will run again with the same seed."""

    # Optional: `jobs_left() -> int`, about how many more jobs `next_job` will hand out; with it,
    # batches shrink near the end instead of leaving one worker busy with a big last batch.


@dataclass
class SchedulerStats:
    """What happened in one `run_episodes` call."""

    completed: int = 0
    calls: int = 0  # worker calls that returned (each ran a batch of episodes)
    episode_cpu_s: float = 0.0  # CPU seconds the workers spent inside the completed episodes
    worker_deaths: int = 0
    retried: list[tuple[str, int]] = field(default_factory=list)  # (env id, seed) re-run after a death


# Episodes per call: about this much work, so a call's ~2 ms cost is ~0.4% of it. In a one-off A/B on
# the 2-core machine, 0.5 s gave 2-worker runs of 27 ms episodes 4-6% more episodes/s than 0.2 s
# (8 against 5.5 episodes per call); a worker that dies, a Ctrl-C or a progress update waits for at
# most this much more work.
BATCH_SECONDS = 0.5
MAX_BATCH = 32


class BatchSizer:
    """How many episodes go into one call: about `target_s` of work, at most `max_batch` episodes,
    from each env's measured episode time (a running mean of the workers' CPU seconds per episode:
    a call's cost is CPU, and CPU time, unlike wall time, does not grow when other processes load
    the machine); a job whose env has no measurement yet ends its batch. `fixed`: always that many."""

    def __init__(self, target_s: float = BATCH_SECONDS, max_batch: int = MAX_BATCH, fixed: int | None = None):
        if fixed is not None and fixed < 1:
            raise ValueError(f"batch size must be >= 1, got {fixed}")
        self.target_s = target_s
        self.max_batch = fixed or max_batch
        self.fixed = fixed
        self._seconds: dict[str, float] = {}  # env key -> mean seconds per episode

    def observe(self, outcome: EpisodeOutcome) -> None:
        self.observe_seconds(outcome.job.env_key, outcome.cpu_time_s or outcome.result.wall_time_s)

    def observe_seconds(self, key: str, seconds: float) -> None:
        """One more episode of env `key` (an env id with its config) took `seconds`."""
        last = self._seconds.get(key)
        self._seconds[key] = seconds if last is None else 0.8 * last + 0.2 * seconds

    def cost(self, job: EpisodeJob) -> float:
        """The share of a batch this job takes up (1.0 = a full batch)."""
        return self.cost_of(job.env_key)

    def cost_of(self, key: str) -> float:
        """The share of a batch an episode of env `key` takes up."""
        if self.fixed:
            return 0.0
        seconds = self._seconds.get(key)
        return 1.0 if seconds is None else seconds / self.target_s

    def limit(self, jobs_left: int | None, slots: int) -> int:
        """At most this many episodes in the next batch: `max_batch`, or an even share of what the
        source has left over the pool's call slots (guided self-scheduling: the last calls are small)."""
        if self.fixed or jobs_left is None:
            return self.max_batch
        return max(1, min(self.max_batch, math.ceil(jobs_left / max(slots, 1))))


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
    """`size` SimulatorWorker actors, created once and reused; a dead one is replaced in its slot.

    `render_threads`: llvmpipe threads per worker (default: the cores shared among the workers,
    see `cluster.render_threads_per_worker`)."""

    def __init__(self, size: int, *, cache_size: int = 2, render_threads: int | None = None,
                 **actor_overrides: Any):
        import ray

        import cluster

        if size < 1:
            raise ValueError(f"--workers must be >= 1, got {size}")
        # max_restarts=0: the pool replaces a dead worker itself (`replace`), so Ray must not also
        # restart it: that would start a process only to kill it, and a call to an actor that Ray is
        # restarting fails as "unavailable" once more, which would count as a second death.
        options = cluster.actor_options(**{"max_restarts": 0, **actor_overrides})
        cpus = ray.cluster_resources().get("CPU", 0)
        if size * options["num_cpus"] > cpus:
            # Ray would queue the extra actors forever instead of failing.
            raise ValueError(f"{size} workers need {size * options['num_cpus']:g} CPUs but the Ray cluster has "
                             f"{cpus:g}; use --workers {int(cpus // max(options['num_cpus'], 1e-9))} or a bigger cluster")
        self._remote = ray.remote(SimulatorWorker).options(**options)
        threads = render_threads if render_threads is not None else cluster.render_threads_per_worker(size, cpus)
        self._args = (cache_size, threads)
        self.actors = [self._remote.remote(*self._args) for _ in range(size)]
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
        self.actors[slot] = self._remote.remote(*self._args)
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
    batch_size: int | None = None,
) -> SchedulerStats:
    """Run the source's episodes on the pool until it has none left; see the module docstring.

    `in_flight_per_worker` bounds the calls (batches) queued on each worker; `batch_size` fixes the
    episodes per call instead of sizing batches from measured episode times."""
    import ray
    from ray.exceptions import RayActorError

    stats = SchedulerStats()
    sizer = BatchSizer(fixed=batch_size)
    in_flight: dict[Any, tuple[int, int, list[EpisodeJob], int]] = {}  # ref -> (slot, generation, batch, call no.)
    running: dict[tuple[int, int], int] = {}  # (slot, generation) of a dead worker -> the call it was running
    calls = itertools.count()
    retry_queue: deque[EpisodeJob] = deque()
    retries: dict[tuple[str, int, Any], int] = {}
    load = [0] * len(pool)
    jobs_left = getattr(source, "jobs_left", None)

    def take_batch() -> list[EpisodeJob]:
        if retry_queue:
            # Alone: an episode that kills its worker must not take its batch-mates down again.
            return [retry_queue.popleft()]
        limit = sizer.limit(jobs_left() if jobs_left is not None else None, len(pool) * in_flight_per_worker)
        batch: list[EpisodeJob] = []
        planned = 0.0
        while len(batch) < limit and planned < 1.0:
            job = source.next_job()
            if job is None:
                break
            batch.append(job)
            planned += sizer.cost(job)
        return batch

    def fill() -> None:
        for depth in range(1, in_flight_per_worker + 1):  # every worker gets one call before any gets two
            if depth > 1 and jobs_left is not None and not retry_queue and jobs_left() < len(pool):
                return  # the last episodes go to whichever worker is free first, not behind a busy one
            for slot in range(len(pool)):
                if load[slot] >= depth:
                    continue
                batch = take_batch()
                if not batch:
                    return
                ref = pool.actors[slot].run_episodes.remote(batch)
                in_flight[ref] = (slot, pool.generations[slot], batch, next(calls))
                load[slot] += 1

    fill()
    while in_flight:
        ready, _ = ray.wait(list(in_flight), num_returns=1)
        for ref in ready:
            slot, generation, batch, call = in_flight.pop(ref)
            if generation == pool.generations[slot]:
                load[slot] -= 1
            try:
                outcomes = ray.get(ref)
            except RayActorError as exc:
                # An actor runs its calls in order: the oldest of the dead worker's calls was running,
                # the later ones were queued behind it and are re-run without being charged a death.
                died = (slot, generation)
                if died not in running:
                    running[died] = min([c for sl, g, _, c in in_flight.values() if (sl, g) == died] + [call])
                charged = call == running[died]
                for job, deaths in _worker_died(pool, slot, generation, batch, exc, stats, retries, load, charged):
                    if deaths > max_retries:
                        source.on_outcome(_given_up(job, deaths, exc))
                        continue
                    stats.retried.append((job.env_id, job.seed))
                    source.on_retry(job, _first_line(exc))
                    retry_queue.append(job)
                continue
            stats.calls += 1
            for outcome in outcomes:
                sizer.observe(outcome)
                stats.completed += 1
                stats.episode_cpu_s += outcome.cpu_time_s
                source.on_outcome(outcome)
        fill()
    return stats


def _worker_died(pool, slot, generation, batch, exc, stats, retries, load, charged) -> list[tuple[EpisodeJob, int]]:
    """Replace the dead worker (once per death); each episode of one of its lost calls with the
    deaths it is charged with so far. Every episode of the running call is charged (which of them
    was running is not known), those of a call queued behind it are not."""
    counted = []
    for job in batch:
        key = (job.env_id, job.seed, job.tag)
        retries[key] = retries.get(key, 0) + (1 if charged else 0)
        counted.append((job, retries[key]))
    if generation == pool.generations[slot]:  # the first sign of this death: replace the actor once
        stats.worker_deaths += 1
        print(f"worker {slot} died ({_first_line(exc)}); replacing it and re-running its episodes",
              file=sys.stderr)
        pool.replace(slot)
        load[slot] = 0
    return counted


def _given_up(job: EpisodeJob, deaths: int, exc: BaseException) -> EpisodeOutcome:
    """The failed outcome of an episode that took its worker down `deaths` times."""
    reason = (f"{ERROR_PREFIX}its worker died {deaths} times on this seed (last: {_first_line(exc)}); "
              "see the Ray worker logs under /tmp/ray/session_latest/logs")
    return EpisodeOutcome(job, ExpertResult(job.seed, False, 0, reason, 0.0), None, worker_pid=-1)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"
