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

from hpt.config import EmbodimentConfig, Execution, ModelConfig, TRUNK_SIZES
from hpt.heads.mlp import MLPHeadConfig
from hpt.normalizer import Normalizer
from hpt.policy import Policy
# CheckpointMismatch: the error strict loading raises, importable from here as before.
from hpt.tensor_files import CheckpointMismatch, check_keys, torch_load_safely  # noqa: F401
from hpt.trunk import Trunk

TRUNK_FILE, MODEL_FILE, CONFIG_FILE = "trunk.pth", "model.pth", "config.yaml"
# Parameters the official Policy creates but its forward never reads.
UNUSED_OFFICIAL = ("modalities_tokens.",)
OFFICIAL_SECTIONS = ("network", "stem", "head", "dataset")
OFFICIAL_IMAGE_SIZE = 224  # normalize_image_numpy resizes every frame to 224 x 224 before ResNet18 (7 x 7 = 49 tokens)


def is_official(path: str | os.PathLike) -> bool:
    p = Path(path)
    return p.is_file() and p.suffix == ".pth" or (p / TRUNK_FILE).is_file() or (p / MODEL_FILE).is_file()


def read_official_config(directory: str | os.PathLike) -> dict[str, Any]:
    """The network/stem/head/dataset sections of an official config.yaml, interpolations resolved.

    The official code saves its Hydra config with OmegaConf.save, so values such as
    `${dataset.horizon}` are interpolations that only OmegaConf resolves; other sections may name
    Hydra's run-time resolvers (`${hydra:runtime.output_dir}`), which exist only inside a Hydra run,
    so only the sections a policy is built from are resolved.
    """
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; an official HPT checkpoint needs the config.yaml published with it "
                                f"(its network.embed_dim/num_blocks/num_heads define the trunk)")
    try:
        cfg = OmegaConf.load(path)
    except (OmegaConfBaseException, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable config.yaml ({type(exc).__name__}: {exc})") from None
    if not isinstance(cfg, DictConfig):
        raise ValueError(f"{path}: holds a {type(cfg).__name__}, not a mapping of config sections")
    out = {}
    for section in OFFICIAL_SECTIONS:
        if section not in cfg or not isinstance(cfg[section], DictConfig):
            continue
        try:
            out[section] = OmegaConf.to_container(cfg[section], resolve=True)
        except OmegaConfBaseException as exc:
            raise ValueError(f"{path}: section {section!r} does not resolve: {exc}".splitlines()[0]) from None
    return out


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


def _unsupported(what: str, value: Any, why: str) -> ValueError:
    return ValueError(f"{CONFIG_FILE}: {what} = {value!r} is not supported: {why}")


def _official_stem(stem: dict[str, Any], modalities: list[str]) -> tuple[list[int], int]:
    """(MLP widths, latent tokens) shared by the stems of `modalities`, or ValueError naming what differs."""
    widths, tokens = {}, {}
    for m in modalities:
        spec = stem.get(m) or {}
        target = str(spec.get("_target_", "hpt.models.policy_stem.MLP"))
        if not target.endswith("policy_stem.MLP"):
            raise _unsupported(f"stem.{m}._target_", target, "stems are MLPs over state or precomputed image features")
        if spec.get("tanh_end", False) or int(spec.get("num_of_copy", 1)) > 1:
            raise _unsupported(f"stem.{m}", {k: spec.get(k) for k in ("tanh_end", "num_of_copy")},
                               "stems without tanh_end, one MLP for every view")
        widths[m] = [int(w) for w in spec.get("widths", [512])]
        if not spec.get("ln", True) and len(widths[m]) > 1:
            raise _unsupported(f"stem.{m}.ln", False, "stem MLPs with several widths have LayerNorms")
        tokens[m] = int((stem.get("crossattn_latent") or {}).get(m, 16))
    if len({tuple(w) for w in widths.values()}) > 1 or len(set(tokens.values())) > 1:
        raise _unsupported("stem widths / crossattn_latent", {"widths": widths, "crossattn_latent": tokens},
                           "every modality's stem has the same widths and latent token count here")
    return widths[modalities[0]], tokens[modalities[0]]


def _official_head(head: dict[str, Any]) -> dict[str, Any]:
    """The ModelConfig head of an official MLP head spec (policy_head.MLP's defaults where it is silent)."""
    target = str(head.get("_target_", "hpt.models.policy_head.MLP"))
    if not target.endswith("policy_head.MLP"):
        raise _unsupported("head._target_", target, "only the official MLP head (hpt.models.policy_head.MLP) loads")
    return {"head": MLPHeadConfig(widths=[int(w) for w in head.get("widths", [512])],
                                  dropout=bool(head.get("dropout", False)), ln=bool(head.get("ln", True)),
                                  tanh=bool(head.get("tanh_end", False)))}


def official_model_config(cfg: dict[str, Any], state: dict[str, torch.Tensor], domain: str,
                          cameras: list[str], image_size: int = OFFICIAL_IMAGE_SIZE) -> ModelConfig:
    """Our ModelConfig for `domain` of an official model: everything the official forward reads comes
    from config.yaml (the official classes' defaults where it is silent); dims from the weights."""
    d, n, h = trunk_dims(cfg, CONFIG_FILE)
    net, stem, head, data = (cfg.get(k) or {} for k in OFFICIAL_SECTIONS)
    pooling = net.get("token_postprocessing", "mean")
    if pooling != "mean":
        raise _unsupported("network.token_postprocessing", pooling,
                           "mean pooling loads; the official action_token head applies its MLP to each action "
                           "token, ours to their concatenation")
    if net.get("no_trunk", False):
        raise _unsupported("network.no_trunk", True, "official models with a trunk load")
    modalities = list(stem.get("modalities", ["image", "state"]))
    if "state" not in modalities or not set(modalities) <= {"image", "state"} or len(set(modalities)) < len(modalities):
        raise _unsupported("stem.modalities", modalities, "state, and optionally image, each once")
    uses_images = "image" in modalities
    if uses_images and str(stem.get("image_encoder", "resnet")) != "resnet":
        raise _unsupported("stem.image_encoder", stem.get("image_encoder"), "ResNet18 features (resnet) only")
    stem_widths, stem_tokens = _official_stem(stem, modalities)
    # The head regresses H actions at once when the dataset multiplies the action by its horizon.
    horizon = int(data.get("action_horizon", 1)) if data.get("action_multiple_horizon", True) else 1
    state_dim = int(state[f"stems.{domain}_state.net.0.weight"].shape[1])
    out_dim = [v for k, v in state.items() if k.startswith(f"heads.{domain}.net.") and k.endswith(".weight")][-1].shape[0]
    if int(out_dim) % horizon:
        raise ValueError(f"{MODEL_FILE}: head of {domain!r} outputs {int(out_dim)} values, not a multiple of "
                         f"dataset.action_horizon {horizon}")
    emb = EmbodimentConfig(state_dim, int(out_dim) // horizon, cameras if uses_images else [],
                           image_size if uses_images else 0)
    return ModelConfig(
        size=size_name(d, n, h), embed_dim=d, num_blocks=n, num_heads=h, drop_path=0.0, pooling="mean",
        # The official Policy's defaults: a history of 4 observations, 1 action executed per prediction.
        observation_horizon=int(net.get("observation_horizon", 4)), action_horizon=horizon,
        stem_tokens=stem_tokens, crossattn_heads=int(stem.get("crossattn_heads", 8)),
        crossattn_dim_head=int(stem.get("crossattn_dim_head", 64)),
        crossattn_dropout=float(stem.get("crossattn_modality_dropout", 0.1)), stem_widths=stem_widths,
        normalize_state=bool(stem.get("normalize_state", True)), **_official_head(head),
        encoder="resnet18" if uses_images else "none", embodiments={domain: emb}, modalities=modalities,
        resize_images=uses_images, pad_history=False, execution=Execution(replan_every=int(net.get("action_horizon", 1))),
    )


def load_official_model(directory: str | os.PathLike, domain: str | None = None, cameras: list[str] | None = None,
                        image_size: int = OFFICIAL_IMAGE_SIZE, encoder_weights: str | None = None):
    """hpt.Policy from an official model.pth + config.yaml; every tensor but the unused modality tokens must match.

    It acts as the official `get_action`: a history of network.observation_horizon observations, a
    new chunk every network.action_horizon steps (1: every step, its first action), frames of any size
    resized to `image_size` (224) by cv2 before ResNet18, image and state tokens in stem.modalities order."""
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
