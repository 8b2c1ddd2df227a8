"""Simulator workers: processes that keep simulators and experts alive and run whole episodes.

An env costs seconds to create and milliseconds per episode, so a worker keeps the few envs it used
last (`cache_size`) and reuses them; the unit of work is one episode (`EpisodeJob`; or `RenderJob`,
a recorded episode to re-render from its simulator states), and one call
may run a small batch of them (`run_episodes`) so that a Ray call's fixed cost is shared by several
short episodes. The class runs in-process as well as a Ray actor (`ray.remote(SimulatorWorker)`).
"""
from __future__ import annotations

import dataclasses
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
        return env_key(self.env_id, self.config)


@dataclass(frozen=True)
class RenderJob:
    """One recorded episode to re-render from its simulator states (`farm render`): reset with its
    seed, restore each step's state, observe every camera of the env made with `config`."""

    env_id: str
    config: dict[str, Any]
    episode: Episode  # as recorded, without images
    tag: Any = None  # the driver's own bookkeeping; returned untouched

    @property
    def seed(self) -> int:
        return int(self.episode.seed)

    @property
    def env_key(self) -> str:
        return env_key(self.env_id, self.config)


def env_key(env_id: str, config: dict[str, Any]) -> str:
    """Which open env a job needs: its id with its config."""
    return env_id + json.dumps(config, sort_keys=True)


@dataclass
class EpisodeOutcome:
    """What a worker returns for one job: the recorded episode (if asked for) and how it ended. For a
    RenderJob: the episode with its new images, and `result.success` says whether the restored states
    reproduced the recorded proprioception (`result.reason` says where not)."""

    job: EpisodeJob | RenderJob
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

    def run_episode(self, job: EpisodeJob | RenderJob) -> EpisodeOutcome:
        """Run one expert episode (or re-render one); an exception becomes a failed result naming it,
        never a crash."""
        start, cpu = time.perf_counter(), time.process_time()
        try:
            if isinstance(job, RenderJob):
                episode, result = self._rerender(job, start)
                expert = {}
            else:
                from generators.experts.base import rollout

                env, policy = self._env_and_expert(job)
                episode, result = rollout(env, policy, job.seed, action_noise=job.action_noise,
                                          record=job.record)
                expert = policy.describe()
            return EpisodeOutcome(job, result, episode, os.getpid(), expert, time.process_time() - cpu)
        except Exception as exc:  # a broken episode must not take the worker (and its envs) down
            self._discard(job.env_key)
            reason = f"{ERROR_PREFIX}{type(exc).__name__}: {exc}"
            detail = traceback.format_exc(limit=6)
            result = ExpertResult(job.seed, False, 0, reason, time.perf_counter() - start)
            return EpisodeOutcome(job, result, None, os.getpid(), {"traceback": detail})

    def run_episodes(self, jobs: list[EpisodeJob | RenderJob]) -> list[EpisodeOutcome]:
        """Run `jobs` one after another in this call; one outcome per job, in the same order."""
        return [self.run_episode(job) for job in jobs]

    def _rerender(self, job: RenderJob, start: float) -> tuple[Episode, ExpertResult]:
        from generators.render import STATE_ATOL, rerender_episode

        ep = job.episode
        env = self._env(job.env_id, job.config)
        images, error, first_bad = rerender_episode(env, job.seed, ep.sim_states, ep.states)
        reason = "" if first_bad is None else (
            f"from step {first_bad} its simulator states give proprioception {error:.3g} away from the "
            f"recorded obs/state (> {STATE_ATOL:g})")
        wall = time.perf_counter() - start
        result = ExpertResult(job.seed, first_bad is None, len(ep.actions), reason, wall)
        return dataclasses.replace(ep, images=images), result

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
        key = env_key(env_id, config)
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
