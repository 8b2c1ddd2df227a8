"""`farm render SRC --out DST`: datasets with images made from a dataset's simulator states, on Ray."""
from __future__ import annotations

import sys
import time
from pathlib import Path

NAME = "render"
HELP = ("re-render a dataset (state-only or not) from its simulator states into a new dataset with "
        "images of the chosen cameras and size, on Ray workers; resumable")


def add_arguments(parser) -> None:
    parser.add_argument("source", type=Path,
                        help="a dataset directory, or a parent of many (a --out of farm generate)")
    parser.add_argument("--out", type=Path, required=True,
                        help="output directory (for a parent SOURCE: one sub-directory per dataset)")
    parser.add_argument("--image-size", type=int, help="pixels a side (default: the source's config)")
    parser.add_argument("--cameras", nargs="+",
                        help="cameras of the embodiment (default: the source's, or all)")
    parser.add_argument("--workers", type=int, default=2, help="Ray workers rendering at once (default 2)")
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="render unfinished datasets too (the output keeps their status)")


def run(args) -> int:
    from generators.render import plan_render, render_datasets
    from generators.dataset.verify import find_datasets, verify_dataset

    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    sources = find_datasets(args.source)
    single = len(sources) == 1 and sources[0] == args.source
    # Every dataset is checked (source verified, cameras and size valid) before Ray starts.
    plans = [plan_render(s, args.out if single else args.out / s.name, image_size=args.image_size,
                         cameras=args.cameras, allow_incomplete=args.allow_incomplete) for s in sources]
    start = time.perf_counter()

    def done(plan, summary) -> None:
        kept = f" ({summary.shards_kept} shard(s) kept from an earlier run)" * bool(summary.shards_kept)
        cams = ", ".join(plan.config["cameras"])
        print(f"{plan.source.env_id}: {summary.episodes} episode(s) rendered, {cams} at "
              f"{plan.config['image_size']} px -> {plan.out}{kept}", file=sys.stderr)

    render_datasets(plans, args.workers, on_done=done, address=args.address)
    bad = [r for r in (verify_dataset(p.out, args.allow_incomplete) for p in plans) if not r.ok]
    for r in bad:
        print(f"FAIL  {r.directory}: {r.problems[0]}", file=sys.stderr)
    print(f"rendered {len(plans) - len(bad)} of {len(plans)} dataset(s) into {args.out} in "
          f"{time.perf_counter() - start:.1f} s; check with `farm verify {args.out}`")
    return 1 if bad else 0
