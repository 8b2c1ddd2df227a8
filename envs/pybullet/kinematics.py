"""Forward kinematics and damped-least-squares IK of an arm's TCP (pinocchio, on the simulated URDF),
and the top-down TCP orientation both the env and the expert use."""
from __future__ import annotations

from pathlib import Path

import numpy as np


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


def wrap_angle(angle):
    """Angle(s) in [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
