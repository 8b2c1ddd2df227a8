"""Stems: per-embodiment tokenizers that map each modality to a fixed number of trunk tokens.

A stem is an MLP to width D over the modality's feature vectors (one per state step, or one per image
feature location, view and step), then cross-attention from `stem_tokens` learnable tokens, so the
token count does not grow with the observation history T. Sinusoidal position encodings are added
to the stem inputs (over the flattened T x views x locations axis), as the official `stem_process`.
"""
from __future__ import annotations

import torch
from torch import nn

from hpt.attention import CrossAttention
from hpt.posenc import sinusoid_table

INIT_SCALE = 0.02


def mlp(input_dim: int, output_dim: int, widths: list[int]) -> nn.Sequential:
    """The official stem MLP: Linear-SiLU, then [Linear-LayerNorm-SiLU] per extra width, then Linear."""
    layers: list[nn.Module] = [nn.Linear(input_dim, widths[0]), nn.SiLU()]
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.SiLU()]
    layers.append(nn.Linear(widths[-1], output_dim))
    return nn.Sequential(*layers)


class Stem(nn.Module):
    """Features (B, T, M, F) -> tokens (B, stem_tokens, D); M = views x locations (1 for state)."""

    def __init__(self, input_dim: int, embed_dim: int, widths: list[int], num_tokens: int,
                 heads: int, dim_head: int, dropout: float):
        super().__init__()
        self.input_dim = input_dim
        self.net = mlp(input_dim, embed_dim, widths)
        self.tokens = nn.Parameter(torch.randn(1, num_tokens, embed_dim) * INIT_SCALE)
        self.cross_attention = CrossAttention(embed_dim, heads=heads, dim_head=dim_head, dropout=dropout)

    def forward(self, x: torch.Tensor, reference: bool = False) -> torch.Tensor:
        b = x.shape[0]
        x = x.reshape(b, -1, x.shape[-1])
        x = x + sinusoid_table(x.shape[1], x.shape[-1], like=x)
        feats = self.net(x)
        return self.cross_attention(self.tokens.expand(b, -1, -1), feats, reference=reference)
