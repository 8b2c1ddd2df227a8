"""Every farm env in Gymnasium's registry, checked by Gymnasium's own `check_env` through `gymnasium.make`.

Ids are discovered from envs.registry; the mapping (envs.gym_ids) must be one-to-one and reversible.
"""
import dataclasses
import warnings

import gymnasium
import pytest
from gymnasium.envs.registration import get_env_id, parse_env_id
from gymnasium.utils.env_checker import check_env

import envs
from envs._template.template import PLANAR2, TASKS, Planar2Env  # registered before any clean_registry

SPECS = envs.all_specs()
# Each family's cheapest env to check (fewest cameras, smallest state; rendering and creation dominate).
ONE_PER_FAMILY = sorted(min((s for s in SPECS if s.sim == sim),
                            key=lambda s: (len(s.embodiment.cameras), s.embodiment.state_dim, s.id)).id
                        for sim in {s.sim for s in SPECS})
# Warnings check_env gives farm envs by design: proprioception is unbounded, actions are in the
# controller's native units (not [-1, 1]), and the env under test is the wrapped one gymnasium.make
# returns (what users get).
EXPECTED_WARNINGS = ("minimum value is -infinity", "maximum value is infinity", "different from the unwrapped",
                     "symmetric and normalized space")


def test_every_registered_env_has_one_gymnasium_id_that_maps_back():
    ids = {s.id: envs.gym_id(s.id) for s in SPECS}
    assert len(set(ids.values())) == len(ids), "two farm ids share a Gymnasium id"
    for env_id, gid in ids.items():
        namespace, name, version = parse_env_id(gid)
        assert namespace == "farm" and version is not None and get_env_id(namespace, name, version) == gid
        assert envs.farm_id(gid) == env_id
        assert gymnasium.registry[gid].kwargs == {"env_id": env_id}


@pytest.mark.parametrize("env_id, expected", [
    ("robosuite/panda/Lift", "farm/robosuite-panda-Lift-v0"),
    ("metaworld/sawyer/pick-place-v3", "farm/metaworld-sawyer-pick-place-v3"),
    ("my-lab/arm-3_B/reach_far", "farm/my.lab-arm.3_B-reach_far-v0"),
    ("s/r/Pick.Cube-v12", "farm/s-r-Pick.Cube-v12"),
    ("s/r/task-v0", "farm/s-r-task-v0-v0"),  # an explicit v0 stays distinct from "task"
    ("s/r/task-v03", "farm/s-r-task-v03-v0"),  # a leading zero is not a Gymnasium version
    ("s/r/task-v1-v2", "farm/s-r-task-v1-v2"),
])
def test_the_mapping_is_reversible_for_awkward_names(env_id, expected):
    assert envs.gym_id(env_id) == expected
    assert envs.farm_id(expected) == env_id
    namespace, name, version = parse_env_id(expected)
    assert get_env_id(namespace, name, version) == expected


def test_names_gymnasium_cannot_take_are_refused_at_registration(clean_registry):
    with pytest.raises(ValueError, match=r"robot name 'arm\.3' cannot be part of a Gymnasium id"):
        envs.register(dataclasses.replace(PLANAR2, robot="arm.3"), TASKS)(Planar2Env)
    with pytest.raises(ValueError, match="task name 'reach far'"):
        envs.register(PLANAR2, [envs.TaskSpec("reach far", "reach", 10)])(Planar2Env)
    with pytest.raises(KeyError):
        envs.spec("template/arm.3/reach")


def test_an_env_registered_later_is_made_by_gymnasium_with_overrides(clean_registry):
    envs.register(dataclasses.replace(PLANAR2, robot="arm-3"), TASKS)(Planar2Env)
    env = gymnasium.make("farm/template-arm.3-reach-v0", image_size=16)
    obs, info = env.reset(seed=3)
    assert env.unwrapped.env_spec.id == "template/arm-3/reach" and obs["images"]["top"].shape == (16, 16, 3)
    assert env.render().shape == (16, 16, 3)
    env.close()
    with pytest.raises(ValueError, match="render_mode 'human' is not supported"):
        gymnasium.make("farm/template-arm.3-reach-v0", render_mode="human")
    with pytest.raises(ValueError, match="unknown option"):
        gymnasium.make("farm/template-arm.3-reach-v0", imge_size=16)


def gymnasium_check(env_id: str, images: bool) -> None:
    """check_env on what gymnasium.make returns; any warning beyond EXPECTED_WARNINGS fails."""
    options = {"image_size": 8} if images else {"render_images": False}
    env = gymnasium.make(envs.gym_id(env_id), **options)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env)
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    unexpected = [str(w.message) for w in caught
                  if issubclass(w.category, UserWarning) and "WARN:" in str(w.message)
                  and not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert not unexpected, unexpected
    assert set(obs) == ({"state", "images"} if images else {"state"})


@pytest.mark.parametrize("images", [True, False], ids=["images", "state-only"])
@pytest.mark.parametrize("env_id", ONE_PER_FAMILY)
def test_gymnasium_checker_passes_one_env_per_family(env_id, images):
    gymnasium_check(env_id, images)


@pytest.mark.slow
@pytest.mark.parametrize("images", [True, False], ids=["images", "state-only"])
@pytest.mark.parametrize("env_id", [s.id for s in SPECS])
def test_gymnasium_checker_passes_every_env(env_id, images):
    gymnasium_check(env_id, images)
