"""PyBullet table-top pick-and-place, written by the project: a table, a cube, a target marker.

Tasks `pick-cube` (grasp and lift the cube) and `place-cube` (put it on the target), for every arm in
`ARMS`: ids `pybullet/<arm>/<task>`. An arm is data (`ArmSpec`: URDF, joints, gripper, home pose);
`register_arm(ArmSpec(...))` adds a new one without new code (docs/envs/pybullet.md).

The action is an end-effector delta (position + yaw) and a gripper command; the env turns it into joint
targets with damped-least-squares IK computed by pinocchio on the same URDF that PyBullet simulates
(`ArmKinematics`, shared by every arm and by the scripted expert).
"""
from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from string import Template
from types import SimpleNamespace

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

ASSETS = Path(__file__).resolve().parent / "assets" / "pybullet"
GRIPPER_FRAGMENT = ASSETS / "parallel_gripper.urdf.xml"
ADDED_GRIPPER_JOINTS = ("farm_finger_left_joint", "farm_finger_right_joint")

CUBE_HALF = 0.02  # the cube is 4 cm wide: it fits every gripper here (8 cm stroke)
TABLE_TOP = 0.0  # robots stand on the table top, the world's z = 0
WORKSPACE_LOW, WORKSPACE_HIGH = (0.42, -0.15), (0.62, 0.15)  # cube and target xy, metres from the base
TARGET_MIN_DISTANCE = 0.1
HOME_TCP = (0.5, 0.0, 0.25)  # every arm starts with its fingers pointing down above the workspace
PHYSICS_HZ = 240.0
CONTROL_HZ = 20.0
MAX_DELTA_POS, MAX_DELTA_YAW = 0.03, 0.2  # per control step: metres, radians
PER_STEP_CALLS = ("stepSimulation", "getJointStates", "getBasePositionAndOrientation",
                  "setJointMotorControlArray", "getCameraImage", "computeViewMatrix")
TCP_LOW, TCP_HIGH = np.array((0.15, -0.5, TABLE_TOP + 0.005)), np.array((0.85, 0.5, 0.6))  # IK targets
LIFT_HEIGHT = 0.06  # pick-cube succeeds once the held cube's bottom is this far above the table
PLACE_TOLERANCE = 0.03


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


TASKS = (
    TaskSpec("pick-cube", "pick up the red cube", max_episode_steps=100, options={"goal": "lift"}),
    TaskSpec("place-cube", "put the red cube on the green target", max_episode_steps=160, options={"goal": "place"}),
)

ARMS: dict[str, ArmSpec] = {}


# ---- the URDF both simulators load ------------------------------------------------------------
def urdf_source(arm: ArmSpec) -> Path:
    """The arm's original URDF file, or FileNotFoundError saying which package provides it."""
    scheme, _, rest = arm.urdf.partition(":")
    if scheme == "pybullet_data" and rest:
        import pybullet_data

        path = Path(pybullet_data.getDataPath()) / rest
    elif scheme == "example-robot-data" and rest:
        path = _robot_data_share() / rest
    else:
        path = Path(arm.urdf)
    if not path.is_file():
        raise FileNotFoundError(f"arm {arm.name!r}: URDF {arm.urdf!r} not found at {path}; check the path "
                                "(example-robot-data URDFs need `pip install example-robot-data`)")
    return path


def _robot_data_share() -> Path:
    try:
        return Path(metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share"))
    except metadata.PackageNotFoundError:
        raise FileNotFoundError("example-robot-data is not installed (pip install example-robot-data)") from None


def assembled_urdf(arm: ArmSpec) -> Path:
    """The arm's URDF with absolute mesh paths (and the added gripper), cached by content.

    PyBullet and pinocchio load this one file, so the IK model is exactly the simulated robot.
    """
    source = urdf_source(arm)
    text = _absolute_mesh_paths(source.read_text(), source.parent)
    if arm.gripper_mount:
        gripper = Template(GRIPPER_FRAGMENT.read_text()).substitute(
            parent=arm.gripper_mount,
            xyz=" ".join(map(str, arm.mount_xyz)),
            rpy=" ".join(map(str, arm.mount_rpy)),
        )
        end = text.rindex("</robot>")
        text = text[:end] + gripper + "\n" + text[end:]
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "hpt_farm_pybullet"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{arm.name}-{digest}.urdf"
    if not path.exists():
        # Several workers may assemble the same arm at once: write aside, then rename atomically.
        tmp = folder / f".{path.name}.{os.getpid()}"
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


def _absolute_mesh_paths(text: str, urdf_dir: Path) -> str:
    share = None

    def resolve(match: re.Match) -> str:
        nonlocal share
        name = match.group(2)
        if name.startswith("package://"):
            rest = name[len("package://"):]
            if (urdf_dir / rest).exists():  # pybullet_data style: package-relative to the URDF
                return f'{match.group(1)}"{urdf_dir / rest}"'
            share = share or _robot_data_share()
            return f'{match.group(1)}"{share / rest}"'
        if not os.path.isabs(name):
            return f'{match.group(1)}"{urdf_dir / name}"'
        return match.group(0)

    return re.sub(r'(filename=)"([^"]+)"', resolve, text)


# ---- kinematics (pinocchio) -------------------------------------------------------------------
class ArmKinematics:
    """Forward kinematics and damped-least-squares IK of the TCP, from the arm's URDF (pinocchio)."""

    def __init__(self, urdf: Path, tcp_link: str, arm_joints: tuple[str, ...], home: np.ndarray):
        import eigenpy
        import pinocchio as pin

        self._pin, self._eigenpy = pin, eigenpy
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        if not self.model.existFrame(tcp_link):
            raise ValueError(f"URDF {urdf.name} has no link {tcp_link!r} (tcp_link)")
        self.tcp = self.model.getFrameId(tcp_link)
        self.q_index, self.v_index = [], []
        for name in arm_joints:
            if not self.model.existJointName(name):
                raise ValueError(f"URDF {urdf.name} has no joint {name!r} (arm_joints)")
            joint = self.model.joints[self.model.getJointId(name)]
            if joint.nq != 1:
                raise ValueError(f"joint {name!r} has {joint.nq} configuration values; only 1-DoF arm joints work")
            self.q_index.append(joint.idx_q)
            self.v_index.append(joint.idx_v)
        self.lower = self.model.lowerPositionLimit[self.q_index]
        self.upper = self.model.upperPositionLimit[self.q_index]
        self.home = np.asarray(home, np.float64)
        self._q = pin.neutral(self.model)
        self._eye6 = np.eye(6)
        self.redundant = len(self.q_index) > 6

    def _full(self, q_arm: np.ndarray) -> np.ndarray:
        self._q[self.q_index] = q_arm
        return self._q

    def fk(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation matrix in the robot base frame."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, self._full(q_arm))
        pose = self.data.oMf[self.tcp]
        return pose.translation.copy(), pose.rotation.copy()

    def ik(self, q_arm, position, rotation, iterations: int = 1, damping: float = 0.05, null_gain: float = 0.05):
        """Joint angles that move the TCP toward (`position`, `rotation`), from `q_arm`.

        Damped least squares keeps steps bounded near singularities; a small null-space pull toward
        the home pose keeps redundant arms from drifting along their redundancy. One iteration per
        control step is enough there: the next step starts again from the measured pose.
        """
        pin, eigenpy = self._pin, self._eigenpy
        q = np.array(q_arm, np.float64)
        damping_eye = (damping**2) * self._eye6
        error = np.empty(6)
        for _ in range(iterations):
            jac = pin.computeFrameJacobian(self.model, self.data, self._full(q), self.tcp, pin.LOCAL_WORLD_ALIGNED)
            pose = self.data.oMf[self.tcp]  # placement updated by computeFrameJacobian
            error[:3] = position - pose.translation
            error[3:] = pin.log3(rotation @ pose.rotation.T)
            J = jac[:, self.v_index]
            # dq = z + J^T (J J^T + d^2 I)^-1 (e - J z): the DLS step plus the pull z toward home,
            # projected onto the null space. One 6x6 solve, by Eigen (numpy's LAPACK call costs more
            # than the whole IK at this size).
            if self.redundant:
                pull = null_gain * (self.home - q)
                q = q + pull + J.T @ eigenpy.LDLT(J @ J.T + damping_eye).solve(error - J @ pull)
            else:
                q = q + J.T @ eigenpy.LDLT(J @ J.T + damping_eye).solve(error)
            q = np.minimum(np.maximum(q, self.lower), self.upper)
        return q


def down_rotation(yaw: float) -> np.ndarray:
    """TCP orientation pointing down at the table (z axis to -z), turned by `yaw` about the vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def tcp_yaw(rotation: np.ndarray) -> float:
    """Yaw of the TCP's x axis about the vertical (the inverse of `down_rotation`)."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))  # np.linalg.norm costs several times more on 3-vectors


def wrap_angle(angle):
    """Angle(s) in [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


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


# ---- the environment ----------------------------------------------------------------------------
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


def register_arm(arm: ArmSpec) -> ArmSpec:
    """Add an arm: registers `pybullet/<arm>/pick-cube` and `pybullet/<arm>/place-cube`."""
    existing = ARMS.get(arm.name)
    if existing is not None and existing != arm:
        raise ValueError(f"arm {arm.name!r} is already registered with a different description; pick a new name")
    ARMS[arm.name] = arm
    register(arm.embodiment(), TASKS, requires=("pybullet", "pinocchio"),
             install_hint="pip install pybullet pin")(PyBulletTableTopEnv)
    return arm


# ---- the arms -------------------------------------------------------------------------------------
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
