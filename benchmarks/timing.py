"""Timing pieces shared by the benchmarks (wall and CPU time of the same block)."""
from __future__ import annotations

import time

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
