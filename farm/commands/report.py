"""`farm report DIR`: success-rate tables of an evaluation run (Markdown, CSV, HTML)."""
from __future__ import annotations

from pathlib import Path

NAME = "report"
HELP = "write report.md/.csv/.html of a `farm eval` run directory and print the Markdown table"


def add_arguments(parser) -> None:
    parser.add_argument("dir", help="the --out directory of farm eval")


def run(args) -> int:
    import sys

    from evaluation.report import build_report, render_markdown, write_report
    from evaluation.store import RECORDS, read_records, torn_last_line

    torn = torn_last_line(args.dir)
    if torn is not None:  # a crash cut the last record short: it is left out, and said so
        print(f"warning: {Path(args.dir) / RECORDS}:{torn}: the last line is incomplete (a run was killed while "
              "writing it); it is left out of the report. Re-running the same `farm eval` command removes it "
              "and runs that episode again", file=sys.stderr)
    paths = write_report(args.dir)
    print(render_markdown(build_report(read_records(args.dir))))
    print("report: " + ", ".join(str(p) for p in paths.values()))
    return 0
