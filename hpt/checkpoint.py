"""Checkpoint directories: config.json, model.safetensors, normalizers.json, train_state.pt (optional)."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from hpt.config import ModelConfig
from hpt.normalizer import Normalizer

FORMAT = "hpt-farm-policy"
FORMAT_VERSION = 1
CONFIG, WEIGHTS, NORMALIZERS, TRAIN_STATE = "config.json", "model.safetensors", "normalizers.json", "train_state.pt"


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_checkpoint(policy, directory: str | os.PathLike, train_state: dict[str, Any] | None = None,
                    trained_on: dict[str, Any] | None = None) -> Path:
    """Write the policy (and optionally the optimiser/scheduler state) to `directory`; `trained_on`
    (hpt.provenance) goes into config.json."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in policy.state_dict().items()}
    _write_atomic(d / WEIGHTS, lambda p: save_file(state, str(p), metadata={"format": FORMAT}))
    norms = {dom: {k: n.to_json() for k, n in v.items()} for dom, v in policy.normalizers.items()}
    _write_atomic(d / NORMALIZERS, lambda p: p.write_text(json.dumps(norms, indent=1)))
    if train_state is not None:
        _write_atomic(d / TRAIN_STATE, lambda p: torch.save(train_state, p))
    # config.json last: a directory with a config.json is a complete checkpoint.
    config = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": policy.config.to_json()}
    if trained_on is not None:
        config["trained_on"] = trained_on
    _write_atomic(d / CONFIG, lambda p: p.write_text(json.dumps(config, indent=1)))
    return d


def read_config(directory: str | os.PathLike) -> ModelConfig:
    path = Path(directory) / CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; {directory} is not an HPT checkpoint directory (farm train --out writes one)")
    data = json.loads(path.read_text())
    if data.get("format") != FORMAT:
        raise ValueError(f"{path}: format {data.get('format')!r} is not {FORMAT!r}")
    return ModelConfig.from_json(data["model"])


def read_normalizers(directory: str | os.PathLike) -> dict[str, dict[str, Normalizer]]:
    data = json.loads((Path(directory) / NORMALIZERS).read_text())
    return {dom: {k: Normalizer.from_json(n) for k, n in v.items()} for dom, v in data.items()}


def pick_device(device: str | torch.device | None) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def load_checkpoint(directory: str | os.PathLike, device: str | torch.device | None = None,
                    execute_steps: int | None = None, temporal_ensemble: bool = False, optimize: str | None = "trace"):
    """The policy stored in `directory`, every tensor loaded strictly, in eval mode.

    `optimize`: "trace" (default), "compile" or None; see hpt.fast (eager remains the fallback)."""
    from hpt.policy import Policy

    config = read_config(directory)
    policy = Policy(config, read_normalizers(directory), pretrained_encoder=False)
    state = load_file(str(Path(directory) / WEIGHTS))
    result = policy.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(f"{directory}/{WEIGHTS} does not match its config.json: missing {result.missing_keys[:10]}, "
                         f"unexpected {result.unexpected_keys[:10]}")
    if execute_steps is not None:
        policy.execute_steps = max(1, int(execute_steps))
    policy.temporal_ensemble = temporal_ensemble
    policy = policy.to(pick_device(device)).eval()
    return policy.optimize(optimize)


def load_train_state(directory: str | os.PathLike) -> dict[str, Any] | None:
    path = Path(directory) / TRAIN_STATE
    return torch.load(path, map_location="cpu", weights_only=False) if path.is_file() else None
