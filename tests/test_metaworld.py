"""Meta-World v3 family: registration, conformance, seeding, replay and the scripted experts.

Real simulators with tiny budgets: state-only checks for every task, camera checks at 32 px for a few
(all 50 under `-m slow`).
"""
import subprocess
import sys

import numpy as np
import pytest

import envs
from envs.metaworld import INSTRUCTIONS

pytest.importorskip("metaworld")

PREFIX = "metaworld/sawyer/"
ALL_IDS = [PREFIX + task for task in sorted(INSTRUCTIONS)]
CAMERA_CHECK_IDS = [PREFIX + t for t in ("pick-place-v3", "door-open-v3", "assembly-v3")]
EXPERT_IDS = [PREFIX + t for t in ("pick-place-v3", "door-open-v3", "drawer-open-v3", "button-press-topdown-v3",
                                   "window-close-v3", "reach-wall-v3")]


def test_every_metaworld_v3_task_is_registered_with_a_policy():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    from metaworld.policies import ENV_POLICY_MAP

    assert set(envs.match([PREFIX + "*"])) == {PREFIX + t for t in ALL_V3_ENVIRONMENTS} == set(ALL_IDS)
    assert len(ALL_IDS) == 50 and set(ENV_POLICY_MAP) == set(INSTRUCTIONS)
    specs = [envs.spec(i) for i in ALL_IDS]
    assert len({s.task.instruction for s in specs}) == 50, "instructions must tell the tasks apart"
    assert {s.embodiment.name for s in specs} == {"metaworld/sawyer"}
    assert all(s.task.max_episode_steps == 500 and s.embodiment.robot_model == "sawyer" for s in specs)
    assert specs[0].embodiment.action_space_kind == "ee_delta_pos+gripper"


def test_registration_works_without_metaworld_or_mujoco():
    code = (
        "import sys; sys.modules['metaworld'] = None; sys.modules['mujoco'] = None\n"
        "import envs.metaworld\n"
        "from envs.registry import _REGISTRY\n"
        "specs = [s for s in _REGISTRY.values() if s.sim == 'metaworld']\n"
        "assert len(specs) == 50 and all(s.requires == ('metaworld', 'mujoco') for s in specs)\n"
        "assert sys.modules['metaworld'] is None and sys.modules['mujoco'] is None\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_every_task_passes_the_state_only_check(env_id):
    env = envs.make(env_id, render_images=False)
    # Gymnasium's own checker runs with cameras below, and state-only in tests/test_gymnasium_registry.py.
    assert envs.check(env, steps=3, gymnasium_checker=False)[-1] == "close_releases_renderer"


@pytest.mark.parametrize("env_id", CAMERA_CHECK_IDS)
def test_tasks_pass_the_full_check_with_cameras(env_id):
    env = envs.make(env_id, image_size=32)
    assert env.cameras == ("corner", "gripperPOV")
    assert envs.check(env, steps=3)[0] == "gymnasium"


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_every_task_passes_the_full_check_with_cameras(env_id):
    envs.check(envs.make(env_id, image_size=32, cameras=["corner", "corner2", "gripperPOV"]), steps=3)


def _initial(env, seed):
    obs, _ = env.reset(seed=seed)
    return obs["state"], env.unwrapped.privileged_observation(), env.get_sim_state()


def test_same_seed_same_task_vector_and_different_seeds_differ():
    env = envs.make(PREFIX + "pick-place-v3", render_images=False)
    space = env._env._random_reset_space
    first = _initial(env, 11)
    env.step(np.ones(4, np.float32))
    _initial(env, 12)
    again = _initial(env, 11)  # after other episodes: the seed alone decides
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    fresh = envs.make(PREFIX + "pick-place-v3", render_images=False)
    np.testing.assert_array_equal(_initial(fresh, 11)[1], first[1])
    puck_goal = []
    for seed in range(5):
        _, privileged, _ = _initial(env, seed)
        rand_vec = env._env._last_rand_vec
        assert np.all(rand_vec >= space.low) and np.all(rand_vec <= space.high)
        puck_goal.append(np.concatenate([privileged[4:7], privileged[-3:]]))
    assert len({tuple(np.round(p, 6)) for p in puck_goal}) == 5, "each seed must place puck and goal anew"
    env.close()
    fresh.close()


def test_state_is_proprioception_and_expert_sees_the_goal():
    env = envs.make(PREFIX + "reach-v3", render_images=False)
    obs, info = env.reset(seed=3)
    privileged = env.unwrapped.privileged_observation()
    np.testing.assert_allclose(obs["state"], privileged[:4], rtol=1e-6)
    np.testing.assert_allclose(privileged[-3:], env._env._target_pos)  # goal observable, not zeros
    assert info["task"] == "reach the goal position" and info["success"] is False
    env.close()


def test_wrapper_steps_exactly_like_metaworld_itself():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = envs.make(PREFIX + "pick-place-v3", render_images=False)
    env.reset(seed=5)
    native = ALL_V3_ENVIRONMENTS["pick-place-v3"]()
    native._partially_observable, native._set_task_called = False, True
    del native.sawyer_observation_space
    native._freeze_rand_vec, native.seeded_rand_vec = False, True
    native.np_random = np.random.default_rng(5)
    native.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        obs, reward, _, _, info = env.step(action)
        n_obs, n_reward, _, _, n_info = native.step(action)
        np.testing.assert_array_equal(env.unwrapped.privileged_observation(), n_obs)
        assert reward == n_reward and info["success"] == bool(n_info["success"])
    env.close()
    native.close()


def test_reset_evaluation_leaves_reward_state_alone():
    env = envs.make(PREFIX + "bin-picking-v3", render_images=False)
    env.reset(seed=0)
    # bin-picking's reward fixes its margin at its first evaluation: that must be the first step's.
    assert env._env._target_to_obj_init is None
    env.close()


def test_farm_time_limit_replaces_metaworld_s():
    env = envs.make(PREFIX + "reach-v3", render_images=False, max_episode_steps=502)
    env.reset(seed=0)
    zero = np.zeros(4, np.float32)
    truncated = [env.step(zero)[3] for _ in range(502)]
    assert truncated[-1] and not any(truncated[:-1])
    assert envs.make(PREFIX + "reach-v3", render_images=False).max_episode_steps == 500
    env.close()


def test_replayed_sim_states_reproduce_observations_and_dynamics():
    from generators.experts.base import expert_for, rollout

    env_id = PREFIX + "pick-place-v3"
    env = envs.make(env_id, image_size=32, max_episode_steps=40)
    episode, _ = rollout(env, expert_for(env_id), seed=2)
    replay = envs.make(env_id, image_size=32)
    replay.reset(seed=99)  # another task vector: set_sim_state must bring back seed 2's
    for t in (0, 17, len(episode.actions) - 1):
        replay.set_sim_state(episode.sim_states[t])
        obs = replay.unwrapped._observe()
        np.testing.assert_array_equal(obs["state"], episode.states[t])
        for cam, frames in episode.images.items():
            np.testing.assert_array_equal(obs["images"][cam], frames[t], err_msg=f"{cam} at step {t}")
    replay.set_sim_state(episode.sim_states[10])
    for t in range(10, 20):  # stepping on from a restored state follows the recorded episode
        obs = replay.step(episode.actions[t])[0]
        np.testing.assert_allclose(obs["state"], episode.states[t + 1], atol=1e-6)
    with pytest.raises(ValueError, match=r"metaworld/sawyer/pick-place-v3: sim state has shape"):
        replay.set_sim_state(episode.sim_states[0][:-1])
    bad = episode.sim_states[0].copy()
    n = replay.unwrapped._mj_state_size
    bad[n + 3 : n + 5] = bad[n : n + 2]  # goal on the puck: pick-place redraws such placements
    with pytest.raises(ValueError, match="placement rules"):
        replay.set_sim_state(bad)
    env.close()
    replay.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_every_task_replays_its_frames(env_id):
    env = envs.make(env_id, image_size=32, cameras=["corner", "corner2", "gripperPOV"])
    other = envs.make(env_id, image_size=32, cameras=["corner", "corner2", "gripperPOV"])
    obs, _ = env.reset(seed=1)
    other.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(2):
        saved = env.get_sim_state()
        other.set_sim_state(saved)
        replayed = other.unwrapped._observe()
        np.testing.assert_array_equal(replayed["state"], obs["state"])
        for cam in obs["images"]:
            np.testing.assert_array_equal(replayed["images"][cam], obs["images"][cam], err_msg=cam)
        obs = env.step(rng.uniform(-1, 1, 4).astype(np.float32))[0]
    env.close()
    other.close()


@pytest.mark.parametrize("env_id", EXPERT_IDS)
def test_expert_succeeds(env_id):
    from generators.experts.base import expert_for, rollout

    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    for seed in (0, 1):
        _, result = rollout(env, expert, seed, record=False)
        assert result.success, f"{env_id} seed {seed}: {result.reason} after {result.steps} steps"
        assert result.steps < 500
    env.close()


# Seeds on which Meta-World's own policy fails: stick-pull's handle ends 12.1 cm from the goal,
# box-close's hand chases the lid it holds, soccer's hand comes down on the ball and knocks it away.
CORRECTED_SEEDS = {"stick-pull-v3": (52, 59), "box-close-v3": (7, 19), "soccer-v3": (0, 13)}


@pytest.mark.parametrize("task", sorted(CORRECTED_SEEDS))
def test_corrected_expert_succeeds_where_metaworld_s_policy_misses(task):
    from metaworld.policies import ENV_POLICY_MAP

    from generators.experts.base import expert_for, rollout

    env_id = PREFIX + task
    env = envs.make(env_id, render_images=False)
    corrected = expert_for(env_id)
    original = expert_for(env_id)
    original._policy = ENV_POLICY_MAP[task]()
    for seed in CORRECTED_SEEDS[task]:
        assert not rollout(env, original, seed, record=False)[1].success
        assert rollout(env, corrected, seed, record=False)[1].success
    env.close()


def test_expert_names_a_missing_policy():
    from generators.experts.metaworld import MetaWorldExpert

    with pytest.raises(KeyError, match="no scripted policy"):
        MetaWorldExpert(PREFIX + "juggle-v3")
