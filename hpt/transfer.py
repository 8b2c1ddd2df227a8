"""Initialising a policy from a pre-trained checkpoint (ours or an official one) for transfer."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from hpt.checkpoint import CONFIG, WEIGHTS, check_checkpoint, read_config, read_weights
from hpt.official import is_official, load_official_trunk, read_official_config, strict_match, trunk_dims, trunk_state
from hpt.tensor_files import CheckpointMismatch, check_keys


def init_kind(path: str | os.PathLike) -> str:
    """"farm" (config.json + model.safetensors) or "official" (trunk.pth/model.pth + config.yaml)."""
    p = Path(path)
    if (p / CONFIG).is_file():
        return "farm"
    if is_official(p):
        return "official"
    raise FileNotFoundError(f"--init {p}: neither an HPT checkpoint directory ({CONFIG} + {WEIGHTS}) nor an official "
                            f"one (trunk.pth or model.pth + config.yaml)")


def check_init(path: str | os.PathLike) -> str:
    """The kind of `--init` checkpoint `path`; a damaged farm checkpoint is refused now, before any
    data is loaded (hpt.checkpoint.check_checkpoint)."""
    kind = init_kind(path)
    if kind == "farm":
        check_checkpoint(path)
    return kind


def init_trunk_dims(path: str | os.PathLike) -> tuple[int, int, int]:
    """(embed_dim, num_blocks, num_heads) of the trunk stored at `path`, from its own config."""
    if init_kind(path) == "farm":
        c = read_config(path)
        return c.embed_dim, c.num_blocks, c.num_heads
    p = Path(path)
    directory = p.parent if p.is_file() else p
    return trunk_dims(read_official_config(directory), str(directory / "config.yaml"))


def _copy_matching(policy, state: dict, prefix: str) -> bool:
    """Copy `prefix*` tensors into the policy if they match exactly; False if the shapes differ."""
    sub = {k: v for k, v in state.items() if k.startswith(prefix)}
    mine = {k: v for k, v in policy.state_dict().items() if k.startswith(prefix)}
    if not sub or not mine:
        return False
    try:
        check_keys(mine, sub, "init checkpoint", prefix)
    except CheckpointMismatch:
        return False
    policy.load_state_dict(sub, strict=False)
    return True


def load_init(policy, path: str | os.PathLike) -> dict[str, Any]:
    """Load the trunk strictly; reuse stems/heads (and a trained encoder) of embodiments both know."""
    if policy.config.no_trunk:
        raise ValueError("--no-trunk trains stem -> head without a trunk; an --init checkpoint would be ignored, drop one")
    report: dict[str, Any] = {"init": str(path), "kind": init_kind(path), "reused": []}
    if report["kind"] == "official":
        trunk = load_official_trunk(path)
        strict_match(policy.trunk["trunk"], trunk.state_dict(), str(path))
        return report
    state = read_weights(path)
    strict_match(policy.trunk["trunk"], trunk_state(state), f"{path}/{WEIGHTS}")
    for domain in policy.config.embodiments:
        parts = [f"stems.{domain}_", f"heads.{domain}.", f"action_tokens.{domain}"]
        if all(_copy_matching(policy, state, p) or not any(k.startswith(p) for k in policy.state_dict()) for p in parts):
            report["reused"].append(domain)
    if "image" in policy.encoders and not policy.encoders["image"].frozen:
        _copy_matching(policy, state, "encoders.image.")
    return report
