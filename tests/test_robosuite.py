"""robosuite family: conformance over the registry, per-arm facts checked against robosuite, experts."""
import numpy as np
import pytest

import envs
from envs.robosuite import ARMS, REST_QUAT, TASKS
from generators.experts import expert_for, has_expert, rollout

pytest.importorskip("robosuite")

ALL_IDS = [s.id for s in envs.all_specs() if s.sim == "robosuite"]  # every arm, shipped or added
ARM_NAMES = sorted({s.robot for s in envs.all_specs() if s.sim == "robosuite"})
# One env per arm and one per task, each arm on the next task in turn, in the default run.
DEFAULT_IDS = [f"robosuite/{arm}/{TASKS[i % len(TASKS)].name}" for i, arm in enumerate(ARM_NAMES)]
SLOW_IDS = [i for i in ALL_IDS if i not in DEFAULT_IDS]
EXPERT_TASKS = ("Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "Door")
TARGET_TASKS = ("Lift", "Stack", "PickPlaceCan")  # >= 80% per arm; Door's rates are in the docs table


def test_every_arm_task_pair_is_registered():
    ids = {s.id for s in envs.all_specs() if s.sim == "robosuite"}
    assert ids == {f"robosuite/{arm}/{task.name}" for arm in ARMS for task in TASKS}
    assert set(ARM_NAMES) == set(ARMS)
    assert all(has_expert(f"robosuite/{arm}/{t}") for arm in ARMS for t in EXPERT_TASKS)


def _check_env(env_id):
    env = envs.make(env_id, image_size=32)
    arm = env_id.split("/")[1]
    # The static spec hard-codes each gripper's joint count; robosuite is the authority.
    joints = len(env.unwrapped._gripper_qpos)
    assert joints == ARMS[arm][1], f"{arm}: robosuite's gripper has {joints} joints, spec {ARMS[arm][1]}"
    assert env.unwrapped.robot.name == ARMS[arm][0]
    assert env.unwrapped.rs.control_freq == env.unwrapped.embodiment.control_hz
    assert envs.check(env, steps=2)[-1] == "close_releases_renderer"


@pytest.mark.parametrize("env_id", DEFAULT_IDS)
def test_env_passes_check(env_id):
    _check_env(env_id)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", SLOW_IDS)
def test_env_passes_check_slow(env_id):
    _check_env(env_id)


def test_state_only_has_no_renderer_and_seeds_without_global_rng():
    env = envs.make("robosuite/panda/Lift", render_images=False)
    assert env.unwrapped.rs.has_offscreen_renderer is False and not env.unwrapped.renderer_open

    def initial(seed):
        obs, _ = env.reset(seed=seed)
        return obs["state"], env.unwrapped.get_sim_state()

    np.random.seed(123)
    first = initial(11)
    after_reset = np.random.rand()
    np.random.seed(123)
    assert after_reset == np.random.rand(), "reset drew from numpy's global RNG"
    np.random.rand(1000)  # a disturbed global RNG must not change what a seed means
    again, other = initial(11), initial(12)
    assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    quat = first[0][3:7]
    assert abs(np.linalg.norm(quat) - 1) < 1e-5 and np.dot(quat, REST_QUAT) > 0.9, f"eef quat {quat}"
    assert not np.allclose(first[1], other[1]), "different seeds placed the cube identically"
    env.close()


def test_sim_state_replays_actions_exactly():
    env = envs.make("robosuite/sawyer/Door", render_images=False)  # Door also moves a model body at reset
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (6, 7)).astype(np.float32)
    actions[:, 6] = 1.0  # closing the gripper exercises its accumulated command
    for a in actions[:3]:
        env.step(a)
    saved = env.unwrapped.get_sim_state()
    expected = [env.step(a)[0]["state"] for a in actions[3:]]
    env.reset(seed=99)
    env.unwrapped.set_sim_state(saved)
    replayed = [env.step(a)[0]["state"] for a in actions[3:]]
    np.testing.assert_allclose(np.stack(replayed), np.stack(expected), atol=1e-6)
    with pytest.raises(ValueError, match="robosuite/sawyer/Door: sim state has shape"):
        env.unwrapped.set_sim_state(saved[:-1])
    env.close()


def test_agentview_is_upright():
    env = envs.make("robosuite/panda/Lift", image_size=32, cameras=["agentview"])
    frame = env.reset(seed=0)[0]["images"]["agentview"].astype(float)
    env.close()
    # Upright, the bright table fills the bottom of the frame and the robot the top.
    assert frame[-8:].mean() > frame[:8].mean() + 20


@pytest.mark.parametrize("env_id", ["robosuite/panda/Lift", "robosuite/ur5e/Lift"])
def test_lift_expert_succeeds(env_id):
    env = envs.make(env_id, render_images=False)
    for seed in (0, 1):
        episode, result = rollout(env, expert_for(env_id), seed)
        assert result.success, f"{env_id} seed {seed}: {result.reason} after {result.steps} steps"
        assert episode.states.shape == (result.steps, env.unwrapped.embodiment.state_dim)
        assert np.abs(episode.actions).max() <= 1.0
    env.close()


def test_experts_find_the_pads_by_role_where_the_gripper_model_misnames_them():
    from generators.experts.robosuite.arm import ArmGeometry

    env = envs.make("robosuite/xarm7/Lift", render_images=False)
    env.reset(seed=0)
    model, gripper = env.unwrapped.rs.sim.model, env.unwrapped.gripper
    # robosuite 1.5.2's xArm7 gripper lists pad geoms its XML does not have.
    assert not set(gripper.important_geoms["left_fingerpad"]) & set(model.geom_names)
    pads = [[model.geom_id2name(g) for g in side] for side in ArmGeometry(env.unwrapped)._pads]
    prefix = gripper.naming_prefix
    assert pads == [[f"{prefix}{side}_finger_pad_{i}" for i in (1, 2)] for side in ("left", "right")]
    _, result = rollout(env, expert_for("robosuite/xarm7/Lift"), 0, record=False)
    env.close()
    assert result.success, f"xarm7 Lift seed 0: {result.reason} after {result.steps} steps"


# kinova3 seed 0 held the nut 6 cm beyond the peg, tilted 24 degrees, and jammed it on the peg's edge,
# at the edge of the arm's reach; the nut turned to put its handle nearer the base and lowered only
# while centred fits.
def _nut_assembly_seed_0(robot):
    """Run `robot`'s NutAssemblySquare expert on seed 0: (expert, result, nut position, peg top centre)."""
    return _nut_assembly_seed(0, robot)


def _nut_assembly_seed(seed, robot):
    """Run `robot`'s NutAssemblySquare expert on `seed`: (expert, result, nut position, peg top centre)."""
    env_id = f"robosuite/{robot}/NutAssemblySquare"
    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    _, result = rollout(env, expert, seed, record=False)
    rs = env.unwrapped.rs
    nut, peg = (rs.sim.data.body_xpos[i].copy() for i in (rs.obj_body_id["SquareNut"], rs.peg1_body_id))
    # The episode ends the step robosuite counts the fit, the nut maybe still sliding down the peg:
    # below the peg's top, the peg is through its hole.
    peg[2] += rs.sim.model.geom_size[rs.sim.model.body_geomadr[rs.peg1_body_id]][2]
    env.close()
    return expert, result, nut, peg


@pytest.mark.parametrize("robot", ["panda", "kinova3"])
def test_nut_assembly_expert_fits_the_nut_on_the_peg(robot):
    _, result, nut, peg = _nut_assembly_seed_0(robot)
    assert result.success, f"seed 0: {result.reason} after {result.steps} steps"
    assert np.abs(nut[:2] - peg[:2]).max() < 0.01 and nut[2] < peg[2], f"nut at {nut}, peg at {peg}"


# jaco seed 0 failed on the handle: its two finger pads, 4.6 cm apart beside the thumb, are wider
# than the handle's free length, so the thumb landed on the frame's corner and pushed the nut away.
# Half opened, it grips the frame's far bar with the thumb in the nut's hole and fits the nut.
def test_nut_assembly_expert_grips_jacos_nut_by_its_frame():
    expert, result, nut, peg = _nut_assembly_seed_0("jaco")
    assert expert.grips_frame() and [p.name for p in expert.phases[:2]] == ["preshape", "approach"]
    assert result.success, f"seed 0: {result.reason} after {result.steps} steps"
    assert np.abs(nut[:2] - peg[:2]).max() < 0.01 and nut[2] < peg[2], f"nut at {nut}, peg at {peg}"


# jaco seed 4 failed gripping the far bar: the nut (yaw -164 degrees) could only be turned to -90 within
# a quarter turn, which put the far bar and the hand 3.3 cm beyond the peg's centre from the base; the
# stretched arm tilted the hand 18 degrees and jammed the nut on the peg's top. Gripping the side bar
# that the same turn brings nearest the base, it fits the nut.
def test_nut_assembly_expert_grips_a_side_bar_where_the_far_bar_ends_beyond_the_peg():
    expert, result, nut, peg = _nut_assembly_seed(4, "jaco")
    grip = expert._grip_local
    assert grip[0] == expert.side_grip_along and abs(grip[1]) == -expert.frame_bar_x, grip
    assert result.success, f"seed 4: {result.reason} after {result.steps} steps"
    assert np.abs(nut[:2] - peg[:2]).max() < 0.01 and nut[2] < peg[2], f"nut at {nut}, peg at {peg}"


# iiwa seed 8 failed with the grasp height cleared for the fingertips as they hang open: Robotiq 140's
# tips swing 7 mm further down while closing, pressed on the table and the fingers stalled 10 cm
# apart, then closed in the air during the lift. Cleared for their closed depth, they pinch the handle.
def test_nut_assembly_expert_clears_the_table_for_closed_fingertips():
    expert, result, nut, peg = _nut_assembly_seed(8, "iiwa")
    # Open, they hang 3.6 cm below the pads.
    assert expert.closed_tip_depth > 0.04, f"closed fingertip depth {expert.closed_tip_depth}"
    assert result.success, f"seed 8: {result.reason} after {result.steps} steps"
    assert np.abs(nut[:2] - peg[:2]).max() < 0.01 and nut[2] < peg[2], f"nut at {nut}, peg at {peg}"


# iiwa seed 5 failed with the integral push reset as the nut went down: held over the peg by it, the
# hand sagged 1.5 cm toward the base while lowering and set the nut, tilted 11 degrees, on the peg's
# top. Keeping the push that held it over the peg, it lowers the nut onto the peg.
def test_nut_assembly_expert_lowers_the_nut_keeping_its_integral_push():
    expert, result, nut, peg = _nut_assembly_seed(5, "iiwa")
    assert next(p for p in expert.phases if p.name == "lower").keep_integral
    assert result.success, f"seed 5: {result.reason} after {result.steps} steps"
    assert np.abs(nut[:2] - peg[:2]).max() < 0.01 and nut[2] < peg[2], f"nut at {nut}, peg at {peg}"


# ur5e seed 6 failed with the hand upright: its forearm landed on the door panel's top edge and the
# pads stopped 5 cm above the lever; leaned away from the door, the hand pinches the lever and
# opens the door. Also checked from the same reset: the fingers close in the sense the hand already
# has (IIWA's half turn ended 13 degrees short at its last joint's limit) and the hand's top leans
# away from the door.
def test_door_expert_leans_clear_of_the_door_and_opens_it():
    env_id = "robosuite/ur5e/Door"
    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    env.reset(seed=6)
    expert.reset(env, 6)
    rs = env.unwrapped.rs
    latch = rs.sim.model.joint_name2id(rs.door.joints[1])
    away = rs.sim.data.site_xpos[rs.door_handle_site_id] - rs.sim.data.xanchor[latch]
    hand_up = -expert.grasp_rot[:, 2]  # every arm's eef z axis points out of the hand, down at rest
    closing = expert.grasp_rot @ expert.arm.closing_axis
    assert np.dot(closing, expert.arm.closing_direction()) > 0
    assert 0.1 < np.dot(hand_up[:2], away[:2] / np.linalg.norm(away[:2])) < 0.4, f"hand up {hand_up}"
    _, result = rollout(env, expert, 6, record=False)
    env.close()
    assert result.success, f"seed 6: {result.reason} after {result.steps} steps"


# panda seed 19 failed leaned 0.2 rad like the other arms: Panda's palm reaches 10 cm either side of
# its pads, past the panel's face 8 cm off the lever, so it pressed on the panel, the hand twisted 62
# degrees before the grasp and the fingers closed beside the lever. Leaned as far as its measured
# palm needs to clear the panel by 1 cm (0.52 rad), it pinches the lever and opens the door.
def test_door_expert_leans_a_wide_hand_clear_of_the_panel():
    env_id = "robosuite/panda/Door"
    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    _, result = rollout(env, expert, 19, record=False)
    env.close()
    assert 0.4 < expert.lean_angle < 0.6, f"lean {expert.lean_angle}"
    assert result.success, f"seed 19: {result.reason} after {result.steps} steps"


# sawyer seed 13 failed with the pads aimed at the handle's live position: a fingertip landed on the
# lever while descending and pushed it down, the hand chased it, and the fingers closed beside the
# lever turned 1.3 rad. Aimed at the lever turned back to at most 0.3 rad, the lever springs back
# before the fingers close on it, and the door opens.
def test_door_expert_grasps_the_lever_near_its_rest():
    env_id = "robosuite/sawyer/Door"
    env = envs.make(env_id, render_images=False)
    expert = expert_for(env_id)
    obs, info = env.reset(seed=13)
    expert.reset(env, 13)
    turn_at_grasp, success, done = None, False, False
    while not done:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, env))
        if turn_at_grasp is None and expert.phase == "turn":
            turn_at_grasp = abs(expert.handle_turn())
        success, done = success or bool(info["success"]), terminated or truncated
    env.close()
    assert turn_at_grasp is not None and turn_at_grasp < 0.4, f"lever at {turn_at_grasp} rad when grasped"
    assert success, "seed 13: the door did not open"


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id", [f"robosuite/{arm}/{task}" for task in TARGET_TASKS for arm in ARM_NAMES]
)
def test_expert_succeeds_slow(env_id):
    env = envs.make(env_id, render_images=False)
    wins = sum(rollout(env, expert_for(env_id), seed, record=False)[1].success for seed in range(3))
    env.close()
    assert wins >= 2, f"{env_id}: expert succeeded in {wins}/3"
