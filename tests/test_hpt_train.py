"""Training, checkpoints, transfer and the closed-loop policy on small datasets in the real farm format."""
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import hpt.features
from farm.cli import main as farm
from hpt import Policy
from hpt.config import EmbodimentConfig, ModelConfig
from hpt.data import DomainData, Mixture
from hpt.train import TrainConfig, train
from test_hpt_helpers import write_dataset
from test_hpt_official import official_trunk_state, write_official, write_resnet_weights

torch.set_num_threads(1)
TINY = ["--num-blocks", "1", "--batch-size", "8", "--no-progress", "--threads", "1"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("hptdata")
    return {
        "arm": str(write_dataset(root / "toy__arm__reach", robot="arm", episodes=4, steps=12)),
        "leg": str(write_dataset(root / "toy__leg__walk", robot="leg", task="walk", state_dim=4, action_dim=2,
                                 episodes=4, steps=12, seed=9)),
        "fin": str(write_dataset(root / "toy__fin__swim", robot="fin", task="swim", state_dim=5, action_dim=3,
                                 episodes=4, steps=12, seed=4)),
    }


@pytest.fixture(scope="module")
def pretrained(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "pre"
    assert farm(["train", "--data", data["arm"], "--data", data["leg"], "--out", str(out), "--steps", "6",
                 "--encoder", "cnn", "--val-every", "3", *TINY]) == 0
    return out


def test_tiny_model_overfits_a_tiny_dataset(tmp_path):
    d = write_dataset(tmp_path / "d", episodes=3, steps=16, cameras=())
    r = train(TrainConfig(data=[str(d)], out=str(tmp_path / "ck"), steps=150, batch_size=32, lr=3e-3, num_blocks=1,
                          encoder="none", warmup_steps=10, val_every=1000, progress=False, observation_horizon=1,
                          action_horizon=4))
    assert r["last_loss"] < r["first_loss"] / 10, r


def test_pretraining_writes_checkpoint_curve_and_validation(pretrained, data):
    files = {p.name for p in pretrained.iterdir()}
    assert {"config.json", "model.safetensors", "normalizers.json", "train_state.pt", "loss_curve.png"} <= files
    records = [json.loads(line) for line in (pretrained / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == list(range(1, 7))
    assert set(records[2]["val"]) == {"toy/arm/reach", "toy/leg/walk"}
    policy = Policy.load(pretrained)
    assert policy.embodiments["toy_arm"] == {"state_dim": 6, "action_dim": 3, "cameras": ["front"], "image_size": 32}
    assert policy.embodiments["toy_leg"]["action_dim"] == 2


def test_resume_continues_from_the_saved_step(pretrained, data, tmp_path):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(pretrained, out)
    assert farm(["train", "--data", data["arm"], "--data", data["leg"], "--out", str(out), "--steps", "8",
                 "--encoder", "cnn", "--resume", *TINY]) == 0
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 9))
    assert torch.load(out / "train_state.pt", weights_only=True)["step"] == 8


def test_transfer_to_a_new_embodiment_with_a_frozen_trunk(pretrained, data, tmp_path):
    out = tmp_path / "fin"
    assert farm(["train", "--data", data["fin"], "--out", str(out), "--steps", "4", "--encoder", "cnn",
                 "--init", str(pretrained), "--freeze-trunk", *TINY]) == 0
    before, after = load_file(str(pretrained / "model.safetensors")), load_file(str(out / "model.safetensors"))
    trunk = [k for k in before if k.startswith("trunk.")]
    assert trunk and all(torch.equal(before[k], after[k]) for k in trunk)
    assert "stems.toy_fin_state.tokens" in after and not any(k.startswith("heads.toy_arm") for k in after)
    assert not torch.equal(before["encoders.image.net.0.weight"], after["encoders.image.net.0.weight"])


def test_transfer_from_an_official_trunk_takes_its_dims(data, tmp_path):
    official = write_official(tmp_path / "hpt-official", official_trunk_state(d=64, blocks=2), d=64, blocks=2, heads=4)
    out = tmp_path / "from-official"
    assert farm(["train", "--data", data["fin"], "--out", str(out), "--steps", "2", "--encoder", "none",
                 "--init", str(official), *TINY]) == 0
    cfg = json.loads((out / "config.json").read_text())["model"]
    assert (cfg["embed_dim"], cfg["num_blocks"], cfg["num_heads"]) == (64, 2, 4)


def test_state_only_data_needs_no_vision_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "no-weights-here"))
    monkeypatch.setenv("HPT_OFFLINE", "1")
    d = write_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=6, cameras=())
    assert farm(["train", "--data", str(d), "--out", str(tmp_path / "ck"), "--steps", "1", *TINY]) == 0
    assert Policy.load(tmp_path / "ck").embodiments["toy_arm"]["cameras"] == []


def test_missing_vision_weights_fail_before_training(data, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "no-weights-here"))
    monkeypatch.setenv("HPT_OFFLINE", "1")
    assert farm(["train", "--data", data["fin"], "--out", str(tmp_path / "ck"), "--steps", "1", *TINY]) == 2
    assert "resnet18-f37072fd.pth" in capsys.readouterr().err


def test_no_trunk_baseline_trains_stem_to_head(data, tmp_path):
    out = tmp_path / "notrunk"
    assert farm(["train", "--data", data["fin"], "--out", str(out), "--steps", "2", "--encoder", "none",
                 "--no-trunk", *TINY]) == 0
    assert not any(k.startswith("trunk.") for k in load_file(str(out / "model.safetensors")))


@pytest.mark.parametrize("args,message", [
    (["--data", "/nonexistent/ds"], "no manifest.json"),
    (["--encoder", "vit9"], "unknown --encoder"),
    (["--freeze-trunk"], "needs a pre-trained trunk"),
    (["--init", "/nonexistent/ckpt"], "neither an HPT checkpoint"),
])
def test_bad_input_fails_before_training_with_the_fix(data, tmp_path, capsys, args, message):
    base = ["train", "--out", str(tmp_path / "o"), "--steps", "1", *TINY]
    if "--data" not in args:
        base += ["--data", data["fin"]]
    assert farm(base + args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_resume_without_a_train_state_is_refused_instead_of_restarting(pretrained, data, tmp_path, capsys):
    import shutil

    out = tmp_path / "weights-only"
    shutil.copytree(pretrained, out)
    (out / "train_state.pt").unlink()
    weights = (out / "model.safetensors").read_bytes()
    assert farm(["train", "--data", data["arm"], "--data", data["leg"], "--out", str(out), "--steps", "8",
                 "--encoder", "cnn", "--resume", *TINY]) == 2
    err = capsys.readouterr().err
    assert "train_state.pt" in err and f"--init {out}" in err
    assert (out / "model.safetensors").read_bytes() == weights  # nothing overwritten


def test_existing_checkpoint_needs_resume(pretrained, data, capsys):
    assert farm(["train", "--data", data["arm"], "--out", str(pretrained), "--steps", "1", *TINY]) == 2
    assert "--resume" in capsys.readouterr().err


def test_batches_mix_datasets_by_sqrt_of_size():
    def fake(n, name):
        return DomainData(None, name, name, {}, EmbodimentConfig(1, 1), [np.zeros((n, 1), np.float32)],
                          [np.zeros((n, 1), np.float32)], None, np.array([(0, t) for t in range(n)]), np.zeros((0, 2)))

    mix = Mixture([fake(100, "a"), fake(400, "b")], batch_size=2, seed=0)
    picks = [mix.sample()[0].domain for _ in range(3000)]
    assert abs(picks.count("b") / picks.count("a") - 2.0) < 0.25  # sqrt(400/100), not 4


def _state_policy(horizon=4, obs_horizon=2):
    cfg = ModelConfig(size="small", num_blocks=1, encoder="none", observation_horizon=obs_horizon,
                      action_horizon=horizon, embodiments={"toy_arm": EmbodimentConfig(3, 2)})
    return Policy(cfg).eval()


def test_save_load_round_trip_gives_identical_outputs(pretrained, tmp_path):
    policy = Policy.load(pretrained)
    policy.save(tmp_path / "copy")
    again = Policy.load(tmp_path / "copy")
    eager = Policy.load(tmp_path / "copy", optimize=None)
    rng = np.random.default_rng(0)
    obs = {"state": rng.normal(size=(3, 6)).astype(np.float32),
           "images": {"front": rng.integers(0, 255, (3, 32, 32, 3), dtype=np.uint8)}}
    for _ in range(3):
        a = policy.act(obs, "toy_arm")
        assert np.array_equal(a, again.act(obs, "toy/arm"))
        assert np.allclose(a, eager.act(obs, "toy_arm"), atol=1e-5)  # traced inference = eager
    assert policy.fast.functions and not policy.fast.failed
    with pytest.raises(ValueError, match="trace, compile"):
        policy.optimize("jit")


def test_trained_trunk_exports_in_the_official_layout(data, tmp_path):
    out, exported = tmp_path / "ck", tmp_path / "official"
    assert farm(["train", "--data", data["fin"], "--out", str(out), "--steps", "1", "--encoder", "none",
                 "--export-trunk", str(exported), *TINY]) == 0
    trunk = torch.load(exported / "trunk.pth", weights_only=True)
    mine = load_file(str(out / "model.safetensors"))
    assert set(trunk) == {k[len("trunk."):] for k in mine if k.startswith("trunk.trunk.")}
    assert all(torch.equal(v, mine["trunk." + k]) for k, v in trunk.items())


def test_act_keeps_history_and_chunks_per_slot():
    policy = _state_policy()
    policy.execute_steps = 4
    s = [np.full((1, 3), float(k), np.float32) for k in range(8)]

    def chunk(window):
        with torch.no_grad():
            return policy.predict("toy_arm", torch.tensor(np.stack(window, 1))).numpy()[0]

    first = chunk([s[0], s[0]])
    got = [policy.act({"state": np.concatenate([s[k], s[k]])}, "toy_arm") for k in range(5)]
    for k in range(4):  # open loop: the first chunk, whatever the observations do meanwhile
        assert np.allclose(got[k], first[k], atol=1e-6)
    assert np.allclose(got[4][0], chunk([s[3], s[4]])[0], atol=1e-6)  # re-planned with the last T=2 observations
    policy.reset(slots=[1])
    a = policy.act({"state": np.concatenate([s[5], s[5]])}, "toy_arm")
    assert np.allclose(a[0], chunk([s[3], s[4]])[1], atol=1e-6)  # slot 0 untouched
    assert np.allclose(a[1], chunk([s[5], s[5]])[0], atol=1e-6)  # slot 1 starts a new episode
    b = policy.act({"state": s[6]}, "toy_arm", slots=[1])
    assert np.allclose(b[0], chunk([s[5], s[5]])[1], atol=1e-6)


def test_temporal_ensemble_averages_overlapping_chunks():
    policy = _state_policy()
    policy.temporal_ensemble = True
    obs = {"state": np.ones((1, 3), np.float32)}
    with torch.no_grad():
        c = policy.predict("toy_arm", torch.ones(1, 2, 3)).numpy()[0]
    assert np.allclose(policy.act(obs, "toy_arm")[0], c[0], atol=1e-6)
    w = np.exp(-0.01 * np.arange(2))
    assert np.allclose(policy.act(obs, "toy_arm")[0], (w[0] * c[1] + w[1] * c[0]) / w.sum(), atol=1e-6)


def test_act_names_both_sides_of_a_mismatch(pretrained):
    policy = Policy.load(pretrained)
    with pytest.raises(ValueError, match="'toy_nope'.*toy_arm"):
        policy.act({"state": np.zeros((1, 6), np.float32)}, "toy_nope")
    with pytest.raises(ValueError, match=r"\(1, 5\).*'toy_arm' expects \(B, 6\)"):
        policy.act({"state": np.zeros((1, 5), np.float32), "images": {}}, "toy_arm")
    with pytest.raises(ValueError, match="lacks camera 'front'"):
        policy.act({"state": np.zeros((1, 6), np.float32), "images": {"side": None}}, "toy_arm")


def test_frozen_encoder_features_are_cached_next_to_the_dataset(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    write_resnet_weights(tmp_path / "torch" / "hub" / "checkpoints" / "resnet18-f37072fd.pth")
    d = write_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=6)
    cfg = dict(data=[str(d)], steps=1, batch_size=4, num_blocks=1, encoder="resnet18", progress=False)
    train(TrainConfig(out=str(tmp_path / "a"), **cfg))
    assert (d / "features" / "resnet18-32px.hdf5").is_file()

    def no_encoding(*a, **k):
        raise AssertionError("features were recomputed despite the cache")

    monkeypatch.setattr(hpt.features, "encode_frames", no_encoding)
    train(TrainConfig(out=str(tmp_path / "b"), **cfg))


def test_data_may_name_a_generate_output_of_several_datasets(tmp_path):
    from hpt.data import expand_dataset_dirs

    for name in ("metaworld__sawyer__reach-v3", "pybullet__kuka__pick-cube"):
        (tmp_path / "out" / name).mkdir(parents=True)
        (tmp_path / "out" / name / "manifest.json").write_text("{}")
    (tmp_path / "out" / "not-a-dataset").mkdir()
    one = str(tmp_path / "out" / "pybullet__kuka__pick-cube")
    assert expand_dataset_dirs([str(tmp_path / "out")]) == [
        str(tmp_path / "out" / "metaworld__sawyer__reach-v3"), one]
    assert expand_dataset_dirs([one]) == [one]
    assert expand_dataset_dirs([str(tmp_path / "missing")]) == [str(tmp_path / "missing")]
