"""End to end on the template arm through real Ray: records, resume, videos, reports, the CLI."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

import envs._template.template  # noqa: F401  (registers template/planar2/reach here)
from evaluation import EvalConfig, evaluate, read_records, write_report
from evaluation.records import OK

ENV = "template/planar2/reach"


def _config(out, episodes, **kw):
    return EvalConfig(policies=["expert", "random"], envs=[ENV], out=str(out), episodes=episodes, workers=2,
                      image_size=32, env_modules=["envs._template.template"], base_seed=0, **kw)


def test_resume_skips_finished_episodes_and_extends_without_duplicates(ray_local, tmp_path):
    first = evaluate(_config(tmp_path, 3, videos=1))
    assert (first.ran, first.skipped) == (6, 0)
    again = evaluate(_config(tmp_path, 3, videos=1))
    assert (again.ran, again.skipped) == (0, 6)
    more = evaluate(_config(tmp_path, 5, videos=1))
    assert (more.ran, more.skipped) == (4, 6)

    lines = (tmp_path / "records.jsonl").read_text().splitlines()
    keys = [(r["policy"], r["env"], r["seed"]) for r in map(json.loads, lines)]
    assert len(keys) == 10 and len(set(keys)) == 10
    records = read_records(tmp_path)
    seeds = {p: sorted(r.seed for r in records if r.policy == p) for p in ("expert", "random")}
    assert seeds == {"expert": [0, 1, 2, 3, 4], "random": [0, 1, 2, 3, 4]}  # paired seeds
    assert all(r.status == OK for r in records)
    expert = [r for r in records if r.policy == "expert"]
    random = [r for r in records if r.policy == "random"]
    assert all(r.success for r in expert) and not any(r.success for r in random)
    assert all(r.length == 100 for r in random)  # the template's time limit

    videos = {r.policy: r.video for r in records if r.video}
    assert videos == {"expert": "videos/expert/template__planar2__reach/ep0000-seed0-success.mp4",
                      "random": "videos/random/template__planar2__reach/ep0000-seed0-failure.mp4"}
    for rel in videos.values():
        assert (tmp_path / rel).read_bytes()[4:8] == b"ftyp"  # an mp4 container


def test_same_seed_gives_the_same_episode_on_any_worker(ray_local, tmp_path):
    mods = ["envs._template.template"]
    a = evaluate(EvalConfig(policies=["expert"], envs=[ENV], out=str(tmp_path / "a"), episodes=4, workers=2,
                            env_modules=mods))
    b = evaluate(EvalConfig(policies=["expert"], envs=[ENV], out=str(tmp_path / "b"), episodes=4, workers=1,
                            env_modules=mods))
    outcome = lambda s: {r.seed: (r.success, r.length, round(r.episode_return, 6)) for r in s.records}  # noqa: E731
    assert outcome(a) == outcome(b) and len({r.length for r in a.records}) > 1


def test_farm_eval_and_farm_report_write_every_format(ray_local, tmp_path, monkeypatch, capsys):
    from farm.cli import main

    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    out = tmp_path / "run"
    code = main(["eval", "--policy", "expert", "--policy", "random", "--env", "template/*/reach", "--episodes", "4",
                 "--workers", "2", "--out", str(out), "--videos", "1", "--image-size", "32", "--seed", "0"])
    assert code == 0
    printed = capsys.readouterr()
    assert "| expert | template/planar2/reach | 100.0 |" in printed.out
    assert "eval 8/8 episodes" in printed.err  # live progress
    rows = list(csv.DictReader((out / "report.csv").open()))
    env_rows = {r["policy"]: r for r in rows if r["level"] == "env"}
    assert env_rows["expert"]["success_rate"] == "1.0000" and env_rows["random"]["successes"] == "0"
    assert float(env_rows["expert"]["ci95_low"]) == pytest.approx(0.5101, abs=1e-4)  # Wilson 4/4
    html = (out / "report.html").read_text()
    assert "<svg" in html and 'href="videos/expert/template__planar2__reach/ep0000-seed0-success.mp4"' in html
    assert "src=" not in html.replace('href="videos', "")  # self-contained: nothing loaded from elsewhere
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert "Paired comparisons" in capsys.readouterr().out and (out / "report.md").exists()
    # The installed console script, from outside the repository (imports resolve through the install).
    farm_script = Path(sys.executable).parent / "farm"
    done = subprocess.run([str(farm_script), "report", str(out)], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "| random | template/planar2/reach | 0.0 |" in done.stdout
    assert main(["eval", "--policy", "expert", "--env", "template/planar2/rech", "--episodes", "1",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "did you mean 'template/planar2/reach'" in capsys.readouterr().err


def test_workers_that_cannot_make_an_env_fail_the_run_before_any_episode(ray_local, tmp_path):
    # An env registered in this test process only: no module the workers import defines it, whatever
    # FARM_ENV_MODULES the shared Ray was started with.
    import envs
    from envs._template.template import PLANAR2, Planar2Env
    from envs.registry import _REGISTRY

    local_id = "template/planar2/local-only"
    envs.register(PLANAR2, [envs.TaskSpec("local-only", "reach", 20)], requires=("mujoco",))(
        type("LocalOnlyEnv", (Planar2Env,), {})
    )
    try:
        with pytest.raises(KeyError, match=f"Ray workers cannot make '{local_id}'.*FARM_ENV_MODULES"):
            evaluate(EvalConfig(policies=["random"], envs=[local_id], out=str(tmp_path), episodes=1, workers=1))
    finally:
        _REGISTRY.pop(local_id, None)
    assert read_records(tmp_path) == []


def test_report_of_an_empty_directory_says_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError, match="run `farm eval --out"):
        write_report(tmp_path)
