import json
import subprocess
import sys

import numpy as np
import pytest

import envs
from envs.base import FarmEnv
from envs.spec import EmbodimentSpec, TaskSpec

TOY = EmbodimentSpec(
    sim="toy", robot="bot", state_names=("x",), action_names=("u",), action_space_kind="joint_delta",
    action_low=(-1.0,), action_high=(1.0,), cameras=("cam",), control_hz=10.0,
)


def test_unknown_id_suggests_closest():
    import envs._template.template  # noqa: F401

    with pytest.raises(KeyError, match=r"did you mean 'template/planar2/reach'.*farm envs"):
        envs.spec("template/planar2/rech")


def test_registration_rejects_duplicates_bad_defaults_and_non_envs(clean_registry):
    class A(FarmEnv):
        pass

    class B(FarmEnv):
        pass

    envs.register(TOY, [TaskSpec("t", "do it", 10)])(A)
    with pytest.raises(ValueError, match="registered twice"):
        envs.register(TOY, [TaskSpec("t", "do it", 10)])(B)
    with pytest.raises(ValueError, match="unknown config keys"):
        envs.register(TOY, [TaskSpec("u", "do it", 10)], imgsize=3)(A)
    with pytest.raises(ValueError, match="JSON"):
        envs.register(TOY, [TaskSpec("v", "do it", 10, options={"f": object()})])(A)
    with pytest.raises(TypeError, match="FarmEnv"):
        envs.register(TOY, [TaskSpec("w", "do it", 10)])(object)


def test_spec_validation():
    with pytest.raises(ValueError, match="action_low/high"):
        EmbodimentSpec(sim="s", robot="r", state_names=("a",), action_names=("u", "v"), action_space_kind="k",
                       action_low=(-1,), action_high=(1, 1), cameras=(), control_hz=1)
    with pytest.raises(ValueError, match="without '/'"):
        EmbodimentSpec(sim="s/x", robot="r", state_names=("a",), action_names=("u",), action_space_kind="k",
                       action_low=(-1,), action_high=(1,), cameras=(), control_hz=1)


def test_missing_simulator_only_disables_its_envs(clean_registry):
    class Missing(FarmEnv):
        pass

    envs.register(TOY, [TaskSpec("needs-missing", "x", 5)], requires=("no_such_simulator_pkg",),
                  install_hint="pip install no-such-simulator")(Missing)
    s = envs.spec("toy/bot/needs-missing")
    assert not s.available and s.to_json()["available"] is False
    with pytest.raises(envs.SimulatorUnavailable, match="pip install no-such-simulator"):
        envs.make("toy/bot/needs-missing")


def test_config_is_validated_before_the_simulator_starts():
    import envs._template.template  # noqa: F401

    with pytest.raises(ValueError, match="unknown option"):
        envs.make("template/planar2/reach", imge_size=64)
    with pytest.raises(ValueError, match="unknown camera"):
        envs.make("template/planar2/reach", cameras=["wrist"])
    with pytest.raises(ValueError, match="image_size"):
        envs.make("template/planar2/reach", image_size=0)


def test_match_globs():
    import envs._template.template  # noqa: F401

    assert envs.match(["template/*/reach"]) == ["template/planar2/reach"]
    with pytest.raises(KeyError, match="no env matches"):
        envs.match(["template/*/nothing"])


def test_template_env_passes_check_and_is_deterministic():
    import envs._template.template  # noqa: F401

    env = envs.make("template/planar2/reach", image_size=32)
    assert envs.check(env)[-1] == "close_releases_renderer"
    env = envs.make("template/planar2/reach", render_images=False)
    obs, info = env.reset(seed=5)
    assert set(obs) == {"state"} and "images" not in env.observation_space.spaces  # no empty images Dict
    assert obs["state"].shape == (6,) and info["task"] and env.render_mode is None and env.render() is None
    first = obs["state"].copy()
    assert np.array_equal(env.reset(seed=5)[0]["state"], first)
    env.close()


def test_check_catches_a_broken_env(clean_registry):
    from envs._template.template import PLANAR2, Planar2Env

    class NoisyState(Planar2Env):
        def _get_state(self):
            return super()._get_state() + np.random.rand(6)  # not a function of the seed

    envs.register(PLANAR2, [TaskSpec("noisy", "reach", 20)], requires=("mujoco",))(NoisyState)
    with pytest.raises(envs.EnvContractError, match="seed_determinism"):
        envs.check(envs.make("template/planar2/noisy", image_size=16))


def test_farm_envs_json_lists_every_env():
    out = subprocess.run([sys.executable, "-m", "farm", "envs", "--json"], capture_output=True, text=True,
                         check=True)
    rows = json.loads(out.stdout)
    assert rows, "no environments registered"
    keys = {"id", "gymnasium_id", "sim", "robot", "robot_model", "description", "task", "state_dim", "action_dim",
            "action_kind", "cameras", "available"}
    assert all(set(r) == keys for r in rows)
    assert len({r["id"] for r in rows}) == len(rows)
    for r in rows:
        e = envs.spec(r["id"]).embodiment
        assert (r["robot_model"], r["description"], r["gymnasium_id"]) == (e.robot_model, e.description,
                                                                           envs.gym_id(r["id"]))
    assert all(r["description"] for r in rows), "every shipped embodiment describes its robot"
    table = subprocess.run([sys.executable, "-m", "farm", "envs", rows[0]["id"]], capture_output=True, text=True,
                           check=True).stdout
    assert all(rows[0][key] in table for key in ("robot_model", "description", "gymnasium_id"))
