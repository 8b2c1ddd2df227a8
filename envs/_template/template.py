"""Template for a new embodiment: copy this file to `envs/<family>.py` and fill in the TODOs.

This file is complete and runnable as it stands: a 2-joint planar arm in MuJoCo that must bring its
fingertip to a target. `farm new-embodiment NAME` copies it with the names replaced. Importing this
module registers `template/planar2/reach` (not loaded by default: files in `envs/_template/` are
skipped; import it, or name it in FARM_ENV_MODULES, to use it).

The rules (see docs/add-embodiment.md):
- Declare the embodiment statically (state/action names, cameras): the registry lists it without
  importing the simulator.
- Import the simulator inside the class only, so a missing simulator only disables these envs.
- `_evaluate()` is the single source of success.
"""
from __future__ import annotations

import numpy as np

from envs.base import FarmEnv
from envs.registry import register
from envs.spec import EmbodimentSpec, TaskSpec

# TODO: describe your robot.
PLANAR2 = EmbodimentSpec(
    sim="template",
    robot="planar2",
    state_names=("joint0_pos", "joint1_pos", "joint0_vel", "joint1_vel", "tip_x", "tip_y"),
    action_names=("joint0_torque", "joint1_torque"),
    action_space_kind="joint_torque",
    action_low=(-1.0, -1.0),
    action_high=(1.0, 1.0),
    cameras=("top",),
    control_hz=50.0,
    robot_model="planar2",
    description="2-joint planar arm (MuJoCo), a template to copy",
)

# TODO: list your tasks.
TASKS = (TaskSpec("reach", "move the fingertip to the red target", max_episode_steps=100),)

_XML = """
<mujoco>
  <compiler angle="radian"/>
  <option timestep="0.01"/>
  <worldbody>
    <light pos="0 0 2"/>
    <camera name="top" pos="0 0 1.1" xyaxes="1 0 0 0 1 0"/>
    <geom type="plane" size="0.6 0.6 0.01" rgba="0.8 0.8 0.8 1"/>
    <body name="link0" pos="0 0 0.05">
      <joint name="joint0" type="hinge" axis="0 0 1" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" rgba="0.2 0.4 0.8 1"/>
      <body name="link1" pos="0.2 0 0">
        <joint name="joint1" type="hinge" axis="0 0 1" damping="0.05" range="-2.8 2.8"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" rgba="0.2 0.8 0.4 1"/>
        <site name="tip" pos="0.2 0 0" size="0.01"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.2 0.2 0.02">
      <geom type="sphere" size="0.03" rgba="0.9 0.1 0.1 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="joint0" gear="0.5" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="joint1" gear="0.5" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


@register(PLANAR2, TASKS, requires=("mujoco",), install_hint="pip install mujoco")
class Planar2Env(FarmEnv):
    """TODO: one line on what this env wraps."""

    extra_config = {"frame_skip": 2}  # family-specific options, overridable in envs.make

    def _setup(self) -> None:
        import mujoco  # the simulator is imported here, never at module level

        from envs.rendering import MujocoCameraRenderer

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(_XML)
        self.data = mujoco.MjData(self.model)
        self._tip = self.model.site("tip").id
        self._renderer = (
            MujocoCameraRenderer(self.model, self.data, self.image_size, shadows=self.config["shadows"])
            if self.render_images
            else None
        )

    def _reset_sim(self, seed, options) -> None:
        rng = np.random.default_rng(seed)
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[:] = rng.uniform(-0.5, 0.5, size=2)
        radius, angle = rng.uniform(0.15, 0.35), rng.uniform(-np.pi, np.pi)
        self.data.mocap_pos[0] = (radius * np.cos(angle), radius * np.sin(angle), 0.02)
        self._mj.mj_forward(self.model, self.data)

    def _apply_action(self, action) -> float:
        self.data.ctrl[:] = action
        for _ in range(self.config["frame_skip"]):
            self._mj.mj_step(self.model, self.data)
        # mj_step leaves positions of sites one integration step behind qpos; refresh them so the
        # observation is a function of the simulator state (and replays exactly).
        self._mj.mj_kinematics(self.model, self.data)
        return -self._distance()

    def _get_state(self) -> np.ndarray:
        tip = self.data.site_xpos[self._tip]
        return np.concatenate([self.data.qpos, self.data.qvel, tip[:2]])

    def _render_camera(self, camera: str) -> np.ndarray:
        return self._renderer.render(camera)

    def _evaluate(self) -> dict:
        distance = self._distance()
        return {"success": distance < 0.03, "distance": distance}

    def _distance(self) -> float:
        return float(np.linalg.norm(self.data.site_xpos[self._tip][:2] - self.data.mocap_pos[0][:2]))

    def get_sim_state(self) -> np.ndarray:
        return np.concatenate([[self.data.time], self.data.qpos, self.data.qvel, self.data.mocap_pos[0]])

    def set_sim_state(self, state) -> None:
        state = np.asarray(state, dtype=np.float64)
        nq, nv = self.model.nq, self.model.nv
        self.data.time = state[0]
        self.data.qpos[:] = state[1 : 1 + nq]
        self.data.qvel[:] = state[1 + nq : 1 + nq + nv]
        self.data.mocap_pos[0] = state[1 + nq + nv : 4 + nq + nv]
        self._mj.mj_forward(self.model, self.data)

    @property
    def renderer_open(self) -> bool:
        return self._renderer is not None and self._renderer.open

    def _teardown(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
