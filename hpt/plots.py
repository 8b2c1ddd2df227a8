"""The loss-curve PNG of a training run."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from generators.dataset.atomic import atomic_path


def plot_losses(history: list[dict], path: Path) -> None:
    """Training loss (raw and smoothed) and per-dataset validation loss against step, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    steps = np.array([h["step"] for h in history])
    loss = np.array([h["loss"] for h in history])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, loss, alpha=0.3, lw=0.8, label="train")
    w = max(1, len(loss) // 50)
    if w > 1:
        smooth = np.convolve(loss, np.ones(w) / w, mode="valid")
        ax.plot(steps[w - 1:], smooth, lw=1.5, label=f"train (mean of {w})")
    val_steps = [h for h in history if h.get("val")]
    for env in sorted({e for h in val_steps for e in h["val"]}):
        pts = [(h["step"], h["val"][env]) for h in val_steps if env in h["val"]]
        ax.plot(*zip(*pts), marker="o", ms=3, label=f"val {env}")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path, ".tmp.png") as tmp:  # savefig picks the format from the last suffix
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
