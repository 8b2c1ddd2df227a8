"""RecordWriter: finished episodes -> EpisodeRecords in the results store, a group per fsync.

Records collected in one round of results are stored together (one fsync) once the workers have
their next calls, so a worker never waits for the disk; an episode counts, and shows in the
progress line, only once it is on disk.
"""
from __future__ import annotations

from pathlib import Path

from evaluation.plan import EvalPlan
from evaluation.progress import Progress
from evaluation.records import SIM_ERROR, EpisodeRecord
from evaluation.store import ResultsStore
from evaluation.tasks import EpisodeTask
from generators.dataset.atomic import write_bytes_atomic


class RecordWriter:
    """Turns episodes' outcomes into records of `plan`'s run and stores them in `store`."""

    def __init__(self, plan: EvalPlan, store: ResultsStore, progress: Progress):
        self.plan, self.store, self.progress = plan, store, progress
        self.recorded = 0
        self.pending: list[EpisodeRecord] = []  # collected, not yet on disk

    def episode(self, task: EpisodeTask, outcome) -> None:
        """An episode that ran to its end (ok, or a policy error): its record, and its video."""
        video = self._save_video(task, outcome) if outcome.video_mp4 else None
        self._add(EpisodeRecord(
            policy=task.policy, env=task.env, seed=task.seed, episode=task.episode, status=outcome.status,
            success=outcome.success, episode_return=outcome.episode_return, length=outcome.length,
            wall_time_s=outcome.wall_time_s, worker=outcome.worker, retries=task.retries,
            batch_reruns=task.batch_reruns, retry_reasons=list(task.retry_reasons), video=video, error=outcome.error,
        ))

    def gave_up(self, task: EpisodeTask, reason: str, worker: str, status: str = SIM_ERROR) -> None:
        """An episode the farm failed on every attempt, the last one (`task`) for `reason`: a farm error."""
        self._add(EpisodeRecord(
            policy=task.policy, env=task.env, seed=task.seed, episode=task.episode, status=status,
            success=None, episode_return=0.0, length=0, wall_time_s=0.0, worker=worker,
            retries=task.retries, batch_reruns=task.batch_reruns,
            retry_reasons=[*task.retry_reasons, reason],
            error=f"gave up after {task.attempts} attempts; last: {reason}",
        ))

    def flush(self) -> None:
        """Store the collected records with one fsync; they count (and show) once on disk."""
        written, self.pending = self.store.append_group(self.pending), []
        for record in written:
            self.recorded += 1
            self.progress.update(record)

    def _add(self, record: EpisodeRecord) -> None:
        record.in_sample = self.plan.in_sample_of(record.key)
        record.execution = self.plan.policy(record.policy).execution
        self.pending.append(record)  # stored by the next flush, with the others of its round

    def _save_video(self, task: EpisodeTask, outcome) -> str:
        verdict = "success" if outcome.success else "failure"
        rel = (Path("videos") / task.policy / task.env.replace("/", "__")
               / f"ep{task.episode:04d}-seed{task.seed}-{verdict}.mp4")
        path = Path(self.plan.config.out) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, outcome.video_mp4)
        return str(rel)
