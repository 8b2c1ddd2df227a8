"""Look at a dataset's episodes: an mp4 per episode and a filmstrip PNG of them all.

Frames come from the images stored in the shards or, for a state-only dataset (or when asked), from
its simulator states: the episode's env is made again with cameras on, reset with the episode's
seed (which builds the same scene), and each step's recorded state is restored (`set_sim_state`)
and rendered, at any image size and with any of the embodiment's cameras. Re-rendering checks the
dataset on the way, as robomimic's playback does: the proprioception a restored state gives must
match the recorded `obs/state`; where it does not, the states cannot reproduce the episode, and
where the dataset also stored images of the same cameras and size, how far the new frames are from
them is reported too.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from generators.dataset import DatasetError, Episode, FarmDataset
from generators.dataset.atomic import atomic_path, write_bytes_atomic

# obs/state is stored as float32: a restored simulator state reproduces it to ~1e-6.
STATE_ATOL = 1e-4
FILMSTRIP_FRAMES = 6


@dataclass
class StateCheck:
    """How well restored simulator states reproduce an episode's recorded proprioception."""

    error: float = 0.0  # the largest |restored - recorded| so far
    first_bad_step: int | None = None  # the first step beyond STATE_ATOL, if any

    def add(self, t: int, restored: np.ndarray, recorded: np.ndarray) -> None:
        step_error = float(np.max(np.abs(restored - recorded)))
        self.error = max(self.error, step_error)
        if self.first_bad_step is None and not step_error <= STATE_ATOL:
            self.first_bad_step = t


@dataclass
class ReplayedEpisode:
    """One replayed episode: where its video is and what re-rendering found."""

    index: int
    seed: int
    success: bool
    steps: int
    source: str  # "stored" images or "rerendered" from simulator states
    video: str
    cameras: list[str]
    state_error: float | None = None  # max |restored proprioception - recorded obs/state|
    first_bad_step: int | None = None  # the first step beyond STATE_ATOL, if any
    pixel_error: float | None = None  # mean |re-rendered - stored| pixel value (0-255), same cameras and size

    @property
    def reproduced(self) -> bool:
        return self.first_bad_step is None


@dataclass
class ReplayPlan:
    """What `replay` will do, settled (and checked) before any simulator starts."""

    dataset: FarmDataset
    episodes: list[int]
    out: Path
    config: dict[str, Any] | None  # the env config to re-render with (None: stored images)
    fps: float

    @property
    def rerender(self) -> bool:
        return self.config is not None


def plan_replay(directory: str | os.PathLike, episodes: list[int], out: str | os.PathLike, *,
                rerender: bool = False, image_size: int | None = None, cameras: list[str] | None = None,
                fps: float | None = None) -> ReplayPlan:
    """Check every argument against the dataset (and the env registry when re-rendering).

    `image_size` or `cameras` mean re-rendering (stored frames have the size and cameras they were
    made with); so does a dataset without images."""
    dataset = FarmDataset(directory)
    n = len(dataset)
    if n == 0:
        raise DatasetError(f"{directory}: no episodes yet (is its `farm generate` still at its first shard?)")
    if not episodes:
        raise ValueError("--episodes needs at least one episode index")
    bad = [k for k in episodes if not 0 <= k < n]
    if bad:
        raise ValueError(f"episode(s) {bad} out of range: {directory} has {n} episodes (0-{n - 1})")
    if fps is not None and not fps > 0:
        raise ValueError(f"--fps must be > 0, got {fps}")
    stored = bool(dataset.manifest["env_config"].get("render_images"))  # then every step has its frames
    rerender = rerender or image_size is not None or cameras is not None or not stored
    config = render_config(dataset, image_size, cameras) if rerender else None
    return ReplayPlan(dataset, list(dict.fromkeys(episodes)), Path(out), config,
                      float(fps or dataset.embodiment.get("control_hz") or 20.0))


def render_config(dataset: FarmDataset, image_size: int | None, cameras: list[str] | None) -> dict[str, Any]:
    """The dataset's env config with cameras on; validated by the registry (unknown camera, size)."""
    import envs

    try:
        spec = envs.spec(dataset.env_id)
    except KeyError as exc:
        raise ValueError(f"{dataset.directory}: its env {dataset.env_id!r} is not registered here, so its "
                         f"states cannot be re-rendered ({exc}); replay its stored images without --rerender "
                         "or register the env (FARM_ENV_MODULES)") from None
    reason = spec.unavailable_reason()
    if reason:
        raise ValueError(f"{dataset.env_id}: cannot re-render: {reason}")
    config = dict(dataset.manifest["env_config"])
    config["render_images"] = True
    if image_size is not None:
        config["image_size"] = image_size
    config["cameras"] = list(cameras) if cameras else list(dataset.cameras or spec.embodiment.cameras)
    return envs.resolve_config(spec, config)


def replay(plan: ReplayPlan, *, progress: bool = True) -> list[ReplayedEpisode]:
    """Write OUT/episode_<k>.mp4 for each planned episode, OUT/filmstrip.png and OUT/replay.json."""
    from tqdm import tqdm

    plan.out.mkdir(parents=True, exist_ok=True)
    results, strips = [], []
    bar = tqdm(total=len(plan.episodes), desc=f"replay {plan.dataset.env_id}", unit="ep", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()), dynamic_ncols=True)
    env = _make_env(plan) if plan.rerender else None
    try:
        for k in plan.episodes:
            episode = plan.dataset.episode(k, images=True)
            frames, found = _frames(env, episode)
            bar.update(1)
            result = ReplayedEpisode(index=k, seed=episode.seed, success=episode.success, steps=len(frames),
                                     source="rerendered" if env is not None else "stored",
                                     video=str(_write_video(plan.out / f"episode_{k}.mp4", frames, plan.fps)),
                                     cameras=list(found.pop("cameras")), **found)
            results.append(result)
            strips.append((result, _pick(frames, FILMSTRIP_FRAMES)))
    finally:
        bar.close()
        if env is not None:
            env.close()
    filmstrip(strips, plan.out / "filmstrip.png", plan.dataset.env_id)
    summary = {"dataset": str(plan.dataset.directory), "env_id": plan.dataset.env_id, "fps": plan.fps,
               "state_atol": STATE_ATOL, "episodes": [asdict(r) for r in results]}
    (plan.out / "replay.json").write_text(json.dumps(summary, indent=1) + "\n")
    return results


def _make_env(plan: ReplayPlan):
    import envs

    return envs.make(plan.dataset.env_id, **plan.config)


def _frames(env, episode: Episode) -> tuple[list[np.ndarray], dict[str, Any]]:
    """The episode's frames (all cameras side by side; stored ones when `env` is None) and what
    re-rendering found."""
    from generators.dataset.video import tile_cameras

    if env is None:
        cams = list(episode.images)
        frames = [tile_cameras({c: episode.images[c][t] for c in cams}) for t in range(len(episode.actions))]
        return frames, {"cameras": cams}
    frames, check, pixel_diffs = [], StateCheck(), []
    comparable = [c for c in env.cameras if c in episode.images
                  and episode.images[c].shape[1:3] == (env.image_size, env.image_size)]
    for t, views in enumerate(rerender_steps(env, episode.seed, episode.sim_states)):
        check.add(t, views["state"], episode.states[t])
        pixel_diffs += [np.abs(views["images"][c].astype(np.int16) - episode.images[c][t]).mean()
                        for c in comparable]
        frames.append(tile_cameras(views["images"]))
    return frames, {"cameras": list(env.cameras), "state_error": check.error,
                    "first_bad_step": check.first_bad_step,
                    "pixel_error": float(np.mean(pixel_diffs)) if pixel_diffs else None}


def rerender_steps(env, seed: int, sim_states: np.ndarray) -> Iterator[dict[str, Any]]:
    """The observation at each recorded step of an episode, from its recorded simulator states."""
    env.reset(seed=seed)  # the episode's scene (objects, layout) before its states are restored
    for state in sim_states:
        # A writable copy: states that come through Ray's object store are read-only views, which
        # MuJoCo's mj_setState refuses.
        env.unwrapped.set_sim_state(np.array(state, dtype=np.float64))
        yield env.unwrapped.observe()


def _write_video(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """The mp4 under its final name only once it is whole."""
    from generators.dataset.video import encode_mp4

    write_bytes_atomic(path, encode_mp4(frames, fps))
    return path


def _pick(frames: list[np.ndarray], count: int) -> list[tuple[int, np.ndarray]]:
    """`count` (step, frame) pairs evenly spread from the first step to the last."""
    steps = np.unique(np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int))
    return [(int(t), frames[t]) for t in steps]


def filmstrip(strips: list[tuple[ReplayedEpisode, list[tuple[int, np.ndarray]]]], path: Path,
              title: str) -> Path:
    """One PNG: a row per episode (seed, outcome, length) of frames from its start to its end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = max(len(frames) for _, frames in strips)
    height, width = strips[0][1][0][1].shape[:2]
    scale = 1.8 / max(height, 1)
    size = (cols * width * scale + 0.9, len(strips) * (height * scale + 0.45) + 0.4)
    fig, axes = plt.subplots(len(strips), cols, squeeze=False, figsize=size)
    for row, (result, frames) in zip(axes, strips):
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
        for ax, (t, frame) in zip(row, frames):
            ax.imshow(frame)
            ax.set_title(f"step {t}", fontsize=7)
        verdict = "success" if result.success else "failure"
        label = f"episode {result.index}\nseed {result.seed}\n{verdict}\n{result.steps} steps"
        row[0].set_ylabel(label, fontsize=7, rotation=0, ha="right", va="center")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path, ".tmp.png") as tmp:  # savefig picks the format from the last suffix
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
