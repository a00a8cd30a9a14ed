"""Attitude (Mahony AHRS) and heading against known rotation sequences."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.frames import GRAVITY_M_S2, matrix_from_euler_ypr
from pdr.config import AhrsConfig
from pdr.heading import heading_from_attitude, heading_to_direction, run_ahrs, tilt_from_accel, with_yaw


def body_rate(t: np.ndarray) -> np.ndarray:
    """Smooth body rates (rad/s): a yaw sweep with pitch/roll nods, like a walker turning."""
    return np.column_stack([
        0.6 * np.sin(2 * np.pi * 0.25 * t),
        0.4 * np.sin(2 * np.pi * 0.4 * t + 1.0),
        0.8 * np.sin(2 * np.pi * 0.05 * t) + 0.3,
    ])


def true_attitude(R0: Rotation, t: np.ndarray, substeps: int = 50) -> Rotation:
    """R(t) by integrating q' = q (x) [0, w]/2 with the midpoint rule on a 50x finer grid."""
    x, y, z, w = R0.as_quat()
    fine_t = (t[:-1, None] + (np.arange(substeps)[None, :] + 0.5) * (np.diff(t)[:, None] / substeps)).ravel()
    rotvecs = (body_rate(fine_t) * np.repeat(np.diff(t) / substeps, substeps)[:, None])
    increments = Rotation.from_rotvec(rotvecs).as_quat().tolist()
    out = [(x, y, z, w)]
    for k, (dx, dy, dz, dw) in enumerate(increments):
        w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)
        if (k + 1) % substeps == 0:
            out.append((x, y, z, w))
    return Rotation.from_quat(np.array(out))


def angle_deg(Ra: Rotation, Rb: Rotation) -> np.ndarray:
    return np.degrees((Ra.inv() * Rb).magnitude())


@pytest.fixture(scope="module")
def sequence():
    t = np.arange(0.0, 20.0, 0.01)
    R0 = Rotation.from_euler("ZXY", [0.3, 0.2, -0.1])
    R = true_attitude(R0, t)
    accel = R.inv().apply(np.array([0.0, 0.0, GRAVITY_M_S2]))  # specific force, no linear accel
    t_ns = (t * 1e9).astype(np.int64)
    return t_ns, body_rate(t), accel, R


def test_gyro_integration_follows_the_known_rotation(sequence):
    t_ns, gyro, accel, R = sequence
    att = run_ahrs(t_ns, gyro, accel, AhrsConfig(kp_rad_s=0.0), R0_world_from_body=R[0].as_matrix())
    est = Rotation.from_quat(att.q_wxyz[:, [1, 2, 3, 0]])
    err = angle_deg(R, est)
    # Trapezoid-rule integration on a 100 Hz grid: second order, tiny error after 20 s.
    assert err.max() < 5e-3
    # The sequence really rotates (the yaw sweeps more than a full turn).
    assert np.ptp(np.unwrap(heading_from_attitude(R.as_matrix()))) > np.radians(300)


def test_gravity_correction_removes_an_initial_tilt_error(sequence):
    t_ns, gyro, accel, R = sequence
    wrong = R[0] * Rotation.from_rotvec(np.radians([8.0, -6.0, 0.0]))
    att = run_ahrs(t_ns, gyro, accel, AhrsConfig(kp_rad_s=2.0), R0_world_from_body=wrong.as_matrix())
    est = Rotation.from_quat(att.q_wxyz[:, [1, 2, 3, 0]])
    up_true = R.inv().apply([0.0, 0.0, 1.0])
    up_est = est.inv().apply([0.0, 0.0, 1.0])
    tilt_err = np.degrees(np.arccos(np.clip(np.sum(up_true * up_est, axis=1), -1, 1)))
    assert tilt_err[0] > 9.0
    assert tilt_err[t_ns > 5e9].max() < 0.01  # converged (time constant ~ 1 / kp)
    # Yaw is not observable from gravity: the correction must not spin it away.
    dpsi = heading_from_attitude(est.as_matrix()) - heading_from_attitude(R.as_matrix())
    assert np.degrees(np.abs(np.angle(np.exp(1j * dpsi[t_ns > 5e9])))).max() < 2.0


def test_tilt_from_accel_inverts_the_zxy_angles():
    rng = np.random.default_rng(0)
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4)
        R = matrix_from_euler_ypr(yaw, pitch, roll)
        f = R.T @ np.array([0.0, 0.0, GRAVITY_M_S2])
        np.testing.assert_allclose(tilt_from_accel(f, yaw), R, atol=1e-12)


def test_heading_equals_zxy_yaw_without_roll_for_any_pitch():
    for yaw in np.radians([-170.0, -90.0, 0.0, 33.0, 179.0]):
        for pitch in np.radians([-80.0, 0.0, 45.0, 89.0]):
            R = matrix_from_euler_ypr(yaw, pitch, 0.0)
            assert heading_from_attitude(R) == pytest.approx(yaw, abs=1e-12)
    # Identity attitude: the phone's head points to +Y, heading 0, direction (0, 1).
    assert heading_from_attitude(np.eye(3)) == 0.0
    np.testing.assert_allclose(heading_to_direction(np.pi / 2), [-1.0, 0.0], atol=1e-15)


def test_with_yaw_sets_the_heading_and_keeps_the_tilt():
    R = matrix_from_euler_ypr(0.4, 0.3, 0.1)
    R2 = with_yaw(R, -1.2)
    assert heading_from_attitude(R2) == pytest.approx(-1.2, abs=1e-12)
    np.testing.assert_allclose(R2.T @ [0, 0, 1], R.T @ [0, 0, 1], atol=1e-12)


def test_attitude_interpolation_hits_the_samples_and_the_midpoints(sequence):
    t_ns, gyro, accel, R = sequence
    att = run_ahrs(t_ns, gyro, accel, AhrsConfig(kp_rad_s=0.0), R0_world_from_body=R[0].as_matrix())
    np.testing.assert_allclose(att.at(t_ns[:50]), att.R_world_from_body[:50], atol=1e-12)
    mid = att.at(t_ns[10:11] + 5_000_000)[0]  # half way between samples 10 and 11
    a, b = Rotation.from_matrix(att.R_world_from_body[10]), Rotation.from_matrix(att.R_world_from_body[11])
    half = a * Rotation.from_rotvec(0.5 * (a.inv() * b).as_rotvec())
    np.testing.assert_allclose(mid, half.as_matrix(), atol=1e-12)
    # Clamped outside the span.
    np.testing.assert_allclose(att.at(np.array([t_ns[-1] + 10**9]))[0], att.R_world_from_body[-1], atol=1e-12)
