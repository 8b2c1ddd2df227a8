import importlib.util
import sys

import pytest

import envs
from farm.cli import main


def test_scaffolded_embodiment_registers_and_passes_check(tmp_path, clean_registry, capsys):
    assert main(["new-embodiment", "mylab", "arm-3", "--out", str(tmp_path)]) == 0
    path = tmp_path / "mylab_arm_3.py"
    spec = importlib.util.spec_from_file_location("mylab_arm_3", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["mylab_arm_3"] = module
    spec.loader.exec_module(module)
    env_spec = envs.spec("mylab/arm-3/reach")
    assert env_spec.embodiment.domain == "mylab_arm-3" and env_spec.entry_point.__name__ == "Arm3Env"
    assert "close_releases_renderer" in envs.check(envs.make("mylab/arm-3/reach", image_size=24))
    # Refuses to overwrite, and rejects names that would break ids.
    assert main(["new-embodiment", "mylab", "arm-3", "--out", str(tmp_path)]) == 2
    assert main(["new-embodiment", "my/lab", "arm", "--out", str(tmp_path)]) == 2
    assert "exists" in capsys.readouterr().err
