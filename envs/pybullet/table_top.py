"""The table-top scene in PyBullet DIRECT mode: a table, a 4 cm cube, a target marker, one arm."""
from __future__ import annotations

import contextlib
import math
import os
import sys
from types import SimpleNamespace

import numpy as np

from envs.base import FarmEnv
from envs.pybullet.arm_spec import ARMS, CONTROL_HZ
from envs.pybullet.kinematics import ArmKinematics, down_rotation, tcp_yaw
from envs.pybullet.urdf import assembled_urdf
from envs.spec import TaskSpec

CUBE_HALF = 0.02  # the cube is 4 cm wide: it fits every gripper here (8 cm stroke)
TABLE_TOP = 0.0  # robots stand on the table top, the world's z = 0
WORKSPACE_LOW, WORKSPACE_HIGH = (0.42, -0.15), (0.62, 0.15)  # cube and target xy, metres from the base
TARGET_MIN_DISTANCE = 0.1
HOME_TCP = (0.5, 0.0, 0.25)  # every arm starts with its fingers pointing down above the workspace
PHYSICS_HZ = 240.0
PER_STEP_CALLS = ("stepSimulation", "getJointStates", "getBasePositionAndOrientation",
                  "setJointMotorControlArray", "getCameraImage", "computeViewMatrix")
TCP_LOW, TCP_HIGH = np.array((0.15, -0.5, TABLE_TOP + 0.005)), np.array((0.85, 0.5, 0.6))  # IK targets
LIFT_HEIGHT = 0.06  # pick-cube succeeds once the held cube's bottom is this far above the table
PLACE_TOLERANCE = 0.03

TASKS = (
    TaskSpec("pick-cube", "pick up the red cube", max_episode_steps=100, options={"goal": "lift"}),
    TaskSpec("place-cube", "put the red cube on the green target", max_episode_steps=160, options={"goal": "place"}),
)


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))  # np.linalg.norm costs several times more on 3-vectors


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level prints on stdout (PyBullet's build banner), which would corrupt JSON output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def connect_direct():
    """The pybullet module and a new DIRECT-mode BulletClient of its own."""
    with quiet_stdout():
        import pybullet
        from pybullet_utils.bullet_client import BulletClient

        return pybullet, BulletClient(connection_mode=pybullet.DIRECT)


class PyBulletTableTopEnv(FarmEnv):
    """A table, a 4 cm cube and a target marker in PyBullet DIRECT mode, one BulletClient per env."""

    def _setup(self) -> None:
        self.arm = ARMS[self.embodiment.robot]
        self.goal = self.env_spec.task.options["goal"]
        urdf = assembled_urdf(self.arm)
        self._pb, self.client = connect_direct()
        # BulletClient builds a new partial on every attribute access (~10 us, as much as the IK):
        # bind the calls made every step once.
        self._calls = SimpleNamespace(**{name: getattr(self.client, name) for name in PER_STEP_CALLS})
        self.client.setGravity(0, 0, -9.81)
        self.client.setTimeStep(1.0 / PHYSICS_HZ)
        self._substeps = int(round(PHYSICS_HZ / CONTROL_HZ))
        self.robot = self.client.loadURDF(str(urdf), useFixedBase=True)
        self._index_joints()
        self.kinematics = ArmKinematics(urdf, self.arm.tcp_link, self.arm.arm_joints, np.asarray(self.arm.home))
        self.home_q = self._solve_home()
        self._build_scene()
        self._front_view = (self.client.computeViewMatrix((1.35, 0.0, 0.75), (0.35, 0.0, 0.12), (0, 0, 1)),
                            self.client.computeProjectionMatrixFOV(50, 1.0, 0.05, 3.0))
        self._wrist_projection = self.client.computeProjectionMatrixFOV(75, 1.0, 0.01, 2.0)
        self._cache: dict | None = None
        self._target_pos: np.ndarray | None = None

    def _index_joints(self) -> None:
        c, joints, links = self.client, {}, {}
        for i in range(c.getNumJoints(self.robot)):
            info = c.getJointInfo(self.robot, i)
            joints[info[1].decode()] = (i, info[2])
            links[info[12].decode()] = i
        missing = [j for j in self.arm.arm_joints + self.arm.gripper_joints if j not in joints]
        if missing:
            raise ValueError(f"arm {self.arm.name!r}: URDF has no joint(s) {missing}; known: {sorted(joints)}")
        if self.arm.tcp_link not in links:
            raise ValueError(f"arm {self.arm.name!r}: URDF has no link {self.arm.tcp_link!r} (tcp_link)")
        self.arm_idx = [joints[j][0] for j in self.arm.arm_joints]
        self.finger_idx = [joints[j][0] for j in self.arm.gripper_joints]
        self.movable_idx = sorted(i for i, kind in joints.values() if kind != self._pb.JOINT_FIXED)
        self.tcp_idx = links[self.arm.tcp_link]
        self._read_idx = self.arm_idx + self.finger_idx
        self._arm_forces = [self.arm.arm_force] * len(self.arm_idx)
        self._finger_forces = [self.arm.gripper_force] * len(self.finger_idx)
        for i in self.finger_idx:
            self.client.changeDynamics(self.robot, i, lateralFriction=1.5)

    def _solve_home(self) -> np.ndarray:
        target = np.asarray(HOME_TCP)
        q = self.kinematics.ik(self.kinematics.home, target, down_rotation(0.0), iterations=200, damping=0.02)
        reached = self.kinematics.fk(q)[0]
        if np.linalg.norm(reached - target) > 0.01:
            raise ValueError(f"arm {self.arm.name!r}: IK from home {self.arm.home} cannot bring the TCP to "
                             f"{HOME_TCP} (got {np.round(reached, 3)}); pick a home seed closer to that pose")
        self.kinematics.home = q  # the null-space pull keeps the arm near this pose
        return q

    def _build_scene(self) -> None:
        c, pb = self.client, self._pb
        table_half = (0.45, 0.5, 0.02)
        table_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=table_half)
        table_vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=table_half, rgbaColor=(0.72, 0.6, 0.45, 1))
        self.table = c.createMultiBody(0, table_col, table_vis, basePosition=(0.35, 0, TABLE_TOP - table_half[2]))
        marker = c.createVisualShape(pb.GEOM_CYLINDER, radius=0.03, length=0.002, rgbaColor=(0.1, 0.75, 0.2, 1))
        self.target = c.createMultiBody(0, -1, marker, basePosition=(0.5, 0.1, TABLE_TOP + 0.001))
        self._cube_shapes = (
            c.createCollisionShape(pb.GEOM_BOX, halfExtents=(CUBE_HALF,) * 3),
            c.createVisualShape(pb.GEOM_BOX, halfExtents=(CUBE_HALF,) * 3, rgbaColor=(0.85, 0.1, 0.1, 1)),
        )
        self.cube = None
        self._spawn_cube((0.5, 0.0, TABLE_TOP + CUBE_HALF), (0, 0, 0, 1))

    def _spawn_cube(self, position, orientation) -> None:
        """A fresh cube body: PyBullet keeps contact caches per body, and teleporting an old cube would
        let the previous episode's contacts change this one's first steps (same seed, same episode)."""
        c, pb = self.client, self._pb
        if self.cube is not None:
            c.removeBody(self.cube)
        self.cube = c.createMultiBody(0.05, *self._cube_shapes, basePosition=position, baseOrientation=orientation)
        c.changeDynamics(self.cube, -1, lateralFriction=1.0, spinningFriction=0.001,
                         activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING)

    def _home_robot(self) -> None:
        for i, q in zip(self.arm_idx, self.home_q):
            self.client.resetJointState(self.robot, i, q, 0.0)
        for i in self.finger_idx:
            self.client.resetJointState(self.robot, i, self.arm.gripper_open, 0.0)

    # ---- FarmEnv hooks ---------------------------------------------------------------------------
    def _reset_sim(self, seed, options) -> None:
        c = self.client
        rng = np.random.default_rng(seed)
        cube_xy = rng.uniform(WORKSPACE_LOW, WORKSPACE_HIGH)
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        target_xy = cube_xy
        while np.linalg.norm(target_xy - cube_xy) < TARGET_MIN_DISTANCE:
            target_xy = rng.uniform(WORKSPACE_LOW, WORKSPACE_HIGH)
        self._home_robot()
        self._spawn_cube((*cube_xy, TABLE_TOP + CUBE_HALF), c.getQuaternionFromEuler((0, 0, yaw)))
        # pick-cube has no target: its marker waits under the table, out of every camera's view.
        target_z = TABLE_TOP + 0.001 if self.goal == "place" else TABLE_TOP - 0.5
        c.resetBasePositionAndOrientation(self.target, (*target_xy, target_z), (0, 0, 0, 1))
        self._cache = self._target_pos = None

    def _apply_action(self, action) -> float:
        c, pb, arm = self._calls, self._pb, self.arm
        now = self._read()
        position = np.minimum(np.maximum(now["tcp"] + action[:3], TCP_LOW), TCP_HIGH)
        rotation = down_rotation(tcp_yaw(now["tcp_rot"]) + float(action[3]))
        q_target = self.kinematics.ik(now["q_arm"], position, rotation)
        closing = (float(action[4]) + 1.0) / 2.0
        finger = arm.gripper_open + (arm.gripper_closed - arm.gripper_open) * closing
        c.setJointMotorControlArray(self.robot, self.arm_idx, pb.POSITION_CONTROL, targetPositions=q_target,
                                    forces=self._arm_forces)
        c.setJointMotorControlArray(self.robot, self.finger_idx, pb.POSITION_CONTROL,
                                    targetPositions=[finger] * len(self.finger_idx), forces=self._finger_forces)
        for _ in range(self._substeps):
            c.stepSimulation()
        self._cache = None
        now = self._read()
        reward = -_norm(now["tcp"] - now["cube"])
        if self.goal == "place":
            reward -= _norm(now["cube"][:2] - now["target"][:2])
        return reward

    def _read(self) -> dict:
        """Everything the hooks need from the simulator, read once per step."""
        if self._cache is None:
            c = self._calls
            n = len(self.arm_idx)
            states = c.getJointStates(self.robot, self._read_idx)
            q_arm = np.array([s[0] for s in states[:n]])
            tcp, tcp_rot = self.kinematics.fk(q_arm)
            cube, cube_quat = c.getBasePositionAndOrientation(self.cube)
            if self._target_pos is None:  # the marker only moves at reset and set_sim_state
                self._target_pos = np.asarray(c.getBasePositionAndOrientation(self.target)[0])
            self._cache = {
                "q_arm": q_arm,
                "opening": sum(abs(s[0] - self.arm.gripper_closed) for s in states[n:]),
                "tcp": tcp,
                "tcp_rot": tcp_rot,
                "cube": np.asarray(cube),
                "cube_quat": np.asarray(cube_quat),
                "target": self._target_pos,
            }
        return self._cache

    def scene(self) -> dict:
        """Privileged object poses for scripted experts: cube position and yaw, target position."""
        now = self._read()
        x, y, z, w = now["cube_quat"]
        yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        return {"cube": now["cube"].copy(), "cube_yaw": yaw, "target": now["target"].copy()}

    def _get_state(self) -> np.ndarray:
        now = self._read()
        return np.concatenate([now["q_arm"], now["tcp"], [now["opening"]]])

    def _evaluate(self) -> dict:
        now = self._read()
        cube_height = float(now["cube"][2] - CUBE_HALF - TABLE_TOP)
        tcp_to_cube = float(np.linalg.norm(now["tcp"] - now["cube"]))
        to_target = float(np.linalg.norm(now["cube"][:2] - now["target"][:2]))
        if self.goal == "lift":
            success = cube_height > LIFT_HEIGHT and tcp_to_cube < 0.03  # held up, not knocked in the air
        else:
            released = now["opening"] > 2 * CUBE_HALF + 0.006
            success = to_target < PLACE_TOLERANCE and cube_height < 0.005 and released
        return {"success": bool(success), "cube_height": cube_height, "tcp_to_cube": tcp_to_cube,
                "cube_to_target": to_target}

    # ---- cameras ---------------------------------------------------------------------------------
    def _render_camera(self, camera: str) -> np.ndarray:
        c, size = self._calls, self.image_size
        if camera == "front":
            view, projection = self._front_view
        else:
            now = self._read()
            rot = now["tcp_rot"]
            # Mounted beside the palm, looking along the approach axis at the fingertips and below.
            eye = now["tcp"] - 0.11 * rot[:, 2] + 0.07 * rot[:, 0]
            view = c.computeViewMatrix(eye, now["tcp"] + 0.12 * rot[:, 2], rot[:, 0])
            projection = self._wrist_projection
        _, _, rgba, _, _ = c.getCameraImage(size, size, view, projection, renderer=self._pb.ER_TINY_RENDERER,
                                            flags=self._pb.ER_NO_SEGMENTATION_MASK)
        return np.ascontiguousarray(np.reshape(rgba, (size, size, 4))[:, :, :3], dtype=np.uint8)

    # ---- simulator state -------------------------------------------------------------------------
    def get_sim_state(self) -> np.ndarray:
        """[cube pos, quat, linear and angular velocity, target pos, joint positions, joint velocities]."""
        c = self.client
        pos, quat = c.getBasePositionAndOrientation(self.cube)
        lin, ang = c.getBaseVelocity(self.cube)
        target = c.getBasePositionAndOrientation(self.target)[0]
        states = c.getJointStates(self.robot, self.movable_idx)
        return np.concatenate([pos, quat, lin, ang, target, [s[0] for s in states], [s[1] for s in states]])

    def set_sim_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        n = len(self.movable_idx)
        if state.shape != (16 + 2 * n,):
            raise ValueError(f"{self.env_spec.id}: sim state needs {16 + 2 * n} values, got {state.shape}")
        c = self.client
        self._spawn_cube(state[0:3], state[3:7])
        c.resetBaseVelocity(self.cube, state[7:10], state[10:13])
        c.resetBasePositionAndOrientation(self.target, state[13:16], (0, 0, 0, 1))
        for k, i in enumerate(self.movable_idx):
            c.resetJointState(self.robot, i, state[16 + k], state[16 + n + k])
        self._cache = self._target_pos = None

    @property
    def renderer_open(self) -> bool:
        return self.client is not None

    def _teardown(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None
