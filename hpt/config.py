"""Model configuration: trunk sizes, stem/head settings, and the embodiments a policy knows."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from hpt.heads import HeadConfig, head_class, head_config
from hpt.heads.registry import upgrade_flat_head

# (embed_dim, num_blocks, num_heads), as published for hpt-small/base/large/xlarge/huge.
TRUNK_SIZES: dict[str, tuple[int, int, int]] = {
    "small": (128, 16, 8),
    "base": (256, 16, 8),
    "large": (512, 16, 8),
    "xlarge": (768, 32, 16),
    "huge": (1024, 80, 16),
}
POOLINGS = ("mean", "action_token")
MODALITIES = ("image", "state")  # the stems' token order in the trunk's sequence, by default


def trunk_size(size: str) -> tuple[int, int, int]:
    """(embed_dim, num_blocks, num_heads) of a named size, or ValueError listing the sizes."""
    if size not in TRUNK_SIZES:
        raise ValueError(f"unknown HPT size {size!r}; choose one of {', '.join(TRUNK_SIZES)}")
    return TRUNK_SIZES[size]


EXECUTION_FORMS = "replan:K (K >= 1), chunk or ensemble"


@dataclass(frozen=True)
class Execution:
    """How closed-loop rollouts turn predicted action chunks into actions.

    `replan_every` = k: predict a chunk, execute its first k actions open-loop, then predict again
    (k = 1 re-plans every step and executes each chunk's first action: the official `get_action` with
    its default network.action_horizon 1). `temporal_ensemble`: predict every step and execute the
    ACT-weighted mean of every chunk that covers the step.
    """

    replan_every: int = 1
    temporal_ensemble: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.replan_every, bool) or not isinstance(self.replan_every, int) or self.replan_every < 1:
            raise ValueError(f"execution replan_every must be an integer >= 1, got {self.replan_every!r}")
        if self.temporal_ensemble and self.replan_every != 1:
            raise ValueError(f"temporal ensembling predicts every step; it cannot re-plan every {self.replan_every}")

    @property
    def label(self) -> str:
        """The mode as `farm eval --execution` writes it and records/reports show it."""
        return "ensemble" if self.temporal_ensemble else f"replan:{self.replan_every}"

    def check_horizon(self, horizon: int, owner: str) -> "Execution":
        """Self, or ValueError when it would execute past the end of `owner`'s H-action chunks."""
        if self.replan_every > horizon:
            raise ValueError(f"execution {self.label} executes {self.replan_every} actions of each chunk, but "
                             f"{owner} predicts chunks of {horizon}; use replan:K with K <= {horizon}, chunk or ensemble")
        return self

    def to_json(self) -> dict[str, Any]:
        return {"temporal_ensemble": True} if self.temporal_ensemble else {"replan_every": self.replan_every}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Execution":
        unknown = set(d) - {"replan_every", "temporal_ensemble"}
        if unknown:
            raise ValueError(f"execution has unknown fields {sorted(unknown)}; it holds replan_every or temporal_ensemble")
        return cls(replan_every=d.get("replan_every", 1), temporal_ensemble=bool(d.get("temporal_ensemble", False)))


def parse_execution(text: str, horizon: int) -> Execution:
    """`replan:K`, `chunk` (the whole H-action chunk open-loop: replan:H) or `ensemble`, for chunks of `horizon`."""
    kind, _, value = str(text).strip().partition(":")
    if kind == "ensemble" and not value:
        return Execution(temporal_ensemble=True)
    if kind == "chunk" and not value:
        return Execution(replan_every=horizon)
    if kind == "replan" and value.isdigit() and int(value) >= 1:
        return Execution(replan_every=int(value))
    raise ValueError(f"execution {text!r} is not one of {EXECUTION_FORMS}")


def default_execution(horizon: int) -> Execution:
    """What `farm train` writes into a checkpoint: half of each chunk open-loop, then re-plan."""
    return Execution(replan_every=max(1, horizon // 2))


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
    # The action head and its own settings (hpt.heads); a head name means its default settings.
    head: HeadConfig = field(default_factory=lambda: head_config("mlp"))
    encoder: str = "resnet18"  # see hpt.encoders.ENCODERS
    augment: str = "none"  # training-time image augmentation (hpt.augment.AUGMENTS); rollouts never augment
    embodiments: dict[str, EmbodimentConfig] = field(default_factory=dict)
    # Stem token order in the trunk's sequence: the official config.yaml's stem.modalities (images
    # first by default, as farm training does); "image" only with an encoder.
    modalities: list[str] | None = None
    # Frames of any size are resized to the embodiment's image_size with cv2's bilinear resize before
    # the encoder, as the official code does (normalize_image_numpy); False: the size must match.
    resize_images: bool = False
    # A new episode's first T-1 steps repeat its first observation, as farm training pads windows;
    # False: they see only the observations so far, as the official get_action.
    pad_history: bool = True
    execution: Execution | None = None  # None: default_execution(action_horizon)

    def __post_init__(self) -> None:
        d, n, h = trunk_size(self.size)
        self.embed_dim = self.embed_dim or d
        self.num_blocks = n if self.num_blocks < 0 else self.num_blocks
        self.num_heads = self.num_heads or h
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")
        self.head = head_config(self.head)
        if self.pooling not in POOLINGS:
            raise ValueError(f"unknown pooling {self.pooling!r}; choose one of {', '.join(POOLINGS)}")
        if self.observation_horizon < 1 or self.action_horizon < 1:
            raise ValueError("observation_horizon and action_horizon must be >= 1")
        self.embodiments = {
            k: v if isinstance(v, EmbodimentConfig) else EmbodimentConfig.from_json(v)
            for k, v in self.embodiments.items()
        }
        if self.modalities is None:
            self.modalities = [m for m in MODALITIES if m != "image" or self.uses_images]
        wanted = ["state"] + (["image"] if self.uses_images else [])
        if sorted(self.modalities) != sorted(wanted):
            raise ValueError(f"modalities {self.modalities} must order exactly {wanted} (encoder {self.encoder!r})")
        if isinstance(self.execution, dict):
            self.execution = Execution.from_json(self.execution)
        self.execution = (self.execution or default_execution(self.action_horizon)).check_horizon(
            self.action_horizon, "this checkpoint")

    @property
    def uses_images(self) -> bool:
        return self.encoder != "none"

    @property
    def uses_action_tokens(self) -> bool:
        """Whether H learned action tokens are appended to the trunk's sequence."""
        return self.pooling == "action_token" or head_class(self.head.kind).consumes == "action_tokens"

    def __getattr__(self, name: str) -> Any:
        # The flat names (head_widths, ...) of the head's settings, as code written before heads had
        # their own config reads them; read-only.
        head = self.__dict__.get("head")
        if isinstance(head, HeadConfig) and name in head_class(head.kind).legacy_fields:
            return getattr(head, head_class(head.kind).legacy_fields[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["head"] = self.head.to_json()
        d["embodiments"] = {k: v.to_json() for k, v in self.embodiments.items()}
        d["execution"] = self.execution.to_json()
        return d

    @classmethod
    def upgrade_json(cls, d: dict[str, Any]) -> dict[str, Any]:
        """A config.json `model` of any version in the current form: flat head fields (`"head": "mlp",
        "head_widths": [...]`) become the nested head config."""
        return upgrade_flat_head(d, {f.name for f in fields(cls)})

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "ModelConfig":
        d = cls.upgrade_json(d)
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"config.json has unknown model fields {sorted(unknown)}; written by a newer version?")
        return cls(**d)
