"""PoolWorker: the base of every worker class an ActorPool runs (generation's, evaluation's).

It owns what every simulator worker needs: the render-thread set-up (before the first GL context),
importing the modules that register extra envs, a cache of the few envs used last (an env costs
seconds to create and milliseconds per episode) and the timing of each job of a call. A subclass
says how to make an env (`make_env`) and how to run one job (`run_job`). The class runs in-process
as well as a Ray actor.
"""
from __future__ import annotations

import importlib
import json
import os
import socket
import time
from collections import OrderedDict
from typing import Any, Callable

from cluster.pool import Reply, WorkerInfo


def env_key(env_id: str, config: dict[str, Any]) -> str:
    """Which open env a job needs: its id with its config."""
    return env_id + json.dumps(config, sort_keys=True)


class EnvCache:
    """The `size` envs used last, by id and config; the least recently used one is closed to make
    room. `on_close(key)` runs whenever one is closed (to forget what belonged to it)."""

    def __init__(self, size: int, make: Callable[[str, dict[str, Any]], Any],
                 on_close: Callable[[str], None] | None = None):
        self.size = max(1, size)
        self._make, self._on_close = make, on_close
        self._open: OrderedDict[str, Any] = OrderedDict()

    def get(self, env_id: str, config: dict[str, Any]):
        """The open env of `env_id` with `config` (made, closing the least recently used, if needed)."""
        key = env_key(env_id, config)
        if key in self._open:
            self._open.move_to_end(key)
            return self._open[key]
        while len(self._open) >= self.size:
            self._discard(next(iter(self._open)))
        self._open[key] = self._make(env_id, config)
        return self._open[key]

    def drop(self, env_id: str, config: dict[str, Any]) -> None:
        """Close and forget an env (one whose simulator raised: its state is suspect)."""
        self._discard(env_key(env_id, config))

    def keys(self) -> list[str]:
        return list(self._open)

    def close(self) -> None:
        """Close every open env."""
        for key in list(self._open):
            self._discard(key)

    def _discard(self, key: str) -> None:
        env = self._open.pop(key, None)
        if env is None:
            return
        if self._on_close is not None:
            self._on_close(key)
        try:
            env.close()
        except Exception:  # closing a broken simulator is best effort; it is discarded either way
            pass


class PoolWorker:
    """Runs calls of jobs for an ActorPool; subclasses implement `make_env` and `run_job`.

    `render_threads`: $LP_NUM_THREADS for Mesa's llvmpipe, which reads it when the first GL context
    is made: how many threads one frame may use (0: the worker's own thread). Workers x threads
    should match the cores, not exceed them. `env_modules`: modules to import first (they register
    envs beyond the shipped ones)."""

    def __init__(self, *, slot: int = 0, cache_size: int = 2, render_threads: int | None = None,
                 env_modules: tuple[str, ...] = ()):
        if render_threads is not None:
            os.environ["LP_NUM_THREADS"] = str(render_threads)
        for module in env_modules:
            importlib.import_module(module)
        self.slot = slot
        self.name = f"{socket.gethostname()}:{os.getpid()}"
        self.node_id = _node_id()
        self.envs = EnvCache(cache_size, self.make_env, self.env_closed)
        self.current: Any = None  # the job running now (None between jobs)

    # ---- what a subclass provides ------------------------------------------------------------
    def make_env(self, env_id: str, config: dict[str, Any]):
        """A new env of `env_id` with `config`."""
        raise NotImplementedError

    def run_job(self, job: Any) -> Any:
        """Run one job; its result (what the pool hands the source as Done.value)."""
        raise NotImplementedError

    def env_closed(self, key: str) -> None:
        """The cache closed the env of `key` (see cluster.worker.env_key)."""

    # ---- called by the pool ------------------------------------------------------------------
    def run_batch(self, jobs: list[Any]) -> Reply:
        """Run `jobs` one after another in this call; per job its result, CPU and wall seconds.

        One call for several short jobs: a Ray call costs the driver and the worker 1-2 ms each."""
        items = []
        for job in jobs:
            cpu, wall = time.process_time(), time.perf_counter()
            self.current = job
            try:
                value = self.run_job(job)
            finally:
                self.current = None
            items.append((value, time.process_time() - cpu, time.perf_counter() - wall))
        return Reply(self.node_id, self.name, items)

    def ready(self) -> WorkerInfo:
        """Who this worker is; answering means it has started."""
        return WorkerInfo(self.slot, self.name, os.getpid(), self.node_id)

    def pid(self) -> int:
        """This worker's process id (tests kill it to check fault tolerance)."""
        return os.getpid()

    def cpu_time(self) -> float:
        """CPU seconds this worker process has used (all threads, the software renderer's included)."""
        return time.process_time()

    def render_threads(self) -> str | None:
        """$LP_NUM_THREADS of this worker: llvmpipe threads per frame (None: Mesa's default, 1 per core)."""
        return os.environ.get("LP_NUM_THREADS")

    def close(self) -> None:
        """Close every open env."""
        self.envs.close()


def _node_id() -> str:
    """Ray's id of the node this process runs on ("" outside Ray)."""
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
