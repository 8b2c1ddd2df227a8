"""EpisodeTask: one (policy, env, seed) to run, as the scheduler hands it to a simulator worker."""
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
    retries: int = 0
    retry_reasons: tuple[str, ...] = ()

    @property
    def key(self) -> EpisodeKey:
        return EpisodeKey(self.policy, self.env, self.seed)

    def retried(self, reason: str) -> "EpisodeTask":
        return replace(self, retries=self.retries + 1, retry_reasons=self.retry_reasons + (reason,))
