"""Meta-World v3: the 50 Sawyer manipulation tasks behind the farm's observation contract.

Ids are `metaworld/sawyer/<task>-v3`. The state is proprioception only (end-effector position and
gripper opening); object and goal poses stay privileged, for scripted experts, through
`privileged_observation()`. Each seed draws its own task vector (object and goal positions), the
way Meta-World's MT1 benchmark samples its tasks, so "same seed, same initial state" holds.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

SAWYER = EmbodimentSpec(
    sim="metaworld",
    robot="sawyer",
    state_names=("ee_x", "ee_y", "ee_z", "gripper_opening"),
    action_names=("ee_dx", "ee_dy", "ee_dz", "gripper"),
    action_space_kind="ee_delta_pos+gripper",
    action_low=(-1.0, -1.0, -1.0, -1.0),
    action_high=(1.0, 1.0, 1.0, 1.0),
    cameras=("corner", "corner2", "gripperPOV"),
    control_hz=80.0,  # MuJoCo timestep 2.5 ms x frame_skip 5
    robot_model="sawyer",
    description="Rethink Sawyer with a parallel gripper, mocap end-effector control (Meta-World v3)",
)

# Instructions follow the task descriptions of the Meta-World paper (Yu et al., CoRL 2019).
INSTRUCTIONS: dict[str, str] = {
    "assembly-v3": "pick up the nut and place it onto the peg",
    "basketball-v3": "pick up the basketball and dunk it into the basket",
    "bin-picking-v3": "pick up the puck from one bin and place it into the other bin",
    "box-close-v3": "pick up the lid and close the box with it",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-topdown-wall-v3": "bypass the wall and press the button from the top",
    "button-press-v3": "press the button from the front",
    "button-press-wall-v3": "bypass the wall and press the button from the front",
    "coffee-button-v3": "push the button on the coffee machine",
    "coffee-pull-v3": "pull the mug from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine",
    "dial-turn-v3": "rotate the dial 180 degrees",
    "disassemble-v3": "pick the nut off the peg",
    "door-close-v3": "close the door",
    "door-lock-v3": "lock the door by rotating the lock clockwise",
    "door-open-v3": "open the door",
    "door-unlock-v3": "unlock the door by rotating the lock counter-clockwise",
    "hand-insert-v3": "insert the gripper into the hole",
    "drawer-close-v3": "push the drawer closed",
    "drawer-open-v3": "open the drawer",
    "faucet-open-v3": "rotate the faucet handle counter-clockwise to open it",
    "faucet-close-v3": "rotate the faucet handle clockwise to close it",
    "hammer-v3": "pick up the hammer and hammer the nail into the wall",
    "handle-press-side-v3": "press the handle down sideways",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up sideways",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "peg-insert-side-v3": "pick up the peg and insert it sideways into the hole",
    "pick-place-wall-v3": "pick up the puck, bypass the wall and place it at the goal",
    "pick-out-of-hole-v3": "pick the puck up out of the hole",
    "reach-v3": "reach the goal position",
    "push-back-v3": "pull the puck back to the goal",
    "push-v3": "push the puck to the goal",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "plate-slide-v3": "slide the plate into the cabinet",
    "plate-slide-side-v3": "slide the plate sideways into the cabinet",
    "plate-slide-back-v3": "slide the plate back out of the cabinet",
    "plate-slide-back-side-v3": "slide the plate sideways out of the cabinet",
    "peg-unplug-side-v3": "unplug the peg sideways",
    "soccer-v3": "kick the soccer ball into the goal",
    "stick-push-v3": "pick up the stick and push the box with it",
    "stick-pull-v3": "pick up the stick and pull the box with it",
    "push-wall-v3": "bypass the wall and push the puck to the goal",
    "reach-wall-v3": "bypass the wall and reach the goal position",
    "shelf-place-v3": "pick up the puck and place it onto the shelf",
    "sweep-into-v3": "sweep the puck into the hole",
    "sweep-v3": "sweep the puck off the table",
    "window-open-v3": "push the window open",
    "window-close-v3": "push the window closed",
}

MAX_PATH_LENGTH = 500  # Meta-World's own episode limit
TASKS = tuple(TaskSpec(name, text, MAX_PATH_LENGTH) for name, text in sorted(INSTRUCTIONS.items()))
FLIPPED_CAMERAS = ("corner", "corner2")  # their up vectors point down in Meta-World's XML: turn 180 deg
MAX_TASK_VECTOR_DRAWS = 10  # a reset draws once per reset_model pass (two), more only to redraw
PRIVILEGED_OBS_DIM = 39  # Meta-World's observation: hand, gripper, objects, previous frame, goal


@register(
    SAWYER,
    TASKS,
    requires=("metaworld", "mujoco"),
    install_hint="pip install metaworld==3.1.1 (it pins mujoco 3.3.0)",
    cameras=["corner", "gripperPOV"],  # two views by default: each camera costs a software render
)
class MetaWorldEnv(FarmEnv):
    """One Meta-World v3 task (a `SawyerXYZEnv`), goal observable to the expert only."""

    # Reflective materials make MuJoCo draw the scene twice; off, a frame costs about half the CPU
    # and looks nearly the same (only the table's faint reflections are gone).
    extra_config = {"reflections": False}

    def _setup(self) -> None:
        import mujoco
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        self._mj = mujoco
        task = self.env_spec.task.name
        self._env = ALL_V3_ENVIRONMENTS[task]()
        self._configure_task_sampling()
        self._state_sig = _integration_state_sig(mujoco)
        self._mj_state_size = mujoco.mj_stateSize(self._env.model, self._state_sig)
        self._rand_vec_size = self._env._random_reset_space.low.size
        self._obs = np.zeros(PRIVILEGED_OBS_DIM)
        self._metrics: dict[str, Any] = {"success": False}
        self._renderer = self._make_renderer() if self.render_images else None

    def _configure_task_sampling(self) -> None:
        env = self._env
        # The settings of Meta-World's MT1 benchmark (goal in the observation), but with the task
        # vector drawn at each reset from env.np_random, which _reset_sim seeds per episode.
        env._partially_observable = False
        del env.sawyer_observation_space  # a cached property that depends on observability
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        # The farm owns the time limit; Meta-World's own raises once 500 steps have passed.
        env.max_path_length = np.iinfo(np.int64).max

    def _make_renderer(self):
        from envs.rendering import MujocoCameraRenderer

        model = self._env.model
        # The offscreen buffer must hold the frame; Meta-World sizes it for 480 px.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.image_size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.image_size)
        if not self.config["reflections"]:
            model.mat_reflectance[:] = 0.0  # visual only: no effect on physics
        return MujocoCameraRenderer(model, self._env.data, self.image_size, shadows=self.config["shadows"])

    # ---- episode -------------------------------------------------------------------------------
    def _reset_sim(self, seed: int, options: dict[str, Any] | None) -> None:
        # Meta-World's reset(seed=) leaves the task vector's RNG alone: seed it here, per episode.
        self._env.np_random = np.random.Generator(np.random.PCG64(seed))
        self._env.reset()
        # Meta-World's reset ends with a simulation step or a move of goal sites and object bodies
        # (dial, button box), so its positions and observation lag the state by a step or show the
        # discarded first draw. Recompute them from the state (the position stage only: a full
        # forward pass would perturb the solver's warm start), so the first frame replays exactly.
        self._mj.mj_fwdPosition(self._env.model, self._env.data)
        self._refresh_observation(prev_obs=None)

    def _evaluate_without_side_effects(self, obs: np.ndarray) -> dict[str, Any]:
        # Some tasks' rewards remember values from their first evaluation (bin-picking's margin,
        # "pickCompleted" flags); restore them so the first step sees what Meta-World's own does.
        before = dict(vars(self._env))
        _, info = self._env.evaluate_state(obs, np.zeros(4, np.float32))
        for key in set(vars(self._env)) - set(before):
            delattr(self._env, key)
        for key, value in before.items():
            if getattr(self._env, key) is not value:
                setattr(self._env, key, value)
        return _metrics(info)

    def _apply_action(self, action: np.ndarray) -> float:
        obs, reward, _, _, info = self._env.step(action)
        self._obs = obs
        self._metrics = _metrics(info)
        return float(reward)

    def _evaluate(self) -> dict[str, Any]:
        # Meta-World's evaluate_state (run inside its step) is the only source of success.
        return self._metrics

    def _get_state(self) -> np.ndarray:
        return self._obs[:4]

    def privileged_observation(self) -> np.ndarray:
        """Meta-World's full 39-D observation (objects and goal included): for experts only."""
        return self._obs.copy()

    def _render_camera(self, camera: str) -> np.ndarray:
        frame = self._renderer.render(camera)
        if camera in FLIPPED_CAMERAS:
            frame = np.ascontiguousarray(frame[::-1, ::-1])
        return frame

    # ---- replay --------------------------------------------------------------------------------
    def get_sim_state(self) -> np.ndarray:
        """[MuJoCo integration state (time, qpos, qvel, warm start, ctrl, mocap), task vector,
        Meta-World's previous-frame observation]."""
        mj_state = np.empty(self._mj_state_size)
        self._mj.mj_getState(self._env.model, self._env.data, mj_state, self._state_sig)
        rand_vec = self._env._last_rand_vec if self._env._last_rand_vec is not None else np.zeros(self._rand_vec_size)
        return np.concatenate([mj_state, rand_vec, self._obs[18:36]])

    def set_sim_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64)
        n, k = self._mj_state_size, self._rand_vec_size
        if state.shape != (n + k + 18,):
            raise ValueError(
                f"{self.env_spec.id}: sim state has shape {state.shape}, expected ({n + k + 18},); "
                "was it saved from another task or Meta-World version?"
            )
        mj_state, rand_vec, prev_obs = state[:n], state[n : n + k], state[n + k :]
        last = self._env._last_rand_vec
        if last is None or not np.array_equal(last, rand_vec):
            self._apply_task_vector(rand_vec)
        self._mj.mj_setState(self._env.model, self._env.data, mj_state, self._state_sig)
        self._mj.mj_forward(self._env.model, self._env.data)
        self._refresh_observation(prev_obs)

    def _apply_task_vector(self, rand_vec: np.ndarray) -> None:
        # The task vector also moves model elements (goal sites, object bodies) and sets the
        # task's reference positions: a reset with that vector frozen rebuilds all of them.
        env = self._env
        draws = 0

        def saved_vector() -> np.ndarray:
            # Tasks redraw until a placement constraint holds; a vector that fails it (one not saved
            # by this env) would make them loop forever.
            nonlocal draws
            draws += 1
            if draws > MAX_TASK_VECTOR_DRAWS:
                raise ValueError(f"{self.env_spec.id}: the sim state's task vector {rand_vec.round(4).tolist()} "
                                 "breaks the task's placement rules; use a state saved by get_sim_state")
            return rand_vec.copy()

        env._last_rand_vec = rand_vec.copy()
        env._get_state_rand_vec = saved_vector  # an instance attribute shadows the sampling method
        try:
            env.reset()
        finally:
            del env._get_state_rand_vec

    def _refresh_observation(self, prev_obs: np.ndarray | None) -> None:
        """Meta-World's observation and metrics of the current state; `prev_obs` None: at a reset."""
        env = self._env
        env._prev_obs = env._get_curr_obs_combined_no_goal() if prev_obs is None else prev_obs.copy()
        obs = env._get_obs()  # as Meta-World's step computes it: current frame, previous frame, goal
        space = env.sawyer_observation_space
        self._obs = np.clip(obs, space.low, space.high)
        self._metrics = self._evaluate_without_side_effects(self._obs)

    # ---- lifetime ------------------------------------------------------------------------------
    @property
    def renderer_open(self) -> bool:
        return self._renderer is not None and self._renderer.open

    def _teardown(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._env.close()


def _integration_state_sig(mujoco) -> int:
    s = mujoco.mjtState
    parts = (s.mjSTATE_TIME, s.mjSTATE_QPOS, s.mjSTATE_QVEL, s.mjSTATE_ACT, s.mjSTATE_WARMSTART,
             s.mjSTATE_CTRL, s.mjSTATE_MOCAP_POS, s.mjSTATE_MOCAP_QUAT)
    sig = 0
    for part in parts:
        sig |= int(part)
    return sig


def _metrics(info: dict[str, Any]) -> dict[str, Any]:
    """Meta-World's info as plain Python values; "success" as a bool."""
    metrics = {key: float(value) for key, value in info.items()}
    metrics["success"] = bool(info["success"])
    return metrics
