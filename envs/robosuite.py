"""robosuite 1.5 arms (Panda, Sawyer, UR5e, IIWA, Kinova3, Jaco) on its single-arm manipulation tasks.

Ids: `robosuite/<arm lower-case>/<Task>`, e.g. `robosuite/panda/Lift`. Control is robosuite's
OSC_POSE in delta mode at 20 Hz: 3 position deltas (x 0.05 m), 3 axis-angle deltas (x 0.5 rad),
both in the robot base frame, and one gripper command (-1 open, +1 close). The state is the
end-effector site pose and the gripper joint positions; object poses stay privileged (experts read
them from the simulator). robosuite is imported only inside the env class.

An arm is one entry of `ARMS`; `register_arm` adds one from another file (docs/envs/robosuite.md,
"Add an arm"; `envs/robosuite_xarm7.py` is one).
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

# arm id -> (robosuite robot name, gripper joint count of its default gripper); `register_arm` adds more
ARMS: dict[str, tuple[str, int]] = {
    "panda": ("Panda", 2),  # PandaGripper
    "sawyer": ("Sawyer", 2),  # RethinkGripper
    "ur5e": ("UR5e", 6),  # Robotiq85Gripper
    "iiwa": ("IIWA", 6),  # Robotiq140Gripper
    "kinova3": ("Kinova3", 6),  # Robotiq85Gripper
    "jaco": ("Jaco", 6),  # JacoThreeFingerGripper
}

TASKS = (
    TaskSpec("Lift", "lift the red cube off the table", 200),
    TaskSpec("Stack", "stack the red cube on top of the green cube", 300),
    TaskSpec("PickPlaceCan", "pick up the can and put it in its bin", 400),
    TaskSpec("NutAssemblySquare", "fit the square nut onto the square peg", 400),
    TaskSpec("Door", "turn the handle and open the door", 300),
)

ACTION_NAMES = ("d_x", "d_y", "d_z", "d_rot_x", "d_rot_y", "d_rot_z", "gripper")
CAMERAS = ("agentview", "robot0_eye_in_hand")
CONTROL_HZ = 20.0
# (x, y, z, w) of the eef site at rest of the arms above; xArm7's is a quarter turn about the vertical off it.
REST_QUAT = np.array([0.5**0.5, 0.5**0.5, 0.0, 0.0])
INSTALL_HINT = "pip install robosuite==1.5.2"
BUILD_SEED = 0  # fixes object sizes at construction, so every instance builds the same model
# Collision geoms that touch their own parent link at rest in robosuite 1.5.2's models. Sawyer's
# link-0 sphere rubs the arm base cylinder, and the friction jams the base joint j0, so the arm
# cannot turn at its base and sideways moves cost centimetres of error. The geom sits 0.3 m up the
# pedestal where no task object reaches, so its collisions are switched off.
SELF_CONTACT_GEOMS = {"sawyer": ("robot0_link0_collision",)}


def arm_spec(arm: str) -> EmbodimentSpec:
    """The embodiment of one robosuite arm with its default gripper."""
    robot, gripper_joints = ARMS[arm]
    state = (
        "eef_pos_x", "eef_pos_y", "eef_pos_z",
        "eef_quat_x", "eef_quat_y", "eef_quat_z", "eef_quat_w",
    ) + tuple(f"gripper_qpos_{i}" for i in range(gripper_joints))
    return EmbodimentSpec(
        sim="robosuite",
        robot=arm,
        state_names=state,
        action_names=ACTION_NAMES,
        action_space_kind="ee_delta_pose+gripper",
        action_low=(-1.0,) * 7,
        action_high=(1.0,) * 7,
        cameras=CAMERAS,
        control_hz=CONTROL_HZ,
        robot_model=arm,  # the physical robot, named as other families name it ("panda", "sawyer")
        description=f"robosuite 1.5 {robot} with its default gripper, OSC_POSE delta control",
    )


def controller_config(robot: str) -> dict[str, Any]:
    """robosuite's BASIC composite controller with OSC_POSE on the one (right) arm only."""
    from robosuite import load_composite_controller_config

    config = load_composite_controller_config(controller="BASIC", robot=robot)
    # BASIC also configures left arm/torso/head/base/legs; single arms warn about each, so keep the arm.
    config["body_parts"] = {"right": config["body_parts"]["right"]}
    return config


def _quiet_robosuite() -> None:
    from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER

    ROBOSUITE_DEFAULT_LOGGER.setLevel(logging.ERROR)
    for handler in ROBOSUITE_DEFAULT_LOGGER.handlers:
        handler.setLevel(logging.ERROR)


class RobosuiteEnv(FarmEnv):
    """One robosuite task with one arm, behind the farm's observation/action contract."""

    def _setup(self) -> None:
        import robosuite

        _quiet_robosuite()
        robot = ARMS[self.embodiment.robot][0]  # robosuite's robot class name
        self.rs = robosuite.make(
            self.env_spec.task.name,
            robots=robot,
            controller_configs=controller_config(robot),
            has_renderer=False,
            has_offscreen_renderer=self.render_images,
            use_camera_obs=False,  # frames come from _render_camera, only for the cameras asked for
            control_freq=int(CONTROL_HZ),
            horizon=10**9,
            ignore_done=True,  # the farm owns the time limit
            hard_reset=False,  # reload-free reset: one model per instance, renderer stays valid
            seed=BUILD_SEED,
        )
        self.robot = self.rs.robots[0]
        self.gripper = self.robot.gripper["right"]
        self._eef_site = self.robot.eef_site_id["right"]
        self._gripper_qpos = np.asarray(self.robot._ref_gripper_joint_pos_indexes["right"])
        self._placed_bodies = placed_bodies(self.rs)
        self._release_self_contacts()
        self._gripper_command_dim = len(np.atleast_1d(self.gripper.format_action(np.zeros(self.gripper.dof))))
        if self.render_images:
            self._configure_renderer()

    def _release_self_contacts(self) -> None:
        model = self.rs.sim.model
        for name in SELF_CONTACT_GEOMS.get(self.embodiment.robot, ()):
            geom = model.geom_name2id(name)
            model.geom_contype[geom] = model.geom_conaffinity[geom] = 0

    def _configure_renderer(self) -> None:
        import mujoco

        context = self.rs.sim._render_context_offscreen
        context.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(bool(self.config["shadows"]))

    # ---- reset / step --------------------------------------------------------------------------
    def _reset_sim(self, seed: int, options: dict[str, Any] | None) -> None:
        # robosuite draws placements and joint noise from env.rng, shared by reference with its
        # samplers and robots; reseeding that generator in place makes the episode a function of
        # `seed` without touching numpy's global RNG.
        self.rs.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.rs.reset()

    def _apply_action(self, action: np.ndarray) -> float:
        _, reward, _, _ = self.rs.step(action.astype(np.float64))
        # robosuite's last sub-step (mj_step2) leaves positions and contacts one integration step
        # behind qpos; refresh them so state, success and replay are functions of the sim state.
        self.rs.sim.forward()
        return float(reward)

    def _evaluate(self) -> dict[str, Any]:
        return {"success": bool(self.rs._check_success())}

    # ---- observations --------------------------------------------------------------------------
    def _get_state(self) -> np.ndarray:
        data = self.rs.sim.data
        fingers = data.qpos[self._gripper_qpos]
        return np.concatenate([data.site_xpos[self._eef_site], self.eef_quat(), fingers])

    def eef_quat(self) -> np.ndarray:
        """End-effector site orientation as (x, y, z, w), in the hemisphere of `REST_QUAT`.

        Every arm's site starts pointing down, a half turn about (1, 1, 0)/sqrt(2), where w is
        near 0: fixing the sign of w would flip the quaternion at random. Taking the sign nearer the
        rest pose keeps it continuous for yaws within +-180 degrees of rest.
        """
        import mujoco

        wxyz = np.empty(4)
        mujoco.mju_mat2Quat(wxyz, self.rs.sim.data.site_xmat[self._eef_site])
        xyzw = np.roll(wxyz, -1)
        return -xyzw if np.dot(xyzw, REST_QUAT) < 0 else xyzw

    def _render_camera(self, camera: str) -> np.ndarray:
        size = self.image_size
        frame = self.rs.sim.render(width=size, height=size, camera_name=camera)
        return np.ascontiguousarray(frame[::-1], dtype=np.uint8)  # OpenGL rows run bottom-up

    # ---- simulator state -----------------------------------------------------------------------
    def get_sim_state(self) -> np.ndarray:
        """MuJoCo (time, qpos, qvel), the controller state that shapes the next torques, reset-placed bodies.

        Controller state: the gripper's accumulated command and the arm's nullspace posture (OSC
        pulls toward the joints it was reset at, which the episode seed set).
        """
        model = self.rs.sim.model
        command = np.broadcast_to(np.atleast_1d(self.gripper.current_action), (self._gripper_command_dim,))
        posture = self._arm_controller.initial_joint
        bodies = [np.concatenate([model.body_pos[b], model.body_quat[b]]) for b in self._placed_bodies]
        physics = self.rs.sim.get_state().flatten()
        return np.concatenate([physics, command, posture, *bodies]).astype(np.float64)

    def set_sim_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64)
        sim = self.rs.sim
        n_mj, n_cmd = 1 + sim.model.nq + sim.model.nv, self._gripper_command_dim
        n_posture = len(self._arm_controller.initial_joint)
        expected = n_mj + n_cmd + n_posture + 7 * len(self._placed_bodies)
        if state.shape != (expected,):
            raise ValueError(f"{self.env_spec.id}: sim state has shape {state.shape}, expected ({expected},)")
        sim.set_state_from_flattened(state[:n_mj])
        self.gripper.current_action = state[n_mj : n_mj + n_cmd].copy()
        self._arm_controller.initial_joint = state[n_mj + n_cmd : n_mj + n_cmd + n_posture].copy()
        offset = n_mj + n_cmd + n_posture
        for i, body in enumerate(self._placed_bodies):
            pose = state[offset + 7 * i : offset + 7 * (i + 1)]
            sim.model.body_pos[body], sim.model.body_quat[body] = pose[:3], pose[3:]
        sim.forward()
        # Controllers cache the eef pose they compute deltas from and skip refreshing it until they
        # have run once; a restored state must not be driven relative to the pose before it.
        for controller in self.robot.part_controllers.values():
            controller.update(force=True)

    # ---- lifecycle -----------------------------------------------------------------------------
    @property
    def _arm_controller(self):
        return self.robot.part_controllers["right"]

    @property
    def renderer_open(self) -> bool:
        sim = getattr(self.rs, "sim", None) if getattr(self, "rs", None) is not None else None
        return sim is not None and sim._render_context_offscreen is not None

    def _teardown(self) -> None:
        if getattr(self, "rs", None) is not None:
            self.rs.close()  # frees the sim and with it the offscreen GL context
            self.rs = None


def placed_bodies(rs_env) -> list[int]:
    """Bodies whose model pose (not a joint) robosuite sets at reset: the Door, PickPlace's visual objects."""
    model = rs_env.sim.model
    names = []
    if hasattr(rs_env, "door"):
        names.append(rs_env.door.root_body)
    names += [obj.root_body for obj in getattr(rs_env, "visual_objects", [])]
    return [model.body_name2id(n) for n in names]


def register_arm(arm: str, robot: str, gripper_joints: int) -> str:
    """Add a robosuite arm with its default gripper: registers `robosuite/<arm>/<Task>` for every task.

    `arm` is the farm's lower-case name, `robot` robosuite's robot name (`robosuite.ALL_ROBOTS`),
    `gripper_joints` the joint count of its default gripper (tests/test_robosuite.py checks it against
    robosuite). Registering imports no simulator.
    """
    if arm != arm.lower() or not arm.isidentifier():
        raise ValueError(f"robosuite arm name {arm!r}: use a lower-case identifier, e.g. {robot.lower()!r}")
    existing = ARMS.get(arm)
    if existing is not None and existing != (robot, gripper_joints):
        raise ValueError(f"robosuite arm {arm!r} is already registered as {existing}; pick another name")
    ARMS[arm] = (robot, gripper_joints)
    register(arm_spec(arm), TASKS, requires=("robosuite", "mujoco"), install_hint=INSTALL_HINT)(RobosuiteEnv)
    return arm


for _arm, (_robot, _joints) in list(ARMS.items()):
    register_arm(_arm, _robot, _joints)
