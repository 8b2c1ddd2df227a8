"""What the farm's wrapper costs over Gymnasium-Robotics' own env, same task, same actions.

    .venv/bin/python benchmarks/overhead_gymnasium.py --steps 2000     # Fetch push and Adroit door

Baseline: `gymnasium.make(<Gymnasium-Robotics id>)` stepped directly (its default wrappers included),
rendering with its own renderer (`render_mode="rgb_array"`, its default view) at the same size. The
farm env does the same work through `envs.make`, one camera, with shadows as the native scene has
them (like-for-like); the farm's default look (shadows off) is reported beside it. Both run with no
episode end in between, in alternating blocks so that load from other processes falls on both
alike; rates use CPU time (the software renderer's threads included). Prints JSON.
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

DEFAULT_ENV = "gymnasium/fetch/push"
BLOCKS = 10


def native_env(gym_id: str, steps: int, render: bool, size: int):
    import contextlib
    import io

    import gymnasium

    with contextlib.redirect_stderr(io.StringIO()):  # a version note printed on import
        import gymnasium_robotics
    gymnasium.register_envs(gymnasium_robotics)
    kwargs = dict(render_mode="rgb_array", width=size, height=size) if render else {}
    env = gymnasium.make(gym_id, max_episode_steps=steps + 10, **kwargs)
    env.reset(seed=0)
    return env


def farm_env(env_id: str, steps: int, render: bool, size: int, native_look: bool):
    spec = envs.spec(env_id)
    env = envs.make(env_id, render_images=render, cameras=[spec.embodiment.cameras[0]], image_size=size,
                    max_episode_steps=steps + 10, terminate_on_success=False, shadows=native_look)
    env.reset(seed=0)
    return env


def measure(steps: int, render: bool, env_id: str = DEFAULT_ENV, size: int = 128) -> dict:
    """Steps/s of the Gymnasium-Robotics env and of `envs.make`'s env on the same `steps` actions."""
    if steps < BLOCKS:
        raise ValueError(f"steps must be >= {BLOCKS} (one per timing block), got {steps}")
    gym_id = envs.spec(env_id).task.options["gym_id"]
    farm = farm_env(env_id, steps, render, size, native_look=True)
    native = native_env(gym_id, steps, render, size)
    # Native actions are the farm's without the slots the task lacks (Adroit's union of arm joints).
    farm_actions = np.random.default_rng(0).uniform(-1, 1, (steps,) + farm.action_space.shape).astype(np.float32)
    native_actions = np.stack([farm.unwrapped._native_action(a) for a in farm_actions])
    runs = {
        "native": (native, lambda a: step_all(native, a, render), native_actions),
        "farm": (farm, lambda a: step_all(farm, a), farm_actions),
    }
    if render:
        defaults = farm_env(env_id, steps, render, size, native_look=False)
        runs["farm_defaults"] = (defaults, lambda a: step_all(defaults, a), farm_actions)
    for _, block, actions in runs.values():  # warm-up: GL context, first frame
        block(actions[:2])
    totals = {name: np.zeros(2) for name in runs}
    for i in range(BLOCKS):
        for name, (_, block, actions) in runs.items():
            totals[name] += timed(lambda: block(np.array_split(actions, BLOCKS)[i]))
    for env, _, _ in runs.values():
        env.close()
    return _report(env_id, gym_id, steps, render, size, totals)


def _report(env_id: str, gym_id: str, steps: int, render: bool, size: int, totals: dict) -> dict:
    rate = {name: {"steps_per_s_cpu": round(steps / t[1], 1), "steps_per_s_wall": round(steps / t[0], 1)}
            for name, t in totals.items()}
    ratio = rate["farm"]["steps_per_s_cpu"] / rate["native"]["steps_per_s_cpu"]
    out = {
        "env": env_id,
        "native_env": gym_id,
        "steps": steps,
        "render": render,
        "image_size": size if render else None,
        **rate,
        "farm_steps_per_s": rate["farm"]["steps_per_s_cpu"],
        "native_steps_per_s": rate["native"]["steps_per_s_cpu"],
        "ratio_farm_to_native": round(ratio, 3),
        "overhead": round(1 - ratio, 3),
        "goal_overhead": 0.10,
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2),
                    "python": platform.python_version(), "mujoco_gl": os.environ.get("MUJOCO_GL")},
    }
    if "farm_defaults" in rate:
        out["farm_defaults_speedup"] = round(
            rate["farm_defaults"]["steps_per_s_cpu"] / rate["native"]["steps_per_s_cpu"], 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="state-only steps (render runs use a tenth)")
    parser.add_argument("--env", action="append", help=f"farm env ids (default {DEFAULT_ENV} and gymnasium/adroit/door)")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()
    results = []
    for env_id in args.env or [DEFAULT_ENV, "gymnasium/adroit/door"]:
        results.append(measure(args.steps, render=False, env_id=env_id))
        results.append(measure(max(BLOCKS, args.steps // 10), render=True, env_id=env_id, size=args.image_size))
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
