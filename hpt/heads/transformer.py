"""A DETR/ACT-style decoder head: H learned action queries cross-attend to every trunk token."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hpt.attention import CrossAttention
from hpt.heads.registry import Head, HeadConfig, register_head

INIT_SCALE = 0.02


@dataclass
class TransformerHeadConfig(HeadConfig):
    heads: int = 8
    dim_head: int = 64
    dropout: float = 0.1


@register_head("transformer")
class TransformerHead(Head):
    """Queries + cross-attention to the trunk tokens, LayerNorm, then an MLP to each action."""

    Config = TransformerHeadConfig
    consumes = "tokens"
    # Before heads had their own config, this head took the stems' cross-attention settings.
    legacy_fields = {"crossattn_heads": "heads", "crossattn_dim_head": "dim_head",
                     "crossattn_dropout": "dropout"}

    def __init__(self, config: TransformerHeadConfig, input_dim: int, action_dim: int, horizon: int,
                 tokens: int | None):
        super().__init__(config, input_dim, action_dim, horizon, tokens)
        inner = config.heads * config.dim_head
        self.tokens = nn.Parameter(torch.randn(1, horizon, input_dim) * INIT_SCALE)
        self.cross_attention = CrossAttention(input_dim, heads=config.heads, dim_head=config.dim_head,
                                              dropout=config.dropout)
        self.norm = nn.LayerNorm(input_dim)
        self.mlp = nn.Sequential(nn.Linear(input_dim, inner), nn.SiLU(), nn.Linear(inner, action_dim))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        queries = self.tokens.expand(len(features), -1, -1)
        decoded = queries + self.cross_attention(queries, features)
        return self.mlp(self.norm(decoded))
