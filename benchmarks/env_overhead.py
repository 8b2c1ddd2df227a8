"""Per family: steps/s through `envs.make` versus the simulator's own API, measured in the same run.

    .venv/bin/python benchmarks/env_overhead.py [--steps N] [--family NAME ...]

Each `benchmarks/overhead_<family>.py` provides `measure(steps, render) -> dict` with at least
`farm_steps_per_s`, `native_steps_per_s` and `overhead` (1 - farm/native); this script runs them with and
without rendering and prints one JSON document.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def family_modules(names: list[str] | None):
    for path in sorted(HERE.glob("overhead_*.py")):
        family = path.stem.removeprefix("overhead_")
        if names and family not in names:
            continue
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield family, module


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="steps per measurement without rendering")
    parser.add_argument("--render-steps", type=int, default=60, help="steps per measurement with rendering")
    parser.add_argument("--family", action="append", help="only these families (default: all)")
    args = parser.parse_args()
    results = {"cpu_count": os.cpu_count(), "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "families": {}}
    for family, module in family_modules(args.family):
        entry = {}
        for render, steps in ((False, args.steps), (True, args.render_steps)):
            key = "with_render" if render else "no_render"
            try:
                entry[key] = module.measure(steps=steps, render=render)
            except Exception as exc:  # one broken family must not hide the others' numbers
                entry[key] = {"error": f"{type(exc).__name__}: {exc}"}
        results["families"][family] = entry
        print(f"{family}: done", file=sys.stderr)
    overheads = []
    for entry in results["families"].values():
        for run in entry.values():
            if "overhead" not in run and "ratio_farm_to_native" in run:
                run["overhead"] = round(1 - run["ratio_farm_to_native"], 3)
            if "overhead" in run:
                overheads.append(run["overhead"])
    results["max_overhead"] = max(overheads) if overheads else None
    results["goal"] = "overhead < 0.10 per family"
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
