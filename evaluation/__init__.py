"""Parallel closed-loop evaluation: scheduler, batched policy inference, results store, reports.

    from evaluation import EvalConfig, evaluate, write_report
    summary = evaluate(EvalConfig(policies=["expert", "random"], envs=["metaworld/sawyer/reach-v3"],
                                  episodes=20, out="out/eval"))
    write_report("out/eval")
"""
from importlib import import_module
from typing import Any

# Names resolve on first use (PEP 562), so that `import evaluation.report` or `evaluation.store` (what
# `farm report` needs) does not pay for Ray, the simulators and torch, which the scheduler imports.
_HOMES = {
    "EvalConfig": "plan", "EvalPlan": "plan", "build_plan": "plan",
    "PolicyMismatch": "policies", "PolicyRef": "policies", "parse_policy": "policies",
    "EpisodeKey": "records", "EpisodeRecord": "records",
    "build_report": "report", "write_report": "report",
    "EvalSummary": "scheduler", "evaluate": "scheduler",
    "compare_paired": "stats", "wilson_interval": "stats",
    "ResultsStore": "store", "StoreError": "store", "read_records": "store",
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'evaluation' has no attribute {name!r}")
    value = getattr(import_module(f"evaluation.{_HOMES[name]}"), name)
    globals()[name] = value
    return value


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
