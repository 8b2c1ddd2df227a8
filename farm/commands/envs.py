"""`farm envs`: list every registered environment; keep the docs' tables of them up to date."""
from __future__ import annotations

import json
import sys

NAME = "envs"
HELP = "list registered environments (id, Gymnasium id, robot model, dims, cameras, availability, description)"


def add_arguments(parser) -> None:
    parser.add_argument("patterns", nargs="*", help="ids or globs to show (default: all)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of objects")
    parser.add_argument("--available", action="store_true", help="only envs whose simulator is importable")
    docs = parser.add_mutually_exclusive_group()
    docs.add_argument("--check-docs", action="store_true",
                      help="exit 1 naming the docs files whose generated env tables and counts are stale")
    docs.add_argument("--write-docs", action="store_true",
                      help="regenerate the env tables and counts in docs/environments.md and docs/envs/*.md")


def run(args) -> int:
    import envs

    if args.check_docs or args.write_docs:
        return _docs(args.write_docs)
    specs = [envs.spec(i) for i in envs.match(args.patterns)] if args.patterns else envs.all_specs()
    rows = [{**s.to_json(), "gymnasium_id": envs.gym_id(s.id)} for s in specs]
    if args.available:
        rows = [r for r in rows if r["available"]]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    header = ("id", "gymnasium id", "model", "state", "action", "kind", "cameras", "available", "description")
    table = [
        (r["id"], r["gymnasium_id"], r["robot_model"], str(r["state_dim"]), str(r["action_dim"]),
         r["action_kind"], ",".join(r["cameras"]), "yes" if r["available"] else "no", r["description"])
        for r in rows
    ]
    widths = [max(len(h), *(len(t[i]) for t in table)) if table else len(h) for i, h in enumerate(header)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip())
    for t in table:
        print("  ".join(c.ljust(w) for c, w in zip(t, widths)).rstrip())
    embodiments = {(r["sim"], r["robot"]) for r in rows}
    print(f"\n{len(rows)} environments, {len(embodiments)} embodiments, "
          f"{sum(r['available'] for r in rows)} available here")
    by_sim = {s.sim: s.unavailable_reason() for s in specs if not s.available}
    for sim, reason in sorted(by_sim.items()):
        print(f"  {sim}: unavailable, e.g. {reason}")
    return 0


def _docs(write: bool) -> int:
    from envs.catalog import DOCS, WRITE_COMMAND, stale_docs, write_docs

    if not DOCS.is_dir():
        raise FileNotFoundError(f"no docs/ directory at {DOCS}; run this from a checkout of the repository")
    if write:
        changed = write_docs()
        print("\n".join(f"updated {p}" for p in changed) or "docs are up to date")
        return 0
    stale = stale_docs()
    for path in stale:
        print(f"{path}: env tables/counts differ from the registry; run `{WRITE_COMMAND}`", file=sys.stderr)
    return 1 if stale else 0
