"""`farm verify DIR`: check datasets (sha256, episode counts, array shapes, finite values) against manifests."""
from __future__ import annotations

import sys

NAME = "verify"
HELP = "check one dataset or every dataset under DIR against its manifest; exit 1 naming what is wrong"


def add_arguments(parser) -> None:
    parser.add_argument("directory", help="a dataset directory, or a parent of many (the --out of farm generate)")


def run(args) -> int:
    from generators.dataset.verify import verify_tree

    reports = verify_tree(args.directory)
    for r in reports:
        if r.ok:
            print(f"ok    {r.directory}  {r.episodes} episodes in {r.shards} shard(s)")
        else:
            print(f"FAIL  {r.directory}")
            for problem in r.problems:
                print(f"      {problem}")
    bad = [r for r in reports if not r.ok]
    print(f"{len(reports) - len(bad)} of {len(reports)} dataset(s) ok", file=sys.stderr)
    return 1 if bad else 0
