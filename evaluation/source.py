"""EvalSource: an evaluation as the farm's pool sees it (a cluster.pool.JobSource).

It hands out the plan's episodes, preferring the env a worker already has loaded, lets short episodes
of policies that run in the worker share a call, and holds back the episodes of a policy whose
server is being replaced. Outcomes come back here: a finished episode is recorded; a simulator or
policy-server failure re-runs the episode with the same seed, at most `--retries` times, then records
it as a farm error (never as a failure of the policy). A worker that died takes its calls with it
(the pool says which episode was running, if known): that episode is charged a retry, its batch-mates
re-run alone, uncharged, and calls that were only queued behind it run again as if new.
"""
from __future__ import annotations

from collections import deque

from cluster.pool import Done, JobSource, Lost
from evaluation.policies import policy_kind
from evaluation.recorder import RecordWriter
from evaluation.records import SERVER_ERROR, SIM_ERROR
from evaluation.servers import PolicyServers
from evaluation.tasks import EpisodeTask, EvalJob
from evaluation.watchdog import death_reason


class EvalSource(JobSource):
    """The episodes still to run (`queue`, front first), their policy servers and where records go."""

    def __init__(self, queue: deque[EpisodeTask], servers: PolicyServers, records: RecordWriter, retries: int):
        self.queue, self.servers, self.records, self.retries = queue, servers, records, retries
        self.last_env: dict[int, str] = {}  # slot -> the env its worker ran last (has loaded)

    # ---- handing out ---------------------------------------------------------------------------
    def next_job(self, slot: int, like: EvalJob | None = None) -> EvalJob | None:
        task = take(self.queue, self.last_env.get(slot), self.servers.down()) if like is None \
            else take_mate(self.queue, like.task)
        if task is None:
            return None
        self.last_env[slot] = task.env
        return self._job(task)

    def jobs_left(self) -> int:
        return len(self.queue)

    def batch_key(self, job: EvalJob) -> str | None:
        """Episodes of one env share calls (sized from its measured episodes) when they may batch."""
        return job.task.env if batchable(job.task) else None

    def _job(self, task: EpisodeTask) -> EvalJob:
        server, generation = self.servers.handle(task.policy)
        return EvalJob(task, server, generation)

    # ---- results -------------------------------------------------------------------------------
    def on_result(self, done: Done) -> None:
        job, outcome = done.job, done.value
        job.returned = True
        if outcome.status == SERVER_ERROR:
            dead = self.servers.lost(job.task.policy, job.generation)
            self._again(job.task, f"{dead}; {outcome.error}", outcome.worker, SERVER_ERROR)
        elif outcome.retryable:
            self._again(job.task, outcome.error or "simulator error", outcome.worker)
        else:
            self.records.episode(job.task, outcome)

    def on_retry(self, lost: Lost) -> EvalJob | None:
        """The worker died with `lost.job` in one of its calls: the job to re-run next (alone), or None
        (given up and recorded, or back in the queue)."""
        task, culprit, reason = lost.job.task, lost.culprit, death_reason(lost.reason)
        if not lost.running:  # only queued behind the call that died: it never started
            self.queue.appendleft(task)
            return None
        if lost.charged:
            again = self._retry_or_give_up(task, reason, lost.worker, SIM_ERROR)
            return self._job(again) if again else None
        if culprit is not None and culprit.returned:
            # Killed for a step that ran over the timeout and then finished: not this episode's fault.
            note = f"re-run: {reason} (seed {culprit.task.seed}, already finished)"
        else:
            note = (f"re-run alone: {reason} in a call of {lost.call_size} episodes with this one"
                    f"{'' if culprit is None else f' (seed {culprit.task.seed} was running)'}")
        return self._job(task.retried(note, charged=False))

    def after_results(self) -> None:
        self.records.flush()  # after the workers got their next calls: none waits for the disk

    def waiting(self) -> list:
        return list(self.servers.restarting)  # replacement policy servers still loading

    def on_ready(self, ref) -> None:
        self.servers.restarted(ref)

    def _again(self, task: EpisodeTask, reason: str, worker: str, status: str = SIM_ERROR) -> None:
        again = self._retry_or_give_up(task, reason, worker, status)
        if again is not None:
            self.queue.appendleft(again)

    def _retry_or_give_up(self, task: EpisodeTask, reason: str, worker: str, status: str) -> EpisodeTask | None:
        """`task` charged one more retry, or None once `--retries` are spent (then recorded as `status`)."""
        if task.retries < self.retries:
            return task.retried(reason)
        self.records.gave_up(task, reason, worker, status)
        return None


def batchable(task: EpisodeTask) -> bool:
    """Whether `task` may share a call: a short episode of a policy that runs in the worker."""
    return policy_kind(task.policy_kind).runs_in_worker and not task.solo


def take(queue: deque[EpisodeTask], env: str | None, waiting: set[str] = frozenset()) -> EpisodeTask | None:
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


def take_mate(queue: deque[EpisodeTask], first: EpisodeTask) -> EpisodeTask | None:
    """The next episode that may share `first`'s call: the same env and config, and batchable."""
    for i, task in enumerate(queue):
        if task.env == first.env and task.env_config == first.env_config and batchable(task):
            del queue[i]
            return task
    return None
