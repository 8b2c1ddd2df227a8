"""`farm train` samples/s at its old and new CPU-thread defaults, alone and beside busy processes.

    .venv/bin/python benchmarks/train_threads.py --data DATASET [--steps 12] [--busy 2] [--json FILE]

"old": torch imported before the farm CLI (OpenMP's default wait policy: threads spin while they
wait) and one torch thread per core, as `farm train` ran before. "new": the CLI as it is
(OMP_WAIT_POLICY=PASSIVE set before torch loads, threads from `hpt.train.default_threads()`).
Each runs `farm train --encoder cnn` for --steps steps on --data (a real farm dataset with cameras),
once on the machine as it is ("quiet") and once beside --busy processes that spin on the CPU.
samples/s is the median of the per-step rates after the first two steps. Prints JSON with the
ratio new/old per condition.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import emit  # noqa: E402

OLD = ("import os, sys, torch\n"  # torch (and its OpenMP runtime) loaded before the CLI sets anything
       "from farm.cli import main\n"
       "sys.exit(main(sys.argv[1:] + ['--threads', str(os.cpu_count())]))\n")
NEW = "import sys\nfrom farm.cli import main\nsys.exit(main(sys.argv[1:]))\n"
SPIN = "while True:\n    pass\n"


def train_rate(code: str, data: str, steps: int, workdir: Path, name: str) -> dict:
    """samples/s of one `farm train` run (median per-step rate after warm-up) and its wall time."""
    out = workdir / name
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    args = ["train", "--data", data, "--out", str(out), "--steps", str(steps), "--encoder", "cnn",
            "--val-every", str(steps + 1), "--save-every", str(steps + 1), "--no-progress"]
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, *args], check=True, env=env, stdout=subprocess.DEVNULL)
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rates = [r["samples_per_s"] for r in records[2:]] or [r["samples_per_s"] for r in records]
    return {"samples_per_s": round(statistics.median(rates), 1), "wall_s": round(time.perf_counter() - start, 1),
            "load_avg": [round(x, 1) for x in os.getloadavg()]}


def measure(data: str, steps: int, busy: int) -> dict:
    """{condition: {old, new, ratio}} for quiet and busy."""
    report: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for condition in ("quiet", "busy"):
            spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(busy if condition == "busy" else 0)]
            try:
                time.sleep(2 if spinners else 0)
                row = {}
                for kind, code in (("old", OLD), ("new", NEW)):
                    row[kind] = train_rate(code, data, steps, Path(tmp), f"{condition}-{kind}")
                    print(json.dumps({condition: {kind: row[kind]}}), file=sys.stderr, flush=True)
            finally:
                for p in spinners:
                    p.kill()
                    p.wait()
            row["ratio_new_over_old"] = round(row["new"]["samples_per_s"] / max(row["old"]["samples_per_s"], 1e-9), 2)
            report[condition] = row
    return report


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="a farm dataset with camera images (farm generate --out/<env>)")
    p.add_argument("--steps", type=int, default=12, help="training steps per run (batch 32)")
    p.add_argument("--busy", type=int, default=os.cpu_count() or 1, help="spinning processes beside training")
    p.add_argument("--json", type=Path, help="also write the report here")
    args = p.parse_args()
    report = {"cores": os.cpu_count(), "busy_processes": args.busy, "steps": args.steps, "data": args.data,
              **measure(args.data, args.steps, args.busy)}
    emit(report, args.json)


if __name__ == "__main__":
    main()
