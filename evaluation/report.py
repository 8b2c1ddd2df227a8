"""Reports of a run directory: success rate per (policy, env) with 95% Wilson intervals, suite and
overall means, paired comparisons on shared seeds; as Markdown, CSV and a self-contained HTML page.

    <out>/report.md    the table to paste into a paper (also printed by `farm report`)
    <out>/report.csv   one row per (policy, env), then per (policy, suite) and per policy overall
    <out>/report.html  the same tables, a bar chart with error bars (inline SVG), links to the videos
"""
from __future__ import annotations

import csv
import itertools
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from evaluation.records import OK, POLICY_ERROR, SERVER_ERROR, SIM_ERROR, EpisodeRecord
from evaluation.stats import PairedComparison, compare_paired, wilson_interval
from evaluation.store import read_records
from evaluation.suites import suite_of


@dataclass
class RateRow:
    """Success of one policy on one env (or the mean over a suite / every env)."""

    policy: str
    scope: str  # env id, "suite:<name>" or "overall"
    episodes: int  # episodes that count (simulator and policy-server errors excluded)
    successes: int
    rate: float
    ci_low: float
    ci_high: float
    mean_length: float
    sim_errors: int = 0
    policy_errors: int = 0
    retried: int = 0
    envs: int = 1
    server_errors: int = 0
    videos: list[str] = field(default_factory=list)
    in_sample: int = 0  # counted episodes on seeds the checkpoint was trained on (--allow-train-seeds)
    execution: str = "-"  # how a checkpoint executed its chunks (replan:K, ensemble); "-" for expert/random

    @property
    def label(self) -> str:
        """The scope as tables show it: marked when any of its episodes is in-sample."""
        if not self.in_sample:
            return self.scope
        share = "" if self.in_sample == self.episodes else f": {self.in_sample} of {self.episodes} episodes"
        return f"{self.scope} (in-sample{share})"


@dataclass
class Comparison:
    a: str
    b: str
    scope: str
    result: PairedComparison


@dataclass
class Report:
    rows: list[RateRow]
    means: list[RateRow]
    comparisons: list[Comparison]
    errors: list[EpisodeRecord]
    batch_reruns: int = 0  # episodes re-run alone because a worker died in a call they shared

    def in_sample_note(self) -> str:
        """One sentence on in-sample rows ("" when there are none)."""
        if not any(r.in_sample for r in self.rows):
            return ""
        return ("in-sample: episodes on seeds the checkpoint was trained on (`farm eval --allow-train-seeds`); "
                "they start where its demonstrations did, so their success rate is not a held-out result.")

    def batch_rerun_note(self) -> str:
        """One sentence on the uncharged re-runs ("" when there were none)."""
        if not self.batch_reruns:
            return ""
        return (f"{self.batch_reruns} episode(s) ran again alone, uncharged, because a worker died in a call "
                "they shared with other episodes (which of them caused it is not known); see `batch_reruns` "
                "and `retry_reasons` in records.jsonl.")


def build_report(records: list[EpisodeRecord]) -> Report:
    """Tables of a run's records (see the module docstring)."""
    policies = list(dict.fromkeys(r.policy for r in records))
    by_pair: dict[tuple[str, str], list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        by_pair[(r.policy, r.env)].append(r)
    rows = [_env_row(p, e, by_pair[(p, e)]) for p in policies for e in sorted({r.env for r in records})
            if (p, e) in by_pair]
    means = []
    for p in policies:
        mine = [row for row in rows if row.policy == p]
        for suite in sorted({suite_of(row.scope) for row in mine}):
            means.append(_mean_row(p, f"suite:{suite}", [row for row in mine if suite_of(row.scope) == suite]))
        means.append(_mean_row(p, "overall", mine))
    errors = [r for r in records if r.status != OK or r.retries]
    return Report(rows=rows, means=means, comparisons=_comparisons(policies, records), errors=errors,
                  batch_reruns=sum(r.batch_reruns > 0 for r in records))


def _env_row(policy: str, env: str, records: list[EpisodeRecord]) -> RateRow:
    counted = [r for r in records if r.counts_for_policy]
    wins = sum(bool(r.success) for r in counted)
    low, high = wilson_interval(wins, len(counted))
    lengths = [r.length for r in counted]
    return RateRow(
        policy=policy, scope=env, episodes=len(counted), successes=wins,
        rate=wins / len(counted) if counted else float("nan"), ci_low=low, ci_high=high,
        mean_length=sum(lengths) / len(lengths) if lengths else float("nan"),
        sim_errors=sum(r.status == SIM_ERROR for r in records),
        policy_errors=sum(r.status == POLICY_ERROR for r in records),
        server_errors=sum(r.status == SERVER_ERROR for r in records),
        retried=sum(r.retries > 0 for r in records),
        videos=sorted(r.video for r in records if r.video),
        in_sample=sum(r.in_sample is True for r in counted),
        execution=_modes(r.execution for r in records),
    )


def _mean_row(policy: str, scope: str, rows: list[RateRow]) -> RateRow:
    """Mean of per-env rates (each env weighs the same); the CI is Wilson's on the pooled episodes."""
    valid = [r for r in rows if r.episodes]
    episodes, wins = sum(r.episodes for r in valid), sum(r.successes for r in valid)
    low, high = wilson_interval(wins, episodes)
    return RateRow(
        policy=policy, scope=scope, episodes=episodes, successes=wins,
        rate=sum(r.rate for r in valid) / len(valid) if valid else float("nan"), ci_low=low, ci_high=high,
        mean_length=sum(r.mean_length for r in valid) / len(valid) if valid else float("nan"),
        sim_errors=sum(r.sim_errors for r in rows), policy_errors=sum(r.policy_errors for r in rows),
        retried=sum(r.retried for r in rows), envs=len(rows), server_errors=sum(r.server_errors for r in rows),
        in_sample=sum(r.in_sample for r in valid),
        execution=_modes(m for r in rows for m in r.execution.split(", ")),
    )


def _modes(modes) -> str:
    """Distinct execution modes, as one cell ("-" when none: expert and random act step by step)."""
    return ", ".join(sorted({m for m in modes if m and m != "-"})) or "-"


def _comparisons(policies: list[str], records: list[EpisodeRecord]) -> list[Comparison]:
    outcome: dict[str, dict[tuple[str, int], bool]] = defaultdict(dict)
    for r in records:
        if r.counts_for_policy:
            outcome[r.policy][(r.env, r.seed)] = bool(r.success)
    out = []
    for a, b in itertools.combinations(policies, 2):
        envs = sorted({e for e, _ in outcome[a]} & {e for e, _ in outcome[b]})
        for env in envs:
            pa = {s: v for (e, s), v in outcome[a].items() if e == env}
            pb = {s: v for (e, s), v in outcome[b].items() if e == env}
            out.append(Comparison(a, b, env, compare_paired(pa, pb)))
        if len(envs) > 1:
            keys = {k: i for i, k in enumerate(sorted(set(outcome[a]) & set(outcome[b])))}
            out.append(Comparison(a, b, "all envs", compare_paired(
                {keys[k]: outcome[a][k] for k in keys}, {keys[k]: outcome[b][k] for k in keys})))
    return out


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
    from evaluation.report_html import render_html

    out = Path(out)
    records = read_records(out)
    if not records:
        raise FileNotFoundError(f"{out} has no evaluation records (records.jsonl); run `farm eval --out {out}` first")
    report = build_report(records)
    paths = {"md": out / "report.md", "csv": out / "report.csv", "html": out / "report.html"}
    paths["md"].write_text(render_markdown(report))
    write_csv(report, paths["csv"])
    paths["html"].write_text(render_html(report, render_markdown))
    return paths
