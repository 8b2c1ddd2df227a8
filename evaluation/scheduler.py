"""The evaluation driver: plan -> pool.run(source) -> store -> report.

`evaluate` checks the whole request (evaluation/plan.py), opens the results store, starts the policy
servers (evaluation/servers.py) and a pool of simulator workers on the farm's one pool (cluster.pool,
workers: evaluation/worker.py), and runs the episodes not yet stored as an `EvalSource`
(evaluation/source.py: batching, env affinity, retries) under the `Heartbeats` watchdog
(evaluation/watchdog.py: hung steps and stuck policy servers); records are written as results come
(evaluation/recorder.py). The report is built from the store (`farm eval` writes it at the end).

Each worker runs one call at a time with the next one already queued behind it (PIPELINE), so an
env starts its next episode the moment one ends and never waits for the slowest episode of a batch.
A call runs one episode, or, for short episodes of a policy that runs in the worker, a few of the
same env: about `BATCH_SECONDS` of them (from measured episode times), since a Ray call costs the
driver and the worker about a millisecond each, several percent of a 30 ms state-only episode.
Videos and served policies' episodes run one per call.
"""
from __future__ import annotations

import os
import time
from collections import deque
from dataclasses import dataclass, field

from evaluation.plan import EvalConfig, EvalPlan, build_plan
from evaluation.progress import CpuUsage, Progress
from evaluation.recorder import RecordWriter
from evaluation.records import EpisodeRecord
from evaluation.servers import PolicyServers
from evaluation.source import EvalSource
from evaluation.store import ResultsStore
from evaluation.tasks import EpisodeTask
from evaluation.watchdog import MAKE_TIMEOUT_S, Heartbeats
from evaluation.worker import CONCURRENCY_GROUPS, MAX_CACHED_ENVS, SimulatorWorker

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
            records = RecordWriter(plan, store, progress)
            run_episodes(plan, todo, store, records, summary)
            progress.maybe_print(force=True)
            summary.ran = records.recorded
        summary.records = [store.done[t.key] for t in plan.tasks if t.key in store.done]
    summary.wall_time_s = time.perf_counter() - start
    return summary


def run_episodes(plan: EvalPlan, todo: list[EpisodeTask], store: ResultsStore, records: RecordWriter,
                 summary: EvalSummary) -> None:
    """Start the policy servers and the workers, then run `todo` on the pool; every collected record
    is on disk before this returns (or raises)."""
    import cluster

    cluster.connect(plan.config.address)
    servers, pool, cpu = PolicyServers(plan, plan.config.batch_wait_s), None, CpuUsage()
    try:
        servers.start()
        pool = start_pool(plan, len(todo))
        store.begin()  # Ray is up and its workers can make every env: from here on the run counts
        queue = deque(todo)
        prepare_envs(pool, queue)
        source = EvalSource(queue, servers, records, plan.config.retries)
        cpu.start(pool.actors)
        try:
            stats = pool.run(source, in_flight=PIPELINE, max_retries=None, target_s=BATCH_SECONDS,
                             watchdog=Heartbeats(plan.config.step_timeout_s, servers))
            summary.calls = stats.calls
        finally:
            records.flush()
            cpu.stop(pool.actors)
    finally:
        summary.policy_batches = servers.stats()
        summary.cpu_s = cpu.seconds
        _close(pool, servers)


def start_pool(plan: EvalPlan, episodes: int):
    """One simulator worker per CPU (or --workers, at most one per episode), every one started and
    able to make every env of the plan; Ray restarts a worker that dies (cluster.pool.RAY_RESTARTS)."""
    import ray

    import cluster
    from cluster.pool import RAY_RESTARTS

    config = plan.config
    modules = [m for m in os.environ.get("FARM_ENV_MODULES", "").split(",") if m] + list(config.env_modules)
    size = max(1, min(config.workers or max(1, int(ray.cluster_resources().get("CPU", 1))), episodes))
    pool = cluster.simulator_pool(SimulatorWorker, size, restart=RAY_RESTARTS, render_threads=config.render_threads,
                                  worker_kwargs={"env_modules": tuple(modules), "cache_size": MAX_CACHED_ENVS},
                                  concurrency_groups=CONCURRENCY_GROUPS)
    # Wait for every worker to start, so a slow start is never taken for a hung step and a worker
    # that cannot start (a module that fails to import) fails the run here, clearly.
    pool.ready(timeout=WORKER_START_TIMEOUT_S)
    missing = ray.get(pool.actors[0].missing_envs.remote(plan.env_ids))
    if missing:
        pool.close(graceful=False)
        env_id, reason = next(iter(missing.items()))
        raise KeyError(f"Ray workers cannot make {env_id!r}: {reason}. If its module is not in envs/, "
                       "name it in FARM_ENV_MODULES before `farm eval` so workers import it too")
    return pool


def prepare_envs(pool, queue: deque) -> None:
    """Every worker creates the env of its first episode at the same time, before any episode runs
    (env creation takes seconds; done lazily, the last worker would start that much later)."""
    import ray

    firsts = [queue[i] for i in range(min(len(pool), len(queue)))]
    try:
        ray.get([pool.actors[w].prepare.remote(task) for w, task in enumerate(firsts)], timeout=MAKE_TIMEOUT_S)
    except (ray.exceptions.GetTimeoutError, ray.exceptions.RayActorError):
        pass  # a worker that hangs or dies here is handled like one that does so in an episode


def _close(pool, servers: PolicyServers) -> None:
    import ray

    if pool is not None:
        pool.close(graceful=False)  # nothing to save in a worker; after Ctrl-C none must be waited for
    for actor in servers.actors():
        ray.kill(actor, no_restart=True)
