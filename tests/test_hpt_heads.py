"""The head registry: every registered head trains and predicts, a new head is one class, and
checkpoints whose config.json holds the flat head fields of earlier versions still load."""
import json
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from hpt.checkpoint import read_config
from hpt.config import EmbodimentConfig, ModelConfig
from hpt.heads import HEADS, Head, HeadConfig, register_head
from hpt.policy import Policy

torch.set_num_threads(1)

# config.json `model` head fields as versions before per-head configs wrote them (every head's flat
# fields, whichever head was chosen); non-default values, to see that each reaches its head.
FLAT_FIELDS = {"head_widths": [64, 32], "diffusion_train_steps": 50, "diffusion_inference_steps": 3,
               "head_dropout": False, "head_ln": True, "head_tanh": False}
NESTED = {"mlp": {"kind": "mlp", "widths": [64, 32], "dropout": False, "ln": True, "tanh": False},
          "transformer": {"kind": "transformer", "heads": 2, "dim_head": 16, "dropout": 0.0},
          "diffusion": {"kind": "diffusion", "train_steps": 50, "inference_steps": 3, "width": 256,
                        "step_embed_dim": 32}}


def _config(head, **kw):
    emb = {"toy_arm": EmbodimentConfig(6, 3)}
    return ModelConfig(size="small", num_blocks=1, encoder="none", embodiments=emb, action_horizon=4,
                       head=head, crossattn_heads=2, crossattn_dim_head=16, crossattn_dropout=0.0, **kw)


@pytest.fixture
def clean_heads():
    before = dict(HEADS)
    yield
    HEADS.clear()
    HEADS.update(before)


@pytest.mark.parametrize("pooling", ["mean", "action_token"])
@pytest.mark.parametrize("kind", list(HEADS))
def test_every_registered_head_trains_predicts_and_round_trips(tmp_path, kind, pooling):
    torch.manual_seed(0)
    policy = Policy(_config(kind, pooling=pooling))
    batch = {"state": torch.randn(3, 2, 6), "action": torch.rand(3, 4, 3)}
    policy.compute_loss("toy_arm", batch).backward()
    assert all(p.grad is not None for p in policy.heads["toy_arm"].parameters())
    policy.save(tmp_path / "ck")
    loaded = Policy.load(tmp_path / "ck", "cpu", optimize=None)
    assert loaded.config.head == policy.config.head
    assert json.loads((tmp_path / "ck" / "config.json").read_text())["model"]["head"]["kind"] == kind
    policy.eval()
    torch.manual_seed(1)
    want = policy.predict("toy_arm", batch["state"])
    torch.manual_seed(1)
    assert torch.equal(loaded.predict("toy_arm", batch["state"]), want) and want.shape == (3, 4, 3)


def test_a_new_head_is_one_registered_class(tmp_path, clean_heads):
    @dataclass
    class LinearConfig(HeadConfig):
        scale: float = 1.0

    @register_head("linear-on-actions")
    class LinearHead(Head):
        """Reads only the H action tokens: one linear map per token."""

        Config = LinearConfig
        consumes = "action_tokens"

        def __init__(self, config, input_dim, action_dim, horizon, tokens):
            super().__init__(config, input_dim, action_dim, horizon, tokens)
            self.scale, self.proj = config.scale, nn.Linear(input_dim, action_dim)

        def forward(self, features):
            return self.scale * self.proj(features)

    policy = Policy(_config({"kind": "linear-on-actions", "scale": 0.5}))
    assert policy.action_tokens["toy_arm"].shape == (1, 4, 128)  # appended, although pooling is "mean"
    batch = {"state": torch.randn(2, 2, 6), "action": torch.rand(2, 4, 3)}
    policy.compute_loss("toy_arm", batch).backward()
    assert policy.action_tokens["toy_arm"].grad.abs().sum() > 0
    policy.save(tmp_path / "ck")
    loaded = Policy.load(tmp_path / "ck", "cpu")
    assert loaded.config.head == LinearConfig(scale=0.5)
    assert loaded.predict("toy_arm", batch["state"]).shape == (2, 4, 3)


@pytest.mark.parametrize("kind", list(NESTED))
def test_a_checkpoint_with_flat_head_fields_loads_and_is_rewritten_nested(tmp_path, kind):
    torch.manual_seed(0)
    policy = Policy(_config(NESTED[kind]))
    policy.save(tmp_path / "ck")
    path = tmp_path / "ck" / "config.json"
    config = json.loads(path.read_text())
    model = {k: v for k, v in config["model"].items() if k != "head"}
    config["model"] = {**model, "head": kind, **FLAT_FIELDS}  # the flat form, as earlier versions wrote it
    path.write_text(json.dumps(config))

    assert read_config(tmp_path / "ck").head == policy.config.head
    loaded = Policy.load(tmp_path / "ck", "cpu", optimize=None)  # every tensor by name and shape
    state = torch.randn(2, 2, 6)
    torch.manual_seed(1)
    want = policy.eval().predict("toy_arm", state)
    torch.manual_seed(1)
    assert torch.equal(loaded.predict("toy_arm", state), want)
    loaded.save(tmp_path / "again")
    rewritten = json.loads((tmp_path / "again" / "config.json").read_text())["model"]
    assert rewritten["head"] == NESTED[kind] and not set(FLAT_FIELDS) & set(rewritten)


def test_a_config_json_naming_an_unknown_head_or_setting_is_refused(tmp_path):
    Policy(_config("mlp")).save(tmp_path / "ck")
    path = tmp_path / "ck" / "config.json"
    config = json.loads(path.read_text())
    for head, says in [({"kind": "gmm"}, "unknown head 'gmm'; choose one of mlp, transformer, diffusion"),
                       ({"kind": "mlp", "width": 3}, "head 'mlp' has no settings ['width']"),
                       ({"kind": "mlp", "widths": "wide"}, "model.head.widths is 'wide'")]:
        config["model"]["head"] = head
        path.write_text(json.dumps(config))
        with pytest.raises(ValueError, match=f"{path}: .*{says}".replace("[", r"\[").replace("]", r"\]")):
            read_config(tmp_path / "ck")


def test_the_docs_example_head_trains_through_farm_train(tmp_path, clean_heads):
    import re
    from pathlib import Path

    from farm.cli import main as farm
    from test_hpt_helpers import write_dataset

    docs = (Path(__file__).resolve().parents[1] / "docs" / "train.md").read_text()
    section = docs.split("## Adding a head", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    exec(compile(code, "docs/train.md", "exec"), {"__name__": "docs_example_head"})
    data = write_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=6, cameras=())
    out = tmp_path / "ck"
    assert farm(["train", "--data", str(data), "--out", str(out), "--steps", "2", "--head", "linear",
                 "--num-blocks", "1", "--batch-size", "4", "--no-progress", "--threads", "1",
                 "--no-tensorboard"]) == 0
    assert json.loads((out / "config.json").read_text())["model"]["head"] == {"kind": "linear", "scale": 1.0}
    assert Policy.load(out, "cpu").predict("toy_arm", torch.zeros(1, 2, 6)).shape == (1, 8, 3)


def test_head_options_reach_the_checkpoint_and_bad_ones_stop_before_any_work(tmp_path, capsys):
    from farm.cli import main as farm
    from test_hpt_helpers import write_dataset

    data = str(write_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=6, cameras=()))
    tiny = ["--steps", "1", "--num-blocks", "1", "--batch-size", "4", "--no-progress", "--threads", "1",
            "--no-tensorboard"]
    out = tmp_path / "ck"
    assert farm(["train", "--data", data, "--out", str(out), "--head", "diffusion", "--head-option",
                 "inference_steps=3", "--head-option", "width=64", *tiny]) == 0
    head = json.loads((out / "config.json").read_text())["model"]["head"]
    assert (head["kind"], head["inference_steps"], head["width"]) == ("diffusion", 3, 64)
    for option, says in [("widht=3", "head 'mlp' has no settings ['widht']; it has ['widths', "),
                         ("widths=wide", "--head-option mlp.widths is 'wide', expected a list"),
                         ("widths", "--head-option 'widths': write KEY=VALUE")]:
        bad = tmp_path / option.replace("=", "-")
        assert farm(["train", "--data", data, "--out", str(bad), "--head-option", option, *tiny]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err
        assert not (bad / "config.json").exists()
