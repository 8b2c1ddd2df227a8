"""Official HPT checkpoints (trunk.pth, model.pth + config.yaml, as published for hpt-small/base/
large/xlarge): strict loading, and exporting our trunks in the same format.

The official trunk is a ModuleDict entry named "trunk", so trunk.pth keys are
`trunk.blocks.{i}.attn.in_proj_weight`, ... and model.pth keys `trunk.trunk.blocks...`,
`stems.<domain>_<modality>...`, `heads.<domain>...`, `normalizer.<domain>.params_dict...`.
Loading here never drops a tensor silently: every trunk tensor must match by name and shape, and
depth/width/heads come from the checkpoint's own config.yaml.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from hpt.checkpoint import torch_load_safely
from hpt.config import EmbodimentConfig, ModelConfig, TRUNK_SIZES
from hpt.normalizer import Normalizer
from hpt.trunk import Trunk

TRUNK_FILE, MODEL_FILE, CONFIG_FILE = "trunk.pth", "model.pth", "config.yaml"
# Parameters the official Policy creates but its forward never reads.
UNUSED_OFFICIAL = ("modalities_tokens.",)


class CheckpointMismatch(ValueError):
    """A checkpoint's tensors do not match the module they are loaded into."""


def is_official(path: str | os.PathLike) -> bool:
    p = Path(path)
    return p.is_file() and p.suffix == ".pth" or (p / TRUNK_FILE).is_file() or (p / MODEL_FILE).is_file()


def read_official_config(directory: str | os.PathLike) -> dict[str, Any]:
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; an official HPT checkpoint needs the config.yaml published with it "
                                f"(its network.embed_dim/num_blocks/num_heads define the trunk)")
    return yaml.safe_load(path.read_text()) or {}


def trunk_dims(cfg: dict[str, Any], source: str) -> tuple[int, int, int]:
    net = cfg.get("network") or {}
    try:
        return int(net["embed_dim"]), int(net["num_blocks"]), int(net["num_heads"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{source}: network.embed_dim/num_blocks/num_heads missing or not integers") from exc


def strict_match(module: torch.nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """Load every tensor of `state` into `module`, or raise CheckpointMismatch listing what differs."""
    check_keys(module.state_dict(), state, source, "the trunk")
    module.load_state_dict(state, strict=True)


def check_keys(expected: dict[str, torch.Tensor], state: dict[str, torch.Tensor], source: str, what: str) -> None:
    """Raise CheckpointMismatch listing missing, unexpected and mis-shaped keys."""
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
              for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or shapes:
        parts = [f"{source} does not match {what}"]
        if missing:
            parts.append(f"missing {len(missing)} keys: {missing[:8]}")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys: {unexpected[:8]}")
        if shapes:
            parts.append(f"wrong shapes: {shapes[:8]}")
        raise CheckpointMismatch("; ".join(parts))


def _torch_load(path: Path) -> dict[str, torch.Tensor]:
    state = torch_load_safely(path, "download the official checkpoint file again")
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not a state dict")
    return state


def trunk_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Trunk tensors from a trunk.pth (`trunk.` prefix), a model.pth (`trunk.trunk.`) or a bare trunk state."""
    for prefix in ("trunk.trunk.", "trunk."):
        if any(k.startswith(prefix) for k in state):
            return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    return dict(state)


def load_official_trunk(path: str | os.PathLike, drop_path: float = 0.0) -> Trunk:
    """A Trunk from an official directory (trunk.pth or model.pth + config.yaml) or a .pth file beside its config.yaml."""
    p = Path(path)
    directory, file = (p.parent, p) if p.is_file() else (p, p / TRUNK_FILE if (p / TRUNK_FILE).is_file() else p / MODEL_FILE)
    if not file.is_file():
        raise FileNotFoundError(f"{p}: neither {TRUNK_FILE} nor {MODEL_FILE} found there")
    d, n, h = trunk_dims(read_official_config(directory), str(directory / CONFIG_FILE))
    trunk = Trunk(d, n, h, drop_path)
    strict_match(trunk, trunk_state(_torch_load(file)), str(file))
    return trunk


def size_name(embed_dim: int, num_blocks: int, num_heads: int) -> str:
    for name, dims in TRUNK_SIZES.items():
        if dims == (embed_dim, num_blocks, num_heads):
            return name
    return "small"  # explicit dims override the named size


def export_official_trunk(trunk: Trunk, directory: str | os.PathLike, extra: dict[str, Any] | None = None) -> Path:
    """Write trunk.pth (official key layout) and a config.yaml that names its dimensions."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = {f"trunk.{k}": v.detach().cpu().clone() for k, v in trunk.state_dict().items()}
    torch.save(state, d / TRUNK_FILE)
    cfg = {"network": {"_target_": "hpt.models.policy.Policy", "embed_dim": trunk.embed_dim,
                       "num_blocks": trunk.num_blocks, "num_heads": trunk.num_heads, **(extra or {})}}
    (d / CONFIG_FILE).write_text(yaml.safe_dump(cfg, sort_keys=False))
    return d


# ---- full official model.pth -> hpt.Policy ------------------------------------------------------
def _official_normalizer(state: dict[str, torch.Tensor], domain: str, key: str, dim: int) -> Normalizer:
    base = f"normalizer.{domain}.params_dict.{key}."
    if base + "scale" not in state:
        return Normalizer(np.ones(dim, np.float32), np.zeros(dim, np.float32), {})
    stats = {s: state[f"{base}input_stats.{s}"].float().tolist() for s in ("min", "max", "mean", "std")
             if f"{base}input_stats.{s}" in state}
    return Normalizer(state[base + "scale"].float().numpy(), state[base + "offset"].float().numpy(), stats)


def official_model_config(cfg: dict[str, Any], state: dict[str, torch.Tensor], domain: str,
                          cameras: list[str], image_size: int) -> ModelConfig:
    d, n, h = trunk_dims(cfg, CONFIG_FILE)
    net, stem, head, data = cfg.get("network", {}), cfg.get("stem", {}), cfg.get("head", {}), cfg.get("dataset", {})
    horizon = int(data.get("action_horizon", 1))
    state_dim = int(state[f"stems.{domain}_state.net.0.weight"].shape[1])
    out_dim = [v for k, v in state.items() if k.startswith(f"heads.{domain}.net.") and k.endswith(".weight")][-1].shape[0]
    uses_images = f"stems.{domain}_image.tokens" in state
    emb = EmbodimentConfig(state_dim, int(out_dim) // horizon, cameras if uses_images else [], image_size if uses_images else 0)
    return ModelConfig(
        size=size_name(d, n, h), embed_dim=d, num_blocks=n, num_heads=h, drop_path=0.0,
        pooling="action_token" if net.get("token_postprocessing") == "action_token" else "mean",
        observation_horizon=int(net.get("observation_horizon", 1) or 1), action_horizon=horizon,
        stem_tokens=int(state[f"stems.{domain}_state.tokens"].shape[1]),
        crossattn_heads=int(stem.get("crossattn_heads", 8)), crossattn_dim_head=int(stem.get("crossattn_dim_head", 64)),
        stem_widths=list(stem.get("state", {}).get("widths", [128])), normalize_state=bool(stem.get("normalize_state", True)),
        head="mlp", head_widths=list(head.get("widths", [256, 128])),
        encoder="resnet18" if uses_images else "none", embodiments={domain: emb},
    )


def load_official_model(directory: str | os.PathLike, domain: str | None = None, cameras: list[str] | None = None,
                        image_size: int = 224, encoder_weights: str | None = None):
    """hpt.Policy from an official model.pth + config.yaml; every tensor but the unused modality tokens must match."""
    from hpt.policy import Policy

    d = Path(directory)
    cfg = read_official_config(d)
    state = _torch_load(d / MODEL_FILE)
    domains = sorted({k.split(".")[1] for k in state if k.startswith("heads.")})
    if domain is None:
        if len(domains) != 1:
            raise ValueError(f"{d / MODEL_FILE} holds domains {domains}; say which one to load")
        domain = domains[0]
    if domain not in domains:
        raise ValueError(f"domain {domain!r} is not in {d / MODEL_FILE}; it holds {domains}")
    config = official_model_config(cfg, state, domain, cameras or ["image"], image_size)
    emb = config.embodiments[domain]
    normalizers = {domain: {"state": _official_normalizer(state, domain, "state", emb.state_dim),
                            "action": _official_normalizer(state, domain, "action", emb.action_dim)}}
    policy = Policy(config, normalizers, encoder_weights=encoder_weights, pretrained_encoder=config.uses_images)
    # Other domains' stems/heads, normalisers (read above) and never-read modality tokens are not model tensors.
    mine = ("trunk.", f"stems.{domain}_", f"heads.{domain}.", f"action_tokens.{domain}")
    ours = {k: v for k, v in state.items() if k.startswith(mine)}
    if any(k.startswith("encoders.") for k in state):
        raise ValueError(f"{d / MODEL_FILE} holds a fine-tuned vision encoder, whose official layout is not supported")
    # The vision encoder is not in model.pth (the official code precomputes ImageNet features).
    wanted = {k: v for k, v in policy.state_dict().items() if not k.startswith("encoders.")}
    check_keys(wanted, ours, str(d / MODEL_FILE), f"an HPT policy for domain {domain!r}")
    policy.load_state_dict(ours, strict=False)
    return policy.eval()
