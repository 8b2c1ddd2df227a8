"""The tables of a report, built from a run's records: success rate per (policy, env) with 95% Wilson
intervals, suite and overall means, paired comparisons on shared seeds. The formats that show them live
in evaluation/report.py (Markdown, CSV) and evaluation/report_html.py (HTML); both import this module.
"""
from __future__ import annotations

import itertools
from collections import defaultdict
from dataclasses import dataclass, field

from evaluation.records import OK, POLICY_ERROR, SERVER_ERROR, SIM_ERROR, EpisodeRecord
from evaluation.stats import PairedComparison, compare_paired, wilson_interval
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
    # The pairs of `comparisons` pooled per suite (the HTML page's summary of them)
    suite_comparisons: list[Comparison] = field(default_factory=list)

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
                  batch_reruns=sum(r.batch_reruns > 0 for r in records),
                  suite_comparisons=_suite_comparisons(policies, records))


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


def _outcomes(records: list[EpisodeRecord]) -> dict[str, dict[tuple[str, int], bool]]:
    """policy -> (env, seed) -> success, over the episodes that count for the policy."""
    outcome: dict[str, dict[tuple[str, int], bool]] = defaultdict(dict)
    for r in records:
        if r.counts_for_policy:
            outcome[r.policy][(r.env, r.seed)] = bool(r.success)
    return outcome


def _pooled(outcome: dict[str, dict[tuple[str, int], bool]], a: str, b: str, scope: str, keys) -> Comparison:
    """a against b over (env, seed) keys both ran, each key one pair."""
    index = {k: i for i, k in enumerate(sorted(keys))}
    return Comparison(a, b, scope, compare_paired({index[k]: outcome[a][k] for k in index},
                                                  {index[k]: outcome[b][k] for k in index}))


def _comparisons(policies: list[str], records: list[EpisodeRecord]) -> list[Comparison]:
    outcome = _outcomes(records)
    out = []
    for a, b in itertools.combinations(policies, 2):
        envs = sorted({e for e, _ in outcome[a]} & {e for e, _ in outcome[b]})
        for env in envs:
            pa = {s: v for (e, s), v in outcome[a].items() if e == env}
            pb = {s: v for (e, s), v in outcome[b].items() if e == env}
            out.append(Comparison(a, b, env, compare_paired(pa, pb)))
        if len(envs) > 1:
            out.append(_pooled(outcome, a, b, "all envs", set(outcome[a]) & set(outcome[b])))
    return out


def _suite_comparisons(policies: list[str], records: list[EpisodeRecord]) -> list[Comparison]:
    """Every pair of policies per suite ("suite:<name>"), each (env, seed) both ran one pair."""
    outcome = _outcomes(records)
    out = []
    for a, b in itertools.combinations(policies, 2):
        shared = set(outcome[a]) & set(outcome[b])
        for suite in sorted({suite_of(e) for e, _ in shared}):
            keys = {k for k in shared if suite_of(k[0]) == suite}
            out.append(_pooled(outcome, a, b, f"suite:{suite}", keys))
    return out
