"""The PyBullet table-top family: contract, IK, success semantics, experts, and an arm added as data."""
import numpy as np
import pytest

import envs
from envs.registry import _REGISTRY

pytest.importorskip("pybullet")
pytest.importorskip("pinocchio")

import envs.pybullet as pbf  # noqa: E402
from generators.experts import expert_for, rollout  # noqa: E402

PYBULLET_IDS = [s.id for s in envs.all_specs() if s.sim == "pybullet"]
XARM7 = dict(
    name="xarm7",
    urdf="example-robot-data:example-robot-data/robots/xarm_description/urdf/xarm7.urdf",
    arm_joints=tuple(f"joint{i}" for i in range(1, 8)),
    home=(0.0, 0.2, 0.0, 1.1, 0.0, 0.9, 0.0),
    gripper_mount="link7",
)


@pytest.fixture
def clean_arms():
    registry, arms = dict(_REGISTRY), dict(pbf.ARMS)
    yield
    _REGISTRY.clear()
    _REGISTRY.update(registry)
    pbf.ARMS.clear()
    pbf.ARMS.update(arms)


def test_every_arm_registers_both_tasks():
    assert sorted(PYBULLET_IDS) == [f"pybullet/{a}/{t.name}" for a in sorted(pbf.ARMS) for t in pbf.TASKS]
    assert {"kuka", "panda", "ur5"} <= set(pbf.ARMS), "the shipped arms"
    spec = envs.spec("pybullet/ur5/place-cube")
    assert spec.embodiment.state_dim == 6 + 4 and spec.embodiment.cameras == ("front", "wrist")
    assert spec.action_space_kind == "ee_delta_pos_yaw+gripper"


@pytest.mark.parametrize("env_id", PYBULLET_IDS)
def test_env_passes_check(env_id):
    assert envs.check(envs.make(env_id, image_size=32))[-1] == "close_releases_renderer"


@pytest.mark.parametrize("arm", sorted(pbf.ARMS))
def test_expert_succeeds_on_two_seeds(arm):
    for task in pbf.TASKS:
        env_id = f"pybullet/{arm}/{task.name}"
        env = envs.make(env_id, render_images=False)
        results = [rollout(env, expert_for(env_id), seed, record=False)[1] for seed in (0, 1)]
        env.close()
        assert all(r.success for r in results), results


@pytest.mark.parametrize("arm", sorted(pbf.ARMS))
def test_ik_reaches_poses_across_the_workspace(arm):
    spec = pbf.ARMS[arm]
    kin = pbf.ArmKinematics(pbf.assembled_urdf(spec), spec.tcp_link, spec.arm_joints, np.asarray(spec.home))
    q = kin.ik(kin.home, np.array(pbf.HOME_TCP), pbf.down_rotation(0.0), iterations=200)
    for target, yaw in [((0.42, -0.15, 0.03), 0.5), ((0.62, 0.15, 0.15), -0.6)]:
        q = kin.ik(q, np.array(target), pbf.down_rotation(yaw), iterations=100)
        position, rotation = kin.fk(q)
        assert np.linalg.norm(position - target) < 1e-3
        assert abs(pbf.wrap_angle(pbf.tcp_yaw(rotation) - yaw)) < 1e-2 and rotation[2, 2] < -0.999


def test_place_succeeds_only_once_the_cube_is_released():
    env = envs.make("pybullet/panda/place-cube", render_images=False)
    env.reset(seed=5)
    base = env.unwrapped
    state = base.get_sim_state()
    state[0:3] = base.scene()["target"][:2].tolist() + [pbf.CUBE_HALF]  # the cube on the marker
    state[7:13] = 0.0
    fingers = [16 + base.movable_idx.index(i) for i in base.finger_idx]
    state[fingers] = pbf.CUBE_HALF  # closed on the cube
    base.set_sim_state(state)
    assert base._evaluate()["success"] is False
    state[fingers] = base.arm.gripper_open
    base.set_sim_state(state)
    assert base._evaluate()["success"] is True
    with pytest.raises(ValueError, match=r"pybullet/panda/place-cube: sim state needs"):
        base.set_sim_state(state[:-1])
    env.close()


def test_front_camera_is_upright():
    env = envs.make("pybullet/kuka/pick-cube", image_size=32, cameras=["front"])
    frame = env.reset(seed=0)[0]["images"]["front"].astype(float)
    env.close()
    brown = frame[:, :, 0] - frame[:, :, 2] > 30  # table pixels: red well above blue
    assert brown[:4].mean() < 0.05, "the top of the front view should be background, not table"
    assert brown[22:28].mean() > 0.9, "the table should fill the lower part of the front view"


def test_an_arm_added_as_data_gets_envs_and_an_expert(clean_arms):
    pbf.register_arm(pbf.ArmSpec(**XARM7))
    assert envs.check(envs.make("pybullet/xarm7/place-cube", image_size=32))
    env = envs.make("pybullet/xarm7/place-cube", render_images=False)
    results = [rollout(env, expert_for(env.unwrapped.env_spec.id), seed, record=False)[1] for seed in (0, 1)]
    env.close()
    assert all(r.success for r in results), results


def test_bad_arm_descriptions_are_rejected_with_the_fix(clean_arms):
    with pytest.raises(ValueError, match="one home angle per arm joint"):
        pbf.ArmSpec(**{**XARM7, "home": (0.0,) * 6})
    pbf.register_arm(pbf.ArmSpec(**{**XARM7, "name": "typo", "arm_joints": XARM7["arm_joints"][:6] + ("jiont7",)}))
    with pytest.raises(ValueError, match=r"no joint\(s\) \['jiont7'\]"):
        envs.make("pybullet/typo/pick-cube")
    pbf.register_arm(pbf.ArmSpec(**{**XARM7, "name": "nofile", "urdf": "pybullet_data:no/such.urdf"}))
    with pytest.raises(FileNotFoundError, match="nofile.*no/such.urdf"):
        envs.make("pybullet/nofile/pick-cube")
    with pytest.raises(ValueError, match="already registered"):
        pbf.register_arm(pbf.ArmSpec(**{**XARM7, "name": "kuka"}))
