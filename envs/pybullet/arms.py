"""The arms the project ships, and `register_arm`, which turns an `ArmSpec` into registered envs."""
from __future__ import annotations

from envs.pybullet.arm_spec import ARMS, ArmSpec
from envs.pybullet.table_top import TASKS, PyBulletTableTopEnv
from envs.registry import register


def register_arm(arm: ArmSpec) -> ArmSpec:
    """Add an arm: registers `pybullet/<arm>/pick-cube` and `pybullet/<arm>/place-cube`."""
    existing = ARMS.get(arm.name)
    if existing is not None and existing != arm:
        raise ValueError(f"arm {arm.name!r} is already registered with a different description; pick a new name")
    ARMS[arm.name] = arm
    register(arm.embodiment(), TASKS, requires=("pybullet", "pinocchio"),
             install_hint="pip install pybullet pin")(PyBulletTableTopEnv)
    return arm


KUKA = register_arm(ArmSpec(
    name="kuka",
    urdf="pybullet_data:kuka_iiwa/model.urdf",
    arm_joints=tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8)),
    home=(0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0),
    gripper_mount="lbr_iiwa_link_7",
    mount_xyz=(0.0, 0.0, 0.045),
    mount_rpy=(0.0, 0.0, 3.141592653589793),  # fingers across the table at the home pose
    description="KUKA LBR iiwa 7 (pybullet_data) with the project's parallel gripper",
))
PANDA = register_arm(ArmSpec(
    name="panda",
    urdf="pybullet_data:franka_panda/panda.urdf",
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    home=(0.0, -0.2, 0.0, -2.3, 0.0, 2.1, 0.785),
    tcp_link="panda_grasptarget",
    gripper_joints=("panda_finger_joint1", "panda_finger_joint2"),
    arm_force=200.0,
    description="Franka Emika Panda with its own hand (pybullet_data)",
))
UR5 = register_arm(ArmSpec(
    name="ur5",
    urdf="example-robot-data:example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
    arm_joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
                "wrist_3_joint"),
    home=(0.0, -1.9, 1.9, -1.57, -1.57, 0.0),
    gripper_mount="tool0",
    description="Universal Robots UR5 (example-robot-data) with the project's parallel gripper",
))
