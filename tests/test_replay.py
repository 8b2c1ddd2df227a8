"""`farm replay`: videos and a filmstrip of real datasets, from stored images or re-rendered from
simulator states, and the check that recorded states reproduce the recorded observations."""
import json

import h5py
import numpy as np
import pytest

from farm.cli import main
from generators.dataset import DatasetError
from generators.replay import plan_replay, replay

DIRNAME = "metaworld__sawyer__reach-v3"


def _frames(path):
    import imageio.v2 as iio

    with iio.get_reader(str(path)) as reader:
        return [frame for frame in reader]


def test_a_state_only_dataset_rerenders_the_frames_a_camera_run_stored(reach_with_images, reach_state_only,
                                                                        tmp_path):
    """Re-rendered from states, each frame is the one the image dataset recorded at that step."""
    from generators.dataset import FarmDataset

    plan = plan_replay(reach_state_only, [0, 1], tmp_path / "re", image_size=24,
                       cameras=FarmDataset(reach_with_images).cameras)
    assert plan.rerender  # a state-only dataset has no frames of its own
    results = replay(plan, progress=False)
    stored = FarmDataset(reach_with_images)
    for result in results:
        assert result.source == "rerendered" and result.reproduced and result.state_error < 1e-5
        episode = stored.episode(result.index)
        frames = _frames(result.video)
        assert len(frames) == result.steps == len(episode.actions)
        # The mp4 is lossy: compare with the stored frames loosely, and against another step's frame.
        want = np.concatenate([episode.images[c][-1] for c in stored.cameras], axis=1).astype(int)
        assert np.abs(frames[-1][: want.shape[0], : want.shape[1]].astype(int) - want).mean() < 6
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5, "the arm moved"
    summary = json.loads((tmp_path / "re" / "replay.json").read_text())
    assert [e["index"] for e in summary["episodes"]] == [0, 1]
    assert (tmp_path / "re" / "filmstrip.png").stat().st_size > 1000


def test_rerendering_an_image_dataset_matches_its_stored_pixels(reach_with_images, tmp_path):
    """Same cameras and size: the renderer gives back the stored pixels (before any video coding)."""
    (result,) = replay(plan_replay(reach_with_images, [1], tmp_path / "re", rerender=True), progress=False)
    assert result.reproduced and result.pixel_error == 0.0


def test_stored_images_need_no_simulator(reach_with_images, tmp_path, monkeypatch):
    import generators.replay as module

    monkeypatch.setattr(module, "_make_env", lambda plan: pytest.fail("made an env for stored images"))
    (result,) = replay(plan_replay(reach_with_images, [0], tmp_path / "stored"), progress=False)
    assert result.source == "stored" and result.state_error is None
    assert len(_frames(result.video)) == result.steps


def test_states_that_do_not_reproduce_the_observations_fail_naming_the_step(reach_state_only, tmp_path,
                                                                             capsys):
    """A tampered simulator state (the arm's joints moved from step 10 on) is found, and the exit is 1."""
    import shutil

    broken = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, broken)
    shard = sorted(broken.glob("shard-*.hdf5"))[0]
    with h5py.File(shard, "r+") as f:
        states = f["data/demo_0/states"]
        tampered = states[()]
        tampered[10:, 1:8] += 0.3  # qpos of the arm's joints (after the time entry)
        states[...] = tampered
    assert main(["replay", str(broken), "--episodes", "0", "--out", str(tmp_path / "re")]) == 1
    err = capsys.readouterr().err
    assert "MISMATCH episode 0: from step 10" in err
    summary = json.loads((tmp_path / "re" / "replay.json").read_text())
    assert summary["episodes"][0]["first_bad_step"] == 10


def test_bad_arguments_fail_before_anything_is_written(reach_state_only, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"episode\(s\) \[7\] out of range: .* has 2 episodes \(0-1\)"):
        plan_replay(reach_state_only, [0, 7], out)
    with pytest.raises(ValueError, match=r"unknown camera\(s\) \['nope'\]"):
        plan_replay(reach_state_only, [0], out, cameras=["nope"])
    with pytest.raises(ValueError, match="--fps must be > 0"):
        plan_replay(reach_state_only, [0], out, fps=0)
    import shutil

    for name in ("a", "b"):
        shutil.copytree(reach_state_only, tmp_path / "root" / name / reach_state_only.name)
    assert main(["replay", str(tmp_path / "root"), "--out", str(out)]) != 0
    assert "holds 2 datasets; name one, e.g. `farm replay " in capsys.readouterr().err
    assert not out.exists()


def test_a_truncated_shard_is_named_with_the_fix(reach_state_only, tmp_path):
    import shutil

    broken = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, broken)
    shard = sorted(broken.glob("shard-*.hdf5"))[0]
    shard.write_bytes(shard.read_bytes()[:200])
    with pytest.raises(DatasetError, match=rf"{shard.name}: unreadable .*farm verify"):
        plan_replay(broken, [0], tmp_path / "out")
