"""`farm train`: pre-training on many farm datasets, transfer to new embodiments, resume.

One stem and head per embodiment, one shared trunk; each batch comes from one dataset, picked with
probability proportional to sqrt(its size); AdamW with linear warm-up then cosine decay; periodic
validation loss on held-out episodes of every dataset; checkpoints that `hpt.Policy.load` reads.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from generators.dataset import read_manifest
from generators.dataset.lock import OutputLock
from hpt.augment import augment_batch, check_augment, default_augment
from hpt.checkpoint import (CONFIG, TRAIN_STATE, check_checkpoint, head_problem, load_train_state, pick_device,
                            save_checkpoint)
from hpt.config import ModelConfig
from hpt.data import (DomainData, Mixture, check_same_embodiment, fit_normalizers, load_domain_data, open_dataset,
                      to_tensors, verify_training_data)
from hpt.encoders import ENCODERS, build_encoder
from hpt.heads import HEADS, head_config
from hpt.plots import plot_losses
from hpt.policy import Policy
from hpt.provenance import read_training_record, training_record
from hpt.train_log import METRICS, TrainingLog, check_loggers
from hpt.transfer import check_init, init_trunk_dims, load_init


@dataclass
class TrainConfig:
    """Everything one `farm train` run needs."""

    data: list[str]
    out: str
    model: str = "small"
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_steps: int | None = None  # None: 10% of the steps, at most 1000
    min_lr: float = 1e-6
    grad_clip: float | None = 1.0
    val_every: int = 200
    val_batches: int = 4
    save_every: int = 1000
    seed: int = 0
    device: str | None = None
    init: str | None = None
    freeze_trunk: bool = False
    no_trunk: bool = False
    head: str = "mlp"
    head_options: dict[str, Any] = field(default_factory=dict)  # settings of the head's Config (hpt.heads)
    encoder: str = "resnet18"
    encoder_weights: str | None = None
    pooling: str = "mean"
    observation_horizon: int = 2
    action_horizon: int = 8
    num_blocks: int | None = None  # override the size's depth (tiny test models)
    resume: bool = False
    progress: bool = True
    threads: int | None = None  # torch CPU threads; None: hpt.train.default_threads()
    augment: str | None = None  # hpt.augment.AUGMENTS; None: shift for a trainable encoder, else none
    tensorboard: bool = True  # event files in `out` (hpt.train_log)
    wandb: bool = False  # a Weights & Biases run (needs the wandb package)
    wandb_project: str = "hpt-farm"
    extra: dict[str, Any] = field(default_factory=dict)


def check_inputs(cfg: TrainConfig) -> None:
    """Every user error found before any data is loaded."""
    if not cfg.data:
        raise ValueError("no --data given; pass one or more dataset directories written by `farm generate`")
    for d in cfg.data:
        open_dataset(d)
    if cfg.steps <= 0 or cfg.batch_size <= 0:
        raise ValueError(f"--steps ({cfg.steps}) and --batch-size ({cfg.batch_size}) must be positive")
    check_loggers(cfg.tensorboard, cfg.wandb)
    if cfg.head not in HEADS:
        raise ValueError(f"unknown --head {cfg.head!r}; choose one of {', '.join(HEADS)}")
    head_config(head_json(cfg))  # unknown settings
    problem = head_problem(head_json(cfg), f"--head-option {cfg.head}")
    if problem:
        raise ValueError(f"{problem}; values are JSON, e.g. --head-option widths=[512,256]")
    if cfg.encoder != "none" and cfg.encoder not in ENCODERS:
        raise ValueError(f"unknown --encoder {cfg.encoder!r}; choose one of none, {', '.join(sorted(ENCODERS))}")
    if cfg.augment is not None and not cfg.resume:
        check_augment(cfg.augment, cfg.encoder != "none" and not ENCODERS[cfg.encoder].frozen)
    out = Path(cfg.out)
    if (out / CONFIG).is_file() and not cfg.resume:
        raise ValueError(f"--out {out} already holds a checkpoint; pass --resume to continue it, or choose another --out")
    if cfg.resume and cfg.init:
        raise ValueError("--resume continues --out's own checkpoint; drop --init")
    if cfg.resume and (out / CONFIG).is_file():
        check_checkpoint(out)
        if not (out / TRAIN_STATE).is_file():  # without it, training would restart at step 0 over the weights
            raise ValueError(f"--resume: {out} holds a checkpoint but no {TRAIN_STATE} to continue from; train into "
                             f"a new --out with --init {out} to start from its weights")
    if cfg.init:
        check_init(cfg.init)
        if cfg.no_trunk:
            raise ValueError("--no-trunk trains stem -> head without a trunk; drop --init (or --no-trunk)")
    if cfg.freeze_trunk and not cfg.init and not cfg.resume:
        raise ValueError("--freeze-trunk needs a pre-trained trunk; pass --init CKPT")
    for d in cfg.data:  # last: it reads every shard, so argument mistakes are reported first
        verify_training_data(d)


def head_json(cfg: TrainConfig) -> dict[str, Any]:
    """The head `cfg` asks for, in its config.json form."""
    return {"kind": cfg.head, **cfg.head_options}


def build_model_config(cfg: TrainConfig, datasets: list[DomainData]) -> ModelConfig:
    dims: dict[str, int] = {}
    if cfg.init:
        d, n, h = init_trunk_dims(cfg.init)
        dims = {"embed_dim": d, "num_blocks": n, "num_heads": h}  # the trunk's own config, not --model
    elif cfg.num_blocks is not None:
        dims = {"num_blocks": cfg.num_blocks}
    return ModelConfig(
        size=cfg.model, **dims, no_trunk=cfg.no_trunk, head=head_config(head_json(cfg)), encoder=cfg.encoder,
        pooling=cfg.pooling,
        observation_horizon=cfg.observation_horizon, action_horizon=cfg.action_horizon,
        embodiments=check_same_embodiment(datasets), augment=cfg.augment, **cfg.extra,
    )


def default_threads() -> int:
    """Torch CPU threads when --threads is not given: the cores the last minute left idle, at least one.

    The farm trains beside generation and evaluation; an intra-op thread per core then waits for
    cores that are busy, and (spinning) burns the CPU it waits for. A thread per idle core does not.
    """
    cores = os.cpu_count() or 1
    busy = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return max(1, min(cores, int(cores - busy + 0.5)))


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warm-up from 0, then cosine decay to `min_ratio`."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def make_optimizer(policy: Policy, cfg: TrainConfig):
    trunk = [p for p in policy.trunk.parameters() if p.requires_grad]
    trunk_ids = {id(p) for p in policy.trunk.parameters()}
    rest = [p for p in policy.parameters() if p.requires_grad and id(p) not in trunk_ids]
    groups = [g for g in ({"params": trunk}, {"params": rest}) if g["params"]]
    opt = torch.optim.AdamW(groups, lr=cfg.lr, eps=1e-7, weight_decay=cfg.weight_decay)
    warmup = cfg.warmup_steps if cfg.warmup_steps is not None else min(1000, cfg.steps // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: lr_factor(s, max(1, warmup), cfg.steps, cfg.min_lr / cfg.lr))
    return opt, sched


@torch.no_grad()
def validate(policy: Policy, datasets: list[DomainData], cfg: TrainConfig, device: torch.device) -> dict[str, float]:
    """Mean loss on held-out episodes, per dataset (env id)."""
    was_training = policy.training
    policy.eval()
    rng = np.random.default_rng(cfg.seed + 1)
    out = {}
    for d in datasets:
        if not len(d.val_index):
            continue
        losses = []
        for _ in range(cfg.val_batches):
            rows = d.val_index[rng.integers(0, len(d.val_index), cfg.batch_size)]
            batch = to_tensors(d.batch(rows, cfg.observation_horizon, cfg.action_horizon), device)
            losses.append(float(policy.compute_loss(d.domain, batch)))
        out[d.env_id] = float(np.mean(losses))
    policy.train(was_training)
    return out


def prepare(cfg: TrainConfig, device: torch.device):
    """Datasets, policy (fresh, from --init, or resumed), optimiser and scheduler, first step."""
    resumed = load_train_state(cfg.out) if cfg.resume else None
    if resumed is not None:
        policy = Policy.load(cfg.out, device, optimize=None)
        c = policy.config
        cfg.observation_horizon, cfg.action_horizon, cfg.encoder = c.observation_horizon, c.action_horizon, c.encoder
        cfg.augment = c.augment
        encoder = policy.encoders["image"] if policy.uses_images else None
    else:
        # check_inputs opened every dataset already; the manifests alone say which have cameras.
        if cfg.encoder != "none" and not any(read_manifest(d).get("cameras") for d in cfg.data):
            cfg.encoder = "none"  # state-only datasets: no vision encoder (nor its weights) is needed
        encoder = build_encoder(cfg.encoder, weights=cfg.encoder_weights)
        if cfg.augment is None:
            cfg.augment = default_augment(cfg.encoder, encoder is None or encoder.frozen)
    datasets = [load_domain_data(d, encoder, device, cfg.seed) for d in cfg.data]
    if resumed is not None:
        unknown = sorted({d.domain for d in datasets} - set(policy.config.embodiments))
        if unknown:
            raise ValueError(f"--resume: {cfg.out} has no stems for {unknown}; resume with the run's original --data")
    else:
        policy = Policy(build_model_config(cfg, datasets), fit_normalizers(datasets, "limits"), encoder=encoder)
        if cfg.init:
            print(json.dumps({"transfer": load_init(policy, cfg.init)}))
    policy.freeze_trunk(cfg.freeze_trunk)
    policy.to(device).train()
    opt, sched = make_optimizer(policy, cfg)
    step = 0
    if resumed is not None:
        opt.load_state_dict(resumed["optimizer"])
        sched.load_state_dict(resumed["scheduler"])
        step = int(resumed["step"])
    return datasets, policy, opt, sched, step


def save(policy: Policy, cfg: TrainConfig, opt, sched, step: int, history: list[dict], trained_on: dict) -> None:
    save_checkpoint(policy, cfg.out, {"step": step, "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                                      "train_config": asdict(cfg)}, trained_on=trained_on)
    plot_losses(history, Path(cfg.out) / "loss_curve.png")


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Run training; returns a summary (first/last train loss, last validation losses, samples/s)."""
    with OutputLock(cfg.out, "farm train"):  # first: a second run into --out is refused before any work
        return _train(cfg)


def _train(cfg: TrainConfig) -> dict[str, Any]:
    check_inputs(cfg)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.set_num_threads(cfg.threads or default_threads())
    device = pick_device(cfg.device)
    trained_on = training_record(cfg.data, cfg.init, read_training_record(cfg.out) if cfg.resume else None)
    datasets, policy, opt, sched, step = prepare(cfg, device)
    mixture = Mixture(datasets, cfg.batch_size, cfg.seed + step)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    history = [json.loads(line) for line in (out / METRICS).read_text().splitlines()] if cfg.resume and (out / METRICS).exists() else []
    params = [p for g in opt.param_groups for p in g["params"]]
    bar = tqdm(total=cfg.steps, initial=step, desc="farm train", disable=not cfg.progress, dynamic_ncols=True)
    rate = None
    shifts = torch.Generator().manual_seed(cfg.seed + step)
    with TrainingLog(out, asdict(cfg), cfg.tensorboard, cfg.wandb, cfg.wandb_project) as log:
        while step < cfg.steps:
            t0 = time.perf_counter()
            data, rows = mixture.sample()
            batch = to_tensors(data.batch(rows, cfg.observation_horizon, cfg.action_horizon), device)
            batch = augment_batch(batch, cfg.augment, shifts)
            loss = policy.compute_loss(data.domain, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            sched.step()
            step += 1
            sps = cfg.batch_size / (time.perf_counter() - t0)
            rate = sps if rate is None else 0.9 * rate + 0.1 * sps
            record: dict[str, Any] = {"step": step, "loss": loss.item(), "lr": sched.get_last_lr()[0],
                                      "samples_per_s": round(sps, 1), "env_id": data.env_id}
            if step % cfg.val_every == 0 or step == cfg.steps:
                record["val"] = validate(policy, datasets, cfg, device)
            history.append(record)
            log.write(record)
            bar.set_postfix(loss=f"{record['loss']:.4f}", samples_s=f"{rate:.0f}")
            bar.update(1)
            if step % cfg.save_every == 0 or step == cfg.steps:
                save(policy, cfg, opt, sched, step, history, trained_on)
                log.flush()
    bar.close()
    losses = [h["loss"] for h in history]
    k = max(1, min(10, len(losses) // 5))
    return {
        "out": str(out), "steps": step, "first_loss": float(np.mean(losses[:k])), "last_loss": float(np.mean(losses[-k:])),
        "val": next((h["val"] for h in reversed(history) if "val" in h), {}), "samples_per_s": round(rate or 0.0, 1),
        "device": str(device), "parameters": sum(p.numel() for p in policy.parameters()),
    }
