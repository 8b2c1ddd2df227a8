"""UFactory xArm7 with its own gripper in robosuite 1.5: an arm added in one file (docs/envs/robosuite.md)."""
from envs.robosuite import register_arm

register_arm("xarm7", "XArm7", gripper_joints=6)
