"""Frames, rotations and angle conventions of ../shared/docs/CONVENTIONS.md, in one place.

- ``R_world_from_body``: 3x3 matrix taking body-frame vectors to the room frame.
- Quaternions: ``q_wxyz`` (scalar first, as in EuRoC CSV) or ``q_xyzw`` (scipy, TUM).
- Reported angles: R_world_from_body = Rz(yaw) Rx(pitch) Ry(roll), scipy ``"ZXY"`` intrinsic.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY_M_S2 = 9.80665
GRAVITY_WORLD = np.array([0.0, 0.0, -GRAVITY_M_S2])

# The usual rear camera in portrait: x_c = x_b, y_c = -y_b, z_c = -z_b (CONVENTIONS.md).
R_BODY_FROM_REAR_CAMERA = np.diag([1.0, -1.0, -1.0])


def wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    q = np.asarray(q_xyzw, dtype=float)
    return q[..., [3, 0, 1, 2]]


def rotation_from_wxyz(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(wxyz_to_xyzw(q_wxyz))


def euler_ypr_from_matrix(R_world_from_body: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) in radians, intrinsic Z-X-Y (CONVENTIONS.md, "Rotations")."""
    return Rotation.from_matrix(R_world_from_body).as_euler("ZXY")


def matrix_from_euler_ypr(yaw: float, pitch: float, roll: float) -> np.ndarray:
    return Rotation.from_euler("ZXY", [yaw, pitch, roll]).as_matrix()


def wrap_angle_rad(a: np.ndarray | float) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def wrap_angle_deg(a: np.ndarray | float) -> np.ndarray:
    """Wrap to (-180, 180] degrees (CONVENTIONS.md, per-angle errors)."""
    return np.degrees(wrap_angle_rad(np.radians(a)))


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(phi).as_matrix()


def so3_log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def rotation_error_deg(R_true: np.ndarray, R_est: np.ndarray) -> float:
    """Convention-free total rotation error |Log(R_true^T R_est)| in degrees."""
    return float(np.degrees(np.linalg.norm(so3_log(R_true.T @ R_est))))
