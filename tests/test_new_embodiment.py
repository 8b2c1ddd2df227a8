"""`farm new-embodiment` scaffolds an env and its expert that work as written, and points to a test
that covers the new family."""
import importlib.util
import shlex
import sys

import envs
from farm.cli import main
from generators.experts import expert_for, rollout
from repo_copy import copy_repo, passed_tests, run_in


def _import(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_scaffolded_embodiment_registers_passes_check_and_has_an_expert(tmp_path, clean_registry, capsys):
    assert main(["new-embodiment", "mylab", "arm-3", "--out", str(tmp_path)]) == 0
    _import(tmp_path / "mylab_arm_3.py", "mylab_arm_3")
    expert_module = _import(tmp_path / "mylab_arm_3_expert.py", "mylab_arm_3_expert")
    env_spec = envs.spec("mylab/arm-3/reach")
    assert env_spec.embodiment.domain == "mylab_arm-3" and env_spec.entry_point.__name__ == "Arm3Env"
    assert "close_releases_renderer" in envs.check(envs.make("mylab/arm-3/reach", image_size=24))
    expert = expert_for("mylab/arm-3/reach")
    assert type(expert) is expert_module.Arm3ReachExpert and expert.name == "mylab-arm-3-ik-pd"
    env = envs.make("mylab/arm-3/reach", render_images=False)
    assert all(rollout(env, expert, seed, record=False)[1].success for seed in (0, 1))
    env.close()
    # Refuses to overwrite, and rejects names that would break ids.
    assert main(["new-embodiment", "mylab", "arm-3", "--out", str(tmp_path)]) == 2
    assert main(["new-embodiment", "my/lab", "arm", "--out", str(tmp_path)]) == 2
    assert "exists" in capsys.readouterr().err


def test_the_next_hint_runs_a_test_that_covers_the_new_family(tmp_path):
    repo = copy_repo(tmp_path / "repo")
    made = run_in(repo, "-m", "farm", "new-embodiment", "mylab", "arm-3")
    assert made.returncode == 0, made.stderr
    assert (repo / "envs/mylab_arm_3.py").is_file() and (repo / "generators/experts/mylab_arm_3.py").is_file()
    hint = next(line for line in made.stdout.splitlines() if line.startswith("next:"))
    command = shlex.split(hint.split("`.venv/bin/python ")[1].split("`")[0])
    result = run_in(repo, *command, "-vv")  # the hint says -q
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    passed = passed_tests(result)
    for name in ("test_env_passes_check_with_and_without_images", "test_expert_succeeds_on_two_seeds"):
        assert any(p.endswith(f"{name}[mylab/arm-3/reach]") for p in passed), result.stdout[-3000:]
    # The same test fails once the new expert no longer reaches its target.
    expert = repo / "generators/experts/mylab_arm_3.py"
    source = expert.read_text().replace("torque = KP * (self._goal - q) - KD * qd", "torque = 0 * qd")
    expert.write_text(source)
    assert run_in(repo, *command).returncode == 1
