"""ManiSkill3's shipped motion-planning solutions (mplib) as farm experts for the Panda tasks.

The solutions in `mani_skill.examples.motionplanning.panda.solutions` step the env themselves. Here
each solution is the same sequence of phases (reach, grasp, close the gripper, move to goal, ...),
with the same target poses and the same mplib screw planner, but a phase is planned only when the
previous phase's joint targets are used up: from the robot's joint positions at that moment, as
the solution does, so `act()` just hands out the next `pd_joint_pos` action. Targets that the
solutions compute mid-episode (StackCube's place pose) are computed when their phase starts.

After the last phase the expert holds its final target, so the robot settles (PickCube's success
needs a static robot). A phase mplib cannot plan ends the script the same way; `failed_phase` says
which one.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np

from generators.experts.base import ExpertPolicy, register_expert

OPEN, CLOSED = 1.0, -1.0  # Panda gripper action (normalised), as PandaArmMotionPlanningSolver
FINGER_LENGTH = 0.025  # grasp depth the solutions use
GRIPPER_STEPS = 6  # control steps to open or close the gripper, as the solutions
HOVER = 0.05  # m above the pushing pose before coming down beside the cube

Phase = tuple[str, Callable[[], "list[np.ndarray] | None"]]


class PandaArm:
    """Joint-target plans for the Panda of one ManiSkill env: mplib screw motions and gripper moves."""

    def __init__(self, ms_env) -> None:
        from mani_skill.examples.motionplanning.panda.motionplanner import PandaArmMotionPlanningSolver

        self.ms = ms_env
        # The solver builds the mplib planner exactly as the solutions do (URDF/SRDF, base pose,
        # 0.9 of the joint velocity and acceleration limits); we only use its planner.
        solver = PandaArmMotionPlanningSolver(
            ms_env, debug=False, vis=False, base_pose=ms_env.agent.robot.pose,
            visualize_target_grasp_pose=False, print_env_info=False,
        )
        self.planner = solver.planner
        self.dof = len(self.planner.joint_vel_limits)
        self.gripper = OPEN

    def qpos(self) -> np.ndarray:
        return self.ms.agent.robot.get_qpos()[0].cpu().numpy()

    def hold(self) -> np.ndarray:
        """Keep the arm where it is, gripper as commanded last."""
        return np.hstack([self.qpos()[: self.dof], self.gripper]).astype(np.float32)

    def plan(self, pose) -> dict | None:
        """mplib screw plan from the current joints to the TCP `pose`, or None (tried twice, as the solutions)."""
        target = np.concatenate([pose.p, pose.q])
        for _ in range(2):
            result = self.planner.plan_screw(target, self.qpos(), time_step=self.ms.control_timestep,
                                             use_point_cloud=False)
            if result["status"] == "Success":
                return result
        return None

    def move(self, pose) -> list[np.ndarray] | None:
        result = self.plan(pose)
        if result is None:
            return None
        return [np.hstack([q, self.gripper]).astype(np.float32) for q in result["position"]]

    def set_gripper(self, state: float) -> list[np.ndarray]:
        self.gripper = state
        return [self.hold()] * GRIPPER_STEPS


# ---- the solutions' phases, one function per task ------------------------------------------------
def top_grasp(ms, actor, at_obb_center: bool):
    """The solutions' top-down grasp of `actor`'s bounding box, closing along the TCP's y axis."""
    from mani_skill.examples.motionplanning.base_motionplanner.utils import compute_grasp_info_by_obb, get_actor_obb

    approaching = np.array([0, 0, -1])
    target_closing = ms.agent.tcp.pose.to_transformation_matrix()[0, :3, 1].cpu().numpy()
    info = compute_grasp_info_by_obb(get_actor_obb(actor), approaching=approaching,
                                     target_closing=target_closing, depth=FINGER_LENGTH)
    center = info["center"] if at_obb_center else actor.pose.sp.p
    return ms.agent.build_grasp_pose(approaching, info["closing"], center)


def pick_cube(ms, arm: PandaArm) -> list[Phase]:
    import sapien

    grasp = top_grasp(ms, ms.cube, at_obb_center=False)
    goal = sapien.Pose(ms.goal_site.pose.sp.p, grasp.q)
    return [
        ("reach", lambda: arm.move(grasp * sapien.Pose([0, 0, -0.05]))),
        ("grasp", lambda: arm.move(grasp)),
        ("close", lambda: arm.set_gripper(CLOSED)),
        ("to_goal", lambda: arm.move(goal)),
    ]


def stack_cube(ms, arm: PandaArm) -> list[Phase]:
    import sapien
    from transforms3d.euler import euler2quat

    grasp = top_grasp(ms, ms.cubeA, at_obb_center=True)
    # As the solution: the first of 0, +pi/2, -pi/2 about the TCP z axis that mplib can reach.
    for angle in (0.0, np.pi / 2, -np.pi / 2):
        candidate = grasp * sapien.Pose(q=euler2quat(0, 0, angle))
        if arm.plan(candidate) is not None:
            grasp = candidate
            break
    lift = sapien.Pose([0, 0, 0.1]) * grasp

    def align():
        # Where cube A must go is known only once it is held: shift the lift pose by the offset
        # from cube A (as grasped) to the top of cube B.
        top_of_b = ms.cubeB.pose * sapien.Pose([0, 0, float(ms.cube_half_size[2] * 2)])
        offset = (top_of_b.p - ms.cubeA.pose.p).cpu().numpy()[0]
        return arm.move(sapien.Pose(lift.p + offset, lift.q))

    return [
        ("reach", lambda: arm.move(grasp * sapien.Pose([0, 0, -0.05]))),
        ("grasp", lambda: arm.move(grasp)),
        ("close", lambda: arm.set_gripper(CLOSED)),
        ("lift", lambda: arm.move(lift)),
        ("align", align),
        ("release", lambda: arm.set_gripper(OPEN)),
    ]


def _slide_cube(ms, arm: PandaArm, dx: float, goal_dx: float) -> list[Phase]:
    """PushCube/PullCube: close the gripper, stand `dx` beside the cube, slide to `goal_dx` beside the goal.

    One step is ours: the solutions reach the pushing pose in one straight screw motion, which can
    sweep the fingers over the cube and knock it aside (PushCube seed 3); we stop 5 cm above that
    pose first and come down vertically.
    """
    import sapien

    q = ms.agent.tcp.pose.sp.q
    reach = sapien.Pose(p=ms.obj.pose.sp.p + np.array([dx, 0, 0]), q=q)
    goal = sapien.Pose(p=ms.goal_region.pose.sp.p + np.array([goal_dx, 0, 0]), q=q)
    return [
        ("close", lambda: arm.set_gripper(CLOSED)),
        ("hover", lambda: arm.move(sapien.Pose([0, 0, HOVER]) * reach)),
        ("reach", lambda: arm.move(reach)),
        ("to_goal", lambda: arm.move(goal)),
    ]


def push_cube(ms, arm: PandaArm) -> list[Phase]:
    return _slide_cube(ms, arm, dx=-0.05, goal_dx=-0.12)


def pull_cube(ms, arm: PandaArm) -> list[Phase]:
    return _slide_cube(ms, arm, dx=0.05, goal_dx=0.05)


SCRIPTS: dict[str, Callable[..., list[Phase]]] = {
    "PickCube-v1": pick_cube,
    "StackCube-v1": stack_cube,
    "PushCube-v1": push_cube,
    "PullCube-v1": pull_cube,
}


class MotionPlanningExpert(ExpertPolicy):
    """ManiSkill3's motion-planning solution for one Panda task, replanned phase by phase."""

    name = "maniskill-motion-planning"
    version = "1"

    def __init__(self, env_id: str) -> None:
        task = env_id.rsplit("/", 1)[-1]
        if task not in SCRIPTS:
            raise KeyError(f"no ManiSkill motion-planning script for {env_id!r}; scripts exist for {sorted(SCRIPTS)}")
        self.env_id = env_id
        self.script = SCRIPTS[task]
        self._arm: PandaArm | None = None
        self._phases: deque[Phase] = deque()
        self._queue: deque[np.ndarray] = deque()
        self._last: np.ndarray | None = None
        self.failed_phase: str | None = None

    def reset(self, env, seed: int) -> None:
        ms = maniskill_env_of(env, self.env_id)
        if self._arm is None or self._arm.ms is not ms:  # the planner loads URDFs: build once per env
            self._arm = PandaArm(ms)
        self._arm.gripper = OPEN
        self._phases = deque(self.script(ms, self._arm))
        self._queue.clear()
        self._last = self._arm.hold()
        self.failed_phase = None

    def act(self, obs, env) -> np.ndarray:
        while not self._queue and self._phases:
            phase, plan = self._phases.popleft()
            actions = plan()
            if actions is None:  # unreachable target: stop here and hold, the episode fails
                self.failed_phase = phase
                self._phases.clear()
            else:
                self._queue.extend(actions)
        if self._queue:
            self._last = self._queue.popleft()
        return self._last.copy()

    def describe(self) -> dict:
        return {**super().describe(), "source": "mani_skill.examples.motionplanning.panda.solutions"}


def maniskill_env_of(env, env_id: str):
    """The ManiSkill BaseEnv inside a farm env, or ValueError naming what was passed instead."""
    base = getattr(env, "unwrapped", env)
    ms = getattr(base, "maniskill_env", None)
    if ms is None:
        raise ValueError(f"the {env_id} expert needs an env from envs.make({env_id!r}), got {base!r}")
    return ms


for _task in SCRIPTS:
    register_expert(f"maniskill/panda/{_task}")(MotionPlanningExpert)
