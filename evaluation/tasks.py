"""EpisodeTask: one (policy, env, seed) to run; EvalJob: the task as the pool hands it to a simulator worker."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from evaluation.records import EpisodeKey


@dataclass(frozen=True)
class EpisodeTask:
    policy: str
    policy_kind: str
    env: str
    episode: int
    seed: int
    env_config: dict[str, Any] = field(hash=False, compare=False)  # envs.make overrides
    video: bool = False
    retries: int = 0  # re-runs counted against --retries (as EpisodeRecord.retries)
    retry_reasons: tuple[str, ...] = ()  # every re-run's reason, those below too
    # Re-runs not counted against --retries: the worker died running a batch of several episodes,
    # so which of them caused it is not known. Such an episode runs alone from then on (`solo`).
    batch_reruns: int = 0

    @property
    def solo(self) -> bool:
        """Runs in a call of its own (a video's episode, or one re-run after its batch's worker died)."""
        return self.video or self.batch_reruns > 0

    @property
    def attempts(self) -> int:
        """Runs so far, this one included."""
        return 1 + self.retries + self.batch_reruns

    @property
    def key(self) -> EpisodeKey:
        return EpisodeKey(self.policy, self.env, self.seed)

    def retried(self, reason: str, charged: bool = True) -> "EpisodeTask":
        return replace(self, retries=self.retries + int(charged), batch_reruns=self.batch_reruns + int(not charged),
                       retry_reasons=self.retry_reasons + (reason,))


@dataclass(eq=False)
class EvalJob:
    """What the pool runs: one episode, with the policy server it acts through (None when its policy runs
    in the worker) and that server's generation (-1: none), so a lost server is replaced once."""

    task: EpisodeTask
    server: Any = None
    generation: int = -1
    returned: bool = False  # its result came back (set in the driver: a hang's culprit may have finished)
