"""`farm study transfer` end to end: plan, the four stages on one Ray, the report; what each stage took.

The stages are in `farm.studies.transfer`, the report in `farm.studies.transfer_report`; this module
is the only one that knows both.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from farm.studies.transfer import (
    STAGES,
    LazyRay,
    StageResult,
    evaluate,
    generate,
    plan,
    pretrain,
    say,
    transfer,
)
from farm.studies.transfer_report import write_report


@dataclass
class StudySummary:
    out: str
    stages: list[StageResult]
    report: dict[str, str]
    seconds: float


def run_transfer_study(recipe_path: str | Path, out: str | Path, *, quick: bool = False, address: str | None = None,
                       workers: int | None = None, progress: bool = True) -> StudySummary:
    """Run (or continue) the study of `recipe_path` in `out`; returns what each stage did."""
    start = time.perf_counter()
    study = plan(recipe_path, out, quick=quick, workers=workers, progress=progress)
    stages: list[StageResult] = []
    with LazyRay(address, study.recipe.workers) as ray:
        for stage in (generate, pretrain, transfer, evaluate):
            stages.append(_timed(stage.__name__, lambda: stage(study, ray)))
            _save_stage(study.out, stages[-1])
    report = _timed("report", lambda: write_report(study, _stage_times(study.out)))
    stages.append(report)
    return StudySummary(out=str(study.out), stages=stages, report=report.detail,
                        seconds=time.perf_counter() - start)



def _timed(name: str, run) -> StageResult:
    t0 = time.perf_counter()
    result = run()
    result.name, result.seconds = name, round(time.perf_counter() - t0, 1)
    say(f"{name}: {result.status} in {result.seconds:.1f} s")
    return result


def _save_stage(out: Path, result: StageResult) -> None:
    """Keep each stage's wall time from the run that did its work (a skip does not overwrite it)."""
    path = out / STAGES
    times = json.loads(path.read_text()) if path.is_file() else {}
    if result.status == "ran" or result.name not in times:
        times[result.name] = {**asdict(result), "finished_at": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
    path.write_text(json.dumps(times, indent=1))


def _stage_times(out: Path) -> dict[str, Any]:
    path = out / STAGES
    return json.loads(path.read_text()) if path.is_file() else {}
