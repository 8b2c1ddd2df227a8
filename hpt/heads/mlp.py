"""The official MLP head (hpt.models.policy_head.MLP): regresses the chunk from the pooled trunk output."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from hpt.heads.registry import Head, HeadConfig, register_head


@dataclass
class MLPHeadConfig(HeadConfig):
    """`dropout`, `ln` and `tanh` are the official head's dropout, ln and tanh_end; they change the
    layer indices (and so the parameter names), as in the official nn.Sequential."""

    widths: list[int] = field(default_factory=lambda: [256, 128])
    dropout: bool = True
    ln: bool = True
    tanh: bool = True


@register_head("mlp")
class MLPHead(Head):
    """Linear-SiLU, [Linear-(Dropout)-(LayerNorm)-SiLU]..., Linear, (Tanh); with action-token pooling
    it reads the concatenation of the H action tokens."""

    Config = MLPHeadConfig
    consumes = "pooled"
    legacy_fields = {"head_widths": "widths", "head_dropout": "dropout", "head_ln": "ln", "head_tanh": "tanh"}

    def __init__(self, config: MLPHeadConfig, input_dim: int, action_dim: int, horizon: int,
                 tokens: int | None):
        super().__init__(config, input_dim, action_dim, horizon, tokens)
        widths = config.widths
        layers: list[nn.Module] = [nn.Linear(input_dim * (tokens or 1), widths[0]), nn.SiLU()]
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b)] + [nn.Dropout(p=0.1)] * config.dropout
            layers += [nn.LayerNorm(b)] * config.ln + [nn.SiLU()]
        layers += [nn.Linear(widths[-1], action_dim * horizon)] + [nn.Tanh()] * config.tanh
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features.flatten(1)).view(len(features), self.horizon, self.action_dim)
