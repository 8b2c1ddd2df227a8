"""Closed-loop state per environment slot: observation history and action chunks.

Each slot keeps its last T observations (a new episode starts by repeating its first observation,
as farm training pads windows, or with `pad_history` off by using the steps so far, as the official
`get_action` does) and, as `policy.execution` says, either the chunk it is executing
open-loop (re-planning every `replan_every` steps; 1: every step, the first action of each chunk,
as the official `get_action`) or, with `temporal_ensemble`, every chunk that still covers the
current step, averaged with ACT's exponential weights (oldest weighted most).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
import torch

from hpt.domains import resolve_domain

ENSEMBLE_DECAY = 0.01  # ACT's m in w_i = exp(-m * i)


@dataclass
class SlotState:
    history: deque = field(default_factory=deque)  # (state (S,), features (V, L, C) | None)
    chunk: np.ndarray | None = None  # (H, A) being executed
    step: int = 0
    chunks: list = field(default_factory=list)  # temporal ensembling: [(chunk, age)]


class Rollouts:
    """Slot states keyed by (domain, slot)."""

    def __init__(self):
        self.slots: dict[tuple[str, int], SlotState] = {}

    def reset(self, slots: Iterable[int] | None = None) -> None:
        if slots is None:
            self.slots.clear()
            return
        wanted = {int(s) for s in slots}
        for key in [k for k in self.slots if k[1] in wanted]:
            del self.slots[key]

    def get(self, domain: str, slot: int) -> SlotState:
        return self.slots.setdefault((domain, int(slot)), SlotState())


def _check_obs(policy, obs: dict[str, Any], embodiment: str) -> tuple[str, np.ndarray, list[np.ndarray]]:
    domain = resolve_domain(embodiment)
    known = policy.config.embodiments
    if domain not in known:
        raise ValueError(f"embodiment {embodiment!r} is unknown to this checkpoint, which knows {sorted(known)}")
    emb = known[domain]
    state = np.asarray(obs["state"], np.float32)
    if state.ndim != 2 or state.shape[1] != emb.state_dim:
        raise ValueError(
            f"obs['state'] has shape {state.shape}, but the checkpoint's embodiment {domain!r} expects "
            f"(B, {emb.state_dim}) states"
        )
    images = []
    if policy.uses_images:
        given = obs.get("images") or {}
        for cam in emb.cameras:
            if cam not in given:
                raise ValueError(f"obs['images'] lacks camera {cam!r}; the checkpoint's {domain!r} uses {emb.cameras}, "
                                 f"the env gave {sorted(given)}")
            img = np.asarray(given[cam])
            want = (len(state), emb.image_size, emb.image_size, 3)
            if policy.config.resize_images and img.dtype == np.uint8 and img.ndim == 4 and img.shape[-1] == 3:
                img = resize_frames(img, emb.image_size)
            if img.shape != want or img.dtype != np.uint8:
                raise ValueError(f"obs['images'][{cam!r}] is {img.dtype}{img.shape}; the checkpoint expects uint8{want}")
            images.append(img)
    return domain, state, images


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 (B, H, W, 3) -> (B, size, size, 3) by cv2.resize's default bilinear interpolation, the
    official preprocessing (normalize_image_numpy) before its ResNet; frames already that size pass."""
    if frames.shape[1:3] == (size, size):
        return frames
    import cv2  # only checkpoints that resize (official ones) need it

    return np.stack([cv2.resize(f, (size, size)) for f in frames])


def _plan_rows(policy, states: list[SlotState]) -> list[int]:
    execution = policy.execution
    if execution.temporal_ensemble:
        return list(range(len(states)))
    return [i for i, s in enumerate(states) if s.chunk is None or s.step >= min(execution.replan_every, len(s.chunk))]


def _window(history: deque, t: int, pad: bool) -> list:
    """The last T observations; early in an episode padded with its first (`pad`) or only those so far."""
    items = list(history)
    return [items[0]] * (t - len(items)) * pad + items


def _ensemble(s: SlotState, chunk: np.ndarray) -> np.ndarray:
    s.chunks = [(c, age + 1) for c, age in s.chunks if age + 1 < len(c)] + [(chunk, 0)]
    actions = np.stack([c[age] for c, age in s.chunks])  # oldest first
    w = np.exp(-ENSEMBLE_DECAY * np.arange(len(actions)))
    return (w[:, None] * actions).sum(0) / w.sum()


def _predict_bucketed(policy, domain: str, state: torch.Tensor, images: torch.Tensor | None) -> np.ndarray:
    """Optimised functions are built per batch size: pad to a power of two so a few serve every count."""
    n = len(state)
    size = 1 << (n - 1).bit_length() if policy.fast is not None else n
    if size != n:
        pad = [0] * (size - n)
        state = torch.cat([state, state[pad]])
        images = None if images is None else torch.cat([images, images[pad]])
    return policy.predict(domain, state, images)[:n].float().cpu().numpy()


def act(policy, obs: dict[str, Any], embodiment: str, slots: Iterable[int] | None = None) -> np.ndarray:
    """See `Policy.act`."""
    domain, state, images = _check_obs(policy, obs, embodiment)
    b = len(state)
    slots = list(range(b)) if slots is None else [int(s) for s in slots]
    if len(slots) != b:
        raise ValueError(f"got {len(slots)} slots for a batch of {b} observations")
    states = [policy.rollouts.get(domain, s) for s in slots]
    plan = _plan_rows(policy, states)
    ensemble = policy.execution.temporal_ensemble
    t = policy.config.observation_horizon
    device = policy.device
    feats = [None] * b
    if images:
        rows = list(range(b)) if t > 1 else plan  # with T = 1 only re-planning rows need features
        if rows:
            pix = torch.from_numpy(np.stack([np.stack([im[r] for im in images]) for r in rows])).to(device)
            out = policy.encode_images(pix)  # (n, V, L, C)
            for j, r in enumerate(rows):
                feats[r] = out[j]
    for i, s in enumerate(states):
        s.history.append((state[i], feats[i]))
        while len(s.history) > t:
            s.history.popleft()
    actions = np.zeros((b, policy.config.embodiments[domain].action_dim), np.float32)
    windows = {i: _window(states[i].history, t, policy.config.pad_history) for i in plan}
    for length in sorted({len(w) for w in windows.values()}):  # one batch per history length
        rows = [i for i in plan if len(windows[i]) == length]
        st = torch.from_numpy(np.stack([[h[0] for h in windows[i]] for i in rows])).to(device)
        im = torch.stack([torch.stack([h[1] for h in windows[i]]) for i in rows]) if images else None
        for i, chunk in zip(rows, _predict_bucketed(policy, domain, st, im)):
            s = states[i]
            if ensemble:
                actions[i] = _ensemble(s, chunk)
            else:
                s.chunk, s.step = chunk, 0
    for i, s in enumerate(states):
        if not ensemble:
            actions[i] = s.chunk[s.step]
            s.step += 1
    emb = policy.config.embodiments[domain]
    if emb.action_low is not None and emb.action_high is not None:
        np.clip(actions, np.asarray(emb.action_low, np.float32), np.asarray(emb.action_high, np.float32), out=actions)
    return actions
