"""A `farm eval` that fails to start leaves nothing a corrected command would be held to."""
import json

from evaluation.store import RECORDS, RUN
from farm.cli import main

ENV = "template/planar2/reach"


def _eval(out, *extra):
    return main(["eval", "--policy", "expert", "--env", ENV, "--episodes", "2", "--workers", "1", "--out", str(out),
                 "--no-report", *extra])


def test_a_start_that_fails_to_reach_ray_does_not_hold_the_retry_to_its_seed(ray_local, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    import envs._template.template  # noqa: F401

    out = tmp_path / "run"
    assert _eval(out, "--address", "127.0.0.1:1") == 2  # nothing listens there
    assert "cannot reach a Ray cluster at '127.0.0.1:1'" in capsys.readouterr().err
    assert not (out / RUN).exists() and not out.exists()  # no settings, no lock, no directory left behind
    assert _eval(out, "--seed", "5") == 0, capsys.readouterr().err  # the corrected command, another seed
    assert json.loads((out / RUN).read_text())["base_seed"] == 5
    seeds = sorted(json.loads(line)["seed"] for line in (out / RECORDS).read_text().splitlines())
    assert seeds == [5, 6]
