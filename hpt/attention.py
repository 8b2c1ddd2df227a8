"""Cross-attention from learned queries to a context (the official Perceiver-style module)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class CrossAttention(nn.Module):
    """Queries (B, Q, D) attend to context (B, N, D); `heads` x `dim_head` inner width, as the official code."""

    def __init__(self, query_dim: int, heads: int = 8, dim_head: int = 64, dropout: float = 0.0):
        super().__init__()
        inner = heads * dim_head
        self.heads, self.scale = heads, dim_head**-0.5
        self.to_q = nn.Linear(query_dim, inner, bias=False)
        self.to_kv = nn.Linear(query_dim, inner * 2, bias=False)
        self.to_out = nn.Linear(inner, query_dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor, reference: bool = False) -> torch.Tensor:
        b, h = x.shape[0], self.heads
        q = self.to_q(x)
        k, v = self.to_kv(context).chunk(2, dim=-1)
        q, k, v = (t.reshape(b, t.shape[1], h, -1).transpose(1, 2) for t in (q, k, v))
        if reference:
            # Explicit softmax(QK^T)V, the official einsum formulation.
            attn = self.dropout((q @ k.transpose(-2, -1) * self.scale).softmax(dim=-1))
            out = attn @ v
        else:
            drop = self.dropout.p if self.training else 0.0
            out = F.scaled_dot_product_attention(q, k, v, dropout_p=drop)
        return self.to_out(out.transpose(1, 2).reshape(b, x.shape[1], -1))
