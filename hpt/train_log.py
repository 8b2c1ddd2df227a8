"""Where `farm train` reports each step: metrics.jsonl (always), TensorBoard event files in the
checkpoint directory (default) and Weights & Biases (when installed and asked for).

The same scalars go to each: `train/loss`, `train/lr`, `train/samples_per_s` every step, and at each
validation `val/loss` (the mean over datasets) and `val/loss/<env id>`; the step is the optimiser step,
so a `--resume`d run continues its curves where they stopped.
"""
from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path
from typing import Any

METRICS = "metrics.jsonl"
TENSORBOARD_PIN = "tensorboard==2.21.0"  # requirements.lock's


def check_loggers(tensorboard: bool, wandb: bool) -> None:
    """ValueError naming the package to install when a logger that was asked for is not importable."""
    if tensorboard and importlib.util.find_spec("tensorboard") is None:
        raise ValueError(f"TensorBoard logging needs the tensorboard package, which is not installed here; "
                         f"pip install {TENSORBOARD_PIN}, or pass --no-tensorboard")
    if wandb and importlib.util.find_spec("wandb") is None:
        raise ValueError("--wandb needs the wandb package, which is not installed here; pip install wandb, "
                         "or drop --wandb")


def scalars(record: dict[str, Any]) -> dict[str, float]:
    """The scalars of one metrics.jsonl record, by tag."""
    out = {"train/loss": record["loss"], "train/lr": record["lr"], "train/samples_per_s": record["samples_per_s"]}
    val = record.get("val") or {}
    if val:
        out["val/loss"] = sum(val.values()) / len(val)
        out.update({f"val/loss/{env_id}": loss for env_id, loss in val.items()})
    return out


class TrainingLog:
    """One run's loggers; `write(record)` each step, `flush()` at each checkpoint, `close()` at the end."""

    def __init__(self, out: str | os.PathLike, run_config: dict[str, Any], tensorboard: bool = True,
                 wandb: bool = False, wandb_project: str = "hpt-farm"):
        self.out = Path(out)
        self.jsonl = open(self.out / METRICS, "a")
        self.tensorboard = self.wandb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(log_dir=str(self.out))
        if wandb:
            import wandb as wandb_module

            # W&B's own settings (WANDB_MODE=offline, ...) apply; its files go under --out.
            self.wandb = wandb_module.init(project=wandb_project, name=self.out.name, dir=str(self.out),
                                           config=run_config)

    def write(self, record: dict[str, Any]) -> None:
        self.jsonl.write(json.dumps(record) + "\n")
        values = scalars(record)
        if self.tensorboard is not None:
            for tag, value in values.items():
                self.tensorboard.add_scalar(tag, value, record["step"])
        if self.wandb is not None:
            self.wandb.log(values, step=record["step"])

    def flush(self) -> None:
        self.jsonl.flush()
        if self.tensorboard is not None:
            self.tensorboard.flush()

    def close(self) -> None:
        self.jsonl.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
        if self.wandb is not None:
            self.wandb.finish()

    def __enter__(self) -> "TrainingLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
