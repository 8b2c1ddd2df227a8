"""The head registry: `@register_head("name")` on a Head subclass makes it a `--head` choice.

A head declares what it reads from the trunk (`consumes`):
- "pooled": the trunk output as ModelConfig.pooling makes it, (B, 1, D) for mean pooling or the
  (B, H, D) action tokens for action-token pooling;
- "action_tokens": the H action tokens (B, H, D), appended to the sequence whatever the pooling;
- "tokens": every output token (B, N, D).
Its settings are its own dataclass (`Config`), stored nested in config.json as
`"head": {"kind": name, ...}`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, is_dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

CONSUMES = ("pooled", "action_tokens", "tokens")
HUBER_BETA = 0.05
HEADS: dict[str, type["Head"]] = {}


def huber(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 with beta 0.05 on normalised actions: the official LOSS."""
    return F.smooth_l1_loss(pred, target, beta=HUBER_BETA)


@dataclass
class HeadConfig:
    """Settings of one head kind: each registered head has its own subclass."""

    kind: ClassVar[str] = ""

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, **asdict(self)}


class Head(nn.Module):
    """Base class: trunk features (B, K, D) -> a normalised action chunk (B, H, A), and its training loss.

    `tokens` is K for "pooled" and "action_tokens" heads (1 or H), None for "tokens" heads (K varies).
    `legacy_fields` maps the flat ModelConfig fields that held this head's settings in checkpoints
    written before heads had their own config to `Config` fields, so those checkpoints still load.
    """

    name: ClassVar[str] = ""
    Config: ClassVar[type[HeadConfig]] = HeadConfig
    consumes: ClassVar[str] = "pooled"
    iterative: ClassVar[bool] = False  # sampled over several network calls: fast inference keeps it eager
    legacy_fields: ClassVar[dict[str, str]] = {}

    def __init__(self, config: HeadConfig, input_dim: int, action_dim: int, horizon: int, tokens: int | None):
        super().__init__()
        self.action_dim, self.horizon = action_dim, horizon

    def loss(self, features: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Training loss for normalised target chunks (B, H, A); regression by default."""
        return huber(self(features), target)


def register_head(name: str):
    """Decorator: make Head subclass `cls` (with its own `Config` dataclass) available as `name`."""

    def decorate(cls: type[Head]) -> type[Head]:
        if name in HEADS:
            raise ValueError(f"head {name!r} is registered twice")
        if not (isinstance(cls, type) and issubclass(cls, Head)):
            raise ValueError(f"head {name!r}: {cls!r} is not a subclass of hpt.heads.Head")
        config = cls.__dict__.get("Config")
        if config is None or not (is_dataclass(config) and issubclass(config, HeadConfig)):
            raise ValueError(f"head {name!r}: {cls.__name__} needs its own Config, a dataclass subclass of "
                             "HeadConfig")
        if cls.consumes not in CONSUMES:
            raise ValueError(f"head {name!r} consumes {cls.consumes!r}; choose one of {', '.join(CONSUMES)}")
        cls.name, config.kind = name, name
        HEADS[name] = cls
        return cls

    return decorate


def head_class(kind: str) -> type[Head]:
    """The head registered as `kind`, or ValueError listing the registered ones."""
    if kind not in HEADS:
        raise ValueError(f"unknown head {kind!r}; choose one of {', '.join(HEADS)} (a head of your own is "
                         "registered with @hpt.heads.register_head when its module is imported)")
    return HEADS[kind]


def head_config(value: "str | dict[str, Any] | HeadConfig") -> HeadConfig:
    """A head config from a kind name (its defaults), its JSON form {"kind": ..., ...} or itself."""
    if isinstance(value, HeadConfig):
        return value
    if isinstance(value, str):
        return head_class(value).Config()
    if not isinstance(value, dict) or not isinstance(value.get("kind"), str):
        raise ValueError(f"head {value!r} is neither a head name nor an object with a \"kind\"")
    cls = head_class(value["kind"])
    settings = {k: v for k, v in value.items() if k != "kind"}
    unknown = set(settings) - {f.name for f in fields(cls.Config)}
    if unknown:
        raise ValueError(f"head {cls.name!r} has no settings {sorted(unknown)}; it has "
                         f"{[f.name for f in fields(cls.Config)]}")
    return cls.Config(**settings)


def legacy_field_names() -> set[str]:
    """Every flat ModelConfig field that once held a head's settings."""
    return {name for cls in HEADS.values() for name in cls.legacy_fields}


def upgrade_flat_head(model: dict[str, Any], model_fields: set[str]) -> dict[str, Any]:
    """A config.json `model` in the flat form (`"head": "mlp", "head_widths": ...`) in the nested form
    (`"head": {"kind": "mlp", "widths": ...}`); a nested one as it is."""
    legacy = legacy_field_names() - model_fields
    if not isinstance(model.get("head"), str) and not legacy & set(model):
        return model
    out = {k: v for k, v in model.items() if k not in legacy}
    kind = model.get("head", "mlp")
    if not isinstance(kind, str):  # nested already; flat leftovers of another head are dropped
        return out
    cls = head_class(kind)
    settings = {new: model[old] for old, new in cls.legacy_fields.items() if old in model}
    out["head"] = {"kind": kind, **settings}
    return out


def feature_tokens(consumes: str, pooling: str, horizon: int) -> int | None:
    """K, the number of feature tokens a head that `consumes` this gets (None: all of them)."""
    if consumes == "tokens":
        return None
    return horizon if consumes == "action_tokens" or pooling == "action_token" else 1


def select_features(x: torch.Tensor, consumes: str, pooling: str, horizon: int) -> torch.Tensor:
    """The part of the trunk output x (B, N, D) that a head consuming `consumes` reads."""
    if consumes == "tokens":
        return x
    if consumes == "action_tokens" or pooling == "action_token":
        return x[:, -horizon:]
    return x.mean(dim=1, keepdim=True)
