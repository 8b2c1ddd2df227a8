"""ResNet18 in plain torch, with torchvision's exact module names, so the standard ImageNet weight
file (resnet18-f37072fd.pth) loads strictly without torchvision.

Weights: an explicit file, else `torch.hub.load_state_dict_from_url` (reads the torch hub cache,
$TORCH_HOME/hub/checkpoints/, and downloads there when online). Offline (HPT_OFFLINE=1, or the
download fails) a missing file is an error that names the file and where to put it.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from hpt.tensor_files import torch_load_safely

RESNET18_URL = "https://download.pytorch.org/models/resnet18-f37072fd.pth"
RESNET18_FILE = "resnet18-f37072fd.pth"


class BasicBlock(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class ResNet18(nn.Module):
    """torchvision.models.resnet18 layout; `features()` is the last feature map (B, 512, H/32, W/32)."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, 1000)  # unused for features; kept so the ImageNet file loads strictly

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.avgpool(self.features(x)), 1))


def hub_checkpoint_path() -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints" / RESNET18_FILE


def resnet18_state_dict(weights: str | os.PathLike | None = None) -> dict[str, torch.Tensor]:
    """The ImageNet ResNet18 state dict from `weights`, the torch hub cache, or a download."""
    if weights is not None:
        path = Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"ResNet18 weights file {path} does not exist")
        return torch_load_safely(path, f"pass the {RESNET18_FILE} that {RESNET18_URL} serves")
    cached = hub_checkpoint_path()
    missing = (
        f"ImageNet ResNet18 weights are missing: put {RESNET18_FILE} (from {RESNET18_URL}) at {cached} "
        f"(the torch hub cache; set TORCH_HOME to move it), or pass the file's path (--encoder-weights)"
    )
    if not cached.is_file() and os.environ.get("HPT_OFFLINE", "") not in ("", "0"):
        raise FileNotFoundError(missing + "; HPT_OFFLINE is set, so it was not downloaded")
    try:
        return torch.hub.load_state_dict_from_url(RESNET18_URL, map_location="cpu", progress=True, weights_only=True)
    except (OSError, RuntimeError) as exc:  # URLError is an OSError; a truncated download a RuntimeError
        raise FileNotFoundError(f"{missing}; downloading failed: {exc}") from exc


def pretrained_resnet18(weights: str | os.PathLike | None = None) -> ResNet18:
    """ResNet18 with the ImageNet weights loaded strictly (every key, every shape)."""
    model = ResNet18()
    state = resnet18_state_dict(weights)
    result = model.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(
            f"ResNet18 weights do not match torchvision's layout: missing {result.missing_keys[:8]}, "
            f"unexpected {result.unexpected_keys[:8]}"
        )
    return model
