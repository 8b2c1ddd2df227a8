"""`farm study transfer`: the whole chain (generate -> pretrain -> transfer -> evaluate -> report) at a
tiny budget through the real CLI, its report, and a re-run that skips every stage."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
VARIANT_KEYS = ["scratch", "no-trunk", "pretrained-frozen", "pretrained-finetuned"]


def _arms_with(tasks: list[str]) -> list[str]:
    """PyBullet embodiments (fast experts, cheap rendering) that have every one of `tasks`."""
    import envs

    arms = sorted({i.rsplit("/", 1)[0] for i in envs.match(["pybullet/*/*"])})
    return [a for a in arms if all(f"{a}/{t}" in envs.match([f"{a}/*"]) for t in tasks)]


def tiny_recipe(path: Path) -> Path:
    """2 pre-training embodiments, a held-out one with 2 tasks, 2 episodes each, 10 steps of a 2-block model."""
    tasks = ["pick-cube", "place-cube"]
    arms = _arms_with(tasks)
    assert len(arms) >= 3, f"needs three PyBullet arms with {tasks}, the registry has {arms}"
    recipe = {
        "name": "tiny", "workers": 2, "image_size": 32,
        "train": {"model": "small", "encoder": "cnn", "num_blocks": 2, "batch_size": 8, "threads": 1},
        "pretrain": {"episodes": 2, "steps": 10, "scaling": [1],
                     "envs": [{"env": f"{a}/pick-cube"} for a in arms[:2]]},
        "heldout": {"embodiment": arms[2], "tasks": tasks, "episodes": 2, "steps": 10},
        "evaluation": {"episodes": 2, "max_steps": 20},
        "quick": {"evaluation": {"episodes": 1}},
    }
    path.write_text(yaml.safe_dump(recipe, sort_keys=False))
    return path


def farm(*args: str, timeout: float = 1200) -> tuple[subprocess.CompletedProcess, float]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "farm", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)
    return done, time.perf_counter() - t0


def line_counts(out: Path) -> dict[str, int]:
    """Lines of every metrics.jsonl and records.jsonl of a study (what a re-run must not add to)."""
    files = list(out.glob("pretrain/*/metrics.jsonl")) + list(out.glob("transfer/*/*/metrics.jsonl")) \
        + list(out.glob("eval/*/records.jsonl"))
    return {str(p.relative_to(out)): len(p.read_text().splitlines()) for p in files}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The tiny study run once, then run again."""
    tmp = tmp_path_factory.mktemp("study")
    recipe, out = tiny_recipe(tmp / "tiny.yaml"), tmp / "out"
    first, first_s = farm("study", "transfer", "--recipe", str(recipe), "--out", str(out), "--no-progress")
    assert first.returncode == 0, first.stderr[-3000:]
    counts = line_counts(out)
    second, second_s = farm("study", "transfer", "--recipe", str(recipe), "--out", str(out), "--no-progress")
    assert second.returncode == 0, second.stderr[-3000:]
    return {"recipe": recipe, "out": out, "first": first, "first_s": first_s, "second": second,
            "second_s": second_s, "counts": counts, "report": json.loads((out / "report.json").read_text())}


def test_report_has_every_variant_and_task_with_intervals(study):
    report, recipe = study["report"], yaml.safe_load(study["recipe"].read_text())
    envs_ = [f"{recipe['heldout']['embodiment']}/{t}" for t in recipe["heldout"]["tasks"]]
    rows = {(r["variant"], r["scope"]): r for r in report["success"]}
    assert set(rows) == {(v, s) for v in VARIANT_KEYS for s in envs_ + ["overall"]}
    for (variant, scope), r in rows.items():
        expected = 2 * (len(envs_) if scope == "overall" else 1)
        assert r["episodes"] + r["sim_errors"] + r["server_errors"] == expected, (variant, scope, r)
        low, high = r["ci95"]
        assert 0 <= low <= r["rate"] <= high <= 1 and high - low > 0.3  # 2 episodes: a wide Wilson interval
    diffs = {(d["variant"], d["scope"]): d for d in report["vs_scratch"]}
    assert set(diffs) == {(v, s) for v in VARIANT_KEYS[1:] for s in envs_ + ["all envs"]}
    for (variant, scope), d in diffs.items():
        mine = rows[(variant, scope if scope != "all envs" else "overall")]
        scratch = rows[("scratch", scope if scope != "all envs" else "overall")]
        assert d["pairs"] == mine["episodes"] == scratch["episodes"]
        assert d["difference"] == pytest.approx((mine["successes"] - scratch["successes"]) / d["pairs"])
        assert d["ci95"][0] <= d["difference"] <= d["ci95"][1] and 0 <= d["mcnemar_p"] <= 1
    md = (study["out"] / "report.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| pybullet/") or line.startswith("| mean over")]
    assert len(table) == len(VARIANT_KEYS) * (len(envs_) + 1)
    assert "# Transfer study: tiny" in study["first"].stdout  # the report, printed


def test_every_variant_trained_the_same_steps_on_the_same_data(study):
    out, report = study["out"], study["report"]
    for env_id, curves in report["loss_curves"].items():
        assert set(curves) == set(VARIANT_KEYS)
        assert {c[-1][0] for c in curves.values()} == {10}, curves  # every run validated at its last step
        configs = [json.loads((out / "transfer" / env_id.rsplit("/", 1)[1] / v / "config.json").read_text())["model"]
                   for v in VARIANT_KEYS]
        assert [c["no_trunk"] for c in configs] == [False, True, False, False]
        assert len({json.dumps(c["embodiments"], sort_keys=True) for c in configs}) == 1
    seeds = {r["seed"] for p in out.glob("eval/*/records.jsonl") for r in map(json.loads, p.read_text().splitlines())}
    assert seeds == set(range(report["evaluation_seeds"][0], report["evaluation_seeds"][1] + 1))
    from envs.seeds import EVALUATION_SEED_BASE

    assert min(seeds) == EVALUATION_SEED_BASE  # the evaluation range, never the generation range's seeds


def test_plots_and_scaling_points(study):
    out, report = study["out"], study["report"]
    for name in ("loss_curves.png", "scaling.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    points = report["scaling"]
    assert [p["datasets"] for p in points] == [1, 2] and [p["trajectories"] for p in points] == [2, 4]
    assert all(p["val_loss"] > 0 and p["val_loss_shared"] > 0 for p in points)
    assert points[0]["val_loss"] == points[0]["val_loss_shared"]


def test_rerun_skips_every_stage(study):
    assert line_counts(study["out"]) == study["counts"]  # no new training steps, no new episodes
    stages = study["second"].stderr.strip().splitlines()[-1]
    for stage in ("generate", "pretrain", "transfer", "evaluate"):
        assert f"{stage} skipped" in stages, stages
    assert "Ray" not in study["second"].stderr and "SimulatorWorker" not in study["second"].stderr
    assert study["second_s"] < max(45.0, study["first_s"] / 3), (study["first_s"], study["second_s"])


def test_another_recipe_in_the_same_out_is_refused(study, tmp_path):
    changed = yaml.safe_load(study["recipe"].read_text())
    changed["heldout"]["steps"] = 11
    (tmp_path / "changed.yaml").write_text(yaml.safe_dump(changed))
    done, _ = farm("study", "transfer", "--recipe", str(tmp_path / "changed.yaml"), "--out", str(study["out"]))
    assert done.returncode == 2 and "heldout" in done.stderr and "another --out" in done.stderr, done.stderr
    quick, _ = farm("study", "transfer", "--recipe", str(study["recipe"]), "--out", str(study["out"]), "--quick")
    assert quick.returncode == 2 and "quick" in quick.stderr, quick.stderr


@pytest.mark.parametrize("edit, names", [
    (lambda r: r.update(epochs=3), "epochs"),
    (lambda r: r["pretrain"].update(stepz=3), "pretrain.stepz"),
    (lambda r: r["train"].update(steps=3), "train.steps"),
    (lambda r: r["heldout"].pop("tasks"), "heldout.tasks"),
    (lambda r: r["quick"]["evaluation"].update(episodes=0), "evaluation.episodes"),
    (lambda r: r["pretrain"].update(scaling=[2]), "pretrain.scaling"),
    (lambda r: r["pretrain"]["envs"].append({"env": r["heldout"]["embodiment"] + "/pick-cube"}), "held-out"),
    (lambda r: r["pretrain"]["envs"].append({"env": "pybullet/nosuch/pick-cube"}), "nosuch"),
    (lambda r: r["quick"].update(heldout={"tasks": ["x"]}), "quick.heldout.tasks"),
])
def test_recipe_errors_name_the_key_before_any_work(tmp_path, capsys, edit, names):
    from farm.cli import main

    recipe = yaml.safe_load(tiny_recipe(tmp_path / "r.yaml").read_text())
    edit(recipe)
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(recipe))
    assert main(["study", "transfer", "--recipe", str(tmp_path / "r.yaml"), "--out", str(tmp_path / "out"),
                 "--quick"]) == 2
    err = capsys.readouterr().err
    assert names in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_shipped_recipe_meets_the_study_minimums():
    from farm.studies.transfer_recipe import load_transfer_recipe, plan_datasets

    for quick in (False, True):
        recipe = load_transfer_recipe(ROOT / "recipes" / "transfer.yaml", quick=quick)
        pretrain, heldout = plan_datasets(recipe)
        assert len({p.env_id.rsplit("/", 1)[0] for p in pretrain}) >= 10
        assert len(heldout) >= 2 and recipe.heldout_embodiment not in {p.env_id.rsplit("/", 1)[0] for p in pretrain}
        if not quick:
            assert 20 <= recipe.heldout_episodes <= 100 and recipe.eval_episodes >= 50


@pytest.mark.slow
def test_quick_study_of_the_shipped_recipe(tmp_path):
    out = tmp_path / "quick"
    done, seconds = farm("study", "transfer", "--recipe", "recipes/transfer.yaml", "--out", str(out), "--quick",
                         "--no-progress", timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert len(report["success"]) == len(VARIANT_KEYS) * 3 and len(report["scaling"]) == 2
    assert seconds < 15 * 60, seconds
