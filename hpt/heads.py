"""Action heads: features from the trunk -> a normalised action chunk (B, H, action_dim).

Every head takes trunk features as (B, K, D): K = 1 after mean pooling, K = H with action tokens,
K = all tokens for the transformer decoder. The MLP and transformer heads regress the chunk with
smooth-L1 (beta 0.05, the official LOSS); the diffusion head learns to denoise it (DDPM training,
DDIM sampling).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from hpt.attention import CrossAttention
from hpt.diffusion import NoiseSchedule

HUBER_BETA = 0.05
INIT_SCALE = 0.02


def huber(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return F.smooth_l1_loss(pred, target, beta=HUBER_BETA)


class MLPHead(nn.Module):
    """The official MLP head: Linear-SiLU, [Linear-(Dropout)-(LayerNorm)-SiLU]..., Linear, (Tanh).

    `dropout`, `ln` and `tanh` are the official head's dropout, ln and tanh_end; they change the
    layer indices (and so the parameter names), as in the official nn.Sequential."""

    def __init__(self, input_dim: int, action_dim: int, horizon: int, widths: list[int], tokens: int = 1,
                 dropout: bool = True, ln: bool = True, tanh: bool = True):
        super().__init__()
        self.action_dim, self.horizon = action_dim, horizon
        layers: list[nn.Module] = [nn.Linear(input_dim * tokens, widths[0]), nn.SiLU()]
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b)] + [nn.Dropout(p=0.1)] * dropout + [nn.LayerNorm(b)] * ln + [nn.SiLU()]
        layers += [nn.Linear(widths[-1], action_dim * horizon)] + [nn.Tanh()] * tanh
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features.flatten(1)).view(len(features), self.horizon, self.action_dim)

    def loss(self, features: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return huber(self(features), target)


class TransformerHead(nn.Module):
    """A DETR/ACT-style decoder: H learned action queries cross-attend to the trunk tokens."""

    def __init__(self, input_dim: int, action_dim: int, horizon: int, heads: int = 8, dim_head: int = 64,
                 dropout: float = 0.1):
        super().__init__()
        self.tokens = nn.Parameter(torch.randn(1, horizon, input_dim) * INIT_SCALE)
        self.cross_attention = CrossAttention(input_dim, heads=heads, dim_head=dim_head, dropout=dropout)
        self.norm = nn.LayerNorm(input_dim)
        self.mlp = nn.Sequential(nn.Linear(input_dim, heads * dim_head), nn.SiLU(), nn.Linear(heads * dim_head, action_dim))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        queries = self.tokens.expand(len(features), -1, -1)
        decoded = queries + self.cross_attention(queries, features)
        return self.mlp(self.norm(decoded))

    def loss(self, features: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return huber(self(features), target)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=-1)


class DiffusionHead(nn.Module):
    """Denoises the flattened chunk, conditioned on pooled trunk features and the diffusion step."""

    def __init__(self, input_dim: int, action_dim: int, horizon: int, width: int = 256, train_steps: int = 100,
                 inference_steps: int = 10, step_embed_dim: int = 32):
        super().__init__()
        self.action_dim, self.horizon, self.step_embed_dim = action_dim, horizon, step_embed_dim
        self.inference_steps = inference_steps
        self.schedule = NoiseSchedule(train_steps)
        flat = action_dim * horizon
        self.cond = nn.Linear(input_dim + step_embed_dim, width)
        self.inp = nn.Linear(flat, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width * 2), nn.Mish(), nn.Linear(width * 2, width))
            for _ in range(3)
        )
        self.film = nn.ModuleList(nn.Linear(width, width * 2) for _ in range(3))
        self.out = nn.Linear(width, flat)

    def denoise(self, noisy: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Predicted noise for `noisy` (B, H*A) at steps `t` (B,)."""
        c = F.mish(self.cond(torch.cat([cond, timestep_embedding(t, self.step_embed_dim)], dim=-1)))
        x = self.inp(noisy)
        for block, film in zip(self.blocks, self.film):
            scale, shift = film(c).chunk(2, dim=-1)
            x = x + block(x * (1 + scale) + shift)
        return self.out(x)

    def forward(self, features: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        cond = features.mean(dim=1)
        sample = self.schedule.ddim_sample(
            lambda x, t: self.denoise(x, t, cond),
            (len(features), self.action_dim * self.horizon), self.inference_steps, cond, generator,
        )
        return sample.view(len(features), self.horizon, self.action_dim)

    def loss(self, features: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        cond = features.mean(dim=1)
        clean = target.flatten(1)
        noise = torch.randn_like(clean)
        t = torch.randint(0, self.schedule.train_steps, (len(clean),), device=clean.device)
        return F.mse_loss(self.denoise(self.schedule.add_noise(clean, noise, t), t, cond), noise)


def build_head(kind: str, input_dim: int, action_dim: int, horizon: int, cfg) -> nn.Module:
    """A head of `kind` (mlp/transformer/diffusion) for one embodiment."""
    if kind == "mlp":
        tokens = horizon if cfg.pooling == "action_token" else 1
        return MLPHead(input_dim, action_dim, horizon, cfg.head_widths, tokens=tokens, dropout=cfg.head_dropout,
                       ln=cfg.head_ln, tanh=cfg.head_tanh)
    if kind == "transformer":
        return TransformerHead(input_dim, action_dim, horizon, cfg.crossattn_heads, cfg.crossattn_dim_head,
                               cfg.crossattn_dropout)
    if kind == "diffusion":
        return DiffusionHead(input_dim, action_dim, horizon, train_steps=cfg.diffusion_train_steps,
                             inference_steps=cfg.diffusion_inference_steps)
    raise ValueError(f"unknown head {kind!r}; choose mlp, transformer or diffusion")
