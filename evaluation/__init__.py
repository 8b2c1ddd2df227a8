"""Parallel closed-loop evaluation: scheduler, batched policy inference, results store, reports.

    from evaluation import EvalConfig, evaluate, write_report
    summary = evaluate(EvalConfig(policies=["expert", "random"], envs=["metaworld/sawyer/reach-v3"],
                                  episodes=20, out="out/eval"))
    write_report("out/eval")
"""
from evaluation.plan import EvalConfig, EvalPlan, build_plan
from evaluation.policies import PolicyMismatch, PolicyRef, parse_policy
from evaluation.records import EpisodeKey, EpisodeRecord
from evaluation.report import build_report, write_report
from evaluation.scheduler import EvalSummary, evaluate
from evaluation.stats import compare_paired, wilson_interval
from evaluation.store import ResultsStore, StoreError, read_records

__all__ = [
    "EpisodeKey",
    "EpisodeRecord",
    "EvalConfig",
    "EvalPlan",
    "EvalSummary",
    "PolicyMismatch",
    "PolicyRef",
    "ResultsStore",
    "StoreError",
    "build_plan",
    "build_report",
    "compare_paired",
    "evaluate",
    "parse_policy",
    "read_records",
    "wilson_interval",
    "write_report",
]
