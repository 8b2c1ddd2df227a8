"""`farm report DIR`: success-rate tables of an evaluation run (Markdown, CSV, HTML)."""
from __future__ import annotations

NAME = "report"
HELP = "write report.md/.csv/.html of a `farm eval` run directory and print the Markdown table"


def add_arguments(parser) -> None:
    parser.add_argument("dir", help="the --out directory of farm eval")


def run(args) -> int:
    from evaluation.report import build_report, render_markdown, write_report
    from evaluation.store import read_records

    paths = write_report(args.dir)
    print(render_markdown(build_report(read_records(args.dir))))
    print("report: " + ", ".join(str(p) for p in paths.values()))
    return 0
