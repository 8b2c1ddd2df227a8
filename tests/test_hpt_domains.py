"""The HPT domain of an embodiment: made by one helper (envs.spec.domain_name), one name per
embodiment, found by hpt from an env spec, an embodiment name or a dataset manifest, and matching the
checkpoints written before."""
import dataclasses

import numpy as np
import pytest

import envs
import envs._template.template  # noqa: F401
from envs.spec import domain_name
from farm.cli import main as farm
from hpt import Policy
from hpt.domains import embodiment_domain, resolve_domain

EMBODIMENTS = sorted({s.embodiment.name: s.embodiment for s in envs.all_specs()}.items())


@pytest.mark.parametrize("name,embodiment", EMBODIMENTS, ids=[n for n, _ in EMBODIMENTS])
def test_every_embodiment_has_the_helpers_domain_and_hpt_finds_it_by_name(name, embodiment):
    assert embodiment.domain == domain_name(embodiment.sim, embodiment.robot)
    assert embodiment.domain.split("_", 1) == [embodiment.sim, embodiment.robot]  # the first '_' ends the sim
    assert resolve_domain(name) == resolve_domain(embodiment.domain) == embodiment.domain
    assert embodiment_domain(embodiment.to_json()) == embodiment.domain
    assert embodiment_domain({"sim": embodiment.sim, "robot": embodiment.robot}) == embodiment.domain


def test_no_two_embodiments_share_a_domain():
    domains = [e.domain for _, e in EMBODIMENTS]
    assert len(set(domains)) == len(domains)


def test_a_sim_name_with_an_underscore_is_refused_with_the_fix(tmp_path):
    spec = envs.spec("template/planar2/reach").embodiment
    # "a_b" + "c" and "a" + "b_c" would both be domain a_b_c: only the second can be registered.
    dataclasses.replace(spec, sim="a", robot="b_c")
    with pytest.raises(ValueError, match="sim 'a_b' must not contain '_'.*use 'a-b'"):
        dataclasses.replace(spec, sim="a_b", robot="c")
    assert farm(["new-embodiment", "my_lab", "arm", "--out", str(tmp_path)]) == 2
    assert not list(tmp_path.iterdir())


def test_a_checkpoint_written_before_serves_the_env_of_its_embodiment(untrained_template_checkpoint):
    # The session fixture writes its domain literally, as earlier versions named it.
    spec = envs.spec("template/planar2/reach")
    policy = Policy.load(untrained_template_checkpoint, "cpu")
    assert list(policy.embodiments) == ["template_planar2"] == [spec.embodiment.domain]
    assert policy.check_compatible(spec.embodiment.name, 6, 2) == spec.embodiment.domain
    obs = {"state": np.zeros((1, 6), np.float32)}
    assert policy.act(obs, spec.embodiment.name).shape == (1, 2)
