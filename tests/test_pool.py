"""cluster.pool and cluster.worker on a real local Ray (2 CPUs): results as they finish, batching,
charged and uncharged re-runs after real worker deaths, both restart policies, the watchdog."""
from __future__ import annotations

import os
import time

import pytest

from cluster.pool import RAY_RESTARTS, REPLACE, ActorPool, BatchSizer, JobSource
from cluster.worker import EnvCache
from tests.pool_workers import Closable, Job, SquareWorker  # importable by the Ray workers too


class Jobs(JobSource):
    """Hands out `jobs` in order; records what came back."""

    def __init__(self, jobs, batch=True):
        self.todo, self.batch = list(jobs), batch
        self.done, self.lost, self.given_up = [], [], []

    def next_job(self, slot, like=None):
        return self.todo.pop(0) if self.todo else None

    def jobs_left(self):
        return len(self.todo)

    def batch_key(self, job):
        return "square" if self.batch else None

    def on_result(self, done):
        self.done.append(done)

    def on_retry(self, lost):
        self.lost.append(lost)
        return lost.job

    def on_given_up(self, lost):
        self.given_up.append(lost)


@pytest.fixture
def pool_of(ray_local):
    pools = []

    def make(size, **kwargs):
        pools.append(ActorPool(SquareWorker, size, **kwargs))
        pools[-1].ready()
        return pools[-1]

    yield make
    for pool in pools:
        pool.close()


def test_every_job_comes_back_once_with_its_worker_and_node(ray_local, pool_of):
    pool = pool_of(2)
    source = Jobs([Job(n) for n in range(40)])
    stats = pool.run(source)
    assert sorted(d.job.n for d in source.done) == list(range(40))
    assert all(d.value == d.job.n ** 2 for d in source.done)
    node = ray_local.get_runtime_context().get_node_id()
    assert {d.node_id for d in source.done} == {node}
    assert {d.worker for d in source.done} == {info.name for info in pool.ready()}
    assert stats.completed == 40 and stats.deaths == 0 and all(d.cpu_s > 0 for d in source.done)
    # Measured ~2 ms jobs go many to a call after the first ones (about BATCH_SECONDS of work).
    assert stats.calls * 2 <= stats.completed


def test_fixed_batches_and_unbatchable_jobs(pool_of):
    pool = pool_of(1)
    stats = pool.run(Jobs([Job(n) for n in range(6)]), batch_size=3)
    assert stats.calls == 2
    stats = pool.run(Jobs([Job(n) for n in range(6)], batch=False), batch_size=3)
    assert stats.calls == 6


@pytest.mark.parametrize("restart", [REPLACE, RAY_RESTARTS])
def test_a_job_that_kills_its_worker_is_charged_its_batch_mates_are_not(pool_of, restart):
    # One worker, calls of 3: [0, crash, 2] runs, [3, 4, 5] waits behind it. Which job killed the
    # worker is not known, so all six re-run alone, uncharged; alone, the crash is known and charged,
    # twice (max_retries=1), then given up. Every other job comes back exactly once.
    pool = pool_of(1, restart=restart)
    jobs = [Job(0), Job(1, "crash"), Job(2), Job(3), Job(4), Job(5)]
    source = Jobs(jobs)
    stats = pool.run(source, batch_size=3, max_retries=1)
    assert sorted(d.job.n for d in source.done) == [0, 2, 3, 4, 5]
    assert [(g.job.n, g.deaths, g.charged) for g in source.given_up] == [(1, 2, True)]
    first = [(lost.job.n, lost.charged, lost.running, lost.call_size) for lost in source.lost[:6]]
    assert first == [(0, False, True, 3), (1, False, True, 3), (2, False, True, 3),
                     (3, False, False, 3), (4, False, False, 3), (5, False, False, 3)]
    charged = [(lost.job.n, lost.deaths) for lost in source.lost[6:] if lost.charged]
    assert charged == [(1, 1)]
    assert stats.deaths == 3 and stats.given_up == 1
    assert all(lost.worker and lost.node_id for lost in source.lost)


def test_the_watchdog_kills_a_stuck_worker_and_charges_the_job_it_names(pool_of):
    class Kill:
        every_s = 0.2

        def __init__(self):
            self.killed = 0

        def check(self, pool):
            for slot, call in pool.running().items():
                hung = [j for j in call.jobs if j.kind == "hang"]
                if hung and time.monotonic() - call.submitted > 1.0 and not self.killed:
                    self.killed += 1
                    pool.kill(slot, "hung (step timeout)", culprit=hung[0])

    pool = pool_of(1)
    source = Jobs([Job(0), Job(30, "hang"), Job(2)])
    watchdog = Kill()
    start = time.monotonic()
    pool.run(source, batch_size=3, max_retries=0, watchdog=watchdog)
    assert time.monotonic() - start < 20
    assert watchdog.killed == 1
    assert [(g.job.n, g.reason) for g in source.given_up] == [(30, "hung (step timeout)")]
    assert sorted(d.job.n for d in source.done) == [0, 2]
    assert [lost.charged for lost in source.lost] == [False, False]


def test_more_workers_than_cpus_is_an_error_not_a_hang(ray_local):
    with pytest.raises(ValueError, match=r"3 workers need 3 CPUs but the Ray cluster has 2; use --workers 2"):
        ActorPool(SquareWorker, 3)


def test_batches_follow_the_measured_time():
    sizer = BatchSizer(target_s=0.1, max_batch=32)
    assert sizer.cost_of("short") == 1.0  # not measured yet: a batch of its own
    sizer.observe_seconds("short", 0.02)
    sizer.observe_seconds("long", 1.5)
    assert sizer.cost_of("short") == pytest.approx(0.2) and sizer.cost_of("long") > 1.0
    assert sizer.limit(None, 4) == 32 and sizer.limit(100, 4) == 25 and sizer.limit(3, 4) == 1
    fixed = BatchSizer(fixed=3)
    assert fixed.cost_of("long") == 0.0 and fixed.limit(1, 4) == 3


def test_env_cache_keeps_the_envs_used_last():
    closed, forgotten = [], []
    cache = EnvCache(2, lambda env_id, config: Closable(f"{env_id}{config}", closed), forgotten.append)
    a = cache.get("a", {"x": 1})
    cache.get("b", {})
    assert cache.get("a", {"x": 1}) is a  # reused, and now the most recently used
    cache.get("c", {})
    assert closed == ["b{}"] and len(forgotten) == 1 and forgotten[0].startswith("b")
    cache.drop("a", {"x": 1})
    cache.close()
    assert closed == ["b{}", "a{'x': 1}", "c{}"]


def test_worker_times_each_job_in_process(monkeypatch):
    monkeypatch.setenv("LP_NUM_THREADS", "5")  # restored afterwards: the worker sets it for its process
    worker = SquareWorker(cache_size=1, render_threads=0)
    reply = worker.run_batch([Job(2), Job(3)])
    assert [value for value, _, _ in reply.items] == [4, 9]
    assert all(cpu > 0 and wall >= cpu * 0.5 for _, cpu, wall in reply.items)
    assert worker.render_threads() == "0" and worker.ready().pid == os.getpid()
