"""Gymnasium-Robotics family: Fetch and Adroit envs on the real simulator, Fetch experts."""
import numpy as np
import pytest

import envs
from generators.experts import expert_for, has_expert, rollout

pytest.importorskip("gymnasium_robotics")

FAMILY = [s.id for s in envs.all_specs() if s.sim == "gymnasium"]


def test_family_registers_fetch_and_adroit_tasks():
    assert set(FAMILY) >= {f"gymnasium/fetch/{t}" for t in ("reach", "push", "pick-and-place", "slide")}
    assert set(FAMILY) >= {f"gymnasium/adroit/{t}" for t in ("door", "hammer", "pen", "relocate")}
    assert envs.spec("gymnasium/adroit/door").embodiment.robot_model == "adroit"
    assert "gymnasium/pusht/push-t" in FAMILY
    assert envs.spec("gymnasium/fetch/push").embodiment.action_space_kind == "ee_delta_pos+gripper"


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # Push-T acts in pixels, by design
@pytest.mark.parametrize("env_id", FAMILY)
def test_env_passes_check(env_id):
    assert envs.check(envs.make(env_id, image_size=32), steps=3)[-1] == "close_releases_renderer"


@pytest.mark.parametrize("env_id", ["gymnasium/fetch/pick-and-place", "gymnasium/adroit/hammer",
                                    "gymnasium/pusht/push-t"])
def test_restored_state_steps_exactly_like_the_original(env_id):
    env = envs.make(env_id, render_images=False)
    base = env.unwrapped
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    actions = rng.uniform(env.action_space.low, env.action_space.high, (8,) + env.action_space.shape)
    actions = actions.astype(np.float32)
    for a in actions[:4]:
        env.step(a)
    saved = base.get_sim_state()
    original = [env.step(a)[0]["state"] for a in actions[4:]]
    env.reset(seed=12)
    base.set_sim_state(saved)
    replayed = [env.step(a)[0]["state"] for a in actions[4:]]
    np.testing.assert_array_equal(np.stack(original), np.stack(replayed))
    env.close()


def test_seed_fixes_object_and_goal():
    env = envs.make("gymnasium/fetch/push", render_images=False)
    base = env.unwrapped

    def scene(seed):
        env.reset(seed=seed)
        return np.concatenate([base.object_position(), base.goal_position()])

    np.testing.assert_array_equal(scene(5), scene(5))
    assert not np.allclose(scene(5), scene(6))
    env.close()


def test_adroit_joints_a_task_lacks_are_zero_and_ignored():
    env = envs.make("gymnasium/adroit/pen", render_images=False)  # pen's hand has no arm
    names = env.unwrapped.embodiment.state_names
    arm = [names.index(f"{j}_pos") for j in ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")]
    action = np.zeros(env.action_space.shape, np.float32)
    env.reset(seed=0)
    a = env.step(action)[0]["state"]
    action[:6] = 1.0  # the arm's six targets
    env.reset(seed=0)
    b = env.step(action)[0]["state"]
    assert np.all(a[arm] == 0.0)
    np.testing.assert_array_equal(a, b)
    env.close()


def test_adroit_action_drives_the_named_joint():
    env = envs.make("gymnasium/adroit/door", render_images=False)
    names = env.unwrapped.embodiment.action_names
    slot = names.index("ARTz_target")
    state_slot = env.unwrapped.embodiment.state_names.index("ARTz_pos")
    action = np.zeros(env.action_space.shape, np.float32)
    env.reset(seed=0)
    for _ in range(5):
        low = env.step(action)[0]["state"][state_slot]
    action[slot] = 1.0
    env.reset(seed=0)
    for _ in range(5):
        high = env.step(action)[0]["state"][state_slot]
    assert high > low + 0.01
    env.close()


def test_fetch_frames_do_not_show_the_mocap_target():
    env = envs.make("gymnasium/fetch/push", image_size=32)
    model = env.unwrapped.model
    marker = np.isin(model.geom_bodyid, np.flatnonzero(model.body_mocapid >= 0))
    assert marker.any() and np.all(model.geom_rgba[marker, 3] == 0.0)
    env.close()


def test_bad_reward_type_names_the_env_and_the_choices():
    with pytest.raises(ValueError, match=r"gymnasium/fetch/reach: reward_type must be 'sparse', 'dense'"):
        envs.make("gymnasium/fetch/reach", reward_type="dens")


def test_reward_type_selects_the_native_reward():
    zero = np.zeros(4, np.float32)
    dense = envs.make("gymnasium/fetch/reach", render_images=False, reward_type="dense")
    dense.reset(seed=0)
    _, reward, _, _, info = dense.step(zero)
    assert reward == pytest.approx(-info["goal_distance"], abs=1e-6)
    sparse = envs.make("gymnasium/fetch/reach", render_images=False)
    sparse.reset(seed=0)
    assert sparse.step(zero)[1] in (-1.0, 0.0)
    dense.close()
    sparse.close()


def test_adroit_has_no_expert():
    assert not any(has_expert(f"gymnasium/adroit/{t}") for t in ("door", "hammer", "pen", "relocate"))


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_pusht_expert_pushes_the_t_onto_the_target():
    env = envs.make("gymnasium/pusht/push-t", render_images=False)
    expert = expert_for("gymnasium/pusht/push-t")
    _, result = rollout(env, expert, 6, record=False)  # the T starts turned and away from the target
    assert result.success, f"push-t expert: {result.reason} after {result.steps} steps"
    assert env.unwrapped._evaluate()["coverage"] > 0.95
    env.close()


@pytest.mark.parametrize("task", ["reach", "push", "pick-and-place"])
def test_fetch_expert_succeeds(task):
    env_id = f"gymnasium/fetch/{task}"
    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    for seed in (0, 1):
        _, result = rollout(env, expert, seed, record=False)
        assert result.success, f"{env_id} expert failed on seed {seed} after {result.steps} steps"
    env.close()


def test_fetch_slide_expert_succeeds_on_most_seeds():
    # Nine strikes in ten land (docs/expert-success/tuning-range/gymnasium.json); seeds 0-7 all did when measured.
    env = envs.make("gymnasium/fetch/slide", render_images=False)
    expert = expert_for("gymnasium/fetch/slide")
    wins = sum(rollout(env, expert, seed, record=False)[1].success for seed in range(8))
    assert wins >= 7, f"slide expert succeeded on {wins}/8 seeds"
    env.close()


def test_fetch_slide_far_goal_is_reached_by_a_shove_then_a_curved_strike():
    # Seed 0: the goal lies 0.76 m away at 27 degrees, beyond one strike; a strike aimed at it
    # curved 5 cm wide and stopped 10 cm short (expert version 2).
    env = envs.make("gymnasium/fetch/slide", render_images=False)
    expert = expert_for("gymnasium/fetch/slide")
    _, result = rollout(env, expert, 0, record=False)
    assert result.success, f"slide expert: {result.reason} after {result.steps} steps"
    assert expert._waypoint is not None  # it parked the puck nearer before the strike
    env.close()


def test_slide_model_predicts_the_curve_of_a_launched_puck():
    # The diamond friction model against the simulator: a puck launched with the velocity the model
    # gives for a target 0.4 m away, 25 degrees off x, passes over it; one launched straight at the
    # target at the same speed curves away toward the diagonal.
    from generators.experts.gymnasium_robotics import slide_launch_velocity

    env = envs.make("gymnasium/fetch/slide", render_images=False)
    target = 0.4 * np.array([np.cos(np.radians(25.0)), np.sin(np.radians(25.0))])
    modelled = slide_launch_velocity(target, 0.94)
    straight = float(np.linalg.norm(modelled)) * target / 0.4
    misses = [_closest_approach(env, velocity, target) for velocity in (modelled, straight)]
    assert misses[0] < 0.03 and misses[1] > 0.05, misses  # 0.05: the success radius
    env.close()


def _closest_approach(env, velocity, target) -> float:
    """Launch the puck (gripper lifted away) with `velocity` and return how close it passes to `target`."""
    import mujoco

    env.reset(seed=0)
    for _ in range(4):  # lift the gripper out of the puck's way
        env.step(np.array([-1.0, 0.0, 1.0, 0.0], np.float32))
    model, data = env.unwrapped.sim_env.model, env.unwrapped.sim_env.data
    joint = model.joint("object0:joint").id
    qpos, qvel = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
    data.qpos[qpos:qpos + 7] = [1.0, 0.75, 0.42, 1.0, 0.0, 0.0, 0.0]
    data.qvel[qvel:qvel + 6] = 0.0
    mujoco.mj_step(model, data, nstep=50)  # settle on the table
    start = data.qpos[qpos:qpos + 2].copy()
    data.qvel[qvel:qvel + 2] = velocity
    closest = np.inf
    for _ in range(60):  # 2.4 s, one control step at a time
        mujoco.mj_step(model, data, nstep=20)
        closest = min(closest, float(np.linalg.norm(data.qpos[qpos:qpos + 2] - start - target)))
    return closest


def test_recorded_fetch_episode_has_images_and_replayable_states():
    env = envs.make("gymnasium/fetch/reach", image_size=32)
    episode, result = rollout(env, expert_for("gymnasium/fetch/reach"), 3)
    assert result.success and episode.images["front"].shape == (result.steps, 32, 32, 3)
    base = env.unwrapped
    base.set_sim_state(episode.sim_states[-1])
    np.testing.assert_allclose(base._get_state(), episode.states[-1], atol=1e-6)
    np.testing.assert_array_equal(base._render_camera("front"), episode.images["front"][-1])
    env.close()
