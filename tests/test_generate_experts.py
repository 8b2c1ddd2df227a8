"""`farm experts`: expert success measured on real Ray workers, its JSON, and the rendered docs page."""
import json
import os

os.environ["FARM_ENV_MODULES"] = "envs._template.template"  # Ray workers register the template env too

import envs._template.template  # noqa: E402,F401
from farm.cli import main  # noqa: E402
from generators.expert_success import markdown_table, render_docs  # noqa: E402

ENV = "template/planar2/reach"


def test_experts_command_measures_and_merges_json(ray_local, tmp_path, capsys):
    out = tmp_path / "template.json"
    out.write_text(json.dumps({"template/planar2/other": {"episodes": 1, "success": 0, "mean_steps": 1.0,
                                                          "s_per_episode": 0.1}}))
    assert main(["experts", "--env", "template/*", "--seeds", "12", "--workers", "2", "--json", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"| {ENV} | 12/12 | 100% |" in printed
    results = json.loads(out.read_text())
    assert set(results) == {ENV, "template/planar2/other"}  # measured env added, the other one kept
    r = results[ENV]
    assert (r["episodes"], r["success"]) == (12, 12) and 5 < r["mean_steps"] < 100 and r["s_per_episode"] > 0


def test_experts_rejects_envs_without_an_expert_before_starting(capsys):
    assert main(["experts", "--env", "gymnasium/adroit/door", "--seeds", "2"]) == 2
    assert "no scripted expert covers 'gymnasium/adroit/door'" in capsys.readouterr().err


def test_render_docs_tables_every_json_and_marks_targets(tmp_path):
    source = tmp_path / "expert-success"
    source.mkdir()
    (source / "metaworld.json").write_text(json.dumps({
        "metaworld/sawyer/reach-v3": {"episodes": 50, "success": 50, "mean_steps": 40.0, "s_per_episode": 0.05},
        "metaworld/sawyer/door-open-v3": {"episodes": 50, "success": 40, "mean_steps": 90.0, "s_per_episode": 0.1},
    }))
    (source / "template.json").write_text(json.dumps({
        ENV: {"episodes": 10, "success": 9, "mean_steps": 20.0, "s_per_episode": 0.001}}))
    page = render_docs(source, tmp_path / "expert-success.md").read_text()
    assert "## metaworld" in page and "## template" in page
    assert "| metaworld/sawyer/reach-v3 | 50/50 | 100% | 40.0 | 0.050 | >= 90% met |" in page
    assert "| metaworld/sawyer/door-open-v3 | 40/50 | 80% | 90.0 | 0.100 | >= 90% **missed** |" in page
    assert "Overall: 99/110 episodes" in page
    (source / "broken.json").write_text(json.dumps({ENV: {"episodes": 3}}))
    try:
        render_docs(source, tmp_path / "x.md")
    except ValueError as exc:
        assert "broken.json" in str(exc) and "success" in str(exc)
    else:
        raise AssertionError("a JSON without success counts was rendered")
    assert markdown_table({}).count("\n") == 1
