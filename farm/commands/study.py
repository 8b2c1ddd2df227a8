"""`farm study transfer`: the HPT paper's transfer experiment, from nothing to one report."""
from __future__ import annotations

import sys
from pathlib import Path

NAME = "study"
HELP = "run a study end to end (transfer: generate -> pre-train -> transfer four ways -> evaluate -> report)"


def add_arguments(parser) -> None:
    parser.add_argument("study", choices=["transfer"], help="which study (docs/study.md)")
    parser.add_argument("--recipe", type=Path, required=True, metavar="FILE.yaml",
                        help="the study's recipe (recipes/transfer.yaml documents the format)")
    parser.add_argument("--out", type=Path, required=True, help="study directory; a re-run continues it")
    parser.add_argument("--quick", action="store_true", help="the recipe's `quick:` scale-down (same path, minutes)")
    parser.add_argument("--workers", type=int, help="Ray simulator workers (default: the recipe's)")
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    from farm.studies.transfer import StudyError
    from farm.studies.transfer_run import run_transfer_study

    try:
        summary = run_transfer_study(args.recipe, args.out, quick=args.quick, address=args.address,
                                     workers=args.workers, progress=not args.no_progress)
    except StudyError as exc:
        print(f"farm study: error: {exc}", file=sys.stderr)
        return 1
    print(Path(summary.report["md"]).read_text())
    stages = ", ".join(f"{s.name} {s.status} ({s.seconds:.0f} s)" for s in summary.stages)
    print(f"{stages}; {summary.seconds:.0f} s in all; report: {summary.report['md']}", file=sys.stderr)
    return 0
