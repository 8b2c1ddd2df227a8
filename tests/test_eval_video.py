"""Evaluation videos of a multi-camera env show every camera side by side (a real 2-camera PyBullet env)."""
import imageio.v2 as imageio
import numpy as np
import pytest

import envs
from evaluation import EvalConfig, evaluate

ENV = "pybullet/kuka/pick-cube"  # cameras: front, wrist
SIZE = 32


@pytest.fixture(scope="module")
def views():
    """What each camera of the env shows at the first observation of seed 0."""
    pytest.importorskip("pybullet")
    env = envs.make(ENV, image_size=SIZE, render_images=True, cameras=None)
    obs, _ = env.reset(seed=0)
    env.close()
    assert list(obs["images"]) == ["front", "wrist"]
    return obs["images"]


def _difference(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def test_a_state_only_run_records_every_camera_side_by_side(ray_local, tmp_path, views):
    # random reads no images, so the run renders none except for the recorded episode.
    summary = evaluate(EvalConfig(policies=["random"], envs=[ENV], out=str(tmp_path), episodes=1, workers=1,
                                  videos=1, max_steps=4, image_size=SIZE, base_seed=0))
    (record,) = summary.records
    frames = [np.asarray(f) for f in imageio.mimread(tmp_path / record.video)]
    assert len(frames) == record.length + 1  # the first observation and one per step
    assert frames[0].shape == (SIZE, 2 * SIZE, 3)  # both 32 px views, not one
    left, right = frames[0][:, :SIZE], frames[0][:, SIZE:]
    # Each half is its camera (H.264 changes pixels a little), in the env's camera order.
    assert _difference(left, views["front"]) < 12 and _difference(right, views["wrist"]) < 12
    assert _difference(left, views["wrist"]) > 3 * _difference(left, views["front"])
