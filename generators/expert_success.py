"""Expert success rates: each env's expert, state-only, on seeds 0..N-1, across Ray workers.

`measure_experts` returns {env id: {"episodes", "success", "mean_steps", "s_per_episode"}}, the
JSON that `farm experts --json` writes and docs/expert-success.md is rendered from.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from generators.actors import EpisodeJob, EpisodeOutcome

# The targets: >= 90% on Meta-World and ManiSkill, >= 80% on robosuite's pick tasks and PyBullet.
TARGETS: dict[str, float] = {
    "metaworld/*": 0.9,
    "maniskill/*": 0.9,
    "robosuite/*/Lift": 0.8,
    "robosuite/*/Stack": 0.8,
    "robosuite/*/PickPlaceCan": 0.8,
    "pybullet/*": 0.8,
}


@dataclass
class ExpertTally:
    """Running totals of one env's expert episodes."""

    episodes: int = 0
    success: int = 0
    steps: int = 0
    seconds: float = 0.0
    errors: list[str] = field(default_factory=list)

    def add(self, outcome: EpisodeOutcome) -> None:
        r = outcome.result
        self.episodes += 1
        self.success += int(r.success)
        self.steps += r.steps
        self.seconds += r.wall_time_s
        if outcome.failed_with_error and len(self.errors) < 3:
            self.errors.append(f"seed {r.seed}: {r.reason}")

    def to_json(self) -> dict[str, Any]:
        n = max(self.episodes, 1)
        return {
            "episodes": self.episodes,
            "success": self.success,
            "mean_steps": round(self.steps / n, 2),
            "s_per_episode": round(self.seconds / n, 4),
        }


def trial_configs(patterns: list[str]) -> dict[str, dict[str, Any]]:
    """State-only config of every env the patterns name; errors (before any simulator starts) for
    unknown ids, unavailable simulators and envs that no expert covers."""
    import envs
    from generators.experts.base import has_expert

    configs = {}
    for env_id in envs.match(patterns):
        spec = envs.spec(env_id)
        reason = spec.unavailable_reason()
        if reason:
            raise ImportError(reason)
        if not has_expert(env_id):
            raise KeyError(f"no scripted expert covers {env_id!r}; `farm experts` needs one (generators/experts/)")
        configs[env_id] = envs.resolve_config(spec, {"render_images": False})
    return configs


class ExpertTrials:
    """JobSource: every env x seeds 0..N-1, env-major so each worker keeps reusing one simulator."""

    def __init__(self, configs: dict[str, dict[str, Any]], seeds: int, progress=None):
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        self.tallies = {env_id: ExpertTally() for env_id in configs}
        self._jobs: Iterator[EpisodeJob] = (
            EpisodeJob(env_id, config, seed, record=False) for env_id, config in configs.items() for seed in range(seeds)
        )
        self._progress = progress

    def next_job(self) -> EpisodeJob | None:
        return next(self._jobs, None)

    def on_outcome(self, outcome: EpisodeOutcome) -> None:
        tally = self.tallies[outcome.job.env_id]
        tally.add(outcome)
        if self._progress is not None:
            self._progress.update(1)
            self._progress.set_postfix_str(f"{outcome.job.env_id} {tally.success}/{tally.episodes}")

    def on_retry(self, job: EpisodeJob, error: str) -> None:
        pass


def measure_experts(
    patterns: list[str], seeds: int, *, workers: int = 2, address: str | None = None, progress: bool = True
) -> dict[str, dict[str, Any]]:
    """Success of each matching env's expert on seeds 0..seeds-1 (see the module docstring)."""
    from tqdm import tqdm

    from generators.scheduling import WorkerPool, ray_session, run_episodes

    configs = trial_configs(patterns)
    bar = tqdm(total=len(configs) * seeds, desc="experts", unit="ep", file=sys.stderr, disable=not progress,
               mininterval=0.5 if sys.stderr.isatty() else 10.0)
    trials = ExpertTrials(configs, seeds, progress=bar)
    with ray_session(address, workers):
        pool = WorkerPool(workers, cache_size=1)
        try:
            run_episodes(pool, trials)
        finally:
            pool.close()
            bar.close()
    for env_id, tally in trials.tallies.items():
        if tally.errors:
            print(f"{env_id}: {len(tally.errors)}+ episodes raised, e.g. {tally.errors[0]}", file=sys.stderr)
    return {env_id: t.to_json() for env_id, t in trials.tallies.items()}


def target_for(env_id: str) -> float | None:
    """The issue's success target for `env_id`, if it has one."""
    import fnmatch

    hits = [t for pattern, t in TARGETS.items() if fnmatch.fnmatchcase(env_id, pattern)]
    return max(hits) if hits else None


def markdown_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown table: env, success k/n, %, mean steps, s/episode (and the target where one exists)."""
    lines = ["| env | success | % | mean steps | s/episode | target |", "|---|---:|---:|---:|---:|---|"]
    for env_id in sorted(results):
        r = results[env_id]
        pct = 100.0 * r["success"] / max(r["episodes"], 1)
        target = target_for(env_id)
        mark = "" if target is None else (f">= {target:.0%} met" if pct >= 100 * target else f">= {target:.0%} **missed**")
        lines.append(
            f"| {env_id} | {r['success']}/{r['episodes']} | {pct:.0f}% | {r['mean_steps']:.1f} "
            f"| {r['s_per_episode']:.3f} | {mark} |"
        )
    return "\n".join(lines)


def render_docs(source_dir: Path, out: Path) -> Path:
    """(Re)write `out` (docs/expert-success.md) from every `source_dir/*.json`, one section per file."""
    files = sorted(Path(source_dir).glob("*.json"))
    sections = [
        "# Expert success rates",
        "",
        "Each env's scripted expert, state-only, on seeds 0..N-1 (`farm experts --env ID --seeds N`).",
        "Regenerate this page with `farm experts --render-docs` after updating docs/expert-success/*.json.",
        "s/episode is the wall time of one episode inside a worker, on the machine that measured it.",
        "",
    ]
    if not files:
        sections.append(f"No measurements yet: write them with `farm experts ... --json {source_dir}/<family>.json`.")
    total_k = total_n = 0
    for path in files:
        try:
            results = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); re-run `farm experts --json {path}`") from None
        _check_results(path, results)
        k = sum(r["success"] for r in results.values())
        n = sum(r["episodes"] for r in results.values())
        total_k, total_n = total_k + k, total_n + n
        sections += [f"## {path.stem}", "", f"{len(results)} envs, {k}/{n} episodes succeeded "
                     f"({100.0 * k / max(n, 1):.1f}%).", "", markdown_table(results), ""]
    if files:
        sections += [f"Overall: {total_k}/{total_n} episodes ({100.0 * total_k / max(total_n, 1):.1f}%).", ""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(sections))
    return out


def _check_results(path: Path, results: Any) -> None:
    keys = {"episodes", "success", "mean_steps", "s_per_episode"}
    if not isinstance(results, dict):
        raise ValueError(f"{path}: expected {{env id: {{{', '.join(sorted(keys))}}}}}")
    for env_id, r in results.items():
        missing = keys - set(r) if isinstance(r, dict) else keys
        if missing:
            raise ValueError(f"{path}: {env_id} lacks {sorted(missing)}; re-run `farm experts --json {path}`")
