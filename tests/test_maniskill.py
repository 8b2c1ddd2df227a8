"""ManiSkill3 family: real SAPIEN/PhysX on CPU (lavapipe), 32 px cameras, the mplib experts."""
import numpy as np
import pytest

import envs
from envs.spec import EnvSpec

pytest.importorskip("mani_skill")

MANISKILL_IDS = [s.id for s in envs.all_specs() if s.sim == "maniskill"]


def test_family_covers_panda_tasks_and_a_second_robot():
    panda = {i.rsplit("/", 1)[-1] for i in MANISKILL_IDS if i.startswith("maniskill/panda/")}
    assert {"PickCube-v1", "StackCube-v1", "PushCube-v1"} <= panda
    assert "maniskill/fetch/PickCube-v1" in MANISKILL_IDS


def _assert_spec_matches_simulator(env) -> None:
    """The statically declared names and bounds are those of the live ManiSkill robot."""
    ms, emb = env.maniskill_env, env.embodiment
    joints = [j.get_name() for j in ms.agent.robot.get_active_joints()]
    assert emb.state_names[: len(joints)] == tuple(f"{j}_pos" for j in joints)
    assert emb.state_dim == 2 * len(joints) + 7
    assert ms.control_mode == "pd_joint_pos"
    low, high = ms.single_action_space.low, ms.single_action_space.high
    bounded = np.isfinite(low)  # Fetch's continuous roll joints are unbounded in ManiSkill
    assert low.shape == env.action_space.shape
    assert np.allclose(env.action_space.low[bounded], low[bounded], atol=1e-4)
    assert np.allclose(env.action_space.high[bounded], high[bounded], atol=1e-4)
    assert sorted(env.cameras) == sorted(ms._sensors), "cameras must be the env's sensors"


# Rendering on lavapipe is most of the cost: by default one env renders its cameras; the others'
# cameras (Fetch's three included) in the slow run. Every env passes the state-only check by default.
RENDERED = ["maniskill/panda/PickCube-v1"]


@pytest.mark.parametrize("env_id", MANISKILL_IDS)
def test_env_passes_check_state_only(env_id):
    env = envs.make(env_id, render_images=False)
    _assert_spec_matches_simulator(env)
    assert env.maniskill_env.obs_mode == "state"  # no sensor rendering in state-only mode
    # Gymnasium's checker costs several more ManiSkill resets; the camera test and
    # tests/test_gymnasium_registry.py (state-only too) run it.
    assert envs.check(env, steps=3, gymnasium_checker=False)[-1] == "close_releases_renderer"
    with pytest.raises(RuntimeError, match="closed"):
        env.maniskill_env


@pytest.mark.parametrize("env_id", [
    i if i in RENDERED else pytest.param(i, marks=pytest.mark.slow) for i in MANISKILL_IDS
])
def test_env_passes_check_with_cameras(env_id):
    env = envs.make(env_id, image_size=32)
    assert envs.check(env, steps=3)[-1] == "close_releases_renderer"


def test_state_only_expert_succeeds_deterministically():
    from generators.experts import expert_for, rollout

    env = envs.make("maniskill/panda/PickCube-v1", render_images=False)
    expert = expert_for("maniskill/panda/PickCube-v1")
    first, result = rollout(env, expert, seed=0)
    again, _ = rollout(env, expert, seed=0)
    _, other = rollout(env, expert, seed=1, record=False)
    assert result.success and other.success, (result, other, expert.failed_phase)
    assert first.images == {} and result.steps < env.max_episode_steps
    np.testing.assert_array_equal(first.actions, again.actions)  # same seed, same demonstration
    np.testing.assert_array_equal(first.sim_states, again.sim_states)
    # The recorded simulator state replays: restoring step k and re-applying the action gives step k+1.
    k = result.steps // 2
    env.set_sim_state(first.sim_states[k])
    obs, *_ = env.step(first.actions[k])
    assert np.allclose(obs["state"], first.states[k + 1], atol=1e-4)
    env.close()


def test_fetch_expert_picks_the_cube_with_torso_and_head_held():
    from generators.experts import expert_for, rollout
    from generators.experts.maniskill import DRIVE_STEPS

    env = envs.make("maniskill/fetch/PickCube-v1", render_images=False)
    expert = expert_for("maniskill/fetch/PickCube-v1")
    demo, result = rollout(env, expert, seed=1)
    assert result.success and result.steps < env.max_episode_steps, (result, expert.failed_phase)
    again, _ = rollout(env, expert, seed=1)
    np.testing.assert_array_equal(demo.actions, again.actions)  # same seed, same demonstration
    actions = demo.actions
    assert actions.shape == (result.steps, 13) and np.all(np.abs(actions) <= np.asarray(env.action_space.high) + 1e-6)
    assert np.all(actions[:, 12] == 0) and np.all(actions[DRIVE_STEPS:, 11] == 0)  # base: roll ahead, then stand
    names = env.embodiment.state_names
    for joint in ("torso_lift_joint", "head_pan_joint", "head_tilt_joint"):
        # Held by a stiffness-1e3 PD drive: the moving arm makes the torso sag ~7 mm, then it recovers.
        track = demo.states[:, names.index(f"{joint}_pos")]
        assert np.ptp(track) < 1e-2 and abs(track[-1] - track[0]) < 5e-3, (joint, track.min(), track.max())
    # The planning model (arm from the torso up, built from ManiSkill's URDF) is the simulated arm.
    arm, ms = expert._arm, env.unwrapped.maniskill_env
    arm.planner.pinocchio_model.compute_forward_kinematics(arm.planner_qpos())
    planned = arm.planner.pinocchio_model.get_link_pose(arm.planner.link_name_2_idx["gripper_link"])
    simulated = ms.agent.torso_lift_link.pose.sp.inv() * ms.agent.tcp.pose.sp
    np.testing.assert_allclose(planned[:3], simulated.p, atol=1e-4)
    assert abs(abs(np.dot(planned[3:], simulated.q)) - 1) < 1e-6
    env.close()


def test_expert_rejects_envs_it_cannot_drive():
    import envs._template.template  # noqa: F401
    from generators.experts import expert_for, has_expert
    from generators.experts.maniskill import MotionPlanningExpert

    assert has_expert("maniskill/panda/StackCube-v1") and has_expert("maniskill/fetch/PickCube-v1")
    assert not has_expert("maniskill/fetch/StackCube-v1")
    with pytest.raises(KeyError, match="no ManiSkill motion-planning script"):
        MotionPlanningExpert("maniskill/panda/OpenCabinetDrawer-v1")
    planar = envs.make("template/planar2/reach", render_images=False)
    with pytest.raises(ValueError, match=r"envs.make\('maniskill/panda/PickCube-v1'\)"):
        expert_for("maniskill/panda/PickCube-v1").reset(planar, seed=0)
    planar.close()


def test_unknown_render_backend_is_rejected_before_the_simulator_starts():
    with pytest.raises(ValueError, match="render_backend"):
        envs.make("maniskill/panda/PickCube-v1", render_backend="vulkan-please")


def test_specs_are_listed_without_starting_sapien():
    spec = envs.spec("maniskill/panda/PickCube-v1")
    assert isinstance(spec, EnvSpec) and spec.embodiment.action_space_kind == "joint_pos+gripper"
    assert spec.embodiment.cameras == ("base_camera", "hand_camera")


def test_state_only_demo_replays_into_camera_frames():
    """Generate state-only, render later: recorded simulator states re-render in a camera env."""
    from generators.experts import expert_for, rollout

    state_env = envs.make("maniskill/panda/PickCube-v1", render_images=False)
    demo, result = rollout(state_env, expert_for("maniskill/panda/PickCube-v1"), seed=3)
    state_env.close()
    assert result.success
    env = envs.make("maniskill/panda/PickCube-v1", image_size=32)
    first = env.reset(seed=3)[0]["images"]["base_camera"]
    env.set_sim_state(demo.sim_states[0])
    np.testing.assert_array_equal(env.render(), first)  # same scene, same frame
    last = len(demo.sim_states) - 1
    env.set_sim_state(demo.sim_states[last])
    assert np.allclose(env._get_state(), demo.states[last], atol=1e-5)
    assert np.abs(env.render().astype(int) - first).mean() > 1.0, "the arm and cube moved: frames must differ"
    env.close()
