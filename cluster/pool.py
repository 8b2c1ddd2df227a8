"""The one pool of Ray actors that every Ray job runs on: generation, rendering, expert checks and
evaluation are *sources* that hand it jobs and take their results as they finish.

    pool = ActorPool(MyWorker, 2, kwargs={"cache_size": 2}, restart=REPLACE)
    stats = pool.run(my_source)          # returns when the source has nothing left and nothing runs
    pool.close()

A worker (a subclass of cluster.worker.PoolWorker) runs a call of a few jobs in order and returns
one result per job. The pool keeps at most `in_flight` calls queued on each actor, round-robin (every
actor gets one call before any gets two), and the last jobs go to whichever actor is free first
instead of queueing behind a busy one. A Ray call costs the driver and the worker 1-2 ms of CPU, as
much as a twentieth of a short state-only episode, so `BatchSizer` groups jobs of the same kind (the
source's `batch_key`) into calls of about `target_s` of work, from their measured CPU time; batches
shrink as the source runs out of work.

An actor that dies (`kill -9`, segfault, OOM, a watchdog's kill) is detected by the error of its
calls. An actor runs its calls in order, so the oldest of its calls was running and those queued
behind it never started. A job of the running call is *charged* a death when it is known to have
been running: the call held only it, or the watchdog named it when it killed the actor. Every other
job of the dead actor (batch-mates of the running one, calls queued behind it) re-runs uncharged.
Every lost job re-runs alone, so that a job which kills its actor takes no batch-mates down with it
again (and is then known, and charged). A job charged more than `max_retries` deaths goes to the
source's `on_given_up` instead. Ray itself never retries a call (max_task_retries=0), and a call's
results arrive together or not at all, so nothing runs twice to completion.

Restart policies: `REPLACE` kills what is left of a dead actor and starts a fresh one in its slot at
once (Ray must not restart it too: max_restarts=0); `RAY_RESTARTS` lets Ray restart it. Either way
the slot gets work again only once its new actor answers `ready()` (a replacement that cannot be
placed, its node gone, gets none), the dead actor's jobs go to whichever live slot is free first,
and a run ends when nothing is in flight and the source has nothing left, even with slots still down.
"""
from __future__ import annotations

import itertools
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

REPLACE = "replace"  # the pool replaces a dead actor itself
RAY_RESTARTS = "ray"  # Ray restarts a dead actor; the pool waits until it answers

# Work per call: a call's ~2 ms cost is then ~0.4% of it, and a worker that dies, a Ctrl-C or a
# progress update waits for at most this much more work.
BATCH_SECONDS = 0.5
MAX_BATCH = 32
READY_RETRY_S = 0.2  # a restarting actor that cannot answer yet is asked again after this
START_FAILURES = 3  # replacements in a row that die before answering ready(): the worker cannot start


class WorkerInfo(NamedTuple):
    """Who an actor is: `name` is host:pid, `node_id` Ray's id of the node it runs on."""

    slot: int
    name: str
    pid: int
    node_id: str


class Reply(NamedTuple):
    """What a worker's `run_batch` returns: its node and name, and per job (value, cpu_s, wall_s)."""

    node_id: str
    worker: str
    items: list[tuple[Any, float, float]]


@dataclass
class Done:
    """One job's result, as its worker returned it, with where and how long it ran."""

    job: Any
    value: Any
    cpu_s: float  # CPU seconds of the worker process during the job (render threads too)
    wall_s: float
    slot: int
    worker: str  # host:pid of the actor process
    node_id: str  # Ray node id of the actor that ran it


@dataclass
class Lost:
    """A job whose actor died before returning it."""

    job: Any
    reason: str  # why the actor died: the first line of Ray's error, or the watchdog's reason
    charged: bool  # it was known to be running: counted against max_retries
    deaths: int  # deaths charged to this job so far, this one included
    running: bool  # it was in the call the actor was running (not in one queued behind it)
    call_size: int  # jobs in its call
    culprit: Any  # the job known to have been running when the actor died (None: not known)
    slot: int
    worker: str  # host:pid of the dead actor, as last known ("" if it never answered)
    node_id: str  # its node, as last known


class JobSource:
    """What a pool runs: it hands out jobs and takes their results. Subclass and override."""

    def next_job(self, slot: int, like: Any = None) -> Any:
        """The next job for the actor in `slot`, or None when nothing should start now. With `like`
        (the first job of a call being filled): only a job that may share that call."""
        raise NotImplementedError

    def on_result(self, done: Done) -> None:
        """A job finished on its worker."""
        raise NotImplementedError

    def on_retry(self, lost: Lost) -> Any:
        """A job's actor died; return the job to re-run (it, or an updated copy), or None to drop it."""
        return lost.job

    def on_given_up(self, lost: Lost) -> None:
        """A job was charged more than max_retries deaths: it will not run again."""
        raise RuntimeError(f"gave up on {lost.job!r} after {lost.deaths} worker deaths: {lost.reason}")

    def jobs_left(self) -> int | None:
        """About how many more jobs `next_job` will hand out (None: unknown); with it, batches
        shrink near the end instead of leaving one actor busy with a big last batch."""
        return None

    def batch_key(self, job: Any) -> str | None:
        """Jobs of one key cost about the same (batches are sized from measurements per key);
        None: the job runs in a call of its own."""
        return None

    def after_results(self) -> None:
        """Called after each round of results, once the actors have their next calls (e.g. to
        store the round's records together)."""

    def waiting(self) -> list[Any]:
        """Object refs the source waits on besides the pool's calls (e.g. a policy server starting);
        the run goes on while there are any, and hands each to `on_ready` once it is ready."""
        return []

    def on_ready(self, ref: Any) -> None:
        """One of `waiting()`'s refs is ready."""


class Watchdog(Protocol):
    """Called every `every_s` seconds during a run; it may look at `pool.running()` and end a
    stuck actor with `pool.kill(slot, reason, culprit)`. It must not block."""

    every_s: float

    def check(self, pool: "ActorPool") -> None: ...


@dataclass
class PoolStats:
    """What happened in one `run`."""

    completed: int = 0  # jobs whose results came back
    calls: int = 0  # calls that returned (each ran a batch of jobs)
    cpu_s: float = 0.0  # CPU seconds the workers spent inside the completed jobs
    deaths: int = 0
    retried: int = 0  # jobs handed to on_retry (re-run after a death)
    given_up: int = 0


@dataclass
class Call:
    """One call in flight: the jobs it runs, in order, on the actor in `slot`."""

    slot: int
    incarnation: int  # which of the slot's actors (counts its deaths)
    jobs: list[Any]
    deaths: list[int]  # deaths charged to each job so far
    number: int
    submitted: float = field(default_factory=time.monotonic)


class BatchSizer:
    """How many jobs go into one call: about `target_s` of work, at most `max_batch` jobs, from each
    key's measured seconds per job (a running mean of the workers' CPU seconds: a call's cost is
    CPU, and CPU time, unlike wall time, does not grow when other processes load the machine); a
    job whose key has no measurement yet ends its batch. `fixed`: always that many."""

    def __init__(self, target_s: float = BATCH_SECONDS, max_batch: int = MAX_BATCH, fixed: int | None = None):
        if fixed is not None and fixed < 1:
            raise ValueError(f"batch size must be >= 1, got {fixed}")
        self.target_s = target_s
        self.max_batch = fixed or max_batch
        self.fixed = fixed
        self._seconds: dict[str, float] = {}  # key -> mean seconds per job

    def observe_seconds(self, key: str, seconds: float) -> None:
        """One more job of `key` took `seconds`."""
        last = self._seconds.get(key)
        self._seconds[key] = seconds if last is None else 0.8 * last + 0.2 * seconds

    def cost_of(self, key: str) -> float:
        """The share of a batch a job of `key` takes up (1.0 = a full batch)."""
        if self.fixed:
            return 0.0
        seconds = self._seconds.get(key)
        return 1.0 if seconds is None else seconds / self.target_s

    def limit(self, jobs_left: int | None, slots: int) -> int:
        """At most this many jobs in the next batch: `max_batch`, or an even share of what the
        source has left over the pool's call slots (guided self-scheduling: the last calls are small)."""
        if self.fixed or jobs_left is None:
            return self.max_batch
        return max(1, min(self.max_batch, math.ceil(jobs_left / max(slots, 1))))


class ActorPool:
    """`size` actors of `worker_cls` (a cluster.worker.PoolWorker), created once and reused.

    Each is made with `worker_cls(*args, slot=i, **kwargs)`; `options` are Ray actor options
    (num_cpus, runtime_env, ...; max_restarts follows `restart`), `concurrency_groups` those of
    ray.remote (e.g. a "watch" group that answers heartbeats while a job runs)."""

    def __init__(self, worker_cls: type, size: int, *, args: tuple = (), kwargs: dict[str, Any] | None = None,
                 restart: str = REPLACE, options: dict[str, Any] | None = None,
                 concurrency_groups: dict[str, int] | None = None):
        import ray

        if size < 1:
            raise ValueError(f"--workers must be >= 1, got {size}")
        if restart not in (REPLACE, RAY_RESTARTS):
            raise ValueError(f"restart must be {REPLACE!r} or {RAY_RESTARTS!r}, got {restart!r}")
        options = {"num_cpus": 1, "max_task_retries": 0, "max_restarts": -1, **(options or {})}
        if restart == REPLACE:
            # The pool replaces a dead actor itself, so Ray must not also restart it: that would start
            # a process only to kill it, and a call to an actor that Ray is restarting fails as
            # "unavailable" once more, which would count as a second death.
            options["max_restarts"] = 0
        _check_cpus(size, options["num_cpus"])
        remote = ray.remote(concurrency_groups=concurrency_groups)(worker_cls) if concurrency_groups \
            else ray.remote(worker_cls)
        self.restart = restart
        self._remote = remote.options(**options)
        self._args, self._kwargs = args, dict(kwargs or {})
        self.actors = [self._start(slot) for slot in range(size)]
        self.incarnations = [0] * size  # deaths seen per slot
        self.known: dict[int, WorkerInfo] = {}  # slot -> the last ready() answer of its actor
        self._run: _Run | None = None

    def _start(self, slot: int):
        return self._remote.remote(*self._args, slot=slot, **self._kwargs)

    def __len__(self) -> int:
        return len(self.actors)

    def ready(self, timeout: float | None = None) -> list[WorkerInfo]:
        """Wait until every actor is up (a worker that cannot start raises here); who each one is."""
        import ray

        infos = ray.get([a.ready.remote() for a in self.actors], timeout=timeout)
        self.known.update({info.slot: info for info in infos})
        return infos

    def pids(self) -> list[int]:
        """Process ids of the actors (waits until each is up)."""
        return [info.pid for info in self.ready()]

    def replace(self, slot: int) -> None:
        """Kill what is left of the actor in `slot` and start a fresh one there."""
        import ray

        try:
            ray.kill(self.actors[slot], no_restart=True)
        except Exception:  # already gone
            pass
        self.actors[slot] = self._start(slot)

    def run(self, source: JobSource, *, in_flight: int = 2, max_retries: int | None = 3,
            batch_size: int | None = None, target_s: float = BATCH_SECONDS,
            watchdog: Watchdog | None = None) -> PoolStats:
        """Run the source's jobs until it has none left and none is running (see the module docstring).

        `in_flight`: calls queued on each actor; `batch_size`: jobs per call instead of sizing
        batches from measured times; `max_retries`: charged deaths a job may cause before it is given
        up (None: never; the source's on_retry decides)."""
        if in_flight < 1:
            raise ValueError(f"in_flight must be >= 1, got {in_flight}")
        sizer = BatchSizer(target_s, fixed=batch_size)
        self._run = _Run(self, source, in_flight, max_retries, sizer, watchdog)
        try:
            return self._run.loop()
        finally:
            self._run = None

    def running(self) -> dict[int, Call]:
        """During a run: per slot with work, its oldest call in flight (the one it is running)."""
        return self._run.running() if self._run else {}

    def kill(self, slot: int, reason: str, culprit: Any = None) -> None:
        """End the actor in `slot` (a watchdog's verdict); its calls fail as for a death, charged to
        `culprit` (the very job object of its running call, from `running()`; None: not known) and
        reported with `reason`."""
        import ray

        if self._run is not None:
            self._run.kills[(slot, self.incarnations[slot])] = (reason, culprit)
        ray.kill(self.actors[slot], no_restart=self.restart == REPLACE)

    def close(self, graceful: bool = True) -> None:
        """Close the workers (unless not `graceful`: after Ctrl-C nobody waits for the calls in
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


def _check_cpus(size: int, num_cpus: float) -> None:
    import ray

    cpus = ray.cluster_resources().get("CPU", 0)
    if size * num_cpus > cpus:
        # Ray would queue the extra actors forever instead of failing.
        raise ValueError(f"{size} workers need {size * num_cpus:g} CPUs but the Ray cluster has "
                         f"{cpus:g}; use --workers {int(cpus // max(num_cpus, 1e-9))} or a bigger cluster")


class _Run:
    """One `ActorPool.run`: fill the actors, collect results, recover from deaths."""

    def __init__(self, pool: ActorPool, source: JobSource, in_flight: int, max_retries: int | None,
                 sizer: BatchSizer, watchdog: Watchdog | None):
        self.pool, self.source, self.depth, self.max_retries = pool, source, in_flight, max_retries
        self.sizer, self.watchdog = sizer, watchdog
        self.stats = PoolStats()
        self.calls: dict[Any, Call] = {}  # ref -> call
        self.queued: list[deque] = [deque() for _ in range(len(pool))]  # per slot: its refs, oldest first
        self.alone: deque[tuple[Any, int]] = deque()  # (job, deaths) to run in a call of its own, first
        self.down: dict[Any, int] = {}  # ready() ref of a restarting actor -> its slot
        self.kills: dict[tuple[int, int], tuple[str, Any]] = {}  # (slot, incarnation) -> (reason, culprit)
        self.numbers = itertools.count()
        self.seen: dict[int, tuple[str, str]] = {}  # slot -> (worker, node) of its actor's last reply
        self.start_failures: dict[int, int] = {}  # slot -> replacements in a row that died unstarted

    def loop(self) -> PoolStats:
        import ray

        self.fill()
        next_watch = time.monotonic() + (self.watchdog.every_s if self.watchdog else 0)
        while self.calls or self.source.waiting() or (self.down and self.work_left()):
            extra = list(self.source.waiting())
            refs = list(self.calls) + list(self.down) + extra
            timeout = self.watchdog.every_s if self.watchdog else None
            ready, rest = ray.wait(refs, num_returns=1, timeout=timeout)
            if ready and rest:  # whatever else has finished too is handled as one round
                ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
            for ref in ready:
                if ref in self.down:
                    self.recovered(ref)
                elif ref in self.calls:  # (not already lost with an earlier call of its dead actor)
                    self.collect(ref)
                elif ref in extra:
                    self.source.on_ready(ref)
            self.fill()  # actors get their next calls before the source's per-round work
            self.source.after_results()
            if self.watchdog and time.monotonic() >= next_watch:
                self.watchdog.check(self.pool)
                next_watch = time.monotonic() + self.watchdog.every_s
        return self.stats

    def work_left(self) -> bool:
        """Whether jobs may still come (None from the source's jobs_left counts as yes)."""
        left = self.source.jobs_left()
        return bool(self.alone) or left is None or left > 0

    # ---- submitting --------------------------------------------------------------------------
    def fill(self) -> None:
        """Round-robin: every free actor gets one call before any gets two."""
        size = len(self.pool)
        down = set(self.down.values())
        for depth in range(1, self.depth + 1):
            left = self.source.jobs_left()
            if depth > 1 and not self.alone and left is not None and left < size:
                return  # the last jobs go to whichever actor is free first, not behind a busy one
            for slot in range(size):
                if slot in down or len(self.queued[slot]) >= depth:
                    continue
                jobs, deaths = self.take(slot)
                if not jobs:
                    return
                self.submit(slot, jobs, deaths)

    def take(self, slot: int) -> tuple[list[Any], list[int]]:
        """The next call's jobs (with their deaths so far): a lost job alone, or a batch from the source."""
        if self.alone:
            job, deaths = self.alone.popleft()
            return [job], [deaths]
        limit = self.sizer.limit(self.source.jobs_left(), len(self.pool) * self.depth)
        first = self.source.next_job(slot)
        if first is None:
            return [], []
        key = self.source.batch_key(first)
        batch, planned = [first], self.sizer.cost_of(key) if key is not None else 1.0
        while key is not None and len(batch) < limit and planned < 1.0:
            job = self.source.next_job(slot, first)
            if job is None:
                break
            other = self.source.batch_key(job)
            if other is None:
                self.alone.append((job, 0))  # it may not share a call: it gets its own, next
                break
            batch.append(job)
            planned += self.sizer.cost_of(other)
        return batch, [0] * len(batch)

    def submit(self, slot: int, jobs: list[Any], deaths: list[int]) -> None:
        ref = self.pool.actors[slot].run_batch.remote(jobs)
        self.calls[ref] = Call(slot, self.pool.incarnations[slot], jobs, deaths, next(self.numbers))
        self.queued[slot].append(ref)

    def running(self) -> dict[int, Call]:
        return {slot: self.calls[refs[0]] for slot, refs in enumerate(self.queued) if refs}

    # ---- collecting --------------------------------------------------------------------------
    def collect(self, ref) -> None:
        import ray
        from ray.exceptions import RayActorError, WorkerCrashedError

        call = self.calls[ref]
        try:
            reply: Reply = ray.get(ref)
        except (RayActorError, WorkerCrashedError) as exc:
            self.actor_died(call.slot, exc)
            return
        self.accept(ref, reply)

    def accept(self, ref, reply: "Reply") -> None:
        """Hand a completed call's results to the source."""
        call = self.calls[ref]
        del self.calls[ref]
        self.queued[call.slot].remove(ref)
        self.seen[call.slot] = (reply.worker, reply.node_id)
        self.stats.calls += 1
        for job, (value, cpu_s, wall_s) in zip(call.jobs, reply.items):
            key = self.source.batch_key(job)
            if key is not None:
                self.sizer.observe_seconds(key, cpu_s or wall_s)
            self.stats.completed += 1
            self.stats.cpu_s += cpu_s
            self.source.on_result(Done(job, value, cpu_s, wall_s, call.slot, reply.worker, reply.node_id))

    def actor_died(self, slot: int, exc: BaseException) -> None:
        """Every call of the slot's dead actor is lost at once: its oldest was running, the others
        were queued behind it. Restart the slot, then hand each lost job to the source.

        A call that completed before the death is not lost, even when its reply is seen after the
        failure of the next one: the actor runs its calls in order, so they are taken first."""
        import ray
        from ray.exceptions import RayActorError, WorkerCrashedError

        for ref in list(self.queued[slot]):
            if not ray.wait([ref], timeout=0)[0]:
                break
            try:
                reply = ray.get(ref)
            except (RayActorError, WorkerCrashedError):
                break
            self.accept(ref, reply)
        lost_calls = [self.calls.pop(ref) for ref in self.queued[slot]]
        self.queued[slot].clear()
        incarnation = self.pool.incarnations[slot]
        reason, culprit = self.kills.pop((slot, incarnation), (_first_line(exc), None))
        self.pool.incarnations[slot] += 1
        self.stats.deaths += 1
        info = self.pool.known.get(slot)
        worker, node = self.seen.pop(slot, None) or ((info.name, info.node_id) if info else ("", ""))
        print(f"worker {slot} ({worker or 'never answered'}) died ({reason}); restarting it and re-running "
              "its jobs", file=sys.stderr)
        self.restart(slot)
        for number, call in enumerate(sorted(lost_calls, key=lambda c: c.number)):
            # The running call's job that is known to have run: the watchdog's culprit, or its only job.
            known = None if number else culprit if culprit is not None or len(call.jobs) > 1 else call.jobs[0]
            for job, deaths in zip(call.jobs, call.deaths):
                charged = known is not None and job is known
                self.lost(Lost(job, reason, charged, deaths + int(charged), number == 0, len(call.jobs),
                               known, slot, worker, node))

    def lost(self, lost: Lost) -> None:
        if lost.charged and self.max_retries is not None and lost.deaths > self.max_retries:
            self.stats.given_up += 1
            self.source.on_given_up(lost)
            return
        self.stats.retried += 1
        job = self.source.on_retry(lost)
        if job is not None:
            self.alone.append((job, lost.deaths))

    def restart(self, slot: int) -> None:
        """Replace the slot's actor (or let Ray restart it); the slot is down until it answers."""
        if self.pool.restart == REPLACE:
            self.pool.replace(slot)
        self.down[self.pool.actors[slot].ready.remote()] = slot

    def recovered(self, ref) -> None:
        """A new actor answered ready() (its slot is up again), or failed to: a restarting one is asked
        again shortly, a replacement that died before answering is replaced again."""
        import ray

        slot = self.down.pop(ref)
        try:
            self.pool.known[slot] = ray.get(ref)
            self.start_failures.pop(slot, None)
            return
        except ray.exceptions.RayError as exc:
            if self.pool.restart == RAY_RESTARTS:  # still restarting
                time.sleep(READY_RETRY_S)
            else:
                self.start_failures[slot] = self.start_failures.get(slot, 0) + 1
                if self.start_failures[slot] >= START_FAILURES:
                    raise RuntimeError(f"worker {slot} died {START_FAILURES} times before it started; last: "
                                       f"{_first_line(exc)} (see the Ray worker logs)") from None
                self.pool.replace(slot)
        self.down[self.pool.actors[slot].ready.remote()] = slot


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"
