"""Gymnasium-Robotics embodiments (MuJoCo): the Fetch mobile-manipulator arm and the Adroit hand.

Ids: `gymnasium/fetch/<reach|push|pick-and-place|slide>` wrap `Fetch*-v4`;
`gymnasium/adroit/<door|hammer|pen|relocate>` wrap `AdroitHand*-v1`. The Gymnasium-Robotics env
does the physics and its controller mapping; this module adds the farm's contract on top: a
proprioception-only state, cameras rendered with shadows off, per-episode seeding, exact simulator
state for replay and `_evaluate()` with each env's own success definition.

The four Adroit tasks mount the same 24-DoF hand on different arms (none for pen, 2-4 DoFs for door
and hammer, 6 for relocate). They share one embodiment whose joints are the union (30); a joint a
task's model lacks reads 0 in the state and its action entry is ignored.
"""
from __future__ import annotations

import contextlib
import io
import warnings
from typing import Any

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.rendering import MujocoCameraRenderer
from envs.spec import EmbodimentSpec, TaskSpec

_REQUIRES = ("mujoco", "gymnasium_robotics")
_INSTALL = "pip install gymnasium-robotics"

# ---- Fetch -------------------------------------------------------------------------------------
FETCH_ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "upperarm_roll", "elbow_flex", "forearm_roll",
                    "wrist_flex", "wrist_roll")
FETCH_FINGERS = ("r_gripper_finger", "l_gripper_finger")
FETCH = EmbodimentSpec(
    sim="gymnasium",
    robot="fetch",
    state_names=("grip_x", "grip_y", "grip_z")
    + tuple(f"{j}_pos" for j in FETCH_ARM_JOINTS + FETCH_FINGERS)
    + tuple(f"{j}_vel" for j in FETCH_ARM_JOINTS + FETCH_FINGERS),
    # 1.0 moves the gripper's mocap target 5 cm; gripper +1 opens, -1 closes (blocked in reach/push/slide).
    action_names=("ee_dx", "ee_dy", "ee_dz", "gripper"),
    action_space_kind="ee_delta_pos+gripper",
    action_low=(-1.0,) * 4,
    action_high=(1.0,) * 4,
    cameras=("front", "external"),
    control_hz=25.0,
    robot_model="fetch",
    description="Fetch 7-DoF arm with parallel gripper, mocap end-effector control (Gymnasium-Robotics)",
)
FETCH_TASKS = (
    TaskSpec("reach", "move the gripper to the red target", 50, {"gym_id": "FetchReach-v4"}),
    TaskSpec("push", "push the black block to the red target", 50, {"gym_id": "FetchPush-v4"}),
    TaskSpec("pick-and-place", "pick up the black block and place it at the red target", 50,
             {"gym_id": "FetchPickAndPlace-v4"}),
    TaskSpec("slide", "slide the black puck across the table to the red target", 50,
             {"gym_id": "FetchSlide-v4"}),
)
# Camera name -> a model camera, or a free camera (lookat, distance, azimuth, elevation).
FETCH_VIEWS: dict[str, Any] = {
    "front": {"lookat": (1.35, 0.75, 0.45), "distance": 1.7, "azimuth": 120.0, "elevation": -35.0},
    "external": "external_camera_0",
}

# ---- Adroit ------------------------------------------------------------------------------------
ADROIT_ARM = ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")
ADROIT_HAND = ("WRJ1", "WRJ0", "FFJ3", "FFJ2", "FFJ1", "FFJ0", "MFJ3", "MFJ2", "MFJ1", "MFJ0",
               "RFJ3", "RFJ2", "RFJ1", "RFJ0", "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
               "THJ4", "THJ3", "THJ2", "THJ1", "THJ0")
ADROIT_JOINTS = ADROIT_ARM + ADROIT_HAND
ADROIT = EmbodimentSpec(
    sim="gymnasium",
    robot="adroit",
    state_names=tuple(f"{j}_pos" for j in ADROIT_JOINTS) + ("palm_x", "palm_y", "palm_z"),
    # Absolute joint targets scaled to [-1, 1] over each actuator's range (the env's own mapping).
    action_names=tuple(f"{j}_target" for j in ADROIT_JOINTS),
    action_space_kind="joint_pos_normalized",
    action_low=(-1.0,) * len(ADROIT_JOINTS),
    action_high=(1.0,) * len(ADROIT_JOINTS),
    cameras=("front", "side"),
    control_hz=100.0,
    robot_model="adroit",
    description="Adroit: 24-DoF Shadow-hand-based hand on a 0-6 DoF arm, position control (Gymnasium-Robotics)",
)
# `scene`: model parameters the task randomises per episode ([model field, id attribute of the env]).
ADROIT_TASKS = (
    TaskSpec("door", "undo the latch and swing the door open", 200,
             {"gym_id": "AdroitHandDoor-v1", "scene": [["body_pos", "door_body_id"]]}),
    TaskSpec("hammer", "pick up the hammer and drive the nail into the board", 200,
             {"gym_id": "AdroitHandHammer-v1", "scene": [["body_pos", "target_body_id"]]}),
    TaskSpec("pen", "rotate the blue pen in the hand to match the green target pen", 200,
             {"gym_id": "AdroitHandPen-v1", "scene": [["body_quat", "target_obj_body_id"]]}),
    TaskSpec("relocate", "pick up the blue ball and move it to the green target", 200,
             {"gym_id": "AdroitHandRelocate-v1",
              "scene": [["body_pos", "obj_body_id"], ["site_pos", "target_obj_site_id"]]}),
)
ADROIT_VIEWS: dict[str, Any] = {
    "front": "fixed",
    "side": {"lookat": (0.0, 0.0, 0.25), "distance": 1.0, "azimuth": 30.0, "elevation": -30.0},
}


class SceneRenderer(MujocoCameraRenderer):
    """Model cameras plus free cameras, each named by the embodiment's camera names."""

    def __init__(self, model, data, size: int, shadows: bool, views: dict[str, Any]):
        import mujoco

        # The offscreen buffer must hold the frame; Gymnasium-Robotics sizes it for its own renderer.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        super().__init__(model, data, size, shadows=shadows)
        self._views: dict[str, Any] = {}
        for name, view in views.items():
            if isinstance(view, str):
                self._views[name] = self.camera_id(view)
                continue
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = view["lookat"]
            cam.distance, cam.azimuth, cam.elevation = view["distance"], view["azimuth"], view["elevation"]
            self._views[name] = cam

    def render(self, camera: str) -> np.ndarray:
        self._renderer.update_scene(self.data, camera=self._views[camera])
        return np.ascontiguousarray(self._renderer.render(), dtype=np.uint8)


class GymnasiumRoboticsEnv(FarmEnv):
    """Shared machinery: the wrapped Gymnasium-Robotics env, its renderer and its simulator state."""

    extra_config = {"reward_type": None}  # None: the task's own ("sparse" for Fetch, "dense" for Adroit)
    views: dict[str, Any] = {}

    def _setup(self) -> None:
        reward_kwargs = self._reward_kwargs()  # a bad value fails before the simulator is imported
        import gymnasium
        import mujoco

        # Its import prints a note on Adroit reward versions to stderr in every worker; the note is
        # in docs/envs/gymnasium.md instead.
        with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")
            import gymnasium_robotics

            gymnasium.register_envs(gymnasium_robotics)
            self.sim_env = gymnasium.make(self.env_spec.task.options["gym_id"], disable_env_checker=True,
                                          **reward_kwargs).unwrapped
        self._mj = mujoco
        self.model, self.data = self.sim_env.model, self.sim_env.data
        _hide_mocap_markers(self.model)
        self._renderer = (
            SceneRenderer(self.model, self.data, self.image_size, self.config["shadows"], self.views)
            if self.render_images
            else None
        )

    def _reward_kwargs(self) -> dict[str, Any]:
        reward_type = self.config["reward_type"]
        if reward_type is None:
            return {}
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"{self.env_spec.id}: reward_type must be 'sparse', 'dense' or None, "
                             f"got {reward_type!r}")
        return {"reward_type": reward_type}

    def _reset_sim(self, seed, options) -> None:
        self.sim_env.reset(seed=seed)  # the env's np_random samples object, goal and scene from `seed`
        self._refresh()

    def _apply_action(self, action) -> float:
        _, reward, _, _, _ = self.sim_env.step(self._native_action(action))
        self._refresh()
        return float(reward)

    def _native_action(self, action: np.ndarray) -> np.ndarray:
        return action

    def _refresh(self) -> None:
        # mj_step leaves body and site positions one substep behind qpos; recomputing them makes the
        # observation (and the mocap update of the next step) a function of the restorable state.
        self._mj.mj_kinematics(self.model, self.data)

    def _render_camera(self, camera: str) -> np.ndarray:
        return self._renderer.render(camera)

    # ---- simulator state -----------------------------------------------------------------------
    def _scene(self) -> list[np.ndarray]:
        """Per-episode task parameters outside qpos (goal, randomised model fields), as live arrays."""
        return []

    def _restore_scene(self) -> None:
        """Bring derived quantities in line with a restored scene."""

    def get_sim_state(self) -> np.ndarray:
        d = self.data
        parts = [[d.time], d.qpos, d.qvel, d.act, d.ctrl, d.qacc_warmstart, d.mocap_pos.ravel(),
                 d.mocap_quat.ravel()] + [np.ravel(a) for a in self._scene()]
        return np.concatenate(parts).astype(np.float64)

    def set_sim_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64)
        d = self.data
        fields = [d.qpos, d.qvel, d.act, d.ctrl, d.qacc_warmstart, d.mocap_pos, d.mocap_quat] + self._scene()
        expected = 1 + sum(np.size(a) for a in fields)
        if state.shape != (expected,):
            raise ValueError(f"{self.env_spec.id}: sim state has shape {state.shape}, expected ({expected},)")
        d.time = state[0]
        _unpack(state[1:], fields)
        self._restore_scene()
        self._mj.mj_forward(self.model, self.data)
        # mj_forward overwrites the solver's warm start; put the saved one back so the next step
        # is the same as it was in the recorded episode.
        _unpack(state[1:], fields)
        self._refresh()

    @property
    def renderer_open(self) -> bool:
        return self._renderer is not None and self._renderer.open

    def _teardown(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self.sim_env.close()


def _hide_mocap_markers(model) -> None:
    """Make the non-colliding geoms of mocap bodies invisible.

    Fetch draws its mocap target as a green crosshair through the whole scene: in camera frames it
    would show the commanded position, which no real robot's camera sees.
    """
    mocap_bodies = np.flatnonzero(model.body_mocapid >= 0)
    markers = np.isin(model.geom_bodyid, mocap_bodies) & (model.geom_contype == 0) & (model.geom_conaffinity == 0)
    model.geom_rgba[markers, 3] = 0.0


def _unpack(flat: np.ndarray, arrays: list[np.ndarray]) -> None:
    """Copy consecutive pieces of `flat` into `arrays`, in place."""
    offset = 0
    for array in arrays:
        n = np.size(array)
        array[...] = flat[offset : offset + n].reshape(np.shape(array))
        offset += n


@register(FETCH, FETCH_TASKS, requires=_REQUIRES, install_hint=_INSTALL)
class FetchEnv(GymnasiumRoboticsEnv):
    """Fetch arm tasks of Gymnasium-Robotics; success is the env's own goal-distance threshold."""

    views = FETCH_VIEWS

    def _setup(self) -> None:
        super()._setup()
        m = self.model
        joints = [f"robot0:{j}_joint" for j in FETCH_ARM_JOINTS + FETCH_FINGERS]
        self._qpos_idx = np.array([m.jnt_qposadr[m.joint(j).id] for j in joints])
        self._qvel_idx = np.array([m.jnt_dofadr[m.joint(j).id] for j in joints])
        self._grip = m.site("robot0:grip").id
        self._object = m.site("object0").id if self.sim_env.has_object else None

    def _reset_sim(self, seed, options) -> None:
        self.sim_env.reset(seed=seed)
        self._restore_scene()
        self._refresh()

    def _apply_action(self, action) -> float:
        # FetchEnv.step minus its observation, which costs as much as the physics (Python loops over
        # joint names) and which the farm recomputes from the refreshed state anyway.
        env = self.sim_env
        env._set_action(np.clip(action, -1.0, 1.0))
        env._mujoco_step(action)
        env._step_callback()
        self._refresh()
        return float(env.compute_reward(self.achieved_goal(), env.goal, None))

    def _get_state(self) -> np.ndarray:
        d = self.data
        return np.concatenate([d.site_xpos[self._grip], d.qpos[self._qpos_idx], d.qvel[self._qvel_idx]])

    # Privileged scene quantities, for scripted experts.
    def gripper_position(self) -> np.ndarray:
        return self.data.site_xpos[self._grip].copy()

    def object_position(self) -> np.ndarray:
        if self._object is None:
            raise ValueError(f"{self.env_spec.id} has no object")
        return self.data.site_xpos[self._object].copy()

    def finger_width(self) -> float:
        """Distance between the fingers (both finger joints' opening), metres."""
        return float(self.data.qpos[self._qpos_idx[-2:]].sum())

    def goal_position(self) -> np.ndarray:
        return np.asarray(self.sim_env.goal, dtype=np.float64).copy()

    def achieved_goal(self) -> np.ndarray:
        return self.object_position() if self._object is not None else self.gripper_position()

    def _evaluate(self) -> dict:
        achieved, goal = self.achieved_goal(), self.goal_position()
        return {
            "success": bool(self.sim_env._is_success(achieved, goal)),
            "goal_distance": float(np.linalg.norm(achieved - goal)),
        }

    def _scene(self) -> list[np.ndarray]:
        return [self.sim_env.goal]

    def _restore_scene(self) -> None:
        self.sim_env._render_callback()  # moves the target marker site to the restored goal


@register(ADROIT, ADROIT_TASKS, requires=_REQUIRES, install_hint=_INSTALL)
class AdroitEnv(GymnasiumRoboticsEnv):
    """Adroit hand tasks of Gymnasium-Robotics (D4RL's door/hammer/pen/relocate)."""

    views = ADROIT_VIEWS

    def _setup(self) -> None:
        super()._setup()
        m = self.model
        present = [j for j in ADROIT_JOINTS if self._has_joint(j)]
        self._state_slots = np.array([ADROIT_JOINTS.index(j) for j in present])
        self._qpos_idx = np.array([m.jnt_qposadr[m.joint(j).id] for j in present])
        # Actuator A_<joint> drives <joint>; the env's action vector follows actuator order.
        actuators = [m.actuator(i).name for i in range(m.nu)]
        self._action_slots = np.array([ADROIT_JOINTS.index(a.removeprefix("A_")) for a in actuators])
        self._palm = m.site("S_grasp").id
        self._state = np.zeros(ADROIT.state_dim)  # joints this task lacks stay 0
        self._success = _ADROIT_SUCCESS[self.env_spec.task.name]

    def _has_joint(self, name: str) -> bool:
        return self._mj.mj_name2id(self.model, self._mj.mjtObj.mjOBJ_JOINT, name) >= 0

    def _native_action(self, action: np.ndarray) -> np.ndarray:
        return action[self._action_slots]

    def _get_state(self) -> np.ndarray:
        # One buffer per env: the base class converts it to a new float32 array for each observation.
        state = self._state
        state[self._state_slots] = self.data.qpos[self._qpos_idx]
        state[-3:] = self.data.site_xpos[self._palm]
        return state

    def _evaluate(self) -> dict:
        success, metric = self._success(self.sim_env, self.data)
        return {"success": bool(success), "goal_metric": float(metric)}

    def _scene(self) -> list[np.ndarray]:
        return [getattr(self.model, field)[getattr(self.sim_env, attr)]
                for field, attr in self.env_spec.task.options["scene"]]


# Success definitions, copied from each env's `step` (gymnasium_robotics/envs/adroit_hand/*.py), so
# they can be evaluated at reset and after a restored state too. Each returns (success, metric).
def _door_success(env, data):
    angle = data.qpos[env.door_hinge_addrs]
    return angle >= 1.35, angle


def _hammer_success(env, data):
    distance = np.linalg.norm(data.site_xpos[env.target_obj_site_id] - data.site_xpos[env.goal_site_id])
    return distance < 0.01, distance


def _pen_success(env, data):
    s = data.site_xpos
    distance = np.linalg.norm(data.xpos[env.obj_body_id] - s[env.eps_ball_site_id])
    pen = (s[env.obj_t_site_id] - s[env.obj_b_site_id]) / env.pen_length
    target = (s[env.tar_t_site_id] - s[env.tar_b_site_id]) / env.tar_length
    similarity = float(np.dot(pen, target))
    return distance < 0.075 and similarity > 0.95, similarity


def _relocate_success(env, data):
    distance = np.linalg.norm(data.xpos[env.obj_body_id] - data.site_xpos[env.target_obj_site_id])
    return distance < 0.1, distance


_ADROIT_SUCCESS = {"door": _door_success, "hammer": _hammer_success, "pen": _pen_success,
                   "relocate": _relocate_success}
