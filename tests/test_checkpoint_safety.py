"""Corrupt datasets and damaged or crafted checkpoints: `farm train` and `farm eval` refuse them with
exit code 2 and one line naming the file and what to do, before any training step or simulator, and
nothing stored in a checkpoint is ever run."""
import json
import os
import pickle
import shutil

import h5py
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import envs
from farm.cli import main as farm
from generators.dataset import MANIFEST, DatasetError, FarmDataset, sha256_file
from hpt.data import load_domain_data
from test_hpt_helpers import write_dataset
from test_hpt_official import official_trunk_state, write_official

torch.set_num_threads(1)
TINY = ["--num-blocks", "1", "--batch-size", "4", "--no-progress", "--threads", "1", "--encoder", "none"]
ENV = envs.registry.all_specs()[0].id  # any registered env: the policy is refused before one is made
SHARD = "shard-00000.hdf5"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    return write_dataset(root / "toy__arm__reach", episodes=4, steps=12, cameras=())


@pytest.fixture(scope="module")
def checkpoint(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "tiny"
    assert farm(["train", "--data", str(dataset), "--out", str(out), "--steps", "2", *TINY]) == 0
    return out


@pytest.fixture
def own_checkpoint(checkpoint, tmp_path):
    """A copy of the tiny checkpoint that a test may damage."""
    return shutil.copytree(checkpoint, tmp_path / "ckpt")


# ---- corrupt datasets ---------------------------------------------------------------------------
def change_an_action(d):
    """Set actions[0, 0] of the first episode to ~1.9e38: finite, so only the shard's sha256 tells."""
    shard = d / SHARD
    with h5py.File(shard, "r") as f:
        offset = f["data/demo_0/actions"].id.get_offset()
    with open(shard, "r+b") as f:
        f.seek(offset + 2)
        low = f.read(1)[0]
        f.seek(offset + 2)
        f.write(bytes([low & 0x7F, 0x7F]))  # little-endian float32: exponent 254
    value = FarmDataset(d).episode(0).actions[0, 0]
    assert 1e38 < value < np.finfo(np.float32).max


def flip_a_header_bit(d):
    """Flip a bit of the HDF5 superblock that the library reads past: the file still opens and reads."""
    shard = d / SHARD
    data = bytearray(shard.read_bytes())
    data[20] ^= 1
    shard.write_bytes(bytes(data))
    assert len(list(FarmDataset(d).episodes())) == 4


def zero_a_shard(d):
    """What two writers of one shard left behind: episodes of zeros, a manifest sha256 that matches them."""
    shard = d / SHARD
    with h5py.File(shard, "r+") as f:
        for key in f["data"]:
            for name in ("obs/state", "actions", "rewards", "dones", "states"):
                f["data"][key][name][...] = 0
    manifest = json.loads((d / MANIFEST).read_text())
    manifest["shards"][0]["sha256"] = sha256_file(shard)
    (d / MANIFEST).write_text(json.dumps(manifest))


@pytest.mark.parametrize("corrupt", [change_an_action, flip_a_header_bit, zero_a_shard],
                         ids=lambda f: f.__name__)
def test_train_refuses_corrupt_data_before_a_step(dataset, tmp_path, capsys, corrupt):
    d = shutil.copytree(dataset, tmp_path / dataset.name)
    corrupt(d)
    out = tmp_path / "out"
    assert farm(["train", "--data", str(d), "--out", str(out), "--steps", "1", *TINY]) == 2
    err = capsys.readouterr().err
    assert f"{d / SHARD}:" in err and "farm generate" in err and f"farm verify {d}" in err, err
    assert not out.exists()  # no step ran, no checkpoint was written


def test_non_finite_loaded_values_name_their_shard(dataset, tmp_path):
    d = shutil.copytree(dataset, tmp_path / dataset.name)
    with h5py.File(d / "shard-00001.hdf5", "r+") as f:
        f["data/demo_3/actions"][2, 1] = np.nan
    shard = d / "shard-00001.hdf5"
    with pytest.raises(DatasetError, match=f"{shard}: episode 3 .*non-finite.*farm generate"):
        load_domain_data(d, None, torch.device("cpu"), seed=0)


# ---- crafted pickles ----------------------------------------------------------------------------
class Payload:
    """Unpickling this runs a shell command that creates `marker`."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def torch_file(path, marker):
    torch.save({"step": 1, "optimizer": {}, "scheduler": Payload(marker)}, path)


def raw_pickle(path, marker):
    with open(path, "wb") as f:
        pickle.dump(Payload(marker), f)


@pytest.mark.parametrize("write", [torch_file, raw_pickle], ids=lambda f: f.__name__)
def test_a_crafted_train_state_is_refused_and_never_run(own_checkpoint, dataset, tmp_path, capsys, write):
    marker = tmp_path / "marker"
    write(own_checkpoint / "train_state.pt", marker)
    metrics = (own_checkpoint / "metrics.jsonl").read_text()
    assert farm(["train", "--data", str(dataset), "--out", str(own_checkpoint), "--steps", "4", "--resume",
                 *TINY]) == 2
    err = capsys.readouterr().err
    assert f"{own_checkpoint / 'train_state.pt'}: refused" in err and "nothing in it was run" in err, err
    assert f"--init {own_checkpoint}" in err
    assert not marker.exists()
    assert (own_checkpoint / "metrics.jsonl").read_text() == metrics


def test_crafted_official_and_resnet_weights_are_refused_and_never_run(dataset, tmp_path, capsys):
    marker = tmp_path / "marker"
    trunk = official_trunk_state(d=64, blocks=1)
    official = write_official(tmp_path / "official", trunk, d=64, blocks=1, heads=4)
    raw_pickle(official / "trunk.pth", marker)
    assert farm(["train", "--data", str(dataset), "--out", str(tmp_path / "a"), "--steps", "1", "--init",
                 str(official), *TINY]) == 2
    assert f"{official / 'trunk.pth'}: refused" in capsys.readouterr().err
    torch_file(tmp_path / "resnet18.pth", marker)
    images = write_dataset(tmp_path / "toy__arm__look", task="look", episodes=2, steps=4)
    assert farm(["train", "--data", str(images), "--out", str(tmp_path / "b"), "--steps", "1", *TINY[:-2],
                 "--encoder", "resnet18", "--encoder-weights", str(tmp_path / "resnet18.pth")]) == 2
    assert f"{tmp_path / 'resnet18.pth'}: refused" in capsys.readouterr().err
    assert not marker.exists()


# ---- damaged checkpoint files -------------------------------------------------------------------
def truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def edit_config(change):
    def edit(path):
        config = json.loads(path.read_text())
        change(config["model"])
        path.write_text(json.dumps(config))
    return edit


def reshape_a_trunk_tensor(path):
    state = load_file(str(path))
    key = next(k for k in state if k.startswith("trunk.") and k.endswith(".weight"))
    state[key] = state[key].reshape(-1)
    save_file(state, str(path))


DAMAGE = {  # name: (file, how, what the message says about it)
    "weights-truncated": ("model.safetensors", truncate, "not a readable safetensors file"),
    "weights-of-another-shape": ("model.safetensors", reshape_a_trunk_tensor, "does not match"),
    "config-wrong-type": ("config.json", edit_config(lambda m: m.update(num_blocks="one")),
                          "model.num_blocks is 'one'"),
    "config-wrong-nested-type": ("config.json",
                                 edit_config(lambda m: m["embodiments"]["toy_arm"].update(state_dim=[6])),
                                 "model.embodiments.toy_arm.state_dim is [6]"),
    "config-not-json": ("config.json", lambda p: p.write_bytes(np.random.default_rng(0).bytes(64)),
                        "not valid JSON"),
    "config-a-json-list": ("config.json", lambda p: p.write_text("[1, 2]"), "holds a JSON list"),
    "normalizers-not-json": ("normalizers.json", lambda p: p.write_text('{"toy_arm": '), "not valid JSON"),
    "train-state-truncated": ("train_state.pt", truncate, "unreadable (truncated"),
    "train-state-empty": ("train_state.pt", lambda p: p.write_bytes(b""), "unreadable (truncated"),
}
COMMANDS = {
    "train --init": lambda ck, data, tmp: ["train", "--data", data, "--out", str(tmp / "new"), "--steps", "1",
                                           "--init", ck, *TINY],
    "train --resume": lambda ck, data, tmp: ["train", "--data", data, "--out", ck, "--steps", "4", "--resume",
                                             *TINY],
    "eval --policy": lambda ck, data, tmp: ["eval", "--policy", ck, "--env", ENV, "--episodes", "1",
                                            "--out", str(tmp / "eval")],
}
CASES = [(d, c) for d in DAMAGE for c in COMMANDS
         if DAMAGE[d][0] != "train_state.pt" or c == "train --resume"]  # only --resume reads train_state.pt


@pytest.mark.parametrize("damage,command", CASES, ids=[f"{d}-{c.replace(' --', '-')}" for d, c in CASES])
def test_a_damaged_checkpoint_file_is_named_with_the_fix(own_checkpoint, dataset, tmp_path, capsys, damage,
                                                         command):
    file, how, says = DAMAGE[damage]
    how(own_checkpoint / file)
    metrics = (own_checkpoint / "metrics.jsonl").read_text()
    assert farm(COMMANDS[command](str(own_checkpoint), str(dataset), tmp_path)) == 2
    err = capsys.readouterr().err
    assert str(own_checkpoint / file) in err and says in err, err
    assert "farm train" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "new").exists()
    assert (own_checkpoint / "metrics.jsonl").read_text() == metrics
