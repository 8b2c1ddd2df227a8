"""SimulatorWorker: evaluation's worker on the farm's one pool (cluster.pool), running whole episodes.

The base class (cluster.worker.PoolWorker) owns the render threads, the env cache and per-job timing;
this one runs an episode and says what it is doing through `heartbeat()` (its own thread): the phase
and the key of the episode it is in, so the driver's watchdog (evaluation/watchdog.py) can see a step
that hangs, have the actor killed and the episode re-run with the same seed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray

from cluster.worker import PoolWorker
from evaluation.policies import PolicyServerLost, ServedPolicyClient, policy_kind
from evaluation.records import OK, POLICY_ERROR, SERVER_ERROR, SIM_ERROR
from evaluation.tasks import EpisodeTask, EvalJob
from generators.dataset.video import encode_mp4, tile_cameras

MAX_CACHED_ENVS = 3  # envs per worker; each holds a simulator and maybe a GL context
CONCURRENCY_GROUPS = {"watch": 1}  # heartbeats are answered while an episode runs


class PolicyFailure(Exception):
    """The policy raised, or returned a non-finite or mis-shaped action."""


@dataclass
class EpisodeOutcome:
    """What a worker returns for one episode; the driver turns it into an EpisodeRecord."""

    status: str
    success: bool | None
    episode_return: float
    length: int
    wall_time_s: float
    worker: str
    error: str | None = None
    retryable: bool = False  # a simulator or policy-server failure: re-run the episode with the same seed
    video_mp4: bytes | None = None


class SimulatorWorker(PoolWorker):
    """Pool worker body; the pool creates it with `slot`, the env modules and render threads."""

    def __init__(self, *, slot: int = 0, cache_size: int = MAX_CACHED_ENVS, render_threads: int | None = None,
                 env_modules: tuple[str, ...] = ()):
        super().__init__(slot=slot, cache_size=cache_size, render_threads=render_threads, env_modules=env_modules)
        import envs

        envs.load_all()
        self._phase: str | None = None
        self._since = 0.0

    def make_env(self, env_id: str, config: dict[str, Any]):
        import envs

        return envs.make(env_id, **config)

    def missing_envs(self, env_ids: list[str]) -> dict[str, str]:
        """Env ids this worker cannot make, with why (not registered here, simulator missing)."""
        import envs

        missing = {}
        for env_id in env_ids:
            try:
                reason = envs.spec(env_id).unavailable_reason()
            except KeyError as exc:
                reason = str(exc.args[0])
            if reason:
                missing[env_id] = reason
        return missing

    def prepare(self, task: EpisodeTask) -> str | None:
        """Create the env `task` needs ahead of its episode and warm it up; returns why not (it is retried then).

        The warm-up (one reset, the policy's imports) is what makes a fresh env's first episode slower
        than the rest; done here, before the run's first episode, every worker starts at full speed.
        """
        try:
            self._enter("make")
            env = self.envs.get(task.env, video_config(task) if task.video else task.env_config)
            if policy_kind(task.policy_kind).runs_in_worker:
                self._policy(task, env, None)
            self._enter("reset")
            env.reset(seed=task.seed)
            return None
        except Exception as exc:  # the episode itself will hit this again and record it properly
            return _describe(exc)
        finally:
            self._phase = None

    @ray.method(concurrency_group="watch")
    def cpu_seconds(self) -> float:
        """CPU time of this worker's process so far (every thread: simulator, renderer, Ray)."""
        return time.process_time()

    @ray.method(concurrency_group="watch")
    def heartbeat(self) -> dict[str, Any]:
        """The current phase ("make", "reset", "step", "policy" or None), how long it has lasted and
        the key of the episode it belongs to (`doing`)."""
        busy = time.monotonic() - self._since if self._phase else 0.0
        job = self.current
        return {"phase": self._phase, "busy_s": busy, "doing": job.task.key if job is not None else None,
                "worker": self.name}

    def run_job(self, job: EvalJob) -> EpisodeOutcome:
        """Run `job.task` from env.reset(seed) to termination/truncation and say how it went.

        `job.server` is the PolicyServer of a served policy (handed with each episode rather than to
        the constructor, so a restarted worker needs nothing that may have left the object store).
        """
        try:
            return self._run(job.task, job.server, time.perf_counter())
        finally:
            self._phase = None

    def _run(self, task: EpisodeTask, server, start: float) -> EpisodeOutcome:
        config = video_config(task) if task.video else task.env_config
        try:
            self._enter("make")
            env = self.envs.get(task.env, config)
            actor = self._policy(task, env, server)
        except Exception as exc:  # env creation failing is a simulator failure: retry elsewhere/later
            return self._outcome(SIM_ERROR, None, 0.0, 0, start, f"env creation: {_describe(exc)}", retryable=True)
        start = time.perf_counter()  # an episode's wall time is its own, not its env's creation
        episode_return, length, frames = 0.0, 0, []
        try:
            self._enter("reset")
            obs, info = env.reset(seed=task.seed)
            self._begin(actor, task.seed)
            success, done = bool(info["success"]), False
            while not done:
                if task.video:
                    frames.append(tile_cameras(obs["images"]))
                action = self._act(actor, obs, env)
                self._enter("step")
                obs, reward, terminated, truncated, info = env.step(action)
                episode_return += float(reward)
                length += 1
                success = success or bool(info["success"])
                done = terminated or truncated
            if task.video:
                frames.append(tile_cameras(obs["images"]))
        except PolicyFailure as exc:
            return self._outcome(POLICY_ERROR, False, episode_return, length, start, str(exc))
        except PolicyServerLost as exc:  # the env is fine (keep it); the episode runs again on a new server
            return self._outcome(SERVER_ERROR, None, episode_return, length, start,
                                 f"policy server lost at step {length}: {exc}", retryable=True)
        except Exception as exc:  # the simulator raised mid-episode: its state is suspect, drop the env
            self.envs.drop(task.env, config)
            return self._outcome(SIM_ERROR, None, episode_return, length, start,
                                 f"{self._phase}: {_describe(exc)}", retryable=True)
        finally:
            _end_quietly(actor)
        video = encode_mp4(frames, env.metadata.get("render_fps", 20)) if frames else None
        return self._outcome(OK, success, episode_return, length, start, None, video=video)

    def _begin(self, actor, seed: int) -> None:
        self._enter("policy")
        try:
            actor.begin(seed)
        except PolicyServerLost:
            raise
        except Exception as exc:
            if not isinstance(actor, ServedPolicyClient):
                raise  # an expert's reset reads the simulator: a simulator failure
            raise PolicyFailure(f"policy reset raised {_describe(exc)}") from None

    def _act(self, actor, obs, env) -> np.ndarray:
        self._enter("policy")
        try:
            action = actor.act(obs)
        except PolicyServerLost:
            raise  # the policy server died: a farm failure, not the policy's, so it is retried
        except Exception as exc:
            raise PolicyFailure(f"policy raised {_describe(exc)}") from None
        try:
            return env.unwrapped.validate_action(action)
        except ValueError as exc:
            raise PolicyFailure(f"policy action rejected: {exc}") from None

    def _policy(self, task: EpisodeTask, env, server):
        kind = policy_kind(task.policy_kind)
        if kind.runs_in_worker:
            return kind.episode_policy(env, task.env)
        looks = task.env_config.get("render_images") and task.env_config.get("cameras")
        return ServedPolicyClient(server, self.slot, env, task.env, cameras=looks or ())

    def _enter(self, phase: str) -> None:
        self._phase, self._since = phase, time.monotonic()

    def _outcome(self, status, success, episode_return, length, start, error, retryable=False, video=None):
        return EpisodeOutcome(status=status, success=success, episode_return=episode_return, length=length,
                              wall_time_s=time.perf_counter() - start, worker=self.name, error=error,
                              retryable=retryable, video_mp4=video)


def video_config(task: EpisodeTask) -> dict[str, Any]:
    """The env config of a recorded episode: as asked, but rendering every camera of the embodiment.

    The video shows all views side by side (tile_cameras); a policy still reads only the cameras it
    was trained with (hpt picks them by name), so the extra views change nothing it sees.
    """
    import envs

    config = dict(task.env_config)
    config["render_images"] = True
    config["cameras"] = list(envs.spec(task.env).embodiment.cameras)
    return config


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"[:500]


def _end_quietly(actor) -> None:
    try:
        actor.end()
    except Exception:  # ending is bookkeeping for batching; a failure here must not mask the outcome
        pass
