"""ManiSkill3: steps/s through `envs.make` versus `gym.make` of the same ManiSkill env, one run.

    .venv/bin/python benchmarks/overhead_maniskill.py [--steps N] [--render]

Both envs run Panda PickCube-v1 (panda_wristcam, pd_joint_pos, physx_cpu, CPU rendering) with the
same joint-target sequence. Only `step` calls are timed, in alternating blocks so that load from
other processes falls on both sides alike; rates are per CPU second of this process (lavapipe's
render threads included), with wall-clock rates alongside.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ENV_ID = "maniskill/panda/PickCube-v1"
BLOCK = 20  # steps per timed block; blocks alternate between the two envs
IMAGE_SIZE = 128


def wiggle(home: np.ndarray, t: int) -> np.ndarray:
    """A smooth joint-target path around the rest pose (gripper open), the same for both envs."""
    action = home.copy()
    action[:7] += 0.15 * np.sin(t / 8.0 + np.arange(7))
    return action.astype(np.float32)


def native_env(render: bool):
    """The ManiSkill env as its users make it, configured as the farm configures it."""
    from envs.rendering import vulkan_icd

    vulkan_icd()
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401

    return gym.make(
        "PickCube-v1", robot_uids="panda_wristcam", obs_mode="rgb" if render else "state",
        control_mode="pd_joint_pos", num_envs=1, sim_backend="physx_cpu", render_backend="cpu",
        sensor_configs=dict(width=IMAGE_SIZE, height=IMAGE_SIZE), reconfiguration_freq=1,
        max_episode_steps=10**6,
    )


class Timed:
    """Steps one env with the wiggle path, resetting when an episode ends; times only `step`."""

    def __init__(self, env, home: np.ndarray) -> None:
        self.env, self.home, self.t = env, home, 0
        self.cpu = self.wall = 0.0
        self.steps = 0
        env.reset(seed=0)

    def run(self, n: int) -> None:
        for _ in range(n):
            action = wiggle(self.home, self.t)
            c, w = time.process_time(), time.perf_counter()
            _, _, terminated, truncated, _ = self.env.step(action)
            self.cpu += time.process_time() - c
            self.wall += time.perf_counter() - w
            self.steps += 1
            self.t += 1
            if bool(terminated) or bool(truncated):
                self.env.reset(seed=self.t)


def measure(steps: int, render: bool) -> dict:
    """Farm vs native steps/s (per CPU second) for `steps` steps each; overhead = 1 - farm/native."""
    import envs

    farm = envs.make(ENV_ID, render_images=render, image_size=IMAGE_SIZE)
    native = native_env(render)
    home = farm.reset(seed=0)[0]["state"][:8].copy()
    home[7] = 1.0  # the state's 8th entry is a finger position; the action's is the open gripper
    sides = {"farm": Timed(farm, home), "native": Timed(native, home)}
    for side in sides.values():
        side.run(3)  # first steps pay one-off costs (render pipelines, caches)
        side.cpu = side.wall = 0.0
        side.steps = 0
    done = 0
    while done < steps:
        n = min(BLOCK, steps - done)
        for side in sides.values():
            side.run(n)
        done += n
    farm.close()
    native.close()
    rate = {k: s.steps / max(s.cpu, 1e-9) for k, s in sides.items()}
    wall = {k: s.steps / max(s.wall, 1e-9) for k, s in sides.items()}
    return {
        "env": ENV_ID,
        "render": render,
        "image_size": IMAGE_SIZE if render else None,
        "steps": steps,
        "farm_steps_per_s": round(rate["farm"], 2),
        "native_steps_per_s": round(rate["native"], 2),
        "overhead": round(1.0 - rate["farm"] / rate["native"], 4),
        "farm_wall_steps_per_s": round(wall["farm"], 2),
        "native_wall_steps_per_s": round(wall["native"], 2),
        "wall_overhead": round(1.0 - wall["farm"] / wall["native"], 4),
        "rate_basis": "process CPU seconds of step calls",
        "cpu_count": os.cpu_count(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per env")
    parser.add_argument("--render", action="store_true", help="with the two 128 px cameras")
    args = parser.parse_args()
    print(json.dumps(measure(args.steps, args.render), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
