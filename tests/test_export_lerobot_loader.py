"""`farm export --format lerobot` opened by LeRobot's own LeRobotDataset (lerobot 0.4.4, in .venv-lerobot).

Slow: the first run builds .venv-lerobot from requirements-lerobot.lock (minutes, ~3 GB of torch wheels);
later runs reuse it and take about a minute. A failure to build the environment fails the test.
"""
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from farm.cli import main
from generators.dataset import export_lerobot

ROOT = Path(__file__).resolve().parent.parent
CHECK = ROOT / "scripts" / "check-lerobot.sh"

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]  # the first run builds .venv-lerobot


@pytest.fixture(scope="module")
def lerobot_venv():
    """Builds (or confirms) .venv-lerobot; a build failure fails the tests with pip's own words."""
    run = subprocess.run(["bash", str(CHECK)], capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, f"building .venv-lerobot failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"


@pytest.fixture(scope="module")
def exported(tmp_path_factory, write_template_dataset):
    """Two expert episodes of the template env, one 32 px camera, in two shards, exported as LeRobot v3."""
    root = tmp_path_factory.mktemp("lerobot")
    farm_dir = write_template_dataset(root / "template__planar2__reach", 2, 32, 1)
    out = root / "export"
    assert main(["export", str(farm_dir), "--format", "lerobot", "--out", str(out)]) == 0
    split = root / "export-one-episode-per-file"  # the layout of exports over EPISODES_PER_FILE episodes
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(export_lerobot, "EPISODES_PER_FILE", 1)
        assert main(["export", str(farm_dir), "--format", "lerobot", "--out", str(split)]) == 0
    assert (split / "data/chunk-000/file-001.parquet").exists()
    assert (split / "videos/observation.images.top/chunk-000/file-001.mp4").exists()
    return farm_dir, out, split


def _check(farm_dir, lerobot_dir, tmp_path):
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf")}  # LeRobot's parquet cache stays in tmp_path
    return subprocess.run(["bash", str(CHECK), str(farm_dir), str(lerobot_dir)], capture_output=True,
                          text=True, timeout=900, env=env)


@pytest.mark.parametrize("layout", ["one file", "one episode per file"])
def test_lerobot_loader_reads_every_frame_of_the_export(lerobot_venv, exported, tmp_path, layout):
    farm_dir, out, split = exported
    out = out if layout == "one file" else split
    run = _check(farm_dir, out, tmp_path)
    assert run.returncode == 0, f"LeRobot disagrees with the export:\n{run.stdout}\n{run.stderr[-5000:]}"
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert summary["episodes"] == 2 and summary["frames"] == info["total_frames"] > 2
    assert summary["cameras"] == ["observation.images.top"] and summary["problems"] == 0
    assert 0 < summary["image_mae"]["observation.images.top"] < 8  # lossy video, yet the same frames


def test_the_check_fails_on_a_shifted_video_and_a_wrong_action(lerobot_venv, exported, tmp_path):
    """The loader check is only worth something if it catches an export that is subtly wrong."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    farm_dir, out, _ = exported
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    episodes_file = bad / "meta/episodes/chunk-000/file-000.parquet"
    table = pq.read_table(episodes_file)
    key = "videos/observation.images.top/from_timestamp"
    starts = table[key].to_pylist()
    starts[1] += 1 / json.loads((bad / "meta/info.json").read_text())["fps"]  # one frame late
    pq.write_table(table.set_column(table.schema.get_field_index(key), key, pa.array(starts)), episodes_file)
    data_file = bad / "data/chunk-000/file-000.parquet"
    table = pq.read_table(data_file)
    actions = np.array(table["action"].to_pylist(), np.float32)
    actions[3, 0] += 0.01
    column = pa.FixedSizeListArray.from_arrays(pa.array(actions.reshape(-1)), actions.shape[1])
    pq.write_table(table.set_column(table.schema.get_field_index("action"), "action", column), data_file)

    run = _check(farm_dir, bad, tmp_path)
    assert run.returncode == 1, run.stdout + run.stderr[-3000:]
    assert "ds[3]['action']" in run.stderr
    assert "FrameTimestampError" in run.stderr or "closest to source frame" in run.stderr
