"""PyBullet table-top pick-and-place, written by the project: a table, a cube, a target marker.

Tasks `pick-cube` (grasp and lift the cube) and `place-cube` (put it on the target), for every arm in
`ARMS`: ids `pybullet/<arm>/<task>`. An arm is data (`ArmSpec`: URDF, joints, gripper, home pose);
`register_arm(ArmSpec(...))` adds a new one without new code (docs/envs/pybullet.md).

The action is an end-effector delta (position + yaw) and a gripper command; the env turns it into joint
targets with damped-least-squares IK computed by pinocchio on the same URDF that PyBullet simulates
(`ArmKinematics`, shared by every arm and by the scripted expert).

Modules: `arm_spec` (ArmSpec, ARMS), `urdf` (the assembled URDF), `kinematics` (FK/IK), `table_top`
(the env), `arms` (the shipped arms and `register_arm`).
"""
from envs.pybullet.arm_spec import ARMS, CONTROL_HZ, MAX_DELTA_POS, MAX_DELTA_YAW, ArmSpec
from envs.pybullet.arms import KUKA, PANDA, UR5, register_arm
from envs.pybullet.kinematics import ArmKinematics, down_rotation, tcp_yaw, wrap_angle
from envs.pybullet.table_top import (
    CUBE_HALF,
    HOME_TCP,
    PHYSICS_HZ,
    TASKS,
    PyBulletTableTopEnv,
    connect_direct,
    quiet_stdout,
)
from envs.pybullet.urdf import assembled_urdf, urdf_source

__all__ = [
    "ARMS",
    "ArmKinematics",
    "ArmSpec",
    "CONTROL_HZ",
    "CUBE_HALF",
    "HOME_TCP",
    "KUKA",
    "MAX_DELTA_POS",
    "MAX_DELTA_YAW",
    "PANDA",
    "PHYSICS_HZ",
    "PyBulletTableTopEnv",
    "TASKS",
    "UR5",
    "assembled_urdf",
    "connect_direct",
    "down_rotation",
    "quiet_stdout",
    "register_arm",
    "tcp_yaw",
    "urdf_source",
    "wrap_angle",
]
