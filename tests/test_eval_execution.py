"""Chunk execution in evaluation: a checkpoint's config.json `execution`, `farm eval --execution`,
and the mode in every record and the report."""
import csv
import re
import json

import numpy as np
import pytest
import torch

import envs
import envs._template.template  # noqa: F401 (registers the template env)
from evaluation import EvalConfig, build_plan, evaluate
from evaluation.policies import parse_policy
from evaluation.policy_kinds.checkpoint import checkpoint_files
from evaluation.policy_server import PolicyServer
from evaluation.records import OK
from farm.cli import main as farm
from hpt.config import EmbodimentConfig, ModelConfig
from hpt.policy import Policy

ENV = "template/planar2/reach"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A state-only HPT policy for the template embodiment, chunks of 4, as `farm train` saves one."""
    torch.manual_seed(0)
    emb = envs.spec(ENV).embodiment
    config = ModelConfig(num_blocks=1, encoder="none", action_horizon=4, observation_horizon=1,
                         embodiments={emb.domain: EmbodimentConfig(emb.state_dim, emb.action_dim)})
    ckpt = tmp_path_factory.mktemp("ckpt") / "chunky"
    Policy(config).save(ckpt)
    return ckpt


def test_config_json_carries_the_default_execution(checkpoint):
    saved = json.loads((checkpoint / "config.json").read_text())["model"]["execution"]
    assert saved == {"replan_every": 2}  # half of each 4-action chunk
    assert Policy.load(checkpoint).execution.label == "replan:2"
    assert Policy.load(checkpoint, execution="chunk").execution.label == "replan:4"
    assert Policy.load(checkpoint, execution="ensemble").temporal_ensemble


def test_the_policy_server_acts_in_the_mode_it_is_given(checkpoint):
    files = {f.name: f.read_bytes() for f in checkpoint_files(checkpoint)}
    server = PolicyServer(files, device="cpu", execution="replan:1")
    assert server.adapter.policy.execution.label == "replan:1"
    policy = server.adapter.policy
    emb = envs.spec(ENV).embodiment
    states = np.random.default_rng(0).normal(size=(3, 1, emb.state_dim)).astype(np.float32)
    policy.reset()
    got = [policy.act({"state": s}, emb.domain)[0] for s in states]
    with torch.no_grad():  # every step a new chunk, its first action
        want = [policy.predict(emb.domain, torch.from_numpy(s[:, None]))[0, 0].numpy() for s in states]
    assert np.allclose(got, want, atol=1e-5)


def test_records_and_report_carry_each_policys_mode(ray_local, checkpoint, tmp_path):
    assert parse_policy(str(checkpoint)).execution == "replan:2"  # its config.json's, without --execution
    cfg = EvalConfig(policies=[str(checkpoint), "random"], envs=[ENV], out=str(tmp_path / "official"), episodes=2,
                     workers=1, max_steps=6, env_modules=["envs._template.template"], execution="replan:1")
    summary = evaluate(cfg)
    mine = [r for r in summary.records if r.policy == "chunky"]
    assert len(mine) == 2 and all(r.status == OK for r in mine)
    assert {r.execution for r in mine} == {"replan:1"}
    assert {r.execution for r in summary.records if r.policy == "random"} == {None}
    stored = [json.loads(line) for line in (tmp_path / "official" / "records.jsonl").read_text().splitlines()]
    assert {r["execution"] for r in stored if r["policy"] == "chunky"} == {"replan:1"}
    assert farm(["report", str(tmp_path / "official")]) == 0
    report = (tmp_path / "official" / "report.md").read_text()
    lines = {line.split(" | ")[0] + " | " + line.split(" | ")[1]: line for line in report.splitlines() if ENV in line}
    assert report.splitlines()[2].endswith("| server errors | execution |")
    assert lines[f"| chunky | {ENV}"].endswith("| replan:1 |") and lines[f"| random | {ENV}"].endswith("| - |")
    rows = list(csv.DictReader((tmp_path / "official" / "report.csv").open()))
    assert {r["execution"] for r in rows if r["policy"] == "chunky"} == {"replan:1"}
    assert "<th>execution</th>" in (tmp_path / "official" / "report.html").read_text()
    # The same run directory with another mode is another experiment: refused, not mixed.
    with pytest.raises(Exception, match="execution"):
        evaluate(EvalConfig(policies=[str(checkpoint)], envs=[ENV], out=str(tmp_path / "official"), episodes=2,
                            workers=1, max_steps=6, env_modules=["envs._template.template"], execution="ensemble"))


@pytest.mark.parametrize("mode,message", [
    ("replan:9", "replan:9 executes 9 actions of each chunk, but this policy \\(action_horizon 4\\)"),
    ("every", "--execution 'every' is not one of replan:K \\(K >= 1\\), chunk or ensemble"),
])
def test_a_mode_that_does_not_fit_is_refused_before_any_rollout(checkpoint, tmp_path, capsys, mode, message):
    code = farm(["eval", "--policy", str(checkpoint), "--env", ENV, "--episodes", "1", "--out", str(tmp_path / "x"),
                 "--execution", mode])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert re.search(message, err), err
    assert not (tmp_path / "x" / "records.jsonl").exists()


def test_a_checkpoint_that_resizes_frames_gets_them_at_the_run_image_size(ray_local, tmp_path):
    """As official models do (render at 128, cv2 to 224 before ResNet18): the env renders at --image-size."""
    emb = envs.spec(ENV).embodiment
    config = ModelConfig(num_blocks=1, action_horizon=2, observation_horizon=1, resize_images=True,
                         embodiments={emb.domain: EmbodimentConfig(emb.state_dim, emb.action_dim, ["top"], 64)})
    ckpt = tmp_path / "resizing"
    Policy(config, pretrained_encoder=False).save(ckpt)
    cfg = EvalConfig(policies=[str(ckpt)], envs=[ENV], out=str(tmp_path / "run"), episodes=1, workers=1,
                     max_steps=3, image_size=32, env_modules=["envs._template.template"])
    plan = build_plan(cfg)
    assert {t.env_config["image_size"] for t in plan.tasks} == {32}
    (record,) = evaluate(cfg).records  # 32 px frames, resized to the checkpoint's 64 px by the policy
    assert record.status == OK and record.length == 3, record.error
