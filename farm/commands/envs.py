"""`farm envs`: list every registered environment."""
from __future__ import annotations

import json

NAME = "envs"
HELP = "list registered environments (id, embodiment, dims, cameras, availability)"


def add_arguments(parser) -> None:
    parser.add_argument("patterns", nargs="*", help="ids or globs to show (default: all)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of objects")
    parser.add_argument("--available", action="store_true", help="only envs whose simulator is importable")


def run(args) -> int:
    import envs

    specs = [envs.spec(i) for i in envs.match(args.patterns)] if args.patterns else envs.all_specs()
    rows = [s.to_json() for s in specs]
    if args.available:
        rows = [r for r in rows if r["available"]]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    header = ("id", "sim", "robot", "task", "state", "action", "kind", "cameras", "available")
    table = [
        (r["id"], r["sim"], r["robot"], r["task"], str(r["state_dim"]), str(r["action_dim"]),
         r["action_kind"], ",".join(r["cameras"]), "yes" if r["available"] else "no")
        for r in rows
    ]
    widths = [max(len(h), *(len(t[i]) for t in table)) if table else len(h) for i, h in enumerate(header)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    for t in table:
        print("  ".join(c.ljust(w) for c, w in zip(t, widths)))
    embodiments = {(r["sim"], r["robot"]) for r in rows}
    print(f"\n{len(rows)} environments, {len(embodiments)} embodiments, "
          f"{sum(r['available'] for r in rows)} available here")
    by_sim = {s.sim: s.unavailable_reason() for s in specs if not s.available}
    for sim, reason in sorted(by_sim.items()):
        print(f"  {sim}: unavailable, e.g. {reason}")
    return 0
