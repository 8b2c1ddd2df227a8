"""The noise schedule of the diffusion head: squared-cosine betas, DDPM noising, DDIM sampling."""
from __future__ import annotations

import math
from typing import Callable

import torch


def cosine_betas(steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """`squaredcos_cap_v2` (Nichol & Dhariwal), the official diffusion head's schedule."""
    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor([min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), max_beta) for i in range(steps)])


class NoiseSchedule:
    """DDPM forward process and deterministic DDIM (eta = 0) reverse process with clipped samples."""

    def __init__(self, train_steps: int = 100):
        self.train_steps = train_steps
        self.alphas_cumprod = torch.cumprod(1.0 - cosine_betas(train_steps), dim=0)

    def _abar(self, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return self.alphas_cumprod.to(like.device)[t].to(like.dtype)[:, None]

    def add_noise(self, clean: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        abar = self._abar(t, clean)
        return abar.sqrt() * clean + (1 - abar).sqrt() * noise

    def ddim_sample(self, predict_noise: Callable, shape: tuple[int, ...], steps: int, like: torch.Tensor,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        x = torch.randn(shape, generator=generator, device=like.device, dtype=like.dtype)
        ts = torch.linspace(self.train_steps - 1, 0, max(1, min(steps, self.train_steps))).round().long().tolist()
        for i, t in enumerate(ts):
            t_vec = torch.full((shape[0],), t, device=like.device, dtype=torch.long)
            eps = predict_noise(x, t_vec)
            abar = self._abar(t_vec, x)
            x0 = ((x - (1 - abar).sqrt() * eps) / abar.sqrt()).clamp(-1, 1)
            eps = (x - abar.sqrt() * x0) / (1 - abar).sqrt()  # consistent with the clipped sample
            if i + 1 < len(ts):
                abar_prev = self._abar(torch.full_like(t_vec, ts[i + 1]), x)
            else:
                abar_prev = torch.ones_like(abar)  # set_alpha_to_one
            x = abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * eps
        return x
