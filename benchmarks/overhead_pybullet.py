"""What the farm's PyBullet env costs over the same scene driven by raw pybullet calls.

    .venv/bin/python benchmarks/overhead_pybullet.py --steps 1000             # every arm, state only and render
    .venv/bin/python benchmarks/overhead_pybullet.py --steps 200 --render --arm panda

Baseline: the same URDF, table and cube built with plain pybullet calls in DIRECT mode, stepped at the
same 240 Hz physics / 20 Hz control, reading the same joint, TCP and cube state each step (and, with
rendering, the same two tiny-renderer views). It replays the joint targets the farm env reached, so both
move the robot alike; the farm env does the rest of its work on top: pinocchio IK, state assembly,
success evaluation, action validation. The two run in alternating blocks so that load from other
processes falls on both alike; rates use CPU time, wall-clock rates are reported too. Prints JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import envs  # noqa: E402
from benchmarks.timing import timed  # noqa: E402
import envs.pybullet as pbf  # noqa: E402

TASK = "place-cube"
BLOCKS = 6


class RawScene:
    """The family's scene in raw pybullet calls: robot, table, cube, target, two cameras."""

    def __init__(self, arm: pbf.ArmSpec, size: int):
        with pbf.quiet_stdout():  # the build banner would corrupt the JSON this prints
            import pybullet as p

            self.cid = cid = p.connect(p.DIRECT)
        self.p, self.size, self.arm = p, size, arm
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(1.0 / pbf.PHYSICS_HZ, physicsClientId=cid)
        self.robot = p.loadURDF(str(pbf.assembled_urdf(arm)), useFixedBase=True, physicsClientId=cid)
        names = {p.getJointInfo(self.robot, i, physicsClientId=cid)[1].decode(): i
                 for i in range(p.getNumJoints(self.robot, physicsClientId=cid))}
        links = {p.getJointInfo(self.robot, i, physicsClientId=cid)[12].decode(): i
                 for i in range(p.getNumJoints(self.robot, physicsClientId=cid))}
        self.arm_idx = [names[j] for j in arm.arm_joints]
        self.finger_idx = [names[j] for j in arm.gripper_joints]
        self.read_idx = self.arm_idx + self.finger_idx
        self.tcp = links[arm.tcp_link]
        half = (0.45, 0.5, 0.02)
        table = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        table_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.72, 0.6, 0.45, 1), physicsClientId=cid)
        p.createMultiBody(0, table, table_vis, basePosition=(0.35, 0, -half[2]), physicsClientId=cid)
        marker = p.createVisualShape(p.GEOM_CYLINDER, radius=0.03, length=0.002, rgbaColor=(0.1, 0.75, 0.2, 1),
                                     physicsClientId=cid)
        p.createMultiBody(0, -1, marker, basePosition=(0.5, 0.1, 0.001), physicsClientId=cid)
        box = (pbf.CUBE_HALF,) * 3
        cube = p.createCollisionShape(p.GEOM_BOX, halfExtents=box, physicsClientId=cid)
        cube_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=box, rgbaColor=(0.85, 0.1, 0.1, 1), physicsClientId=cid)
        self.cube = p.createMultiBody(0.05, cube, cube_vis, basePosition=(0.5, 0, pbf.CUBE_HALF), physicsClientId=cid)
        # The same contact settings as the farm's scene; a cube left to sleep would be cheaper to simulate.
        p.changeDynamics(self.cube, -1, lateralFriction=1.0, spinningFriction=0.001,
                         activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
        for i in self.finger_idx:
            p.changeDynamics(self.robot, i, lateralFriction=1.5, physicsClientId=cid)
        self.projection = p.computeProjectionMatrixFOV(50, 1.0, 0.05, 3.0)
        self.front = p.computeViewMatrix((1.35, 0.0, 0.75), (0.35, 0.0, 0.12), (0, 0, 1))

    def start_like(self, env) -> None:
        """Put robot and cube where the farm env's episode starts."""
        p, cid, base = self.p, self.cid, env.unwrapped
        scene = base.scene()
        p.resetBasePositionAndOrientation(self.cube, scene["cube"], base._read()["cube_quat"], physicsClientId=cid)
        for i, q in zip(self.arm_idx, base.home_q):
            p.resetJointState(self.robot, i, q, physicsClientId=cid)
        for i in self.finger_idx:
            p.resetJointState(self.robot, i, self.arm.gripper_open, physicsClientId=cid)

    def step(self, arm_targets, finger_target: float, render: bool) -> None:
        p, cid, arm = self.p, self.cid, self.arm
        p.setJointMotorControlArray(self.robot, self.arm_idx, p.POSITION_CONTROL, targetPositions=arm_targets,
                                    forces=[arm.arm_force] * len(self.arm_idx), physicsClientId=cid)
        p.setJointMotorControlArray(self.robot, self.finger_idx, p.POSITION_CONTROL,
                                    targetPositions=[finger_target] * len(self.finger_idx),
                                    forces=[arm.gripper_force] * len(self.finger_idx), physicsClientId=cid)
        for _ in range(round(pbf.PHYSICS_HZ / pbf.CONTROL_HZ)):
            p.stepSimulation(physicsClientId=cid)
        p.getJointStates(self.robot, self.read_idx, physicsClientId=cid)
        p.getBasePositionAndOrientation(self.cube, physicsClientId=cid)
        tcp = p.getLinkState(self.robot, self.tcp, computeForwardKinematics=True, physicsClientId=cid)
        if render:
            p.getCameraImage(self.size, self.size, self.front, self.projection, renderer=p.ER_TINY_RENDERER,
                             flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)
            rot = np.reshape(p.getMatrixFromQuaternion(tcp[5]), (3, 3))
            eye = np.asarray(tcp[4]) - 0.11 * rot[:, 2] + 0.07 * rot[:, 0]
            wrist = p.computeViewMatrix(eye, np.asarray(tcp[4]) + 0.12 * rot[:, 2], rot[:, 0])
            p.getCameraImage(self.size, self.size, wrist, p.computeProjectionMatrixFOV(75, 1.0, 0.01, 2.0),
                             renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.cid)


def farm_env(arm: str, steps: int, render: bool, size: int):
    env = envs.make(f"pybullet/{arm}/{TASK}", render_images=render, image_size=size,
                    max_episode_steps=steps + 1, terminate_on_success=False)
    env.reset(seed=0)
    return env


def joint_targets(arm: str, actions: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """The joint positions the farm env reaches under `actions`: what the raw scene replays."""
    env = farm_env(arm, len(actions), False, 8)
    spec, n = env.unwrapped.arm, len(env.unwrapped.arm.arm_joints)
    out = []
    for action in actions:
        obs = env.step(action)[0]
        closing = (float(action[4]) + 1.0) / 2.0
        out.append((obs["state"][:n].astype(np.float64), spec.gripper_open + (spec.gripper_closed - spec.gripper_open) * closing))
    env.close()
    return out


def measure(steps: int, render: bool, arm: str = "panda", size: int = 64) -> dict:
    """Steps/s of `envs.make("pybullet/<arm>/place-cube")` and of the raw scene on the same motion."""
    if steps < BLOCKS:
        raise ValueError(f"steps must be >= {BLOCKS} (one per timing block), got {steps}")
    if arm not in pbf.ARMS:
        raise ValueError(f"unknown arm {arm!r}; known: {sorted(pbf.ARMS)}")
    rng = np.random.default_rng(0)
    actions = (rng.uniform(-1, 1, (steps, 5)) * np.array([0.02, 0.02, 0.02, 0.1, 1.0])).astype(np.float32)
    targets = joint_targets(arm, actions)
    env, raw = farm_env(arm, steps, render, size), RawScene(pbf.ARMS[arm], size)
    raw.start_like(env)
    totals = {"farm": np.zeros(2), "native": np.zeros(2)}
    runs = {"farm": lambda idx: [env.step(actions[i]) for i in idx],
            "native": lambda idx: [raw.step(*targets[i], render) for i in idx]}
    for k, idx in enumerate(np.array_split(np.arange(steps), BLOCKS)):
        for name in sorted(runs, reverse=k % 2 == 1):  # alternate which goes first
            totals[name] += timed(lambda: runs[name](idx))
    env.close()
    raw.close()
    return _report(arm, steps, render, size, totals)


def _report(arm: str, steps: int, render: bool, size: int, totals: dict) -> dict:
    rate = {name: {"steps_per_s_cpu": round(steps / t[1], 1), "steps_per_s_wall": round(steps / t[0], 1)}
            for name, t in totals.items()}
    farm, native = rate["farm"]["steps_per_s_cpu"], rate["native"]["steps_per_s_cpu"]
    return {
        "env": f"pybullet/{arm}/{TASK}",
        "steps": steps,
        "render": render,
        "image_size": size if render else None,
        "cameras": ["front", "wrist"] if render else [],
        "farm_steps_per_s": farm,
        "native_steps_per_s": native,
        "overhead": round(1 - farm / native, 3),
        "ratio_farm_to_native": round(farm / native, 3),
        "rates": rate,
        "goal": "overhead < 0.10",
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2),
                    "python": platform.python_version()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="state-only steps (render runs use a fifth)")
    parser.add_argument("--render", action="store_true", help="only the render case")
    parser.add_argument("--arm", action="append", help="arms to measure (default: every arm)")
    parser.add_argument("--image-size", type=int, default=64)
    args = parser.parse_args()
    results = []
    for arm in args.arm or sorted(pbf.ARMS):
        if not args.render:
            results.append(measure(args.steps, render=False, arm=arm))
        render_steps = args.steps if args.render else max(BLOCKS, args.steps // 5)
        results.append(measure(render_steps, render=True, arm=arm, size=args.image_size))
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
