"""`farm train` logs where researchers look: TensorBoard event files in --out, read back with
TensorBoard's own EventAccumulator; W&B when installed and asked for."""
import importlib.util
import json

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from farm.cli import main as farm
from test_hpt_helpers import write_dataset

TINY = ["--num-blocks", "1", "--batch-size", "4", "--no-progress", "--threads", "1", "--encoder", "none"]
TRAIN_TAGS = ("train/loss", "train/lr", "train/samples_per_s")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(write_dataset(tmp_path_factory.mktemp("logs") / "toy__arm__reach", episodes=2, steps=6, cameras=()))


def events(directory):
    acc = EventAccumulator(str(directory))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def metrics(directory):
    return [json.loads(line) for line in (directory / "metrics.jsonl").read_text().splitlines()]


def test_event_files_hold_loss_validation_lr_and_speed_per_step_and_resume_continues(dataset, tmp_path):
    out = tmp_path / "ck"
    assert farm(["train", "--data", dataset, "--out", str(out), "--steps", "4", "--val-every", "2", *TINY]) == 0
    assert list(out.glob("events.out.tfevents.*"))
    got, records = events(out), metrics(out)
    assert set(got) == {*TRAIN_TAGS, "val/loss", "val/loss/toy/arm/reach"}
    for tag, key in zip(TRAIN_TAGS, ("loss", "lr", "samples_per_s")):
        assert [s for s, _ in got[tag]] == [1, 2, 3, 4]
        assert [v for _, v in got[tag]] == pytest.approx([r[key] for r in records], rel=1e-6)
    val = [r["val"]["toy/arm/reach"] for r in records if "val" in r]
    assert [s for s, _ in got["val/loss/toy/arm/reach"]] == [2, 4]
    assert [v for _, v in got["val/loss/toy/arm/reach"]] == pytest.approx(val, rel=1e-6)
    assert got["val/loss"] == got["val/loss/toy/arm/reach"]  # the mean over one dataset

    assert farm(["train", "--data", dataset, "--out", str(out), "--steps", "6", "--val-every", "2", "--resume",
                 *TINY]) == 0
    assert [s for s, _ in events(out)["train/loss"]] == [1, 2, 3, 4, 5, 6]


def test_no_tensorboard_writes_no_event_file(dataset, tmp_path):
    out = tmp_path / "ck"
    assert farm(["train", "--data", dataset, "--out", str(out), "--steps", "1", "--no-tensorboard", *TINY]) == 0
    assert (out / "metrics.jsonl").is_file() and not list(out.glob("events.out.tfevents.*"))


@pytest.mark.skipif(importlib.util.find_spec("wandb") is not None, reason="wandb is installed here")
def test_wandb_asked_for_but_missing_names_the_install(dataset, tmp_path, capsys):
    out = tmp_path / "ck"
    assert farm(["train", "--data", dataset, "--out", str(out), "--steps", "1", "--wandb", *TINY]) == 2
    err = capsys.readouterr().err
    assert "pip install wandb" in err and len(err.strip().splitlines()) == 1, err
    assert not (out / "config.json").exists() and not (out / "metrics.jsonl").exists()


def test_wandb_offline_writes_a_run_under_out(dataset, tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "ck"
    assert farm(["train", "--data", dataset, "--out", str(out), "--steps", "2", "--wandb", *TINY]) == 0
    assert list((out / "wandb").glob("offline-run-*"))
