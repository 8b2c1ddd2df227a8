"""The transfer study's report: success with Wilson intervals and paired differences against
From-Scratch (evaluation.report / evaluation.stats), validation-loss curves, the pre-training scaling plot.

    <out>/report.md      tables and plots, to read or paste
    <out>/report.json    every number in them
    <out>/loss_curves.png  validation loss of the four variants per held-out task
    <out>/scaling.png    final pre-training validation loss against the number of pre-training datasets
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from evaluation.report import Comparison, RateRow, build_report
from evaluation.stats import PairedComparison
from evaluation.store import read_records
from farm.studies.transfer import SCRATCH, VARIANTS, Study

GOAL_POINTS = 0.15  # the paper's claim, "by over 20%", as the study's bar: +15 points, intervals apart


def write_report(study: Study, stage_times: dict[str, Any]):
    """Write the report files of `study` (rebuilt from its outputs every time: it costs seconds)."""
    from farm.studies.transfer import StageResult
    from evaluation.report import write_report as write_eval_report

    tasks = [p.env_id for p in study.heldout_plans]
    records = []
    for env_id in tasks:
        directory = study.eval_dir(_task(env_id))
        seeds = set(study.eval_seeds())
        records += [r for r in read_records(directory) if r.seed in seeds and r.env == env_id]
        write_eval_report(directory)  # the evaluation's own tables, errors and videos, as `farm report` writes them
    report = build_report(records)
    numbers = {
        "recipe": study.recipe.path, "quick": study.recipe.quick,
        "evaluation_seeds": [study.recipe.evaluation_seed, study.recipe.evaluation_seed + study.recipe.eval_episodes - 1],
        "success": [_row_json(r) for r in _in_table_order(report, tasks)],
        "vs_scratch": [_comparison_json(v, scope, c) for v, scope, c in against_scratch(report.comparisons)],
        "loss_curves": {env_id: {v.key: validation_curve(study.transfer_checkpoint(_task(env_id), v))
                                 for v in VARIANTS} for env_id in tasks},
        "scaling": scaling_points(study),
        "stages": stage_times,
    }
    numbers["goal"] = goal_check(report)
    paths = {"md": study.out / "report.md", "json": study.out / "report.json",
             "loss_curves": study.out / "loss_curves.png", "scaling": study.out / "scaling.png"}
    plot_loss_curves(numbers["loss_curves"], paths["loss_curves"])
    plot_scaling(numbers["scaling"], paths["scaling"])
    paths["json"].write_text(json.dumps(numbers, indent=1))
    paths["md"].write_text(render_markdown(study, numbers))
    return StageResult("report", "ran", 0.0, {k: str(p) for k, p in paths.items()})


def _in_table_order(report, tasks: list[str]) -> list[RateRow]:
    """Per task the variants in VARIANTS order, then their means over the tasks."""
    order = {v.key: i for i, v in enumerate(VARIANTS)}
    rows = sorted(report.rows, key=lambda r: (tasks.index(r.scope), order.get(r.policy, 99)))
    return rows + sorted((m for m in report.means if m.scope == "overall"), key=lambda m: order.get(m.policy, 99))


def _task(env_id: str) -> str:
    return env_id.rsplit("/", 1)[1]


def _label(key: str) -> str:
    return next((v.label for v in VARIANTS if v.key == key), key)


def _row_json(r: RateRow) -> dict[str, Any]:
    return {"variant": r.policy, "scope": r.scope, "episodes": r.episodes, "successes": r.successes,
            "rate": r.rate, "ci95": [r.ci_low, r.ci_high], "mean_length": r.mean_length,
            "sim_errors": r.sim_errors, "server_errors": r.server_errors}


def against_scratch(comparisons: list[Comparison]) -> list[tuple[str, str, PairedComparison]]:
    """(variant, scope, variant - From-Scratch) for every variant, per task and over all tasks."""
    out = []
    for c in comparisons:
        if c.b == SCRATCH.key:
            out.append((c.a, c.scope, c.result))
        elif c.a == SCRATCH.key:
            r = c.result
            out.append((c.b, c.scope, PairedComparison(
                n=r.n, a_successes=r.b_successes, b_successes=r.a_successes, only_a=r.only_b, only_b=r.only_a,
                difference=-r.difference, ci_low=-r.ci_high, ci_high=-r.ci_low, p_value=r.p_value)))
    order = {v.key: i for i, v in enumerate(VARIANTS)}
    return sorted(out, key=lambda t: (t[1] == "all envs", t[1], order.get(t[0], 99)))


def _comparison_json(variant: str, scope: str, r: PairedComparison) -> dict[str, Any]:
    return {"variant": variant, "scope": scope, "pairs": r.n, "difference": r.difference,
            "ci95": [r.ci_low, r.ci_high], "mcnemar_p": r.p_value, "only_variant": r.only_a, "only_scratch": r.only_b}


def goal_check(report) -> dict[str, Any]:
    """Does each pre-trained variant beat From-Scratch and No-Trunk by >= 15 points, intervals apart
    (means over the tasks, Wilson intervals on the pooled episodes)?"""
    overall = {m.policy: m for m in report.means if m.scope == "overall"}
    out = {}
    for v in VARIANTS:
        if not v.uses_pretrained or v.key not in overall:
            continue
        mine = overall[v.key]
        verdicts = {}
        for other in (SCRATCH.key, "no-trunk"):
            if other in overall:
                o = overall[other]
                verdicts[other] = bool(mine.rate - o.rate >= GOAL_POINTS and mine.ci_low > o.ci_high)
        out[v.key] = {"met": bool(verdicts) and all(verdicts.values()), "against": verdicts}
    return out


def validation_curve(checkpoint: Path) -> list[list[float]]:
    """[[step, mean validation loss over the run's datasets], ...] from the checkpoint's metrics.jsonl."""
    from hpt.train import METRICS

    path = checkpoint / METRICS
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [[r["step"], sum(r["val"].values()) / len(r["val"])] for r in rows if r.get("val")]


def _final_val(checkpoint: Path) -> dict[str, float]:
    from hpt.train import METRICS

    path = checkpoint / METRICS
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    return next((r["val"] for r in reversed(rows) if r.get("val")), {})


def scaling_points(study: Study) -> list[dict[str, Any]]:
    """Per pre-training run: datasets, trajectories, final validation loss (own datasets, and the
    datasets every run shares: the first k of the smallest run, the same held-out episodes in each)."""
    from generators.dataset import read_manifest

    counts = study.scaling_counts
    common = {p.env_id for p in study.pretrain_plans[:counts[0]]}
    points = []
    for k in counts:
        val = _final_val(study.pretrain_checkpoint(k))
        trajectories = sum(read_manifest(d)["counts"]["kept"] for d in study.pretrain_dirs[:k])
        shared = [v for e, v in val.items() if e in common]
        points.append({"datasets": k, "trajectories": trajectories,
                       "embodiments": len({p.env_id.rsplit("/", 1)[0] for p in study.pretrain_plans[:k]}),
                       "val_loss": sum(val.values()) / len(val) if val else None,
                       "val_loss_shared": sum(shared) / len(shared) if shared else None,
                       "shared_datasets": sorted(common), "val_by_dataset": val})
    return points


# ---- plots -----------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_loss_curves(curves: dict[str, dict[str, list]], path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 4), squeeze=False)
    for ax, (env_id, by_variant) in zip(axes[0], curves.items()):
        for key, points in by_variant.items():
            if points:
                ax.plot(*zip(*points), marker="o", ms=3, label=_label(key))
        ax.set_title(env_id, fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylabel("validation loss (held-out demonstrations)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_scaling(points: list[dict[str, Any]], path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    xs = [p["datasets"] for p in points]
    for key, label in (("val_loss", "all of the run's datasets"), ("val_loss_shared", "datasets every run has")):
        pts = [(x, p[key]) for x, p in zip(xs, points) if p[key] is not None]
        if pts:
            ax.plot(*zip(*pts), marker="o", label=label)
    for p in points:
        ax.annotate(f"{p['trajectories']} traj.", (p["datasets"], p["val_loss"] or 0), fontsize=7,
                    textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("pre-training datasets")
    ax.set_ylabel("final validation loss (held-out episodes)")
    ax.set_xticks(xs)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---- Markdown --------------------------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "n/a" if x is None or x != x else f"{100 * x:.1f}"


def render_markdown(study: Study, numbers: dict[str, Any]) -> str:
    r = study.recipe
    diffs = {(d["variant"], d["scope"]): d for d in numbers["vs_scratch"]}
    lines = [f"# Transfer study: {r.name}{' (--quick)' if r.quick else ''}", "",
             f"Held-out embodiment {r.heldout_embodiment}: {r.heldout_episodes} demonstrations per task, "
             f"{r.heldout_steps} training steps per variant; pre-trained on {len(study.pretrain_plans)} datasets "
             f"of {len({p.env_id.rsplit('/', 1)[0] for p in study.pretrain_plans})} embodiments "
             f"({r.pretrain_episodes} episodes each, {r.pretrain_steps} steps). Evaluation seeds "
             f"{numbers['evaluation_seeds'][0]}-{numbers['evaluation_seeds'][1]}, the same for every variant.", "",
             "## Success rate", "",
             "| task | variant | success | % | 95% CI | vs From-Scratch (pts) | 95% CI | McNemar p |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for row in numbers["success"]:
        scope = "mean over tasks" if row["scope"] == "overall" else row["scope"]
        d = diffs.get((row["variant"], "all envs" if row["scope"] == "overall" else row["scope"]))
        if row["scope"] == "overall" and len(study.heldout_plans) == 1:
            d = diffs.get((row["variant"], study.heldout_plans[0].env_id))
        diff = (f"{_pts(d['difference'])} | {_pts(d['ci95'][0])} to {_pts(d['ci95'][1])} | "
                f"{d['mcnemar_p']:.3g}") if d else "- | - | -"
        lines.append(f"| {scope} | {_label(row['variant'])} | {row['successes']}/{row['episodes']} | "
                     f"{_pct(row['rate'])} | {_pct(row['ci95'][0])}-{_pct(row['ci95'][1])} | {diff} |")
    lines += ["", "95% CI of a rate: Wilson score interval; of a difference: Newcombe's interval for paired "
              "proportions on the shared seeds; p: exact McNemar test. Mean over tasks: the mean of the per-task "
              "rates, its interval Wilson's on the pooled episodes.", ""]
    for key, g in numbers["goal"].items():
        against = ", ".join(f"{_label(o)}: {'yes' if ok else 'no'}" for o, ok in g["against"].items())
        lines.append(f"- {_label(key)} beats by >= {100 * GOAL_POINTS:.0f} points with intervals apart: "
                     f"{'met' if g['met'] else 'not met'} ({against})")
    lines += ["", "## Validation loss of the four variants", "", "![validation loss](loss_curves.png)", "",
              "Mean loss on the held-out 10% of each task's demonstrations (their episodes, not evaluation seeds).",
              "", "## Pre-training scaling", "", "![scaling](scaling.png)", "",
              "| datasets | embodiments | trajectories | final val loss | on the shared datasets |",
              "|---:|---:|---:|---:|---:|"]
    for p in numbers["scaling"]:
        lines.append(f"| {p['datasets']} | {p['embodiments']} | {p['trajectories']} | {_fmt(p['val_loss'])} | "
                     f"{_fmt(p['val_loss_shared'])} |")
    shared = ", ".join(numbers["scaling"][0]["shared_datasets"]) if numbers["scaling"] else ""
    lines += ["", f"Each run has the same steps; its validation loss is on the held-out 10% of the episodes of each "
              f"of its datasets. Shared datasets: {shared}.", "", "## Stages", "",
              "| stage | last ran | wall time (s) | |", "|---|---|---:|---|"]
    for name, s in numbers["stages"].items():
        detail = ", ".join(f"{k} {v}" for k, v in s.get("detail", {}).items())
        lines.append(f"| {name} | {s.get('finished_at', '')} | {s['seconds']:.1f} | {detail} |")
    total = sum(s["seconds"] for s in numbers["stages"].values())
    lines += ["", f"Sum of the stages' wall times: {total:.0f} s. Each evaluation's own report (errors, retries): "
              + ", ".join(f"eval/{_task(p.env_id)}/report.md" for p in study.heldout_plans) + "."]
    return "\n".join(lines) + "\n"


def _pts(x: float) -> str:
    """A difference in percentage points, signed, without a negative zero."""
    return f"{100 * x + 0.0:+.1f}".replace("-0.0", "+0.0")


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4f}"
