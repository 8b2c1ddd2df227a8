"""Training and evaluation seeds: checkpoints record what they were trained on, and `farm eval`
refuses their training seeds unless told, marking such episodes in-sample."""
import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys

import pytest
import torch

# Set before Ray starts, so that its workers register the template env too.
os.environ["FARM_ENV_MODULES"] = "envs._template.template"

from envs.seeds import (EVALUATION_SEED_BASE, GENERATION_SEED_BASE, RANGE_SIZE,  # noqa: E402
                        VALIDATION_SEED_BASE)
from evaluation import EvalConfig, build_plan, read_records  # noqa: E402
from farm.cli import build_parser  # noqa: E402
from farm.cli import main as farm  # noqa: E402
from generators.dataset import read_manifest  # noqa: E402
from generators.expert_success import render_docs  # noqa: E402
from hpt.config import EmbodimentConfig, ModelConfig  # noqa: E402
from hpt.policy import Policy  # noqa: E402
from hpt.provenance import training_seeds  # noqa: E402
from test_hpt_helpers import write_dataset  # noqa: E402

ENV = "template/planar2/reach"
MODULE = "envs._template.template"
TINY = ["--num-blocks", "1", "--batch-size", "8", "--no-progress", "--threads", "1", "--action-horizon", "4",
        "--steps", "2", "--encoder", "none"]


def _kept_seeds(dataset) -> list[int]:
    return [s for shard in read_manifest(dataset)["shards"] for s in shard["seeds"]]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, write_template_dataset):
    """A tiny state-only checkpoint trained by `farm train` on 3 template expert episodes (2 shards)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("seeds")
    data = write_template_dataset(root / "template__planar2__reach", 3, 16, 2)
    ckpt = root / "seen-hpt"
    assert farm(["train", "--data", str(data), "--out", str(ckpt), *TINY]) == 0
    return data, ckpt


def test_default_ranges_are_disjoint_and_the_defaults_use_them(trained):
    bases = [GENERATION_SEED_BASE, VALIDATION_SEED_BASE, EVALUATION_SEED_BASE]
    assert all(a + RANGE_SIZE <= b for a, b in zip(bases, bases[1:]))
    parser = build_parser()
    eval_args = parser.parse_args(["eval", "--policy", "random", "--episodes", "1", "--out", "x"])
    assert eval_args.seed == EVALUATION_SEED_BASE
    assert parser.parse_args(["experts", "--env", ENV]).seed == EVALUATION_SEED_BASE
    data, ckpt = trained
    assert min(_kept_seeds(data)) >= GENERATION_SEED_BASE and max(_kept_seeds(data)) < VALIDATION_SEED_BASE
    # The checkpoint at the default seeds: planned, nothing in-sample.
    plan = build_plan(EvalConfig(policies=[str(ckpt)], envs=[ENV], out="unused", episodes=3,
                                 env_modules=[MODULE]))
    assert [t.seed for t in plan.tasks] == [EVALUATION_SEED_BASE + k for k in range(3)]
    assert not plan.in_sample and plan.in_sample_of(plan.tasks[0].key) is False


def test_a_checkpoint_records_its_datasets_and_their_seeds(trained):
    data, ckpt = trained
    record = json.loads((ckpt / "config.json").read_text())["trained_on"]
    (d,) = record["datasets"]
    assert d["env_id"] == ENV and d["path"] == str(data.resolve()) and d["episodes"] == 3
    assert d["manifest_sha256"] == hashlib.sha256((data / "manifest.json").read_bytes()).hexdigest()
    assert [s for a, b in d["seeds"] for s in range(a, b + 1)] == _kept_seeds(data)
    assert "init" not in record


def test_eval_refuses_training_seeds_before_ray_starts(trained, tmp_path):
    data, ckpt = trained
    seeds = _kept_seeds(data)
    out = tmp_path / "run"
    code = ("import sys, ray; from farm.cli import main; rc = main(sys.argv[1:]); "
            "print('ray started:', ray.is_initialized()); sys.exit(rc)")
    done = subprocess.run(
        [sys.executable, "-c", code, "eval", "--policy", str(ckpt), "--env", ENV, "--episodes", "5",
         "--seed", "0", "--out", str(out)], capture_output=True, text=True,
        env={**os.environ, "FARM_ENV_MODULES": MODULE})
    assert done.returncode == 2, done.stderr
    assert "ray started: False" in done.stdout
    error = done.stderr.strip().splitlines()[-1]
    overlap = [s for s in seeds if s < 5]
    assert f"checkpoint 'seen-hpt' was trained on {ENV} seeds {overlap[0]}" in error
    assert f"({len(overlap)} seeds)" in error or len(overlap) == 1
    assert "seeds 0-4" in error and f"--seed {EVALUATION_SEED_BASE} (the default" in error
    assert "--allow-train-seeds" in error
    assert not out.exists() or not any(out.iterdir())  # no run.json, no records


def test_allow_train_seeds_runs_them_marked_in_sample(ray_local, trained, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FARM_ENV_MODULES", MODULE)
    data, ckpt = trained
    last = max(_kept_seeds(data))  # seed `last` is a training episode's, `last + 1` is not
    out = tmp_path / "run"
    assert farm(["eval", "--policy", str(ckpt), "--policy", "random", "--env", ENV, "--episodes", "2",
                 "--seed", str(last), "--max-steps", "5", "--workers", "2", "--out", str(out),
                 "--allow-train-seeds"]) == 0
    flags = {(r.policy, r.seed): r.in_sample for r in read_records(out)}
    assert flags == {("seen-hpt", last): True, ("seen-hpt", last + 1): False,
                     ("random", last): False, ("random", last + 1): False}
    printed = capsys.readouterr().out
    assert f"| seen-hpt | {ENV} (in-sample: 1 of 2 episodes) |" in printed
    assert f"| random | {ENV} |" in printed and "not a held-out result" in printed
    rows = {(r["level"], r["policy"], r["scope"]): r for r in csv.DictReader((out / "report.csv").open())}
    assert rows[("env", "seen-hpt", ENV)]["in_sample_episodes"] == "1"
    assert rows[("env", "random", ENV)]["in_sample_episodes"] == "0"
    assert "(in-sample: 1 of 2 episodes)" in (out / "report.html").read_text()


def test_transfer_and_resume_keep_the_datasets_seen_before(trained, tmp_path):
    data, pre = trained
    toy = write_dataset(tmp_path / "toy__arm__reach", episodes=2, steps=8, cameras=(), seed=7)
    tuned = tmp_path / "tuned"
    assert farm(["train", "--data", str(toy), "--out", str(tuned), "--init", str(pre), *TINY]) == 0
    record = json.loads((tuned / "config.json").read_text())["trained_on"]
    assert [d["env_id"] for d in record["datasets"]] == ["toy/arm/reach"]
    assert record["datasets"][0]["seeds"] == [[7, 8]]
    assert record["init"]["checkpoint"] == str(pre.resolve()) and record["init"]["kind"] == "farm"
    assert record["init"]["trained_on"] == json.loads((pre / "config.json").read_text())["trained_on"]
    seen = training_seeds(tuned)
    assert seen.by_env["toy/arm/reach"] == [[7, 8]] and seen.unknown == []
    assert [s for a, b in seen.by_env[ENV] for s in range(a, b + 1)] == _kept_seeds(data)

    resumed = tmp_path / "resumed"
    shutil.copytree(tuned, resumed)
    assert farm(["train", "--data", str(toy), "--out", str(resumed), "--resume", *TINY[:-4], "--steps", "3",
                 "--encoder", "none"]) == 0
    assert json.loads((resumed / "config.json").read_text())["trained_on"] == record


def test_a_checkpoint_without_a_record_is_evaluated_with_seeds_unknown(tmp_path, capsys):
    import envs._template.template  # noqa: F401

    config = ModelConfig(size="small", num_blocks=1, encoder="none", action_horizon=4,
                         embodiments={"template_planar2": EmbodimentConfig(6, 2)})
    Policy(config).save(tmp_path / "unrecorded")
    plan = build_plan(EvalConfig(policies=[str(tmp_path / "unrecorded")], envs=[ENV],
                                 out=str(tmp_path / "run"), episodes=2, base_seed=0))
    assert plan.in_sample_of(plan.tasks[0].key) is None
    assert "'unrecorded': training seeds unknown" in capsys.readouterr().err


def test_experts_measure_the_evaluation_range_unless_told(ray_local, tmp_path, capsys):
    out = tmp_path / "template.json"
    assert farm(["experts", "--env", ENV, "--seeds", "2", "--seed", str(VALIDATION_SEED_BASE),
                 "--workers", "2", "--json", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"seeds {VALIDATION_SEED_BASE}-{VALIDATION_SEED_BASE + 1} (validation range):" in printed
    assert json.loads(out.read_text())[ENV]["base_seed"] == VALIDATION_SEED_BASE


def test_expert_tables_show_tuning_range_figures_beside_held_out_ones(tmp_path):
    source = tmp_path / "expert-success"
    (source / "tuning-range").mkdir(parents=True)
    row = {"episodes": 50, "mean_steps": 20.0, "s_per_episode": 0.01}
    held_out_row = {**row, "success": 48, "base_seed": EVALUATION_SEED_BASE}
    (source / "template.json").write_text(json.dumps({ENV: held_out_row}))
    (source / "tuning-range" / "template.json").write_text(json.dumps({ENV: {**row, "success": 50}}))
    page = render_docs(source, tmp_path / "page.md").read_text()
    held_out = page.index("## template\n")
    tuning = page.index("## template, tuning range (seeds 0-49)\n")
    assert held_out < tuning
    assert f"48/50 episodes succeeded (96.0%), seeds {EVALUATION_SEED_BASE}-{EVALUATION_SEED_BASE + 49} " \
           "(evaluation range)" in page[held_out:tuning]
    assert "50/50 episodes succeeded (100.0%), seeds 0-49 (generation range)" in page[tuning:]
    assert "Overall: 48/50" in page and "Overall in the tuning range: 50/50" in page
