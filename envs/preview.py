"""Roll out a few random steps and save camera views: a quick look at an embodiment."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np


def preview_env(env_id: str, *, steps: int, image_size: int, seed: int, out: Path) -> dict[str, Any]:
    """Random actions for `steps` steps from reset(seed); one PNG per camera of the last frame."""
    import imageio.v3 as iio

    import envs

    start = time.perf_counter()
    env = envs.make(env_id, image_size=image_size)
    try:
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        done = 0
        for done in range(1, steps + 1):
            action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        images = {}
        for cam, frame in obs["images"].items():
            path = out / f"{env.env_spec.dirname}__{cam}.png"
            iio.imwrite(path, frame)
            images[cam] = str(path)
        return {
            "id": env_id,
            "steps": done,
            "state_dim": int(obs["state"].shape[0]),
            "success": bool(info["success"]),
            "task": info["task"],
            "images": images,
            "seconds": time.perf_counter() - start,
        }
    finally:
        env.close()


def contact_sheet(results: list[dict[str, Any]], path: Path) -> Path:
    """One PNG with a row per env and a column per camera, labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import imageio.v3 as iio
    import matplotlib.pyplot as plt

    cols = max((len(r["images"]) for r in results), default=1) or 1
    fig, axes = plt.subplots(len(results), cols, figsize=(2.6 * cols, 2.8 * len(results)), squeeze=False)
    for row, r in zip(axes, results):
        for ax in row:
            ax.axis("off")
        for ax, (cam, file) in zip(row, r["images"].items()):
            ax.imshow(iio.imread(file))
            ax.set_title(f"{r['id']}\n{cam}", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
