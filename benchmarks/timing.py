"""Timing pieces shared by the benchmarks (wall and CPU time of the same block)."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def timed(fn) -> np.ndarray:
    """[wall seconds, CPU seconds of this process] spent in `fn()`."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return np.array([time.perf_counter() - wall, time.process_time() - cpu])


def step_all(env, actions, render: bool = False) -> None:
    """Step `env` through `actions`, rendering after each step when asked (the native API's way)."""
    for action in actions:
        env.step(action)
        if render:
            env.render()


def run_together(commands: list[list[str]]) -> list[dict]:
    """Start one process per command, let each set up (imports, env, warm-up) until it calls
    `wait_for_go()`, then start all their timed parts at once; the JSON object each prints last."""
    procs = [subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for cmd in commands]
    for proc in procs:  # every one set up before any is timed
        while proc.stdout.readline().strip() != "ready":
            if proc.poll() is not None:
                raise RuntimeError(f"{' '.join(proc.args[:3])} exited ({proc.returncode}) before it was ready")
    for proc in procs:
        proc.stdin.write("go\n")
        proc.stdin.flush()
    return [json.loads(proc.communicate()[0].strip().splitlines()[-1]) for proc in procs]


def wait_for_go() -> None:
    """In a process of `run_together`: say it is set up, and return when all are."""
    print("ready", flush=True)
    sys.stdin.readline()


def together(runs: list[dict], episodes: int) -> dict:
    """Episodes/s and CPU s/episode of runs made at the same time (`wall_s`, `cpu_s` each)."""
    return {"episodes_per_s": episodes / max(r["wall_s"] for r in runs),
            "cpu_s_per_episode": sum(r["cpu_s"] for r in runs) / episodes}


def emit(report: dict, json_path: Path | None = None) -> None:
    """Print a benchmark's report as JSON on stdout, and also write it to `json_path` if given."""
    text = json.dumps(report, indent=1)
    print(text)
    if json_path:
        json_path.write_text(text + "\n")
