"""Training data: farm datasets (generators.dataset.FarmDataset) as windows of (T states [+ images or
features]) -> (H future actions), held-out episodes for validation, and the sqrt-size mixture.

Windows are padded at episode edges by repeating the first observation and the last action, so
every step of every episode is a training sample.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from generators.dataset import DatasetError, FarmDataset
from generators.dataset.verify import REGENERATE, verify_dataset
from hpt.config import EmbodimentConfig
from hpt.domains import embodiment_domain
from hpt.features import episode_features
from hpt.normalizer import Normalizer, merge_stats

VAL_RATIO = 0.1


def expand_dataset_dirs(paths: list[str]) -> list[str]:
    """Each path as given if it is a dataset; a folder of datasets (a `farm generate --out`) as the
    datasets in it, found as `farm verify` finds them."""
    from generators.dataset.verify import find_datasets

    out: list[str] = []
    for p in paths:
        try:
            out.extend(str(d) for d in find_datasets(p))
        except FileNotFoundError:
            out.append(str(p))  # open_dataset reports what is wrong with a non-dataset
    return out


def open_dataset(directory: str | Path) -> FarmDataset:
    """A FarmDataset with stats, or a clear error naming the directory and the fix."""
    d = Path(directory)
    if not (d / "manifest.json").is_file():
        raise FileNotFoundError(f"--data {d}: no manifest.json there; pass a dataset directory written by `farm generate`")
    ds = FarmDataset(d)
    if len(ds) == 0:
        raise DatasetError(f"--data {d}: the dataset has no episodes yet; run `farm generate` first")
    ds.stats()  # raises naming the missing stats.json
    return ds


def verify_training_data(directory: str | Path) -> None:
    """Refuse a dataset that fails `farm verify` (shard sha256 against the manifest, counts, shapes,
    finite values), naming its first problem: a corrupt shard must not train without a word."""
    problems = verify_dataset(directory, allow_incomplete=True).problems
    if problems:
        first = problems[0] if "farm generate" in problems[0] else f"{problems[0]}; {REGENERATE}"
        more = f" ({len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise DatasetError(f"--data {directory} fails `farm verify`: {first}{more}; "
                           f"`farm verify {directory}` lists every problem")


def shard_of(ds: FarmDataset, episode: int) -> Path:
    """The shard file holding episode `episode` (in reading order), from the manifest's counts."""
    for shard in ds.manifest["shards"]:
        if episode < shard["episodes"]:
            return ds.directory / shard["file"]
        episode -= shard["episodes"]
    return ds.directory


def domain_of(ds: FarmDataset) -> str:
    """The HPT domain of a dataset's embodiment."""
    return embodiment_domain(ds.embodiment)


@dataclass
class DomainData:
    """One dataset directory, in memory, split into train/validation episodes."""

    directory: Path
    domain: str
    env_id: str
    stats: dict[str, Any]
    embodiment: EmbodimentConfig
    states: list[np.ndarray]
    actions: list[np.ndarray]
    visual: list[np.ndarray] | None  # per episode (T, V, H, W, 3) uint8 or (T, V, L, C) float16 features
    train_index: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    val_index: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    def split(self, seed: int) -> None:
        n = len(self.states)
        n_val = 0 if n < 2 else max(1, int(round(VAL_RATIO * n)))
        val = set(np.random.default_rng(seed).permutation(n)[:n_val].tolist())

        def windows(eps):
            return np.array([(e, t) for e in eps for t in range(len(self.actions[e]))], np.int64).reshape(-1, 2)

        self.train_index = windows([e for e in range(n) if e not in val])
        self.val_index = windows(sorted(val))

    def batch(self, rows: np.ndarray, obs_horizon: int, act_horizon: int) -> dict[str, np.ndarray]:
        """Windows at `rows` (N, 2) of (episode, step)."""
        s_off = np.arange(-obs_horizon + 1, 1)
        a_off = np.arange(act_horizon)
        out: dict[str, list] = {"state": [], "action": [], "visual": []}
        for e, t in rows:
            n = len(self.actions[e])
            obs_t = np.clip(t + s_off, 0, n - 1)
            out["state"].append(self.states[e][obs_t])
            out["action"].append(self.actions[e][np.clip(t + a_off, 0, n - 1)])
            if self.visual is not None:
                out["visual"].append(self.visual[e][obs_t])
        batch = {k: np.stack(v) for k, v in out.items() if v}
        return batch


def load_domain_data(directory: str | Path, encoder, encoder_device: torch.device, seed: int) -> DomainData:
    """Read a dataset into memory; with a frozen encoder, images become (cached) features."""
    ds = open_dataset(directory)
    emb_json = ds.embodiment
    cameras = list(ds.cameras) if encoder is not None else []
    states, actions = [], []
    for i, (state, action) in enumerate(ds.state_actions()):
        if not (np.all(np.isfinite(state)) and np.all(np.isfinite(action))):
            raise DatasetError(f"{shard_of(ds, i)}: episode {i} of {directory} has non-finite states or "
                               f"actions; {REGENERATE} (`farm verify {directory}` lists every problem)")
        states.append(np.asarray(state, np.float32))
        actions.append(np.asarray(action, np.float32))

    def frames_of(i: int) -> np.ndarray:
        images = ds.episode(i, images=True).images
        missing = [c for c in cameras if c not in images]
        if missing:
            raise DatasetError(f"--data {directory}: episodes lack camera images {missing} (a state-only dataset?); "
                               f"train with --encoder none, or re-generate with images")
        return np.stack([images[c] for c in cameras], axis=1)

    visual, image_size = None, 0
    if cameras:
        first = frames_of(0)
        image_size = int(first.shape[2])
        if encoder.frozen:
            visual = episode_features(ds, cameras, image_size, encoder, encoder_device, frames_of)
        else:
            visual = [first] + [frames_of(i) for i in range(1, len(ds))]
    emb = EmbodimentConfig(
        state_dim=int(states[0].shape[1]), action_dim=int(actions[0].shape[1]), cameras=cameras, image_size=image_size,
        action_low=emb_json.get("action_low"), action_high=emb_json.get("action_high"),
    )
    data = DomainData(Path(directory), domain_of(ds), ds.env_id, ds.stats(), emb, states, actions, visual)
    data.split(seed)
    return data


def check_same_embodiment(datasets: list[DomainData]) -> dict[str, EmbodimentConfig]:
    """One EmbodimentConfig per domain; datasets of one domain must agree on dims and cameras."""
    out: dict[str, tuple[EmbodimentConfig, Path]] = {}
    for d in datasets:
        if d.domain in out:
            first, where = out[d.domain]
            a, b = first.to_json(), d.embodiment.to_json()
            for k in ("state_dim", "action_dim", "cameras", "image_size"):
                if a[k] != b[k]:
                    raise DatasetError(f"datasets {where} and {d.directory} are both embodiment {d.domain!r} but differ in "
                                       f"{k}: {a[k]} vs {b[k]}")
        else:
            out[d.domain] = (d.embodiment, d.directory)
    return {k: v[0] for k, v in out.items()}


def fit_normalizers(datasets: list[DomainData], mode: str) -> dict[str, dict[str, Normalizer]]:
    """Per-domain state/action normalisers from the datasets' stats.json (merged over tasks)."""
    by_domain: dict[str, list[dict]] = {}
    for d in datasets:
        by_domain.setdefault(d.domain, []).append(d.stats)
    return {
        dom: {k: Normalizer.fit(merge_stats(stats, k), mode) for k in ("state", "action")}
        for dom, stats in by_domain.items()
    }


class Mixture:
    """Picks the dataset of each batch with probability proportional to sqrt(its number of windows)."""

    def __init__(self, datasets: list[DomainData], batch_size: int, seed: int):
        self.datasets = [d for d in datasets if len(d.train_index)]
        sizes = np.array([len(d.train_index) for d in self.datasets], np.float64)
        self.weights = np.sqrt(sizes) / np.sqrt(sizes).sum()
        self.batch_size = batch_size
        self.rng = np.random.default_rng(seed)

    def sample(self) -> tuple[DomainData, np.ndarray]:
        d = self.datasets[self.rng.choice(len(self.datasets), p=self.weights)]
        rows = d.train_index[self.rng.integers(0, len(d.train_index), self.batch_size)]
        return d, rows


def to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    out = {"state": torch.from_numpy(batch["state"]).to(device), "action": torch.from_numpy(batch["action"]).to(device)}
    if "visual" in batch:
        v = torch.from_numpy(batch["visual"]).to(device)
        out["images"] = v if v.dtype == torch.uint8 else v.float()
    return out
