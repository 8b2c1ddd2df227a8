"""`hpt.Policy`: the whole HPT model (stems, trunk, heads, normalisers, vision encoder) and its
batched closed-loop interface (`reset`, `act`)."""
from __future__ import annotations

import os
from typing import Any, Iterable

import numpy as np
import torch
from torch import nn

from hpt.checkpoint import (check_weights_fit, pick_device, read_config, read_normalizers, read_weights,
                            save_checkpoint)
from hpt.config import EmbodimentConfig, Execution, ModelConfig, parse_execution
from hpt.domains import resolve_domain
from hpt.encoders import build_encoder
from hpt.heads import build_head, head_class, select_features
from hpt.normalizer import Normalizer
from hpt.posenc import sinusoid_table
from hpt.rollout import Rollouts, act
from hpt.stems import INIT_SCALE, Stem
from hpt.trunk import Trunk


def init_weights(m: nn.Module) -> None:
    """The official `_init_weights`: xavier-uniform Linear weights, zero biases, unit LayerNorms."""
    if isinstance(m, nn.Linear):
        nn.init.xavier_uniform_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


class Policy(nn.Module):
    """One trunk shared by every embodiment; one stem per (embodiment, modality) and one head per embodiment."""

    def __init__(self, config: ModelConfig, normalizers: dict[str, dict[str, Normalizer]] | None = None,
                 encoder_weights: str | None = None, pretrained_encoder: bool = True, encoder: nn.Module | None = None):
        super().__init__()
        self.config = config
        c = config
        self.trunk = nn.ModuleDict({"trunk": Trunk(c.embed_dim, 0 if c.no_trunk else c.num_blocks, c.num_heads,
                                                   c.drop_path)})
        self.trunk.apply(init_weights)
        self.stems = nn.ModuleDict()
        self.heads = nn.ModuleDict()
        self.action_tokens = nn.ParameterDict()
        self.encoders = nn.ModuleDict()
        if encoder is None:
            encoder = build_encoder(c.encoder, weights=encoder_weights, pretrained=pretrained_encoder)
        if encoder is not None:
            self.encoders["image"] = encoder
        self.normalizers: dict[str, dict[str, Normalizer]] = {}
        embodiments, c.embodiments = dict(c.embodiments), {}
        for domain, emb in embodiments.items():
            self.add_embodiment(domain, emb, (normalizers or {}).get(domain))
        self.execution: Execution = c.execution  # how `act` executes chunks; set to override the config's
        self.rollouts = Rollouts()
        self.fast = None

    # ---- building ----------------------------------------------------------------------------
    def add_embodiment(self, domain: str, emb: EmbodimentConfig, normalizers: dict[str, Normalizer] | None = None):
        """New stem(s), head and normalisers for `domain`, freshly initialised."""
        c = self.config
        if domain in c.embodiments:
            raise ValueError(f"embodiment {domain!r} already exists in this policy")
        stem_args = dict(embed_dim=c.embed_dim, widths=c.stem_widths, num_tokens=c.stem_tokens,
                         heads=c.crossattn_heads, dim_head=c.crossattn_dim_head, dropout=c.crossattn_dropout)
        new = [Stem(emb.state_dim, **stem_args)]
        self.stems[f"{domain}_state"] = new[0]
        if emb.cameras and "image" in self.encoders:
            new.append(Stem(self.encoders["image"].feature_dim, **stem_args))
            self.stems[f"{domain}_image"] = new[-1]
        self.heads[domain] = build_head(c.head, c.embed_dim, emb.action_dim, c.action_horizon, c.pooling)
        new.append(self.heads[domain])
        for m in new:
            m.apply(init_weights)
        if c.uses_action_tokens:
            self.action_tokens[domain] = nn.Parameter(torch.randn(1, c.action_horizon, c.embed_dim) * INIT_SCALE)
        c.embodiments[domain] = emb
        self.set_normalizers(domain, normalizers or {
            "state": Normalizer(np.ones(emb.state_dim, np.float32), np.zeros(emb.state_dim, np.float32), {}),
            "action": Normalizer(np.ones(emb.action_dim, np.float32), np.zeros(emb.action_dim, np.float32), {}),
        })

    def set_normalizers(self, domain: str, normalizers: dict[str, Normalizer]) -> None:
        """Use these state/action normalisers for `domain` (kept as device tensors, not in the state dict)."""
        self.normalizers[domain] = normalizers
        device = next(self.parameters()).device
        for key, n in normalizers.items():
            for part in ("scale", "offset"):
                t = torch.as_tensor(getattr(n, part), dtype=torch.float32, device=device)
                self.register_buffer(f"_norm_{domain}_{key}_{part}", t, persistent=False)

    def normalize(self, domain: str, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"_norm_{domain}_{key}_scale") + getattr(self, f"_norm_{domain}_{key}_offset")

    def unnormalize(self, domain: str, key: str, y: torch.Tensor) -> torch.Tensor:
        return (y - getattr(self, f"_norm_{domain}_{key}_offset")) / getattr(self, f"_norm_{domain}_{key}_scale")

    @property
    def embodiments(self) -> dict[str, dict[str, Any]]:
        """{domain: {"state_dim", "action_dim", "cameras", "image_size"}}."""
        return {
            d: {"state_dim": e.state_dim, "action_dim": e.action_dim, "cameras": list(e.cameras) if self.uses_images else [],
                "image_size": e.image_size if self.uses_images else 0}
            for d, e in self.config.embodiments.items()
        }

    def check_compatible(self, embodiment: str, state_dim: int, action_dim: int) -> str:
        """The domain of `embodiment`, or ValueError naming the env's and the checkpoint's side."""
        domain = resolve_domain(embodiment)
        known = self.config.embodiments
        if domain not in known:
            raise ValueError(f"embodiment {embodiment!r} is unknown to this checkpoint, which knows {sorted(known)}")
        e = known[domain]
        if (state_dim, action_dim) != (e.state_dim, e.action_dim):
            raise ValueError(f"env {embodiment!r} has state/action dims {state_dim}/{action_dim}, the checkpoint's "
                             f"{domain!r} has {e.state_dim}/{e.action_dim}")
        return domain

    @property
    def uses_images(self) -> bool:
        return "image" in self.encoders

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def freeze_trunk(self, frozen: bool = True) -> None:
        self.trunk.requires_grad_(not frozen)

    # ---- model ---------------------------------------------------------------------------------
    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (..., H, W, 3) -> features (..., L, C); frozen encoders run without gradients."""
        enc = self.encoders["image"]
        lead = images.shape[:-3]
        flat = images.reshape(-1, *images.shape[-3:])
        if enc.frozen:
            feats = None
            if self.fast is not None and not torch.is_grad_enabled():
                feats = self.fast.encode(enc, flat)  # BatchNorm folded into the convolutions
            if feats is None:
                with torch.no_grad():
                    feats = enc(flat)
        else:
            feats = enc(flat)
        return feats.reshape(*lead, *feats.shape[1:])

    def _history(self, x: torch.Tensor) -> torch.Tensor:
        """Random observation-history masking during training: keep the last h of T steps, h ~ U{1..T}."""
        t = x.shape[1]
        if self.training and self.config.random_horizon_masking and t > 1:
            h = int(np.random.randint(1, t + 1))
            return x[:, t - h:]
        return x

    def forward_features(self, domain: str, state: torch.Tensor, images: torch.Tensor | None = None,
                         reference: bool = False) -> torch.Tensor:
        """(B, T, state_dim) raw states [+ (B, T, V, H, W, 3) uint8 images or (B, T, V, L, C) features] -> (B, K, D),
        the trunk output the head reads (what it consumes: hpt.heads.registry)."""
        tokens = {}
        image_stem = self.stems[f"{domain}_image"] if f"{domain}_image" in self.stems else None
        if image_stem is not None:
            if images is None:
                raise ValueError(f"embodiment {domain!r} needs images from cameras {self.config.embodiments[domain].cameras}")
            feats = self.encode_images(images) if images.dtype == torch.uint8 else images
            tokens["image"] = image_stem(self._history(feats), reference=reference)
        s = self.normalize(domain, "state", state) if self.config.normalize_state else state
        tokens["state"] = self.stems[f"{domain}_state"](self._history(s)[:, :, None], reference=reference)
        x = torch.cat([tokens[m] for m in self.config.modalities if m in tokens], dim=1)
        c = self.config
        if c.uses_action_tokens:
            x = torch.cat([x, self.action_tokens[domain].expand(len(x), -1, -1)], dim=1)
        x = x + sinusoid_table(x.shape[1], x.shape[2], like=x)
        x = self.trunk["trunk"](x, reference=reference)
        return select_features(x, head_class(c.head.kind).consumes, c.pooling, c.action_horizon)

    def compute_loss(self, domain: str, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Training loss on one single-embodiment batch {"state", "action" (B, H, A) raw, ["images"]}."""
        features = self.forward_features(domain, batch["state"], batch.get("images"))
        target = self.normalize(domain, "action", batch["action"])
        return self.heads[domain].loss(features, target)

    def predict(self, domain: str, state: torch.Tensor, images: torch.Tensor | None = None,
                reference: bool = False) -> torch.Tensor:
        """Action chunks (B, H, A) in the embodiment's native units (optimised when `optimize` was called)."""
        if self.fast is not None and not reference and not self.training and not torch.is_grad_enabled():
            out = self.fast(self, domain, state, images)
            if out is not None:
                return out
        return self.predict_eager(domain, state, images, reference)

    def predict_eager(self, domain: str, state: torch.Tensor, images: torch.Tensor | None = None,
                      reference: bool = False) -> torch.Tensor:
        chunk = self.heads[domain](self.forward_features(domain, state, images, reference=reference))
        return self.unnormalize(domain, "action", chunk)

    def optimize(self, mode: str | None = "trace") -> "Policy":
        """Use traced ("trace") or compiled ("compile") inference in `predict`/`act`; None: eager."""
        from hpt.fast import FastInference

        self.fast = FastInference(mode) if mode else None
        return self

    def train(self, mode: bool = True) -> "Policy":
        if mode and getattr(self, "fast", None) is not None:
            self.fast.clear()  # optimised functions hold frozen copies of weights that training will change
        return super().train(mode)

    # ---- closed loop ---------------------------------------------------------------------------
    @property
    def execute_steps(self) -> int:
        """Actions of each chunk executed open-loop before re-planning (1 when temporal ensembling)."""
        return self.execution.replan_every

    @execute_steps.setter
    def execute_steps(self, steps: int) -> None:
        self.execution = Execution(replan_every=max(1, int(steps)))

    @property
    def temporal_ensemble(self) -> bool:
        return self.execution.temporal_ensemble

    @temporal_ensemble.setter
    def temporal_ensemble(self, on: bool) -> None:
        self.execution = Execution(temporal_ensemble=True) if on else Execution(self.execution.replan_every)

    def set_execution(self, mode: "str | Execution") -> Execution:
        """Execute chunks as `mode` (an Execution, or `replan:K`, `chunk`, `ensemble`) from now on;
        ValueError when it does not fit this policy's chunks."""
        c = self.config
        execution = parse_execution(mode, c.action_horizon) if isinstance(mode, str) else mode
        self.execution = execution.check_horizon(c.action_horizon, f"this policy (action_horizon {c.action_horizon})")
        return self.execution

    def reset(self, slots: Iterable[int] | None = None) -> None:
        """Forget observation history and pending action chunks of `slots` (every slot if None)."""
        self.rollouts.reset(slots)

    @torch.inference_mode()
    def act(self, obs: dict[str, Any], embodiment: str, slots: Iterable[int] | None = None) -> np.ndarray:
        """One action per environment: obs {"state": (B, S), "images": {camera: (B, H, W, 3) uint8}} ->
        (B, action_dim) float32 in native units. `slots` name the env of each row (default range(B))."""
        return act(self, obs, embodiment, slots)

    # ---- files ---------------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike, train_state: dict | None = None) -> None:
        """Write config.json, model.safetensors, normalizers.json (and train_state.pt) to `directory`."""
        save_checkpoint(self, directory, train_state)

    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | torch.device | None = None, execution: Any = None,
             optimize: str | None = "trace") -> "Policy":
        """The policy stored in checkpoint `directory`, every tensor loaded strictly, in eval mode on
        `device` (CUDA when present if None).

        `execution`: None (the checkpoint's config.json `execution`), or an override (`replan:K`, `chunk`,
        `ensemble` or an hpt.config.Execution).
        `optimize`: "trace" (default), "compile" or None; see hpt.fast (eager remains the fallback)."""
        policy = cls(read_config(directory), read_normalizers(directory), pretrained_encoder=False)
        state = read_weights(directory)
        check_weights_fit(policy, state, directory)
        policy.load_state_dict(state, strict=False)
        if execution is not None:
            policy.set_execution(execution)
        policy = policy.to(pick_device(device)).eval()
        return policy.optimize(optimize)
