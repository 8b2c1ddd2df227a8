"""Model configuration: trunk sizes, stem/head settings, and the embodiments a policy knows."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

# (embed_dim, num_blocks, num_heads), as published for hpt-small/base/large/xlarge/huge.
TRUNK_SIZES: dict[str, tuple[int, int, int]] = {
    "small": (128, 16, 8),
    "base": (256, 16, 8),
    "large": (512, 16, 8),
    "xlarge": (768, 32, 16),
    "huge": (1024, 80, 16),
}
HEADS = ("mlp", "transformer", "diffusion")
POOLINGS = ("mean", "action_token")


def trunk_size(size: str) -> tuple[int, int, int]:
    """(embed_dim, num_blocks, num_heads) of a named size, or ValueError listing the sizes."""
    if size not in TRUNK_SIZES:
        raise ValueError(f"unknown HPT size {size!r}; choose one of {', '.join(TRUNK_SIZES)}")
    return TRUNK_SIZES[size]


@dataclass
class EmbodimentConfig:
    """What a policy needs to know about one embodiment (domain `<sim>_<robot>`)."""

    state_dim: int
    action_dim: int
    cameras: list[str] = field(default_factory=list)
    image_size: int = 0  # square frames; 0 when the policy uses no images
    action_low: list[float] | None = None  # the env's action bounds, for clipping de-normalised actions
    action_high: list[float] | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "EmbodimentConfig":
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


@dataclass
class ModelConfig:
    """Architecture of one HPT policy. Defaults follow the official config.yaml where it sets them."""

    size: str = "small"
    embed_dim: int = 0  # 0: from `size`
    num_blocks: int = -1  # -1: from `size`
    num_heads: int = 0  # 0: from `size`
    drop_path: float = 0.1
    no_trunk: bool = False  # paper baseline: stem -> head
    pooling: str = "mean"  # "mean" or "action_token"
    observation_horizon: int = 2  # T steps of history fed to the stems
    action_horizon: int = 8  # H: length of the predicted action chunk
    stem_tokens: int = 16  # learnable tokens per modality (crossattn_latent)
    crossattn_heads: int = 8
    crossattn_dim_head: int = 64
    crossattn_dropout: float = 0.1
    stem_widths: list[int] = field(default_factory=lambda: [128])
    random_horizon_masking: bool = True
    normalize_state: bool = True
    normalizer_mode: str = "limits"
    head: str = "mlp"
    head_widths: list[int] = field(default_factory=lambda: [256, 128])
    diffusion_train_steps: int = 100
    diffusion_inference_steps: int = 10
    encoder: str = "resnet18"  # see hpt.encoders.ENCODERS
    augment: str = "none"  # training-time image augmentation (hpt.augment.AUGMENTS); rollouts never augment
    embodiments: dict[str, EmbodimentConfig] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d, n, h = trunk_size(self.size)
        self.embed_dim = self.embed_dim or d
        self.num_blocks = n if self.num_blocks < 0 else self.num_blocks
        self.num_heads = self.num_heads or h
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")
        if self.head not in HEADS:
            raise ValueError(f"unknown head {self.head!r}; choose one of {', '.join(HEADS)}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"unknown pooling {self.pooling!r}; choose one of {', '.join(POOLINGS)}")
        if self.observation_horizon < 1 or self.action_horizon < 1:
            raise ValueError("observation_horizon and action_horizon must be >= 1")
        self.embodiments = {
            k: v if isinstance(v, EmbodimentConfig) else EmbodimentConfig.from_json(v)
            for k, v in self.embodiments.items()
        }

    @property
    def uses_images(self) -> bool:
        return self.encoder != "none"

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["embodiments"] = {k: v.to_json() for k, v in self.embodiments.items()}
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"config.json has unknown model fields {sorted(unknown)}; written by a newer version?")
        return cls(**d)
