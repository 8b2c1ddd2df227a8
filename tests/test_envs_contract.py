"""Registry-wide invariants: coverage of the families, and every spec well-formed.

Families and ids are discovered from the registry (what the envs/ package ships, plus plugins), so
adding an embodiment needs no edit here. Each family's own test file runs `envs.check` over every one
of its envs with real simulators.
"""
import json

import pytest

import envs
from envs.registry import shipped_specs


def _specs():
    return envs.all_specs()


def test_five_families_many_embodiments_all_available_here():
    specs = shipped_specs()
    assert len({s.sim for s in specs}) >= 5
    assert len(specs) >= 80
    assert len({s.embodiment.name for s in specs}) >= 12
    models = {s.embodiment.robot_model for s in specs}
    assert len(models) >= 8
    assert all(m == m.lower() for m in models), "robot_model names are lower-case, shared across sims"
    unavailable = [s.unavailable_reason() for s in specs if not s.available]
    assert not unavailable, unavailable[:3]


@pytest.mark.parametrize("env_id", [s.id for s in _specs()])
def test_spec_is_well_formed(env_id):
    s = envs.spec(env_id)
    assert s.id.count("/") == 2 and s.dirname.count("__") == 2
    assert s.task.instruction and s.task.max_episode_steps > 0
    assert s.embodiment.cameras, "every embodiment needs at least one camera"
    json.dumps(s.to_json())
    json.dumps(s.embodiment.to_json())
    # One embodiment = one state/action definition, whichever task registered it.
    same = [o for o in _specs() if o.embodiment.name == s.embodiment.name]
    assert all(o.embodiment == s.embodiment for o in same)
