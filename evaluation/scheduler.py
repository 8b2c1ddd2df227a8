"""The evaluation driver: build -> schedule -> collect -> write.

Each simulator worker runs one call at a time with the next one already queued behind it, so an env
starts its next episode the moment one ends and never waits for the slowest episode of a batch. A
call runs one episode, or, for short episodes of the expert or random policy, a few of the same env:
about `BATCH_SECONDS` of them (sized from measured episode times, generators.scheduling.BatchSizer),
since a Ray call costs the driver and the worker about a millisecond each, several percent of a
30 ms state-only episode. Videos and checkpoint episodes run one per call.

The driver watches heartbeats: a worker stuck in a step longer than the step timeout is killed and
restarted by Ray, and the episode it was in (the heartbeat names it) goes back to the queue with the
same seed, at most `retries` times, then is recorded as a simulator error. A worker that dies in a
call of one episode charges that episode the same way. One that dies in a batch of several (which
episode killed it is unknown) sends every episode of the batch back to run alone, uncharged; a seed
that crashes its worker then does so alone and is charged. A checkpoint's policy server that dies is
replaced (evaluation/servers.py); the episodes it was serving are re-run the same way and, after
`retries`, recorded as server errors.
"""
from __future__ import annotations

import os
import time
from collections import defaultdict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evaluation.plan import EvalConfig, EvalPlan, build_plan
from evaluation.policies import policy_kind
from evaluation.progress import CpuUsage, Progress
from evaluation.records import SERVER_ERROR, SIM_ERROR, EpisodeRecord
from evaluation.servers import PolicyServers
from evaluation.store import ResultsStore
from evaluation.tasks import EpisodeTask
from evaluation.worker import EpisodeOutcome, simulator_worker_actor
from generators.dataset.atomic import write_bytes_atomic
from generators.scheduling import BatchSizer

HEARTBEAT_EVERY_S = 1.0
HEARTBEAT_GRACE_S = 5.0  # a worker that cannot answer its heartbeat this long holds the GIL: stuck
MAKE_TIMEOUT_S = 300.0  # creating an env (model compile, first GL context) is slow but bounded
KILL_WAIT_S = 30.0  # a killed worker whose episode has not failed by then is watched (and killed) again
WORKER_START_TIMEOUT_S = 600.0
PIPELINE = 2  # calls per worker (one running, one queued), so it never waits for the driver between episodes
BATCH_SECONDS = 0.3  # a batch of short episodes is about this much work: the call's cost is ~0.5% of it


@dataclass
class EvalSummary:
    out: str
    planned: int
    skipped: int  # already in the store from an earlier run
    ran: int
    records: list[EpisodeRecord] = field(default_factory=list)
    wall_time_s: float = 0.0
    policy_batches: dict[str, dict[str, float]] = field(default_factory=dict)
    # CPU seconds the driver and the simulator workers spent while episodes ran (env creation excluded)
    cpu_s: dict[str, float] = field(default_factory=dict)
    calls: int = 0  # worker calls that returned episodes (a call runs one episode or a batch)

    @property
    def episodes_per_s(self) -> float:
        return self.ran / self.wall_time_s if self.wall_time_s > 0 else 0.0


def evaluate(config: EvalConfig, progress_stream=None) -> EvalSummary:
    """Run every episode of `config` not yet in its results store; returns what happened."""
    plan = build_plan(config)
    start = time.perf_counter()
    with ResultsStore(config.out, config.settings(plan.policies)) as store:
        todo = [t for t in plan.tasks if t.key not in store.done]
        already = [store.done[t.key] for t in plan.tasks if t.key in store.done]
        summary = EvalSummary(out=config.out, planned=len(plan.tasks), skipped=len(already), ran=0)
        if todo:
            progress = Progress(len(plan.tasks), already, stream=progress_stream)
            run = _Run(plan, store, progress)
            try:
                run.execute(todo)
            finally:
                summary.policy_batches = run.policy_stats()
                summary.cpu_s = run.cpu_seconds()
                summary.calls = run.calls
                run.close()
            progress.maybe_print(force=True)
            summary.ran = run.recorded
        summary.records = [store.done[t.key] for t in plan.tasks if t.key in store.done]
    summary.wall_time_s = time.perf_counter() - start
    return summary


class _Run:
    """One scheduling pass over the episodes still to do."""

    def __init__(self, plan: EvalPlan, store: ResultsStore, progress: Progress):
        import cluster

        self.plan, self.config, self.store, self.progress = plan, plan.config, store, progress
        cluster.connect(self.config.address)
        self.recorded = 0
        self.pending: list[EpisodeRecord] = []  # collected, not yet on disk
        self.cpu = CpuUsage()
        self.servers = PolicyServers(plan, self.config.batch_wait_s)
        self.workers: list[Any] = []
        self.sizer = BatchSizer(target_s=BATCH_SECONDS)
        self.calls = 0
        # ref -> (worker, the call's episodes, each one's server generation)
        self.busy: dict[Any, tuple[int, list[EpisodeTask], list[int]]] = {}
        self.in_flight: dict[int, list[Any]] = defaultdict(list)  # worker -> its refs, oldest first
        self.recovering: dict[Any, int] = {}  # ready() ref -> worker being restarted
        self.last_env: dict[int, str] = {}
        self.beats: dict[Any, tuple[int, float]] = {}  # heartbeat ref -> (worker, sent at)
        self.kill_reasons: dict[int, tuple[str, Any]] = {}  # worker -> (why it was killed, the episode's key or None)
        self.killed_at: dict[int, float] = {}

    # ---- build ---------------------------------------------------------------------------------
    def _start_workers(self, n: int) -> None:
        import ray

        import cluster

        modules = [m for m in os.environ.get("FARM_ENV_MODULES", "").split(",") if m] + list(self.config.env_modules)
        threads = self.config.render_threads
        if threads is None:
            # Mesa's llvmpipe gives each frame as many threads as the machine has cores; with one
            # worker per core that oversubscribes every core. Split the cores between workers instead.
            threads = cluster.render_threads_per_worker(n, ray.cluster_resources().get("CPU", 1))
        self.workers = [
            simulator_worker_actor(i, env_modules=modules, render_threads=threads)
            for i in range(n)
        ]
        # Wait for every worker to start, so a slow start is never taken for a hung step and a
        # worker that cannot start (a module that fails to import) fails the run here, clearly.
        self.names = ray.get([w.ready.remote() for w in self.workers], timeout=WORKER_START_TIMEOUT_S)
        missing = ray.get(self.workers[0].missing_envs.remote(self.plan.env_ids))
        if missing:
            env_id, reason = next(iter(missing.items()))
            raise KeyError(f"Ray workers cannot make {env_id!r}: {reason}. If its module is not in envs/, "
                           "name it in FARM_ENV_MODULES before `farm eval` so workers import it too")

    def _worker_count(self, todo: int) -> int:
        import ray

        n = self.config.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        return max(1, min(n, todo))

    # ---- schedule and collect ------------------------------------------------------------------
    def execute(self, todo: list[EpisodeTask]) -> None:
        import ray

        self.servers.start()
        self._start_workers(self._worker_count(len(todo)))
        self.store.begin()  # Ray is up and its workers can make every env: from here on the run counts
        queue = deque(todo)
        self._prepare_envs(queue)
        self.cpu.start(self.workers)
        try:
            self._schedule(queue)
        finally:
            self._flush()  # every collected record is on disk before the run reports done (or fails)
            self.cpu.stop(self.workers)

    def _schedule(self, queue: deque) -> None:
        import ray

        next_heartbeat = time.monotonic() + HEARTBEAT_EVERY_S
        while queue or self.busy or self.recovering or self.servers.restarting:
            self._fill(queue)
            waiting = list(self.busy) + list(self.recovering) + list(self.servers.restarting)
            ready, rest = ray.wait(waiting, num_returns=1, timeout=HEARTBEAT_EVERY_S)
            if ready and rest:  # whatever else has finished too is handled (and stored) as one group
                ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
            for ref in ready:
                if ref in self.recovering:
                    self._recovered(ref)
                elif ref in self.servers.restarting:
                    self.servers.restarted(ref)
                elif ref in self.busy:  # not already requeued with the crash of the episode ahead of it
                    self._collect(ref, queue)
            self._fill(queue)  # workers get their next episodes before the driver waits for the disk
            self._flush()
            if time.monotonic() >= next_heartbeat:
                self._watch_heartbeats()
                next_heartbeat = time.monotonic() + HEARTBEAT_EVERY_S

    def _prepare_envs(self, queue: deque) -> None:
        """Every worker creates the env of its first episode at the same time, before any episode runs
        (env creation takes seconds; done lazily, the last worker would start that much later)."""
        import ray

        firsts = [queue[i] for i in range(min(len(self.workers), len(queue)))]
        try:
            ray.get([self.workers[w].prepare.remote(task) for w, task in enumerate(firsts)], timeout=MAKE_TIMEOUT_S)
        except (ray.exceptions.GetTimeoutError, ray.exceptions.RayActorError):
            pass  # a worker that hangs or dies here is handled like one that does so in an episode

    def _fill(self, queue: deque) -> None:
        """Keep PIPELINE episodes queued on every live worker: the next one starts the moment one ends."""
        down = set(self.recovering.values())
        waiting = self.servers.down()  # checkpoints whose replacement server is still loading
        for depth in range(1, PIPELINE + 1):  # round-robin: every worker gets one before any gets two
            if depth > 1 and len(queue) < len(self.workers):
                break  # the last episodes go to whichever worker is free first, not behind a busy one
            for worker in range(len(self.workers)):
                if queue and worker not in down and len(self.in_flight[worker]) < depth:
                    task = _take(queue, self.last_env.get(worker), waiting)
                    if task is None:
                        return
                    self._submit(worker, self._batch(task, queue))

    def _batch(self, first: EpisodeTask, queue: deque) -> list[EpisodeTask]:
        """`first` and, if its episodes are short, more of the same env from `queue`: about
        BATCH_SECONDS of work, fewer as the queue runs out (the last calls are small)."""
        if not _batchable(first):
            return [first]
        limit = self.sizer.limit(len(queue) + 1, len(self.workers) * PIPELINE)
        batch, planned, i = [first], self.sizer.cost_of(first.env), 0
        while i < len(queue) and len(batch) < limit and planned < 1.0:
            task = queue[i]
            if task.env == first.env and _batchable(task) and task.env_config == first.env_config:
                del queue[i]
                batch.append(task)
                planned += self.sizer.cost_of(task.env)
            else:
                i += 1
        return batch

    def _submit(self, worker: int, tasks: list[EpisodeTask]) -> None:
        self.last_env[worker] = tasks[-1].env
        handles = [self.servers.handle(task.policy) for task in tasks]
        servers = [server for server, _ in handles]
        ref = self.workers[worker].run_episodes.remote(tasks, servers if any(servers) else None)
        self.busy[ref] = (worker, tasks, [generation for _, generation in handles])
        self.in_flight[worker].append(ref)

    def _collect(self, ref, queue: deque) -> None:
        """Record a call's finished episodes, or requeue them after a crash."""
        import ray

        worker, tasks, generations = self.busy.pop(ref)
        running = self.in_flight[worker][0] == ref  # actor tasks run in order: the oldest was running
        self.in_flight[worker].remove(ref)
        try:
            outcomes: list[EpisodeOutcome] = ray.get(ref)
        except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError) as exc:
            if running:
                self.killed_at.pop(worker, None)
                reason, culprit = self.kill_reasons.pop(worker, None) or (f"worker died ({type(exc).__name__})", None)
                self._worker_lost(tasks, culprit, reason, queue, self.names[worker])
                # The calls queued behind it died with the actor without running: not their fault.
                for queued in self.in_flight.pop(worker, []):
                    queue.extendleft(reversed(self.busy.pop(queued)[1]))
            else:
                queue.extendleft(reversed(tasks))  # they were only waiting behind the failed call: not their fault
            if worker not in self.recovering.values():
                self._recover(worker)
            return
        self.calls += 1
        for task, outcome, generation in zip(tasks, outcomes, generations):
            if _batchable(task):
                self.sizer.observe_seconds(task.env, outcome.cpu_time_s)
            self._outcome(task, outcome, generation, queue)

    def _worker_lost(self, tasks: list[EpisodeTask], culprit, reason: str, queue: deque, worker: str) -> None:
        """The worker died running `tasks`. The episode that was running (`culprit`: known when the
        worker was killed for a hang, or when the call had one episode) is charged a retry; the
        others of a batch are re-run uncharged, alone."""
        if culprit is not None and all(task.key != culprit for task in tasks):
            # Killed for a step that ran over the timeout and then finished: not these episodes' fault.
            for task in reversed(tasks):
                queue.appendleft(task.retried(f"re-run: {reason} (seed {culprit.seed}, already finished)",
                                              charged=False))
            return
        if culprit is None and len(tasks) == 1:
            culprit = tasks[0].key
        for task in reversed(tasks):  # appendleft in reverse: they run again in their order
            if task.key == culprit:
                self._requeue_or_fail(task, queue, reason, worker=worker)
            else:
                note = (f"re-run alone: {reason} in a call of {len(tasks)} episodes with this one"
                        f"{'' if culprit is None else f' (seed {culprit.seed} was running)'}")
                queue.appendleft(task.retried(note, charged=False))

    def _outcome(self, task: EpisodeTask, outcome: EpisodeOutcome, generation: int, queue: deque) -> None:
        if outcome.status == SERVER_ERROR:
            dead = self.servers.lost(task.policy, generation)
            self._requeue_or_fail(task, queue, f"{dead}; {outcome.error}", worker=outcome.worker, status=SERVER_ERROR)
        elif outcome.retryable:
            self._requeue_or_fail(task, queue, outcome.error or "simulator error", worker=outcome.worker)
        else:
            self._record(task, outcome)

    def _requeue_or_fail(self, task: EpisodeTask, queue: deque, reason: str, worker: str,
                         status: str = SIM_ERROR) -> None:
        if task.retries < self.config.retries:
            queue.appendleft(task.retried(reason))
            return
        final = task.retried(reason)
        self._write(EpisodeRecord(
            policy=task.policy, env=task.env, seed=task.seed, episode=task.episode, status=status,
            success=None, episode_return=0.0, length=0, wall_time_s=0.0, worker=worker,
            retries=task.retries, batch_reruns=task.batch_reruns, retry_reasons=list(final.retry_reasons),
            error=f"gave up after {task.attempts} attempts; last: {reason}",
        ))

    def _record(self, task: EpisodeTask, outcome: EpisodeOutcome) -> None:
        video = self._save_video(task, outcome) if outcome.video_mp4 else None
        self._write(EpisodeRecord(
            policy=task.policy, env=task.env, seed=task.seed, episode=task.episode, status=outcome.status,
            success=outcome.success, episode_return=outcome.episode_return, length=outcome.length,
            wall_time_s=outcome.wall_time_s, worker=outcome.worker, retries=task.retries,
            batch_reruns=task.batch_reruns, retry_reasons=list(task.retry_reasons), video=video, error=outcome.error,
        ))

    def _write(self, record: EpisodeRecord) -> None:
        record.in_sample = self.plan.in_sample_of(record.key)
        record.execution = self.plan.policy(record.policy).execution
        self.pending.append(record)  # stored by the next _flush, with the others of its group

    def _flush(self) -> None:
        """Store the collected records with one fsync; they count (and show) once on disk."""
        written, self.pending = self.store.append_group(self.pending), []
        for record in written:
            self.recorded += 1
            self.progress.update(record)

    def _save_video(self, task: EpisodeTask, outcome: EpisodeOutcome) -> str:
        verdict = "success" if outcome.success else "failure"
        rel = Path("videos") / task.policy / task.env.replace("/", "__") / f"ep{task.episode:04d}-seed{task.seed}-{verdict}.mp4"
        path = Path(self.config.out) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, outcome.video_mp4)
        return str(rel)

    # ---- reliability ---------------------------------------------------------------------------
    def _recover(self, worker: int) -> None:
        """Wait (without blocking the others) until Ray has restarted `worker`'s actor."""
        self.recovering[self.workers[worker].ready.remote()] = worker

    def _recovered(self, ref) -> None:
        import ray

        worker = self.recovering.pop(ref)
        try:
            self.names[worker] = ray.get(ref)
        except ray.exceptions.RayError:  # still restarting: ask again
            time.sleep(0.2)
            self._recover(worker)

    def _watch_heartbeats(self) -> None:
        """Kill workers stuck in one step longer than the step timeout; Ray restarts them.

        Non-blocking: answers are read on the next round, so watching never delays results.
        """
        import ray

        now = time.monotonic()
        for ref, (worker, sent) in list(self.beats.items()):
            answered, _ = ray.wait([ref], timeout=0)
            if answered:
                del self.beats[ref]
                try:
                    beat = ray.get(ref)
                except ray.exceptions.RayError:
                    continue  # the worker died; its episode's own ref reports that
                self._judge(worker, beat)
            elif now - sent > max(self.config.step_timeout_s, HEARTBEAT_GRACE_S):
                # The heartbeat thread cannot even answer: something holds the interpreter.
                del self.beats[ref]
                self._kill(worker, f"unresponsive for {now - sent:.0f}s (step timeout)")
        asked = {w for w, _ in self.beats.values()}
        for worker in {w for w, _, _ in self.busy.values()}:
            killed = self.killed_at.get(worker)
            if worker not in asked and (killed is None or now - killed > KILL_WAIT_S):
                self.beats[self.workers[worker].heartbeat.remote()] = (worker, now)

    def _judge(self, worker: int, beat: dict) -> None:
        """Kill what a worker has waited on too long: its own process, or the policy server it asked."""
        limit = MAKE_TIMEOUT_S if beat["phase"] == "make" else self.config.step_timeout_s
        if beat["phase"] not in ("make", "reset", "step", "policy") or beat["busy_s"] <= limit:
            return
        reason = f"{beat['phase']} hung for more than {limit:g}s (step timeout)"
        _, tasks, generations = self.busy.get(next(iter(self.in_flight[worker]), None), (None, [], []))
        hung = next((i for i, task in enumerate(tasks) if task.key == beat["doing"]), None)
        if hung is None:
            return  # that episode has finished since the beat was answered; the next beat tells
        if beat["phase"] == "policy" and generations[hung] >= 0:
            # A checkpoint's action that does not come: the server is stuck, not the simulator.
            self.servers.kill(tasks[hung].policy, generations[hung], f"no action within the step timeout ({limit:g}s)")
        else:
            self._kill(worker, reason, beat["doing"])

    def _kill(self, worker: int, reason: str, culprit=None) -> None:
        import ray

        # Its episode's failure is then reported as a hang, not a crash, and charged to `culprit`.
        self.kill_reasons[worker] = (reason, culprit)
        self.killed_at[worker] = time.monotonic()
        ray.kill(self.workers[worker], no_restart=False)

    # ---- teardown ------------------------------------------------------------------------------
    def cpu_seconds(self) -> dict[str, float]:
        return self.cpu.seconds

    def policy_stats(self) -> dict[str, dict[str, float]]:
        return self.servers.stats()

    def close(self) -> None:
        import ray

        for actor in self.workers + self.servers.actors():
            ray.kill(actor, no_restart=True)


def _batchable(task: EpisodeTask) -> bool:
    """Whether `task` may share a call: a short episode of a policy that runs in the worker."""
    return policy_kind(task.policy_kind).runs_in_worker and not task.solo


def _take(queue: deque, env: str | None, waiting: set[str] = frozenset()) -> EpisodeTask | None:
    """The next episode, preferring the env this worker already has loaded (env creation is slow);
    none of a policy in `waiting` (its server is being replaced). None when nothing can run now."""
    first = None
    for i, task in enumerate(queue):
        if task.policy in waiting:
            continue
        if env is None or task.env == env:
            del queue[i]
            return task
        if first is None:
            first = i
    if first is None:
        return None
    task = queue[first]
    del queue[first]
    return task
