"""Action heads: trunk features -> a normalised action chunk (B, H, action_dim), one per embodiment.

Each head is one class in one file of this package, registered by `@register_head("name")` with its
own config dataclass and a declaration of what it consumes (hpt.heads.registry); `farm train --head
name` then builds it and config.json stores its settings. Every module of this package is imported
here, so a new file is all a new head needs; a head defined elsewhere registers when its module is
imported. Built in: `mlp` (the official head), `transformer` (action queries over the trunk
tokens), `diffusion` (DDPM training, DDIM sampling).
"""
from __future__ import annotations

import importlib
import pkgutil

from hpt.heads.registry import (CONSUMES, HEADS, Head, HeadConfig, feature_tokens, head_class, head_config,
                                huber, register_head, select_features)

# The built-in heads first, in this order (the order --head lists them), then any other file here.
for _name in ("mlp", "transformer", "diffusion", *sorted(m.name for m in pkgutil.iter_modules(__path__))):
    if _name != "registry":
        importlib.import_module(f"{__name__}.{_name}")


def build_head(config: HeadConfig, input_dim: int, action_dim: int, horizon: int, pooling: str) -> Head:
    """The head `config` describes, for one embodiment whose trunk is `pooling`-pooled."""
    cls = head_class(config.kind)
    return cls(config, input_dim, action_dim, horizon, feature_tokens(cls.consumes, pooling, horizon))


__all__ = ["CONSUMES", "HEADS", "Head", "HeadConfig", "build_head", "feature_tokens", "head_class",
           "head_config", "huber", "register_head", "select_features"]
