"""Reports of a run directory: success rate per (policy, env) with 95% Wilson intervals, suite and
overall means, paired comparisons on shared seeds; as Markdown, CSV and a self-contained HTML page.

    <out>/report.md    the table to paste into a paper (also printed by `farm report`)
    <out>/report.csv   one row per (policy, env), then per (policy, suite) and per policy overall
    <out>/report.html  suite summaries, a policy x env grid coloured by success, the same tables
                       (sortable, grouped by suite), links to the videos (evaluation/report_html.py)
"""
from __future__ import annotations

import csv
from pathlib import Path

from evaluation.report_html import render_html
from evaluation.report_tables import Comparison, RateRow, Report, build_report
from evaluation.store import read_records

__all__ = ["CSV_FIELDS", "Comparison", "RateRow", "Report", "build_report", "render_html", "render_markdown",
           "write_csv", "write_report"]


# ---- Markdown ----------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.1f}"


def _rate_table(rows: list[RateRow], scope_title: str) -> list[str]:
    lines = [f"| policy | {scope_title} | success % | 95% CI | episodes | mean length | sim errors | server errors "
             "| execution |", "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r.policy} | {r.label} | {_pct(r.rate)} | {_pct(r.ci_low)}-{_pct(r.ci_high)} | "
                     f"{r.episodes} | {r.mean_length:.1f} | {r.sim_errors} | {r.server_errors} | {r.execution} |")
    return lines


def render_markdown(report: Report) -> str:
    """The report as Markdown: the per-env table first (the one for a paper), then the rest."""
    lines = ["## Success rate per policy and env", ""]
    lines += _rate_table(report.rows, "env")
    lines += ["", "Success % over episodes that ran (simulator and policy-server errors excluded; policy errors "
              "count as failures); 95% CI: Wilson score interval."]
    if report.in_sample_note():
        lines += ["", report.in_sample_note()]
    lines += ["", "## Suite and overall means", ""]
    lines += _rate_table(report.means, "scope")
    lines += ["", "Mean of per-env success rates; CI: Wilson on the pooled episodes."]
    if report.comparisons:
        lines += ["", "## Paired comparisons (same seeds)", "",
                  "| A | B | env | pairs | A % | B % | A - B (pts) | 95% CI | McNemar p |",
                  "|---|---|---|---:|---:|---:|---:|---:|---:|"]
        for c in report.comparisons:
            r = c.result
            mark = " *" if r.significant else ""
            a_rate = r.a_successes / r.n if r.n else float("nan")
            b_rate = r.b_successes / r.n if r.n else float("nan")
            lines.append(f"| {c.a} | {c.b} | {c.scope} | {r.n} | {_pct(a_rate)} | {_pct(b_rate)} | "
                         f"{100 * r.difference:+.1f} | {100 * r.ci_low:+.1f} to {100 * r.ci_high:+.1f} | "
                         f"{r.p_value:.3g}{mark} |")
        lines += ["", "CI: Newcombe's score interval for paired proportions; p: exact McNemar test on the "
                  "discordant seeds (* p < 0.05)."]
    if report.errors:
        lines += ["", "## Errors and retries", "", "| policy | env | seed | status | retries | error |",
                  "|---|---|---:|---|---:|---|"]
        for e in report.errors:
            why = (e.error or "; ".join(e.retry_reasons)).replace("|", "/").replace("\n", " ")
            lines.append(f"| {e.policy} | {e.env} | {e.seed} | {e.status} | {e.retries} | {why[:200]} |")
    if report.batch_reruns:
        lines += ["", report.batch_rerun_note()]
    return "\n".join(lines) + "\n"


# ---- CSV ---------------------------------------------------------------------------------------
CSV_FIELDS = ["level", "policy", "scope", "episodes", "successes", "success_rate", "ci95_low", "ci95_high",
              "mean_length", "sim_errors", "policy_errors", "retried_episodes", "envs", "server_errors",
              "in_sample_episodes", "execution"]


def write_csv(report: Report, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_FIELDS)
        for level, rows in (("env", report.rows), ("mean", report.means)):
            for r in rows:
                writer.writerow([level, r.policy, r.scope, r.episodes, r.successes, f"{r.rate:.4f}",
                                 f"{r.ci_low:.4f}", f"{r.ci_high:.4f}", f"{r.mean_length:.2f}", r.sim_errors,
                                 r.policy_errors, r.retried, r.envs, r.server_errors, r.in_sample, r.execution])


def write_report(out: str | Path) -> dict[str, Path]:
    """Write report.md, report.csv and report.html into the run directory `out`; returns their paths."""
    out = Path(out)
    records = read_records(out)
    if not records:
        raise FileNotFoundError(f"{out} has no evaluation records (records.jsonl); run `farm eval --out {out}` first")
    report = build_report(records)
    paths = {"md": out / "report.md", "csv": out / "report.csv", "html": out / "report.html"}
    paths["md"].write_text(render_markdown(report))
    write_csv(report, paths["csv"])
    paths["html"].write_text(render_html(report))
    return paths
