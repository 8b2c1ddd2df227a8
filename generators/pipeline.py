"""`farm generate` as a library call: plans -> workers -> episodes as they finish -> sharded datasets.

    plans = recipe.plan_envs(["metaworld/sawyer/reach-v3"], GenerationSettings(episodes=10))
    summary = generate(plans, out="out/reach", workers=2)

One `EnvGeneration` per env owns that env's DatasetWriter and decides which attempt (seed) runs
next; `MixtureSource` hands the worker pool (cluster.pool) work from the first env that still needs
some, so envs overlap at their boundaries instead of idling the workers. Results are committed in attempt order,
so the dataset depends only on the seeds: a resumed, re-run or differently-parallel run gives the
same arrays. Ctrl-C flushes what was committed; the same command then continues from there.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from generators.dataset import RESERVE_BYTES, DatasetError, DatasetWriter, check_free_space, free_bytes
from generators.dataset.lock import lock_outputs
from generators.env_args import robomimic_env_args
from generators.recipe import EnvPlan
from generators.worker import EpisodeJob, EpisodeSource, JobOutcome

SHARD_BYTES = 256 * 2**20  # aim for shard files of about this size (uncompressed)
MAX_EPISODES_PER_SHARD = 100
ERRORS_BEFORE_ABORT = 3  # an env whose first episodes all raise is broken, not unlucky


class GenerationError(RuntimeError):
    """An env cannot produce episodes (its expert or simulator raises every time)."""


def episode_bytes_estimate(plan: EnvPlan, max_steps: int) -> int:
    """About the most one episode of `plan` takes before compression: its frames and 64 floats a step."""
    frame = plan.config["image_size"] ** 2 * 3 * len(plan.cameras)
    return max(1, frame * max_steps + 64 * max_steps * 4)


def episodes_per_shard(plan: EnvPlan, max_steps: int) -> int:
    """Shard size in episodes, so that image shards stay near SHARD_BYTES (before compression)."""
    return max(1, min(MAX_EPISODES_PER_SHARD, SHARD_BYTES // episode_bytes_estimate(plan, max_steps)))


def _max_steps(plan: EnvPlan) -> int:
    import envs

    return plan.config["max_episode_steps"] or envs.spec(plan.env_id).task.max_episode_steps


class EnvGeneration:
    """One env's attempts: which seed runs next, what is in flight, what the writer has committed."""

    def __init__(self, plan: EnvPlan, out: Path, progress_position: int = 0, progress: bool = True):
        import envs

        spec = envs.spec(plan.env_id)
        self.plan = plan
        self.directory = out / spec.dirname
        max_steps = _max_steps(plan)
        self.writer = DatasetWriter(
            self.directory,
            env_id=plan.env_id,
            env_config=plan.config,
            embodiment=spec.embodiment.to_json(),
            instruction=spec.task.instruction,
            cameras=plan.cameras,
            generator=plan.expert,
            base_seed=plan.seed,
            target_episodes=plan.episodes,
            max_attempts=plan.max_attempts,
            keep_failed=plan.keep_failed,
            episodes_per_shard=episodes_per_shard(plan, max_steps),
            env_args=robomimic_env_args(plan.env_id, plan.config, plan.cameras),
        )
        self._next = self.writer.next_attempt
        self._in_flight: set[int] = set()
        self._kept_waiting: set[int] = set()  # received, to be kept, not yet committed
        self.errors: list[str] = []
        self.reruns = 0
        self._started = time.perf_counter()
        self._attempted_at_start = self.writer.attempted
        self.progress = _progress_bar(plan, self.writer, progress_position, progress)
        self._finished: dict[str, Any] | None = None  # the final manifest, once finish() ran
        self.show_log = progress and self.progress is None

    @property
    def done(self) -> bool:
        return self.writer.done

    def wants_more(self) -> bool:
        """True while the kept + expected episodes fall short of the target and attempts remain."""
        w = self.writer
        if w.done or self._next >= self.plan.max_attempts:
            return False
        self._kept_waiting = {i for i in self._kept_waiting if i >= w.next_attempt}  # drop the committed
        return w.kept + len(self._kept_waiting) + len(self._in_flight) < self.plan.episodes

    def jobs_left(self) -> int:
        """About how many more attempts this env will start: its shortfall over its success rate so far."""
        if not self.wants_more():
            return 0
        w = self.writer
        short = self.plan.episodes - w.kept - len(self._kept_waiting) - len(self._in_flight)
        ok = (w.kept + 1) / (w.attempted + 1)
        return min(self.plan.max_attempts - self._next, math.ceil(short / ok))

    def next_job(self) -> EpisodeJob:
        if self._next == self._attempted_at_start:
            self._started = time.perf_counter()  # rates count from the first episode, not from Ray start-up
        index = self._next
        self._next += 1
        self._in_flight.add(index)
        p = self.plan
        return EpisodeJob(p.env_id, p.config, self.writer.seed_of(index), p.action_noise, True, (p.env_id, index))

    def commit(self, outcome: JobOutcome) -> None:
        """Hand one finished attempt to the writer (which commits in attempt order)."""
        index = outcome.job.tag[1]
        self._in_flight.discard(index)
        if outcome.failed_with_error:
            self._note_error(outcome)
        if self.writer.done:
            return  # an attempt started speculatively before the target was met
        keep = outcome.episode is not None and (outcome.result.success or self.plan.keep_failed)
        if keep:
            self._kept_waiting.add(index)
        self.writer.add(index, outcome.episode if keep else None)
        self._show()
        if self.writer.done:
            # Finished now, not when the last env is: its stats.json and final status are written
            # while the workers go on with the next env, and a later Ctrl-C leaves it complete.
            self.finish()

    def note_rerun(self) -> None:
        self.reruns += 1
        if self._finished is None:  # (a late, speculative attempt of a finished env is not its dataset's)
            self.writer.manifest["worker_reruns"] = self.writer.manifest.get("worker_reruns", 0) + 1

    def _note_error(self, outcome: JobOutcome) -> None:
        self.errors.append(f"seed {outcome.job.seed}: {outcome.result.reason}")
        if len(self.errors) >= ERRORS_BEFORE_ABORT and self.writer.kept == 0:
            detail = outcome.expert.get("traceback", "")
            raise GenerationError(
                f"{self.plan.env_id}: its first {len(self.errors)} episodes raised, e.g. {self.errors[0]}\n{detail}"
            )

    def status_line(self, eta: bool = True) -> str:
        """`kept k/n, k of a attempted (s% ok), r ep/s, ETA t s`."""
        w = self.writer
        elapsed = max(time.perf_counter() - self._started, 1e-9)
        attempts_rate = (w.attempted - self._attempted_at_start) / elapsed
        ok = w.kept / max(w.attempted, 1)
        line = f"kept {w.kept}/{self.plan.episodes}, {w.kept} of {w.attempted} attempted ({100 * ok:.0f}% ok), " \
               f"{attempts_rate:.2f} ep/s"
        if eta and attempts_rate > 0 and ok > 0:
            line += f", ETA {(self.plan.episodes - w.kept) / (attempts_rate * ok):.0f} s"
        return line

    def _show(self) -> None:
        w, bar = self.writer, self.progress
        if bar is None:
            return
        bar.set_postfix_str(self.status_line(eta=False).split(", ", 1)[1], refresh=False)  # tqdm shows kept + ETA
        bar.update(w.kept - bar.n)  # update() honours mininterval

    def finish(self) -> dict[str, Any]:
        """Flush, write stats.json and the final status (once: again, the same manifest)."""
        if self._finished is None:
            self._finished = self.writer.finish()
            self._show()
            if self.progress is not None:
                self.progress.refresh()
                self.progress.close()
        return self._finished


def _progress_bar(plan: EnvPlan, writer: DatasetWriter, position: int, enabled: bool):
    from tqdm import tqdm

    if not enabled or not sys.stderr.isatty():
        return None  # a log file gets LogProgress's plain lines instead of cursor-moving bars
    return tqdm(total=plan.episodes, initial=writer.kept, desc=plan.env_id, unit="ep", position=position,
                file=sys.stderr, leave=True, dynamic_ncols=True, mininterval=0.5)


class LogProgress:
    """Progress for logs (stderr not a terminal): one line per unfinished env every `interval` s."""

    def __init__(self, interval: float = 10.0):
        self.interval = interval
        self._last = time.perf_counter()

    def __call__(self, generations: list[EnvGeneration]) -> None:
        now = time.perf_counter()
        if now - self._last < self.interval:
            return
        self._last = now
        for g in generations:
            if not g.done:
                print(f"{g.plan.env_id}: {g.status_line()}", file=sys.stderr, flush=True)


class MixtureSource(EpisodeSource):
    """The pool's source over several envs: work from the first env (in plan order) that still needs some."""

    def __init__(self, generations: list[EnvGeneration], on_commit: Callable[[EnvGeneration], None] | None = None,
                 log_progress: LogProgress | None = None):
        self.generations = {g.plan.env_id: g for g in generations}
        self._on_commit = on_commit
        self._log = log_progress

    def next_job(self, slot: int, like: Any = None) -> EpisodeJob | None:
        for g in self.generations.values():
            if g.wants_more():
                return g.next_job()
        return None

    def jobs_left(self) -> int:
        """About how many more jobs `next_job` will hand out (the pool sizes batches with it)."""
        return sum(g.jobs_left() for g in self.generations.values())

    def on_outcome(self, outcome: JobOutcome) -> None:
        g = self.generations[outcome.job.env_id]
        g.commit(outcome)
        if self._log is not None:
            self._log(list(self.generations.values()))
        if self._on_commit is not None:
            self._on_commit(g)

    def on_retry(self, lost):
        self.generations[lost.job.env_id].note_rerun()
        return lost.job


@dataclass
class GenerationSummary:
    """What `generate` produced: per env the final manifest, plus the worker pool's facts."""

    manifests: dict[str, dict[str, Any]]
    worker_deaths: int
    reruns: int
    seconds: float
    episodes_run: int = 0  # episodes the workers completed (kept or not)
    calls: int = 0  # worker calls they took (episodes_run / calls = the mean batch)
    episode_cpu_s: float = 0.0  # CPU seconds the workers spent inside those episodes
    # Per env, "seed S: reason" of each attempt that raised or kept crashing its worker (counted as failed)
    errors: dict[str, list[str]] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return all(m["status"] == "complete" for m in self.manifests.values())


def generate(
    plans: list[EnvPlan],
    out: str | Path,
    *,
    workers: int = 2,
    address: str | None = None,
    progress: bool = True,
    in_flight_per_worker: int = 2,
    batch_size: int | None = None,
    on_commit: Callable[[EnvGeneration], None] | None = None,
    on_pool: Callable[[Any], None] | None = None,
    pool=None,
) -> GenerationSummary:
    """Generate every plan's dataset under `out` (see the module docstring).

    `on_commit(generation)` runs after each committed result and `on_pool(pool)` once the workers
    exist (hooks for progress reporting and for tests that interrupt or kill workers mid-run).
    `pool`: an existing generation pool to run on (generators.worker.generation_pool; kept open); by
    default one of `workers` actors is started on a local Ray (or `address`) and closed at the end.
    `batch_size`: episodes per worker call (default: sized from each env's measured episode time,
    see cluster.pool).
    """
    import envs

    start = time.perf_counter()
    out = Path(out)
    # Each dataset directory is locked before anything in it is touched (a second run into it is
    # refused here), and there must be room for an episode before Ray starts.
    with lock_outputs([out / envs.spec(p.env_id).dirname for p in plans], "farm generate"):
        _check_space_for_an_episode(plans, out)
        generations = [EnvGeneration(p, out, i, progress) for i, p in enumerate(plans)]
        for g in generations:
            if g.writer.repaired:
                print(f"{g.directory}: re-generating {', '.join(g.writer.repaired)} "
                      "(missing or sha256 mismatch)", file=sys.stderr)
        pending = [g for g in generations if not g.done]
        _warn_if_short_of_space(pending, out)
        stats = _generate_pending(generations, pending, workers, address, pool, on_pool, on_commit,
                                  in_flight_per_worker, batch_size)
        manifests = {g.plan.env_id: g.finish() for g in generations}
    return GenerationSummary(
        manifests=manifests,
        worker_deaths=stats.deaths if stats else 0,
        reruns=stats.retried if stats else 0,
        seconds=time.perf_counter() - start,
        episodes_run=stats.completed if stats else 0,
        calls=stats.calls if stats else 0,
        episode_cpu_s=stats.cpu_s if stats else 0.0,
        errors={g.plan.env_id: g.errors for g in generations if g.errors},
    )


def _generate_pending(generations, pending, workers, address, pool, on_pool, on_commit, in_flight_per_worker,
                      batch_size):
    """Run the pending envs' episodes on `pool` or a pool of `workers` of its own; on any error
    (Ctrl-C, a full disk) what was committed is flushed first."""
    import cluster
    from generators.worker import generation_pool

    if not pending:
        return None
    try:
        if pool is not None:
            return _run(pool, pending, on_pool, on_commit, in_flight_per_worker, batch_size)
        with cluster.ray_session(address, workers):
            own_pool = generation_pool(min(workers, _attempts_left(pending)), cache_size=2)
            try:
                stats = _run(own_pool, pending, on_pool, on_commit, in_flight_per_worker, batch_size)
            except BaseException:
                _flush(generations)  # first, so a second Ctrl-C cannot lose committed episodes
                own_pool.close(graceful=False)
                raise
            own_pool.close()
            return stats
    except BaseException:
        _flush(generations)
        raise


def _check_space_for_an_episode(plans: list[EnvPlan], out: Path) -> None:
    """DiskFullError now, not after Ray started, when `out` cannot take even one episode."""
    need = max(episode_bytes_estimate(p, _max_steps(p)) for p in plans) + RESERVE_BYTES if plans else 0
    check_free_space(out, need, "one episode and its shard")


def _warn_if_short_of_space(pending: list[EnvGeneration], out: Path) -> None:
    """A warning when the episodes still to write may not fit (estimated before compression)."""
    need = sum((g.plan.episodes - g.writer.kept) * episode_bytes_estimate(g.plan, _max_steps(g.plan))
               for g in pending)
    free = free_bytes(out)
    if free < need:
        print(f"warning: {out} has {free / 2**20:.1f} MB free; the episodes to write may take up to "
              f"{need / 2**20:.1f} MB before compression. If the disk fills, the run stops with everything "
              "committed kept, and the same command continues it later", file=sys.stderr)


def _flush(generations: list[EnvGeneration]) -> None:
    """Keep what was committed (the same command resumes after it) and close the progress bars."""
    for g in generations:
        try:
            g.writer.flush()
        except DatasetError as exc:  # the manifest still lists only complete shards: resume re-runs the rest
            print(exc, file=sys.stderr)
        if g.progress is not None:
            g.progress.close()


def _run(pool, pending, on_pool, on_commit, in_flight_per_worker, batch_size):
    if on_pool is not None:
        on_pool(pool)
    log = LogProgress() if any(g.show_log for g in pending) else None
    with _CtrlC() as ctrl_c:
        def committed(g: EnvGeneration) -> None:
            ctrl_c.check()
            if on_commit is not None:
                on_commit(g)

        source = MixtureSource(pending, committed, log)
        return pool.run(source, in_flight=in_flight_per_worker, batch_size=batch_size)


class _CtrlC:
    """Ctrl-C that cannot be lost: Python prints and drops a KeyboardInterrupt raised while a
    finaliser or weakref callback runs (Ray's object references have many), so the interrupt is
    also remembered and raised again after the next committed result. Main thread only."""

    def __init__(self):
        self.pressed = False
        self._previous = None

    def __enter__(self) -> "_CtrlC":
        import signal
        import threading

        if threading.current_thread() is threading.main_thread() \
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)

    def _handler(self, signum, frame):
        self.pressed = True
        raise KeyboardInterrupt

    def check(self) -> None:
        if self.pressed:
            raise KeyboardInterrupt


def _attempts_left(generations: list[EnvGeneration]) -> int:
    return max(1, sum(g.plan.max_attempts - g.writer.next_attempt for g in generations))
