"""Every family without a test file of its own (tests/test_<sim>*.py): each of its envs passes envs.check
with and without images, and its scripted expert, if it has one, succeeds on two seeds.

This is the test `farm new-embodiment` points to: a new family is covered here from the first run.
"""
from pathlib import Path

import pytest

import envs
from generators.experts import expert_for, has_expert, rollout

TESTS = Path(__file__).resolve().parent


def _has_own_tests(sim: str) -> bool:
    return any(TESTS.glob(f"test_{sim}*.py"))


IDS = [s.id for s in envs.all_specs() if not _has_own_tests(s.sim) and s.available]


@pytest.mark.parametrize("env_id", IDS)
def test_env_passes_check_with_and_without_images(env_id):
    assert envs.check(envs.make(env_id, image_size=16), steps=3)[-1] == "close_releases_renderer"
    assert envs.check(envs.make(env_id, render_images=False), steps=3)[-1] == "close_releases_renderer"


@pytest.mark.parametrize("env_id", [i for i in IDS if has_expert(i)])
def test_expert_succeeds_on_two_seeds(env_id):
    env = envs.make(env_id, render_images=False)
    try:
        results = [rollout(env, expert_for(env_id), seed, record=False)[1] for seed in (0, 1)]
    finally:
        env.close()
    assert all(r.success for r in results), results


def test_every_shipped_family_is_covered_somewhere():
    uncovered = {s.sim for s in envs.registry.shipped_specs()} - {s.sim for s in envs.all_specs()
                                                                   if _has_own_tests(s.sim)}
    assert uncovered <= {envs.spec(i).sim for i in IDS}, uncovered
