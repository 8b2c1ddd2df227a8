"""EpisodeRecord: what one finished evaluation episode leaves in the results store."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

OK = "ok"
POLICY_ERROR = "policy_error"  # NaN / mis-shaped action: the policy's fault, counted as a failure
SIM_ERROR = "sim_error"  # crash, hang or exception of the simulator after every retry: not the policy's fault
SERVER_ERROR = "server_error"  # the checkpoint's policy server died on every attempt: not the policy's fault
STATUSES = (OK, POLICY_ERROR, SIM_ERROR, SERVER_ERROR)
FARM_ERRORS = (SIM_ERROR, SERVER_ERROR)  # failures of the farm, not evidence about the policy


@dataclass(frozen=True)
class EpisodeKey:
    """Identity of one episode: the store holds at most one record per key."""

    policy: str
    env: str
    seed: int

    def __str__(self) -> str:
        return f"{self.policy} on {self.env} seed {self.seed}"


@dataclass
class EpisodeRecord:
    """One finished episode. `success` is None for simulator and server errors (not policy outcomes)."""

    policy: str
    env: str
    seed: int
    episode: int  # index within the (policy, env) run: seed = base_seed + episode
    status: str
    success: bool | None
    episode_return: float
    length: int
    wall_time_s: float
    worker: str
    retries: int = 0  # re-runs counted against --retries (the simulator or policy server failed it)
    retry_reasons: list[str] = field(default_factory=list)  # every re-run's reason, those below too
    video: str | None = None
    error: str | None = None
    finished_at: float = field(default_factory=time.time)
    # Re-runs alone, not counted in `retries`: a worker died in a call this episode shared with others,
    # and which of them caused it is not known.
    batch_reruns: int = 0
    # How a checkpoint executed its action chunks (hpt.config.Execution's label: `replan:K` re-plans
    # every K steps, `ensemble` averages overlapping chunks); None for expert and random policies.
    execution: str | None = None
    # True: the seed is one of the checkpoint's training seeds (`farm eval --allow-train-seeds`), so the
    # episode starts where one of its demonstrations did; False: held out (expert, random, or checked);
    # None: not known (a checkpoint that records no training datasets, or a record older than the check).
    in_sample: bool | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"episode record status {self.status!r} is not one of {STATUSES}")

    @property
    def key(self) -> EpisodeKey:
        return EpisodeKey(self.policy, self.env, int(self.seed))

    @property
    def counts_for_policy(self) -> bool:
        """Whether this episode is evidence about the policy (simulator and policy-server errors are not)."""
        return self.status not in FARM_ERRORS

    def to_json(self) -> dict[str, Any]:
        # Shallow: every field is a plain value but retry_reasons (dataclasses.asdict deep-copies all,
        # a measurable part of the driver's time per episode).
        row = {name: getattr(self, name) for name in _FIELD_NAMES}
        row["retry_reasons"] = list(self.retry_reasons)
        return row

    @classmethod
    def from_json(cls, row: dict[str, Any]) -> "EpisodeRecord":
        return cls(**{k: v for k, v in row.items() if k in _FIELD_NAMES})


_FIELD_NAMES = tuple(f.name for f in dataclasses.fields(EpisodeRecord))
