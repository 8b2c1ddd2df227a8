"""Worker priority: `farm generate` with 2 workers at Ray's default niceness (15) and at the farm's (0),
on an idle machine and beside ordinary busy processes.

    .venv/bin/python benchmarks/worker_priority.py [--env metaworld/sawyer/reach-v3] [--episodes 200]
        [--rounds 3] [--busy 1] [--json FILE]

Prints one JSON object, every number measured in this run on this machine: for each worker niceness
and each load (0 busy processes, and `--busy` nice-0 processes that spin on a core each, started
after the pool is warm and stopped after the run), the farm's state-only episodes/s with 2 warm
workers (best and every round), the bare single-process loop's episodes/s under the same load, and
`ratios`: the farm at niceness 0 against niceness 15 under each load. Rounds interleave the two
niceness settings, each on its own local Ray (the setting is per Ray instance), so that drift of the
machine's speed reaches both alike.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import envs  # noqa: E402
from benchmarks.generation import _settings, bare_loop, farm_run, warm  # noqa: E402
from benchmarks.timing import emit  # noqa: E402
from generators.recipe import plan_envs  # noqa: E402
from generators.worker import generation_pool  # noqa: E402

RAY_DEFAULT_NICENESS = 15


def busy(n: int) -> list[subprocess.Popen]:
    """`n` processes at this one's niceness that each keep a core busy until killed."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    time.sleep(0.5)  # running before the clock starts
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        proc.kill()
        proc.wait()


def one_round(env_id: str, config: dict, niceness: int, episodes: int, loads: list[int], seed: int,
              tmp: Path) -> dict[str, dict[str, float]]:
    """On a fresh local Ray with `worker_niceness=niceness`: for each load, the farm's 2-worker run and
    the bare loop, both beside that many busy processes."""
    import cluster

    cluster.connect(num_cpus=2, _system_config={"worker_niceness": niceness})
    pool = generation_pool(2)
    out = {}
    try:
        warm(pool, env_id, config, tmp / f"warm-{niceness}-{seed}")
        for load in loads:
            procs = busy(load)
            try:
                plans = plan_envs([env_id], _settings(config, episodes, seed=seed))
                farm = farm_run(plans, pool, tmp / f"farm-{niceness}-{seed}-{load}")
                bare = bare_loop(env_id, config, range(seed, seed + episodes // 2))
            finally:
                stop(procs)
            out[f"busy_{load}"] = {f"niceness_{niceness}": farm["episodes_per_s"],
                                   "bare_loop": bare["episodes_per_s"]}
    finally:
        pool.close()
        cluster.shutdown()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="metaworld/sawyer/reach-v3")
    parser.add_argument("--episodes", type=int, default=200, help="state-only episodes per farm run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--busy", type=int, default=1, help="busy nice-0 processes in the loaded runs")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    if args.busy < 1 or args.rounds < 1 or args.episodes < 2:
        parser.error("--busy and --rounds must be >= 1, --episodes >= 2")

    config = envs.resolve_config(envs.spec(args.env), {"render_images": False})
    loads = [0, args.busy]
    rounds: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for niceness in (RAY_DEFAULT_NICENESS, 0):
                seed = 10_000 * (r + 1)
                result = one_round(args.env, config, niceness, args.episodes, loads, seed, Path(tmp))
                for load, sides in result.items():
                    for side, rate in sides.items():
                        rounds.setdefault(load, {}).setdefault(side, []).append(round(rate, 2))
    best = {load: {side: max(v) for side, v in sides.items()} for load, sides in rounds.items()}
    report = {"env": args.env, "episodes": args.episodes, "rounds": args.rounds, "cores": os.cpu_count(),
              "episodes_per_s": best, "rounds_episodes_per_s": rounds,
              "ratios": {f"niceness_0_vs_15_{load}": b["niceness_0"] / b[f"niceness_{RAY_DEFAULT_NICENESS}"]
                         for load, b in best.items()}}
    emit(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
