"""Simulator workers: processes that keep simulators and experts alive and run whole episodes.

An env costs seconds to create and milliseconds per episode, so a worker keeps the few envs it used
last (`cache_size`) and reuses them; the unit of work is one episode (`EpisodeJob`), and one call
may run a small batch of them (`run_episodes`) so that a Ray call's fixed cost is shared by several
short episodes. The class runs in-process as well as a Ray actor (`ray.remote(SimulatorWorker)`).
"""
from __future__ import annotations

import json
import os
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from generators.dataset import Episode
from generators.experts.base import ExpertResult

ERROR_PREFIX = "error: "


@dataclass(frozen=True)
class EpisodeJob:
    """One episode to run: which env (with which config), which seed, how to record it."""

    env_id: str
    config: dict[str, Any]
    seed: int
    action_noise: float = 0.0
    record: bool = True
    tag: Any = None  # the driver's own bookkeeping (e.g. the attempt index); returned untouched

    @property
    def env_key(self) -> str:
        return self.env_id + json.dumps(self.config, sort_keys=True)


@dataclass
class EpisodeOutcome:
    """What a worker returns for one job: the recorded episode (if asked for) and how it ended."""

    job: EpisodeJob
    result: ExpertResult
    episode: Episode | None
    worker_pid: int
    expert: dict[str, Any] = field(default_factory=dict)
    cpu_time_s: float = 0.0  # CPU seconds of the worker process during the episode (render threads too)

    @property
    def failed_with_error(self) -> bool:
        return self.result.reason.startswith(ERROR_PREFIX)


class SimulatorWorker:
    """Runs expert episodes; keeps the `cache_size` most recently used envs (and their experts) open."""

    def __init__(self, cache_size: int = 2, render_threads: int | None = None):
        if render_threads is not None:
            # Mesa's llvmpipe reads this when the first GL context is made: how many threads one
            # frame may use (0: the calling thread itself). Workers x threads should match the
            # cores, not exceed them.
            os.environ["LP_NUM_THREADS"] = str(render_threads)
        import envs

        envs.load_all()  # registers the families, and FARM_ENV_MODULES (passed by cluster.connect)
        self.cache_size = max(1, cache_size)
        self._open: OrderedDict[str, tuple[Any, Any]] = OrderedDict()

    def pid(self) -> int:
        """This worker's process id (tests kill it to check fault tolerance)."""
        return os.getpid()

    def cpu_time(self) -> float:
        """CPU seconds this worker process has used (all threads, the software renderer's included)."""
        return time.process_time()

    def run_episode(self, job: EpisodeJob) -> EpisodeOutcome:
        """Run one expert episode; an exception becomes a failed result naming it, never a crash."""
        from generators.experts.base import rollout

        start, cpu = time.perf_counter(), time.process_time()
        try:
            env, expert = self._env_and_expert(job)
            episode, result = rollout(env, expert, job.seed, action_noise=job.action_noise, record=job.record)
            cpu = time.process_time() - cpu
            return EpisodeOutcome(job, result, episode, os.getpid(), expert.describe(), cpu)
        except Exception as exc:  # a broken episode must not take the worker (and its envs) down
            self._discard(job.env_key)
            reason = f"{ERROR_PREFIX}{type(exc).__name__}: {exc}"
            detail = traceback.format_exc(limit=6)
            result = ExpertResult(job.seed, False, 0, reason, time.perf_counter() - start)
            return EpisodeOutcome(job, result, None, os.getpid(), {"traceback": detail})

    def run_episodes(self, jobs: list[EpisodeJob]) -> list[EpisodeOutcome]:
        """Run `jobs` one after another in this call; one outcome per job, in the same order."""
        return [self.run_episode(job) for job in jobs]

    def render_states(self, env_id: str, config: dict[str, Any], seed: int, sim_states, states):
        """An episode re-rendered from its recorded simulator states (`farm render`): frames of every
        camera at every step, and how well the states reproduce the recorded proprioception."""
        from generators.render import rerender_episode

        return rerender_episode(self._env(env_id, config), seed, sim_states, states)

    def render_threads(self) -> str | None:
        """$LP_NUM_THREADS of this worker: llvmpipe threads per frame (None: Mesa's default, 1 per core)."""
        return os.environ.get("LP_NUM_THREADS")

    def close(self) -> None:
        """Close every open env."""
        for key in list(self._open):
            self._discard(key)

    def _env_and_expert(self, job: EpisodeJob):
        env = self._env(job.env_id, job.config)
        if self._open[job.env_key][1] is None:  # opened for rendering, which needs no expert
            from generators.experts.base import expert_for

            self._open[job.env_key] = (env, expert_for(job.env_id))
        return self._open[job.env_key]

    def _env(self, env_id: str, config: dict[str, Any]):
        """The open env of `env_id` with `config` (made, closing the least recently used, if needed)."""
        key = EpisodeJob(env_id, config, 0).env_key
        if key in self._open:
            self._open.move_to_end(key)
            return self._open[key][0]
        import envs

        while len(self._open) >= self.cache_size:
            self._discard(next(iter(self._open)))
        self._open[key] = (envs.make(env_id, **config), None)
        return self._open[key][0]

    def _discard(self, key: str) -> None:
        pair = self._open.pop(key, None)
        if pair is not None:
            try:
                pair[0].close()
            except Exception:  # closing a broken simulator is best effort
                pass
