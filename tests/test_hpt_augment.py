"""Random-shift augmentation: per-sample shifts of uint8 frames, training only, recorded in the checkpoint."""
import json

import numpy as np
import pytest
import torch

from farm.cli import main as farm
from generators.dataset import DatasetWriter, Episode
from hpt.augment import SHIFT_PAD, augment_batch, random_shift
from hpt.train import TrainConfig, prepare

torch.set_num_threads(1)


def _frames(b=6, t=2, v=2, h=16, w=16):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (b, t, v, h, w, 3), generator=g, dtype=torch.int64).to(torch.uint8)


def _textured_dataset(directory, episodes=3, steps=10, size=16):
    """A farm dataset whose frames have structure (a shift changes them) and whose actions follow the state."""
    embodiment = {"name": "toy/arm", "domain": "toy_arm", "sim": "toy", "robot": "arm", "robot_model": "arm",
                  "state_names": ["s0", "s1"], "action_names": ["a0"], "action_space_kind": "joint_delta",
                  "action_low": [-1.0], "action_high": [1.0], "cameras": ["front"], "control_hz": 10.0}
    writer = DatasetWriter(directory, env_id="toy/arm/reach", env_config={"image_size": size}, embodiment=embodiment,
                           instruction="reach", cameras=["front"], generator={"name": "test", "version": 1},
                           base_seed=0, target_episodes=episodes, max_attempts=episodes, episodes_per_shard=episodes)
    rng = np.random.default_rng(0)
    for k in range(episodes):
        states = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
        frames = rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8)
        writer.add(k, Episode(seed=k, success=True, states=states, actions=np.tanh(states[:, :1]),
                              rewards=np.zeros(steps, np.float32), dones=np.eye(steps, dtype=np.uint8)[-1],
                              sim_states=np.zeros((steps, 2)), images={"front": frames}))
    writer.finish()
    return directory


def _offset(shifted: torch.Tensor, original: torch.Tensor, pad: int) -> tuple[int, int]:
    """The (dy, dx) whose replicate-padded crop of `original` equals `shifted` (both (H, W, C))."""
    h, w = original.shape[:2]
    for dy in range(-pad, pad + 1):
        for dx in range(-pad, pad + 1):
            rows = np.clip(np.arange(h) + dy, 0, h - 1)
            cols = np.clip(np.arange(w) + dx, 0, w - 1)
            if torch.equal(original[rows][:, cols], shifted):
                return dy, dx
    raise AssertionError("not a shift of the original frame")


def test_shift_crops_each_sample_and_camera_alike_over_its_history():
    x = _frames()
    y = random_shift(x, SHIFT_PAD, torch.Generator().manual_seed(1))
    assert y.shape == x.shape and y.dtype == torch.uint8
    offsets = {}
    for b in range(x.shape[0]):
        for v in range(x.shape[2]):
            per_t = {_offset(y[b, t, v], x[b, t, v], SHIFT_PAD) for t in range(x.shape[1])}
            assert len(per_t) == 1, f"sample {b} camera {v}: frames of one history shifted differently {per_t}"
            offsets[b, v] = per_t.pop()
    assert all(max(abs(dy), abs(dx)) <= SHIFT_PAD for dy, dx in offsets.values())
    assert len(set(offsets.values())) > 3, f"shifts do not differ per sample: {offsets}"
    assert torch.equal(random_shift(x, 0), x)


def test_features_and_none_pass_through_untouched():
    feats = {"state": torch.zeros(2, 2, 3), "images": torch.randn(2, 2, 1, 4, 8)}
    assert augment_batch(feats, "shift") is feats
    frames = {"images": _frames()}
    assert augment_batch(frames, "none") is frames
    assert not torch.equal(augment_batch(frames, "shift", torch.Generator().manual_seed(2))["images"], frames["images"])


def test_train_augments_batches_and_records_it(tmp_path):
    d = _textured_dataset(tmp_path / "toy__arm__reach")
    tiny = ["--steps", "1", "--encoder", "cnn", "--num-blocks", "1", "--batch-size", "4", "--no-progress", "--threads", "1"]
    runs = {}
    for name, extra in (("default", []), ("none", ["--augment", "none"])):
        out = tmp_path / name
        assert farm(["train", "--data", str(d), "--out", str(out), *tiny, *extra]) == 0
        runs[name] = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])["loss"]
        assert json.loads((out / "config.json").read_text())["model"]["augment"] == (extra[-1] if extra else "shift")
    assert runs["default"] != runs["none"], "the same seed gave the same first loss: frames were not shifted"
    cfg = TrainConfig(data=[str(d)], out=str(tmp_path / "default"), steps=2, resume=True, progress=False, threads=1)
    prepare(cfg, torch.device("cpu"))
    assert cfg.augment == "shift", "a resumed run keeps the checkpoint's augmentation"


@pytest.mark.parametrize("args, message", [
    (["--encoder", "resnet18", "--augment", "shift"], "cached features"),
])
def test_augmenting_features_is_refused_before_training(tmp_path, capsys, args, message):
    d = _textured_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=6)
    assert farm(["train", "--data", str(d), "--out", str(tmp_path / "ck"), "--steps", "1", *args]) == 2
    assert message in capsys.readouterr().err
