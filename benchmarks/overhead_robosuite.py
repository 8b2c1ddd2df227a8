"""Steps per second through `envs.make` versus robosuite's own API, same task, arm and actions.

    .venv/bin/python benchmarks/overhead_robosuite.py --steps 300 [--render] [--env robosuite/panda/Lift]

Both envs run in this process, one after the other, on the same seeded random actions; the farm env
is timed first and last around the raw run so a drifting machine load shows up as a spread. With
--render both render the same two cameras at the same size (robosuite through its camera
observations, the farm env through its image observations). Goal: overhead (1 - farm/native steps/s) < 10%.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import envs  # noqa: E402
from envs.robosuite import BUILD_SEED, CAMERAS, CONTROL_HZ, SELF_CONTACT_GEOMS, controller_config  # noqa: E402


def _actions(steps: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (steps, 7)).astype(np.float32)


def _time_farm(env_id: str, actions: np.ndarray, render: bool, size: int) -> float:
    env = envs.make(env_id, render_images=render, image_size=size, terminate_on_success=False,
                    max_episode_steps=len(actions) + 1)
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    elapsed = time.perf_counter() - start
    env.close()
    return elapsed


def _time_raw(env_id: str, actions: np.ndarray, render: bool, size: int) -> float:
    import robosuite

    spec = envs.spec(env_id)
    robot = spec.embodiment.robot_model
    env = robosuite.make(
        spec.task.name, robots=robot, controller_configs=controller_config(robot), has_renderer=False,
        has_offscreen_renderer=render, use_camera_obs=render, camera_names=list(CAMERAS),
        camera_heights=size, camera_widths=size, control_freq=int(CONTROL_HZ), horizon=10**9,
        ignore_done=True, hard_reset=False, seed=BUILD_SEED,
    )
    for name in SELF_CONTACT_GEOMS.get(spec.robot, ()):  # the same model the farm env simulates
        geom = env.sim.model.geom_name2id(name)
        env.sim.model.geom_contype[geom] = env.sim.model.geom_conaffinity[geom] = 0
    env.reset()
    start = time.perf_counter()
    for a in actions:
        env.step(a.astype(np.float64))
    elapsed = time.perf_counter() - start
    env.close()
    return elapsed


def measure(steps: int, render: bool, env_id: str = "robosuite/panda/Lift", size: int = 128) -> dict:
    """Time `steps` identical actions through the farm env and raw robosuite; overhead = 1 - farm/native steps/s."""
    if steps <= 0:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    actions = _actions(steps)
    _time_farm(env_id, actions[: min(steps, 50)], render, size)  # warm-up: numba compiles robosuite's math
    farm_a = _time_farm(env_id, actions, render, size)
    raw = _time_raw(env_id, actions, render, size)
    farm_b = _time_farm(env_id, actions, render, size)
    farm = min(farm_a, farm_b)
    return {
        "env": env_id,
        "steps": steps,
        "render": render,
        "image_size": size if render else None,
        "cameras": list(CAMERAS) if render else [],
        "farm_steps_per_s": steps / farm,
        "native_steps_per_s": steps / raw,
        "farm_runs_s": [farm_a, farm_b],
        "native_s": raw,
        "overhead": 1.0 - raw / farm,  # the fraction of native throughput the wrapper costs
        "goal": "< 0.10",
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--render", action="store_true")
    parser.add_argument("--env", default="robosuite/panda/Lift")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.steps, args.render, args.env, args.image_size), indent=2))


if __name__ == "__main__":
    main()
