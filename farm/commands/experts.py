"""`farm experts`: measure scripted-expert success per env (state-only, seeds SEED..SEED+N-1, Ray workers)."""
from __future__ import annotations

import json
from pathlib import Path

from envs.seeds import EVALUATION_SEED_BASE

NAME = "experts"
HELP = "measure each env's scripted expert (success k/n, mean steps, s/episode) or render the docs table"

DOCS_SOURCE = Path("docs/expert-success")
DOCS_PAGE = Path("docs/expert-success.md")


def add_arguments(parser) -> None:
    parser.add_argument("--env", action="append", default=[], metavar="ID|GLOB",
                        help="env id or glob (repeatable), e.g. 'metaworld/sawyer/*'")
    parser.add_argument("--seeds", type=int, default=50,
                        help="episodes per env, seeds SEED..SEED+N-1 (default 50)")
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED_BASE,
                        help=f"first seed (default {EVALUATION_SEED_BASE}, the evaluation range: held out "
                        "from the seeds 0-49 the experts were tuned on; --seed 0 measures the tuning range)")
    parser.add_argument("--workers", type=int, default=2, help="Ray simulator workers (default 2)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results as JSON here")
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--render-docs", action="store_true",
                        help=f"(re)write {DOCS_PAGE} from every {DOCS_SOURCE}/*.json and exit")


def run(args) -> int:
    from generators.expert_success import markdown_table, measure_experts, render_docs, seeds_label

    if args.render_docs:
        print(f"wrote {render_docs(DOCS_SOURCE, DOCS_PAGE)}")
        return 0
    if not args.env:
        raise ValueError("name at least one env: --env ID|GLOB (farm envs lists all), or use --render-docs")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    results = measure_experts(args.env, args.seeds, base_seed=args.seed, workers=args.workers,
                              address=args.address, progress=not args.no_progress)
    print(f"{seeds_label(results)}:")
    print(markdown_table(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        merged = json.loads(args.json.read_text()) if args.json.exists() else {}
        merged.update(results)  # measuring a few envs again keeps the others' numbers in the file
        args.json.write_text(json.dumps(dict(sorted(merged.items())), indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0
