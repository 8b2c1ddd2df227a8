"""What a PyBullet arm is, as data (`ArmSpec`), and the table of registered arms (`ARMS`)."""
from __future__ import annotations

from dataclasses import dataclass

from envs.spec import EmbodimentSpec

ADDED_GRIPPER_JOINTS = ("farm_finger_left_joint", "farm_finger_right_joint")
CONTROL_HZ = 20.0
MAX_DELTA_POS, MAX_DELTA_YAW = 0.03, 0.2  # per control step: metres, radians


@dataclass(frozen=True)
class ArmSpec:
    """One arm, described by data: a new arm is a new entry, not new code.

    `urdf` is `pybullet_data:<path>`, `example-robot-data:<path under share/>` or a file path. Arms
    without a gripper get the project's parallel gripper mounted on `gripper_mount` (their flange).
    """

    name: str
    urdf: str
    arm_joints: tuple[str, ...]
    home: tuple[float, ...]  # joint seed of the home pose; IK then puts the TCP at HOME_TCP
    tcp_link: str = "farm_tcp"  # tool centre point between the fingertips; its z axis is the approach
    gripper_joints: tuple[str, ...] = ADDED_GRIPPER_JOINTS
    gripper_open: float = 0.04  # per finger joint
    gripper_closed: float = 0.0
    gripper_mount: str | None = None  # flange link for the added gripper; None: the URDF has a gripper
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    arm_force: float = 300.0  # N or N.m per arm joint motor
    gripper_force: float = 40.0
    description: str = ""

    def __post_init__(self) -> None:
        if len(self.home) != len(self.arm_joints):
            raise ValueError(
                f"arm {self.name!r}: home has {len(self.home)} values, arm_joints has {len(self.arm_joints)}; "
                "give one home angle per arm joint"
            )
        if not self.gripper_joints:
            raise ValueError(f"arm {self.name!r}: gripper_joints is empty; leave the default to add a gripper")

    def embodiment(self) -> EmbodimentSpec:
        """The farm's static description of this arm (state, action, cameras)."""
        return EmbodimentSpec(
            sim="pybullet",
            robot=self.name,
            state_names=tuple(f"{j}_pos" for j in self.arm_joints) + ("ee_x", "ee_y", "ee_z", "gripper_opening"),
            action_names=("ee_dx", "ee_dy", "ee_dz", "ee_dyaw", "gripper"),
            action_space_kind="ee_delta_pos_yaw+gripper",
            action_low=(-MAX_DELTA_POS,) * 3 + (-MAX_DELTA_YAW, -1.0),
            action_high=(MAX_DELTA_POS,) * 3 + (MAX_DELTA_YAW, 1.0),
            cameras=("front", "wrist"),
            control_hz=CONTROL_HZ,
            robot_model=self.name,
            description=self.description or f"{self.name} arm in PyBullet, pinocchio IK",
        )


ARMS: dict[str, ArmSpec] = {}
