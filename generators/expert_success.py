"""Expert success rates: each env's expert, state-only, on seeds B..B+N-1, across Ray workers.

B defaults to the evaluation range (envs.seeds.EVALUATION_SEED_BASE): the experts were written and
tuned on seeds 0-49, so a rate measured there is in-sample for them. `measure_experts` returns
{env id: {"episodes", "success", "mean_steps", "s_per_episode", "base_seed"}}, the JSON that
`farm experts --json` writes and docs/expert-success.md is rendered from (files without
"base_seed" were measured from seed 0).
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from envs.seeds import EVALUATION_SEED_BASE, range_of
from generators.worker import EpisodeJob, EpisodeSource, JobOutcome

TUNING_DIR = "tuning-range"  # under the docs source: measurements on the seeds the experts were tuned on
TUNING_SEEDS = "0-49"

# Success targets: >= 90% on Meta-World and ManiSkill, >= 80% on robosuite's pick tasks and PyBullet.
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
    base_seed: int = EVALUATION_SEED_BASE

    def add(self, outcome: JobOutcome) -> None:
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
            "base_seed": self.base_seed,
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


class ExpertTrials(EpisodeSource):
    """The pool's source: every env x seeds base_seed..base_seed+N-1, env-major so each worker keeps reusing
    one simulator."""

    def __init__(self, configs: dict[str, dict[str, Any]], seeds: int, progress=None,
                 base_seed: int = EVALUATION_SEED_BASE):
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        if base_seed < 0:
            raise ValueError(f"--seed must be >= 0, got {base_seed}")
        self.tallies = {env_id: ExpertTally(base_seed=base_seed) for env_id in configs}
        self._jobs: Iterator[EpisodeJob] = (
            EpisodeJob(env_id, config, base_seed + k, record=False)
            for env_id, config in configs.items() for k in range(seeds)
        )
        self._progress = progress

    def next_job(self, slot: int, like: Any = None) -> EpisodeJob | None:
        return next(self._jobs, None)

    def on_outcome(self, outcome: JobOutcome) -> None:
        tally = self.tallies[outcome.job.env_id]
        tally.add(outcome)
        if self._progress is not None:
            self._progress.update(1)
            self._progress.set_postfix_str(f"{outcome.job.env_id} {tally.success}/{tally.episodes}")


def measure_experts(
    patterns: list[str], seeds: int, *, base_seed: int = EVALUATION_SEED_BASE, workers: int = 2,
    address: str | None = None, progress: bool = True
) -> dict[str, dict[str, Any]]:
    """Success of each matching env's expert on seeds base_seed..base_seed+seeds-1 (see the module
    docstring)."""
    from tqdm import tqdm

    import cluster
    from generators.worker import generation_pool

    configs = trial_configs(patterns)
    bar = tqdm(total=len(configs) * seeds, desc="experts", unit="ep", file=sys.stderr, disable=not progress,
               mininterval=0.5 if sys.stderr.isatty() else 10.0)
    trials = ExpertTrials(configs, seeds, progress=bar, base_seed=base_seed)
    with cluster.ray_session(address, workers):
        pool = generation_pool(workers, cache_size=1)
        try:
            pool.run(trials)
        finally:
            pool.close()
            bar.close()
    for env_id, tally in trials.tallies.items():
        if tally.errors:
            print(f"{env_id}: {len(tally.errors)}+ episodes raised, e.g. {tally.errors[0]}", file=sys.stderr)
    return {env_id: t.to_json() for env_id, t in trials.tallies.items()}


def target_for(env_id: str) -> float | None:
    """The success target for `env_id`, if it has one."""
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
    """(Re)write `out` (docs/expert-success.md) from every `source_dir/*.json` (one section per file)
    and, beside each family, its tuning-range measurement `source_dir/tuning-range/<family>.json`."""
    source_dir = Path(source_dir)
    measured, tuning = _read_results(source_dir), _read_results(source_dir / TUNING_DIR)
    sections = [
        "# Expert success rates",
        "",
        "Each env's scripted expert, state-only, on seeds B..B+N-1 (`farm experts --env ID --seeds N`; B is "
        f"`--seed`, by default {EVALUATION_SEED_BASE}, the evaluation range of envs.seeds).",
        f"The experts were written and tuned on seeds {TUNING_SEEDS}: their rates there are in-sample. "
        f"Where they were measured, they follow each family, labelled \"tuning range\" "
        f"(docs/expert-success/{TUNING_DIR}/).",
        "Regenerate this page with `farm experts --render-docs` after updating docs/expert-success/*.json.",
        "s/episode is the wall time of one episode inside a worker, on the machine that measured it.",
        "What each expert version changed, and what it measured then: [expert-history.md](expert-history.md).",
        "",
    ]
    if not measured:
        sections += [f"No held-out measurements yet: write them with `farm experts --env 'FAMILY/*' --json "
                     f"{source_dir}/FAMILY.json`.", ""]
    for family in sorted(set(measured) | set(tuning)):
        for results, title in ((measured.get(family), family),
                               (tuning.get(family), f"{family}, tuning range (seeds {TUNING_SEEDS})")):
            if results:
                k, n = _totals(results)
                sections += [f"## {title}", "", f"{len(results)} envs, {k}/{n} episodes succeeded "
                             f"({100.0 * k / max(n, 1):.1f}%), {seeds_label(results)}.", "",
                             markdown_table(results), ""]
    for group, what in ((measured, ""), (tuning, " in the tuning range")):
        if group:
            merged = {env: r for results in group.values() for env, r in results.items()}
            k, n = _totals(merged)
            share = f"{100.0 * k / max(n, 1):.1f}%"
            sections += [f"Overall{what}: {k}/{n} episodes ({share}), {seeds_label(merged)}.", ""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(sections))
    return out


def _read_results(directory: Path) -> dict[str, dict[str, Any]]:
    """{file stem: results} of every `directory/*.json`, each checked."""
    found = {}
    for path in sorted(directory.glob("*.json")):
        try:
            results = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); re-run `farm experts --json {path}`") from None
        _check_results(path, results)
        found[path.stem] = results
    return found


def _totals(results: dict[str, dict[str, Any]]) -> tuple[int, int]:
    return sum(r["success"] for r in results.values()), sum(r["episodes"] for r in results.values())


def seeds_label(results: dict[str, dict[str, Any]]) -> str:
    """Which seeds `results` were measured on, e.g. `seeds 1000000-1000049 (evaluation range)`."""
    spans = sorted({(r.get("base_seed", 0), r["episodes"]) for r in results.values()})
    if not spans:
        return "no seeds"
    ranges = sorted({range_of(base) for base, _ in spans})
    return (", ".join(f"seeds {b}-{b + n - 1}" for b, n in spans[:3]) + (", ..." if len(spans) > 3 else "")
            + f" ({' and '.join(ranges)} range)")


def _check_results(path: Path, results: Any) -> None:
    keys = {"episodes", "success", "mean_steps", "s_per_episode"}
    if not isinstance(results, dict):
        raise ValueError(f"{path}: expected {{env id: {{{', '.join(sorted(keys))}}}}}")
    for env_id, r in results.items():
        missing = keys - set(r) if isinstance(r, dict) else keys
        if missing:
            raise ValueError(f"{path}: {env_id} lacks {sorted(missing)}; re-run `farm experts --json {path}`")
