"""GenerationWorker: the pool worker that runs expert episodes and re-renders recorded ones.

The unit of work is one episode: an `EpisodeJob` (generation, `farm experts`) or a
`generators.render.RenderJob` (`farm render`: a recorded episode re-rendered from its simulator
states); each job kind says how it runs (`job.run(worker)`), so the worker needs to know none of
them. A call may run a small batch of jobs (cluster.pool sizes them), and the worker keeps the envs
(and their experts) it used last open (cluster.worker.EnvCache). `EpisodeSource` is the base of the
drivers that feed the pool these jobs and take their `JobOutcome`s. The class runs in-process as
well as a Ray actor.
"""
from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

from cluster.pool import JobSource, Lost
from cluster.worker import PoolWorker, env_key
from generators.experts.base import ExpertResult

ERROR_PREFIX = "error: "


@dataclass(frozen=True)
class EpisodeJob:
    """One expert episode to run: which env (with which config), which seed, how to record it."""

    env_id: str
    config: dict[str, Any]
    seed: int
    action_noise: float = 0.0
    record: bool = True
    tag: Any = None  # the driver's own bookkeeping (e.g. the attempt index); returned untouched

    @property
    def env_key(self) -> str:
        return env_key(self.env_id, self.config)

    def run(self, worker: "GenerationWorker") -> tuple[Any, ExpertResult, dict[str, Any]]:
        """The recorded episode (None unless `record`), how it ended, and what the expert was."""
        from generators.experts.base import rollout

        env, expert = worker.env_and_expert(self.env_id, self.config)
        episode, result = rollout(env, expert, self.seed, action_noise=self.action_noise, record=self.record)
        return episode, result, expert.describe()


@dataclass
class JobOutcome:
    """What a worker returns for one job: the episode (if recorded) and how it ended. For a RenderJob:
    the episode with its new images, and `result.success` says whether the restored states
    reproduced the recorded proprioception (`result.reason` says where not)."""

    job: Any  # EpisodeJob or generators.render.RenderJob
    result: ExpertResult
    episode: Any  # generators.dataset.Episode or None
    worker_pid: int
    expert: dict[str, Any] = field(default_factory=dict)
    cpu_time_s: float = 0.0  # CPU seconds of the worker process during the job (render threads too)
    node_id: str = ""  # Ray node of the worker that ran it

    @property
    def failed_with_error(self) -> bool:
        return self.result.reason.startswith(ERROR_PREFIX)


class GenerationWorker(PoolWorker):
    """Runs generation's jobs; keeps the `cache_size` most recently used envs (and their experts) open."""

    def __init__(self, *, slot: int = 0, cache_size: int = 2, render_threads: int | None = None,
                 env_modules: tuple[str, ...] = ()):
        super().__init__(slot=slot, cache_size=cache_size, render_threads=render_threads,
                         env_modules=env_modules)
        import envs

        envs.load_all()  # registers the families, and FARM_ENV_MODULES (passed by cluster.connect)
        self._experts: dict[str, Any] = {}  # env key -> the expert of that open env

    def make_env(self, env_id: str, config: dict[str, Any]):
        import envs

        return envs.make(env_id, **config)

    def env_closed(self, key: str) -> None:
        self._experts.pop(key, None)

    def env_and_expert(self, env_id: str, config: dict[str, Any]):
        """The open env of `env_id` with `config` and its expert (made when first needed: an env
        opened for rendering needs none)."""
        env = self.envs.get(env_id, config)
        key = env_key(env_id, config)
        if key not in self._experts:
            from generators.experts.base import expert_for

            self._experts[key] = expert_for(env_id)
        return env, self._experts[key]

    def run_job(self, job) -> JobOutcome:
        """Run one job; an exception becomes a failed result naming it, never a crash."""
        start = time.perf_counter()
        try:
            episode, result, expert = job.run(self)
            return JobOutcome(job, result, episode, os.getpid(), expert)
        except Exception as exc:  # a broken episode must not take the worker (and its envs) down
            self.envs.drop(job.env_id, job.config)
            result = ExpertResult(job.seed, False, 0, f"{ERROR_PREFIX}{type(exc).__name__}: {exc}",
                                  time.perf_counter() - start)
            return JobOutcome(job, result, None, os.getpid(), {"traceback": traceback.format_exc(limit=6)})


class EpisodeSource(JobSource):
    """A pool source of GenerationWorker jobs: each result arrives as a JobOutcome (`on_outcome`),
    and a job whose worker died more than max_retries times as a failed one whose reason says so,
    like a job that raised, so the run goes on with the next seeds instead of stopping at the same
    seed on every resume."""

    def on_outcome(self, outcome: JobOutcome) -> None:
        """A job finished (or was given up)."""
        raise NotImplementedError

    def batch_key(self, job) -> str:
        return job.env_key

    def on_result(self, done) -> None:
        outcome: JobOutcome = done.value
        outcome.cpu_time_s, outcome.node_id = done.cpu_s, done.node_id
        self.on_outcome(outcome)

    def on_given_up(self, lost: Lost) -> None:
        reason = (f"{ERROR_PREFIX}its worker died {lost.deaths} times on this seed (last: {lost.reason}); "
                  "see the Ray worker logs under /tmp/ray/session_latest/logs")
        result = ExpertResult(lost.job.seed, False, 0, reason, 0.0)
        self.on_outcome(JobOutcome(lost.job, result, None, worker_pid=-1, node_id=lost.node_id))


def generation_pool(size: int, *, cache_size: int = 2, render_threads: int | None = None, **actor_overrides):
    """A cluster ActorPool of `size` GenerationWorkers (a dead one is replaced in its slot).

    `render_threads`: llvmpipe threads per worker (default: the cores shared among the workers,
    see cluster.render_threads_per_worker)."""
    import cluster

    return cluster.simulator_pool(GenerationWorker, size, render_threads=render_threads,
                                  worker_kwargs={"cache_size": cache_size}, **actor_overrides)
