"""A diffusion head: DDPM training and DDIM sampling of the flattened chunk (hpt.diffusion's schedule)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from hpt.diffusion import NoiseSchedule
from hpt.heads.registry import Head, HeadConfig, register_head


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=-1)


@dataclass
class DiffusionHeadConfig(HeadConfig):
    train_steps: int = 100
    inference_steps: int = 10
    width: int = 256
    step_embed_dim: int = 32


@register_head("diffusion")
class DiffusionHead(Head):
    """Denoises the flattened chunk, conditioned on the pooled trunk output and the diffusion step."""

    Config = DiffusionHeadConfig
    consumes = "pooled"
    iterative = True
    legacy_fields = {"diffusion_train_steps": "train_steps", "diffusion_inference_steps": "inference_steps"}

    def __init__(self, config: DiffusionHeadConfig, input_dim: int, action_dim: int, horizon: int,
                 tokens: int | None):
        super().__init__(config, input_dim, action_dim, horizon, tokens)
        width, self.step_embed_dim = config.width, config.step_embed_dim
        self.inference_steps = config.inference_steps
        self.schedule = NoiseSchedule(config.train_steps)
        flat = action_dim * horizon
        self.cond = nn.Linear(input_dim + self.step_embed_dim, width)
        self.inp = nn.Linear(flat, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width * 2), nn.Mish(),
                          nn.Linear(width * 2, width))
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
