"""The shared trunk: pre-LayerNorm transformer blocks, parameter names as in the official HPT code.

`Trunk.state_dict()` keys are `blocks.{i}.norm_1.weight`, `blocks.{i}.attn.in_proj_weight`,
`blocks.{i}.attn.bias_k`, `blocks.{i}.mlp.fc1.weight`, ... (the official `trunk.pth` stores the same
tensors under a `trunk.` prefix, because its trunk is a ModuleDict entry named "trunk").

Two ways to run the same weights: the default fused path (scaled-dot-product attention on
batch-first tensors, the learned key/value bias token appended to K and V), and `reference=True`,
which calls `torch.nn.MultiheadAttention` eagerly on sequence-first tensors exactly as the official
code does. Both give the same outputs; the benchmark checks that.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from hpt.config import trunk_size

LN_EPS = 1e-6
MLP_RATIO = 4


class DropPath(nn.Module):
    """Stochastic depth per sample (timm's DropPath)."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


def fused_attention(attn: nn.MultiheadAttention, x: torch.Tensor) -> torch.Tensor:
    """Self-attention of batch-first `x` (B, L, D) with `attn`'s weights, via one fused SDPA call."""
    b, n, d = x.shape
    h = attn.num_heads
    q, k, v = F.linear(x, attn.in_proj_weight, attn.in_proj_bias).chunk(3, dim=-1)
    if attn.bias_k is not None:
        # add_bias_kv: one learned key and value appended to every sequence (after the projection).
        k = torch.cat([k, attn.bias_k.expand(b, 1, d)], dim=1)
        v = torch.cat([v, attn.bias_v.expand(b, 1, d)], dim=1)
    q, k, v = (t.reshape(b, -1, h, d // h).transpose(1, 2) for t in (q, k, v))
    drop = attn.dropout if attn.training else 0.0
    out = F.scaled_dot_product_attention(q, k, v, dropout_p=drop)
    return attn.out_proj(out.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """x + DropPath(Attn(LN(x))); x + DropPath(MLP(LN(x)))."""

    def __init__(self, dim: int, num_heads: int, drop_path: float = 0.0):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, num_heads, bias=True, add_bias_kv=True)
        self.drop_path = DropPath(drop_path) if drop_path > 0 else nn.Identity()
        self.norm_1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.mlp = Mlp(dim, MLP_RATIO * dim)
        self.norm_2 = nn.LayerNorm(dim, eps=LN_EPS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop_path(fused_attention(self.attn, self.norm_1(x)))
        return x + self.drop_path(self.mlp(self.norm_2(x)))

    def forward_reference(self, x_lbd: torch.Tensor) -> torch.Tensor:
        """The official computation on sequence-first (L, B, D) tokens."""
        y = self.norm_1(x_lbd)
        x_lbd = x_lbd + self.drop_path(self.attn(y, y, y, need_weights=False)[0])
        return x_lbd + self.drop_path(self.mlp(self.norm_2(x_lbd)))


class Trunk(nn.Module):
    """Transformer trunk over (B, L, D) tokens; no final norm (as the official trunk)."""

    def __init__(self, embed_dim: int, num_blocks: int, num_heads: int, drop_path: float = 0.0):
        super().__init__()
        self.embed_dim, self.num_heads = embed_dim, num_heads
        # Progressive drop path: 0 in the first block up to `drop_path` in the last.
        rates = [drop_path * i / max(num_blocks - 1, 1) for i in range(num_blocks)]
        self.blocks = nn.Sequential(*[Block(embed_dim, num_heads, r) for r in rates])

    @property
    def num_blocks(self) -> int:
        return len(self.blocks)

    def forward(self, tokens: torch.Tensor, reference: bool = False) -> torch.Tensor:
        if reference:
            x = tokens.transpose(0, 1)
            for blk in self.blocks:
                x = blk.forward_reference(x)
            return x.transpose(0, 1)
        for blk in self.blocks:
            tokens = blk(tokens)
        return tokens


def build_trunk(size: str = "small", drop_path: float = 0.1, **overrides: int) -> Trunk:
    """The trunk of a named size (small/base/large/xlarge/huge); overrides: embed_dim, num_blocks, num_heads."""
    d, n, h = trunk_size(size)
    return Trunk(
        overrides.get("embed_dim", d), overrides.get("num_blocks", n), overrides.get("num_heads", h), drop_path
    )
