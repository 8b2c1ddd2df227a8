"""EvalConfig (what `farm eval` was asked) and the plan: every (policy x env x episode), checked.

Everything that can be wrong with the request is found here, before any simulator starts: unknown
envs, unavailable simulators, missing experts, checkpoints without a stem/head for an embodiment,
state/action dimension mismatches, and evaluation seeds a checkpoint was trained on (scored on the
initial states of its own demonstrations, a success rate says nothing about held-out episodes).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

from envs.seeds import EVALUATION_SEED_BASE, VALIDATION_SEED_BASE
from evaluation.policies import PolicyRef, check_policy_fits, parse_policy
from evaluation.records import EpisodeKey
from evaluation.suites import expand_suites
from evaluation.tasks import EpisodeTask


@dataclass
class EvalConfig:
    """One evaluation run. Episode k of every (policy, env) uses seed `base_seed + k` (paired); the
    default is the evaluation range (envs.seeds), disjoint from `farm generate`'s."""

    policies: list[str]
    envs: list[str]  # ids or globs
    out: str
    episodes: int
    suites: list[str] = field(default_factory=list)
    workers: int | None = None  # None: one per CPU of the cluster
    base_seed: int = EVALUATION_SEED_BASE
    videos: int = 0  # record the first K episodes of every (policy, env)
    max_steps: int | None = None  # None: each task's own limit
    image_size: int = 128
    render_images: bool = False  # render every step even for policies that do not look (benchmarks)
    retries: int = 2  # re-runs of an episode whose simulator crashed or hung
    step_timeout_s: float = 60.0
    render_threads: int | None = None  # llvmpipe threads per worker; None: cluster.render_threads_per_worker; 0: the worker's own thread
    address: str | None = None
    env_modules: list[str] = field(default_factory=list)  # extra modules that register envs
    env_options: dict[str, Any] = field(default_factory=dict)  # envs.make overrides for every env
    batch_wait_s: float = 0.02  # longest a checkpoint's batch waits for slower envs
    execution: str | None = None  # every checkpoint's chunk execution (replan:K, chunk, ensemble); None: its own
    allow_train_seeds: bool = False  # score checkpoints on their training seeds too (records: in_sample)

    def validate(self) -> None:
        if not self.policies:
            raise ValueError("no --policy given; use expert, random, a checkpoint directory or pkg.module:factory")
        if not self.envs and not self.suites:
            raise ValueError("no --env or --suite given (farm envs lists the ids)")
        for name, value, low in (("--episodes", self.episodes, 1), ("--videos", self.videos, 0),
                                 ("--retries", self.retries, 0)):
            if not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"--max-steps must be >= 1, got {self.max_steps}")
        if self.step_timeout_s <= 0:
            raise ValueError(f"--step-timeout must be > 0 seconds, got {self.step_timeout_s}")
        if self.execution is not None:
            from hpt.config import EXECUTION_FORMS, parse_execution

            try:
                parse_execution(self.execution, horizon=1)  # the form; each checkpoint's chunks are checked on load
            except ValueError:
                raise ValueError(f"--execution {self.execution!r} is not one of {EXECUTION_FORMS}") from None

    def settings(self, policies: list[PolicyRef]) -> dict[str, Any]:
        """What the records of a run directory depend on (checked again when a run continues)."""
        return {
            "base_seed": self.base_seed,
            "max_steps": self.max_steps,
            "image_size": self.image_size,
            "render_images": self.render_images,
            "env_options": self.env_options,
            "policies": {p.name: p.identity() for p in policies},
            "policy_paths": {p.name: p.path for p in policies if p.path},
        }


@dataclass
class EvalPlan:
    config: EvalConfig
    policies: list[PolicyRef]
    env_ids: list[str]
    tasks: list[EpisodeTask]
    in_sample: frozenset[EpisodeKey] = frozenset()  # episodes on a checkpoint's own training seeds
    seeds_unknown: frozenset[str] = frozenset()  # checkpoints that record no training datasets

    def policy(self, name: str) -> PolicyRef:
        return next(p for p in self.policies if p.name == name)

    def in_sample_of(self, key: EpisodeKey) -> bool | None:
        """Whether episode `key` runs on a training seed of its policy (None: the checkpoint's training
        seeds are unknown)."""
        if key.policy in self.seeds_unknown:
            return None
        return key in self.in_sample


def build_plan(config: EvalConfig) -> EvalPlan:
    """Resolve policies and envs, check every pairing, and list the episodes (env-major order)."""
    import importlib

    import envs

    config.validate()
    for module in config.env_modules:
        importlib.import_module(module)
    policies = _unique([parse_policy(p, config.execution) for p in config.policies])
    env_ids = envs.match(list(config.envs) + expand_suites(config.suites))
    specs = [envs.spec(e) for e in env_ids]
    for env_spec in specs:
        reason = env_spec.unavailable_reason()
        if reason:
            raise envs.SimulatorUnavailable(reason)
        for policy in policies:
            check_policy_fits(policy, env_spec)
            envs.resolve_config(env_spec, env_config(config, policy, env_spec))  # bad options fail here
    in_sample, unknown = check_training_seeds(config, policies, env_ids)
    tasks = [
        EpisodeTask(policy=p.name, policy_kind=p.kind, env=s.id, episode=k, seed=config.base_seed + k,
                    env_config=env_config(config, p, s), video=k < config.videos)
        for s in specs for p in policies for k in range(config.episodes)
    ]
    return EvalPlan(config=config, policies=policies, env_ids=env_ids, tasks=tasks, in_sample=in_sample,
                    seeds_unknown=unknown)


def check_training_seeds(config: EvalConfig, policies: list[PolicyRef],
                         env_ids: list[str]) -> tuple[frozenset[EpisodeKey], frozenset[str]]:
    """Episodes that would score a checkpoint on its own training seeds, and the checkpoints whose
    training seeds are unknown. Raises ValueError naming them unless `allow_train_seeds`."""
    from hpt.provenance import describe_seeds, training_seeds

    seeds = range(config.base_seed, config.base_seed + config.episodes)
    in_sample: set[EpisodeKey] = set()
    unknown: set[str] = set()
    clashes: list[str] = []
    for policy in policies:
        if not policy.policy_kind.has_training_seeds:
            continue
        seen = training_seeds(policy.path)
        if seen is None:
            unknown.add(policy.name)
            _note(f"checkpoint {policy.name!r}: training seeds unknown (its config.json records no training "
                  "datasets), so in-sample episodes cannot be told apart")
            continue
        for init in seen.unknown:
            _note(f"checkpoint {policy.name!r}: the training seeds of its --init checkpoint {init} are "
                  "unknown")
        for env_id in env_ids:
            overlap = seen.overlap(env_id, seeds)
            in_sample.update(EpisodeKey(policy.name, env_id, s) for s in overlap)
            if overlap:
                clashes.append(f"checkpoint {policy.name!r} was trained on {env_id} seeds "
                               f"{describe_seeds(overlap)}")
    if clashes and not config.allow_train_seeds:
        raise ValueError(
            f"{'; '.join(clashes)}, and this evaluation runs seeds {seeds.start}-{seeds.stop - 1} "
            f"(--seed {config.base_seed}, --episodes {config.episodes}): those episodes would replay the "
            f"initial states of its own demonstrations. Evaluate on held-out seeds with --seed "
            f"{EVALUATION_SEED_BASE} (the default; --seed {VALIDATION_SEED_BASE} to choose settings), or pass "
            "--allow-train-seeds to run them anyway, marked in-sample in the records and the report")
    return frozenset(in_sample), frozenset(unknown)


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def env_config(config: EvalConfig, policy: PolicyRef, env_spec) -> dict[str, Any]:
    """envs.make overrides: a policy sees the cameras and image size it reads (a checkpoint: those it was
    trained with)."""
    out: dict[str, Any] = {"image_size": config.image_size, "render_images": config.render_images,
                           "cameras": None, **config.env_options}
    if config.max_steps is not None:
        out["max_episode_steps"] = config.max_steps
    cameras, size = policy.image_config(env_spec.embodiment.domain)
    if cameras:
        out.update(render_images=True, cameras=cameras, image_size=int(size or config.image_size))
    return out


def _unique(policies: list[PolicyRef]) -> list[PolicyRef]:
    names: dict[str, PolicyRef] = {}
    for p in policies:
        if p.name in names:
            if names[p.name].path != p.path:
                raise ValueError(f"two policies are both named {p.name!r} ({names[p.name].path} and {p.path}); "
                                 "rename one checkpoint directory")
            continue
        names[p.name] = p
    return list(names.values())
