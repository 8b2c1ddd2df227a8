"""Vision encoders behind a registry: images (N, H, W, 3) uint8 -> feature tokens (N, L, C).

- `resnet18`: frozen ImageNet ResNet18 feature map (L = (H/32)^2 locations, C = 512), the paper's
  default; its features can be precomputed into a cache next to the dataset (hpt.features).
- `cnn`: a small convolutional encoder trained with the policy; needs no weights.
- `none`: proprioception only.

Add another (R3M/DINOv2-style) with `@register_encoder("name")` on a factory returning an Encoder.
"""
from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from hpt.resnet import pretrained_resnet18

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
ENCODERS: dict[str, Callable[..., "Encoder"]] = {}


def register_encoder(name: str):
    """Decorator: make a factory `(**options) -> Encoder` available by `name`."""

    def decorate(factory):
        if name in ENCODERS:
            raise ValueError(f"vision encoder {name!r} is registered twice")
        ENCODERS[name] = factory
        return factory

    return decorate


def build_encoder(name: str, **options) -> "Encoder | None":
    """The encoder registered as `name` (None for "none")."""
    if name == "none":
        return None
    if name not in ENCODERS:
        raise ValueError(f"unknown vision encoder {name!r}; choose one of none, {', '.join(sorted(ENCODERS))}")
    return ENCODERS[name](**options)


class Encoder(nn.Module):
    """Base class: `frozen` encoders are never trained, so their features may be cached."""

    name = "encoder"
    feature_dim = 0
    frozen = False

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> float (N, 3, H, W), ImageNet-normalised."""
        x = images.permute(0, 3, 1, 2).float().div_(255.0)
        mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
        return (x - mean) / std

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        fmap = self.feature_map(self.preprocess(images))
        return fmap.flatten(2).transpose(1, 2)  # (N, C, h, w) -> (N, h*w, C)

    def num_tokens(self, image_size: int) -> int:
        with torch.no_grad():
            p = next(self.parameters())
            probe = torch.zeros(1, image_size, image_size, 3, dtype=torch.uint8, device=p.device)
            return int(self(probe).shape[1])


@register_encoder("resnet18")
class ResNet18Encoder(Encoder):
    name, feature_dim, frozen = "resnet18", 512, True

    def __init__(self, weights: str | None = None, pretrained: bool = True):
        super().__init__()
        from hpt.resnet import ResNet18

        # pretrained=False builds the layout only (a checkpoint's stored weights replace it on load).
        self.net = pretrained_resnet18(weights) if pretrained else ResNet18()
        self.net.eval()
        self.net.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        self.net.eval()  # frozen: BatchNorm keeps its ImageNet statistics
        return self

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.features(x)


@register_encoder("cnn")
class SmallCNN(Encoder):
    """Four stride-2 conv blocks (GroupNorm, SiLU): 128 px -> 8x8 = 64 tokens of 128 channels."""

    name, feature_dim, frozen = "cnn", 128, False

    def __init__(self, width: int = 32, **_ignored):
        super().__init__()
        chans = [3, width, width * 2, width * 4, self.feature_dim]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:]):
            layers += [nn.Conv2d(a, b, 3, 2, 1), nn.GroupNorm(8, b), nn.SiLU()]
        self.net = nn.Sequential(*layers)

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


@register_encoder("keypoints")
class SpatialSoftmaxCNN(Encoder):
    """Convolutions at 1/4 resolution, then a spatial softmax (Levine et al. 2016, robomimic's image
    BC): each of 32 keypoint maps becomes its expected (x, y) in [-1, 1]. One token per image with the
    64 coordinates, so where an object is reaches the policy directly rather than through pooling."""

    name, frozen = "keypoints", False
    num_keypoints = 32
    feature_dim = 2 * num_keypoints

    def __init__(self, width: int = 32, **_ignored):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, width, 3, 2, 1), nn.GroupNorm(8, width), nn.SiLU(),
            nn.Conv2d(width, width, 3, 1, 1), nn.GroupNorm(8, width), nn.SiLU(),
            nn.Conv2d(width, 2 * width, 3, 2, 1), nn.GroupNorm(8, 2 * width), nn.SiLU(),
            nn.Conv2d(2 * width, 2 * width, 3, 1, 1), nn.GroupNorm(8, 2 * width), nn.SiLU(),
            nn.Conv2d(2 * width, self.num_keypoints, 1),
        )

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        fmap = self.feature_map(self.preprocess(images))  # (N, K, h, w)
        n, k, h, w = fmap.shape
        attention = fmap.flatten(2).softmax(-1).view(n, k, h, w)
        ys = torch.linspace(-1, 1, h, device=fmap.device, dtype=fmap.dtype)
        xs = torch.linspace(-1, 1, w, device=fmap.device, dtype=fmap.dtype)
        x = (attention.sum(2) * xs).sum(-1)  # (N, K)
        y = (attention.sum(3) * ys).sum(-1)
        return torch.stack([x, y], -1).reshape(n, 1, 2 * k)
