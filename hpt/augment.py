"""Image augmentation for training from camera frames on small data.

`shift` is the random shift of DrQ (Kostrikov et al. 2020) and robomimic's CropRandomizer: pad each
frame by `SHIFT_PAD` pixels, replicating its border, and crop a window of the original size at a
random offset. Each (sample, camera) gets its own offset; the T frames of one sample's observation
history share it, so motion between them stays what the camera saw. It works on uint8 frames by
index arithmetic (exact, no interpolation) and is applied to training batches only: validation and
rollouts see the frames as rendered.
"""
from __future__ import annotations

import torch

AUGMENTS = ("none", "shift")
SHIFT_PAD = 4  # pixels; DrQ's 4 px at 84 px, about robomimic's 76-of-84 crop


def check_augment(name: str, trainable_encoder: bool) -> None:
    """ValueError naming the option and the fix when `name` is unknown or cannot apply."""
    if name not in AUGMENTS:
        raise ValueError(f"unknown --augment {name!r}; choose one of {', '.join(AUGMENTS)}")
    if name != "none" and not trainable_encoder:
        raise ValueError(f"--augment {name} changes camera frames, but a frozen encoder (resnet18) trains from cached "
                         f"features; use --encoder cnn, or --augment none")


def default_augment(encoder: str, frozen: bool) -> str:
    """`shift` for encoders trained with the policy on frames, `none` otherwise."""
    return "shift" if encoder != "none" and not frozen else "none"


def random_shift(images: torch.Tensor, pad: int = SHIFT_PAD, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, T, V, H, W, C) frames -> the same shape and dtype, each (b, v) shifted by up to `pad`
    pixels in each direction (border replicated), the same shift for all T frames."""
    if pad <= 0:
        return images
    b, t, v, h, w, c = images.shape
    x = images.transpose(1, 2).reshape(b * v, t, h, w, c).permute(0, 2, 3, 1, 4)  # (N, H, W, T, C)
    n = b * v
    off = torch.randint(-pad, pad + 1, (n, 2), generator=generator, device="cpu").to(images.device)
    rows = (torch.arange(h, device=images.device)[None] + off[:, :1]).clamp_(0, h - 1)  # (N, H)
    cols = (torch.arange(w, device=images.device)[None] + off[:, 1:]).clamp_(0, w - 1)  # (N, W)
    idx = torch.arange(n, device=images.device)[:, None, None]
    out = x[idx, rows[:, :, None], cols[:, None, :]]  # (N, H, W, T, C)
    return out.permute(0, 3, 1, 2, 4).reshape(b, v, t, h, w, c).transpose(1, 2).contiguous()


def augment_batch(batch: dict[str, torch.Tensor], name: str, generator: torch.Generator | None = None) -> dict:
    """`batch` with its uint8 "images" augmented by `name` (a new dict; features are left alone)."""
    images = batch.get("images")
    if name == "none" or images is None or images.dtype != torch.uint8:
        return batch
    return {**batch, "images": random_shift(images, SHIFT_PAD, generator)}
