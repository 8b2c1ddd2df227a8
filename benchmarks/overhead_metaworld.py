"""What the farm's wrapper costs over Meta-World's own env class, same task, same actions.

    .venv/bin/python benchmarks/overhead_metaworld.py --steps 2000            # state only and render
    .venv/bin/python benchmarks/overhead_metaworld.py --steps 300 --render    # render only

Baseline: the task's `SawyerXYZEnv` class set up as Meta-World's MT1 benchmark does (goal observable)
and stepped directly, rendering with its own renderer (`render_mode="rgb_array"`, one camera). The
farm env does the same work through `envs.make`: one camera at the same size, and for the
like-for-like number Meta-World's own look (shadows, reflections); the farm's cheaper defaults
(no shadows, no reflections) are reported beside it. The two run in alternating blocks so that
load from other processes falls on both alike, and each rate comes from its least disturbed
(fastest) block; rates use CPU time (the software renderer's threads included), wall-clock rates
are reported too. Prints JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import envs  # noqa: E402  (sets MUJOCO_GL before mujoco is imported)
from benchmarks.timing import step_all, timed  # noqa: E402

TASK = "pick-place-v3"
CAMERA = "corner"
BLOCKS = 10


def native_env(render: bool, size: int):
    """Meta-World's env class with MT1's settings, its task vector drawn from a seeded RNG."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    kwargs = dict(render_mode="rgb_array", camera_name=CAMERA, width=size, height=size) if render else {}
    env = ALL_V3_ENVIRONMENTS[TASK](**kwargs)
    env._partially_observable = False
    del env.sawyer_observation_space
    env._set_task_called = True
    env._freeze_rand_vec, env.seeded_rand_vec = False, True
    env.max_path_length = np.iinfo(np.int64).max  # a long run without resets, as the farm env does
    env.np_random = np.random.default_rng(0)
    env.reset()
    return env


def farm_env(steps: int, render: bool, size: int, metaworld_look: bool):
    look = dict(shadows=True, reflections=True) if metaworld_look else {}
    env = envs.make(f"metaworld/sawyer/{TASK}", render_images=render, cameras=[CAMERA], image_size=size,
                    max_episode_steps=steps + 1, terminate_on_success=False, **look)
    env.reset(seed=0)
    return env


def measure(steps: int, render: bool, size: int = 128) -> dict:
    """Steps/s of Meta-World's env class and of `envs.make`'s env on the same `steps` actions."""
    if steps < BLOCKS:
        raise ValueError(f"steps must be >= {BLOCKS} (one per timing block), got {steps}")
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 4)).astype(np.float32)
    blocks = np.array_split(actions, BLOCKS)
    runs = {
        "native": (native_env(render, size), lambda env, a: step_all(env, a, render)),
        "farm": (farm_env(steps, render, size, metaworld_look=True), step_all),
    }
    if render:
        runs["farm_defaults"] = (farm_env(steps, render, size, metaworld_look=False), step_all)
    for env, block in runs.values():  # warm-up: GL context, first frame
        block(env, actions[:2])
    per_step = {name: [] for name in runs}  # (wall, cpu) seconds per step, one entry per block
    for chunk in blocks:
        for name, (env, block) in runs.items():
            per_step[name].append(np.array(timed(lambda: block(env, chunk))) / len(chunk))
    for env, _ in runs.values():
        env.close()
    return _report(steps, render, size, {name: np.min(times, axis=0) for name, times in per_step.items()})


def _report(steps: int, render: bool, size: int, best: dict) -> dict:
    rate = {name: {"steps_per_s_cpu": round(1 / t[1], 1), "steps_per_s_wall": round(1 / t[0], 1)}
            for name, t in best.items()}
    ratio = rate["farm"]["steps_per_s_cpu"] / rate["native"]["steps_per_s_cpu"]
    out = {
        "task": TASK,
        "steps": steps,
        "render": render,
        "image_size": size if render else None,
        "camera": CAMERA if render else None,
        **rate,
        "ratio_farm_to_native": round(ratio, 3),
        "overhead_percent": round((1 / ratio - 1) * 100, 1),
        "goal_overhead_percent": 10,
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2),
                    "python": platform.python_version(), "mujoco_gl": os.environ.get("MUJOCO_GL")},
    }
    if "farm_defaults" in rate:
        out["farm_defaults_speedup"] = round(rate["farm_defaults"]["steps_per_s_cpu"] / rate["native"]["steps_per_s_cpu"], 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="state-only steps (render runs use a tenth)")
    parser.add_argument("--render", action="store_true", help="only the render case")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()
    results = [] if args.render else [measure(args.steps, render=False)]
    render_steps = args.steps if args.render else max(BLOCKS, args.steps // 10)
    results.append(measure(render_steps, render=True, size=args.image_size))
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
