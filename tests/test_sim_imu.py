"""The simulated IMU against the true kinematics: rest, gyro = d/dt attitude, strapdown."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.frames import GRAVITY_M_S2, GRAVITY_WORLD, rotation_from_wxyz
from datasets.sim import load_scenario
from datasets.sim.engine import T0_NS, make_path
from datasets.sim.imu import IMU_PRESETS, imu_preset, simulate_imu


def _imu(name: str, preset: str, duration_s: float, seed: int = 0, t_start_s: float = 0.0):
    sc = load_scenario(name)
    path = make_path(sc, np.random.default_rng(seed))
    cfg = imu_preset(preset)
    t = t_start_s + np.arange(int(duration_s * cfg.rate_hz) + 1) / cfg.rate_hz
    return simulate_imu(path.kinematics(t), cfg, T0_NS, np.random.default_rng(seed + 1)), path


def test_imu_at_rest_reads_plus_g_on_the_up_axis():
    sim, _ = _imu("paper-static", "noiseless", 2.0)  # phone flat, screen up: body z is up
    np.testing.assert_allclose(sim.imu.accel_m_s2, np.tile([0.0, 0.0, GRAVITY_M_S2], (len(sim.imu), 1)), atol=1e-9)
    np.testing.assert_allclose(sim.imu.gyro_rad_s, 0.0, atol=1e-12)
    # pitched phone at the start of a walk (standing still): +g along R^T z_world
    sim, _ = _imu("paper-walk", "noiseless", 0.5)
    up_in_body = np.einsum("nji,j->ni", rotation_from_wxyz(sim.groundtruth.q_wxyz).as_matrix(), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(sim.imu.accel_m_s2, GRAVITY_M_S2 * up_in_body, atol=2e-3)  # tremor only
    # a noisy preset: the mean minus the true bias is g within the scale-factor error
    sim, _ = _imu("paper-static", "mid", 4.0, seed=3)
    mean = (sim.imu.accel_m_s2 - sim.groundtruth.bias_accel_m_s2).mean(axis=0)
    assert mean[2] == pytest.approx(GRAVITY_M_S2, abs=4 * IMU_PRESETS["mid"].accel_scale_sigma * GRAVITY_M_S2 + 0.01)
    assert np.abs(mean[:2]).max() < 0.01
    assert np.abs(sim.groundtruth.bias_accel_m_s2[0]).max() > 0  # turn-on bias is drawn and reported


def test_gyro_equals_derivative_of_true_attitude():
    """Finite differences of the GT quaternions (200 Hz) against the noiseless gyro, over a stop,
    an on-the-spot turn and walking (paper-walk 3-8 s)."""
    sim, _ = _imu("paper-walk", "noiseless", 5.0, t_start_s=3.0)
    R = rotation_from_wxyz(sim.groundtruth.q_wxyz)
    dt = 1.0 / 200.0
    omega_fd = (R[:-1].inv() * R[1:]).as_rotvec() / dt  # body-frame rate at the interval midpoint
    omega_mid = 0.5 * (sim.imu.gyro_rad_s[:-1] + sim.imu.gyro_rad_s[1:])
    assert np.abs(omega_mid).max() > 1.0  # the window contains the turn
    np.testing.assert_allclose(omega_fd, omega_mid, atol=5e-3)
    # the world-frame rate would be a different vector while the phone is pitched
    omega_world = np.einsum("nij,nj->ni", R[:-1].as_matrix(), omega_mid)
    assert np.abs(omega_world - omega_fd).max() > 0.3


def test_strapdown_of_noiseless_imu_reproduces_ground_truth():
    sim, _ = _imu("paper-walk", "noiseless", 8.0, t_start_s=2.0)
    gt, imu = sim.groundtruth, sim.imu
    dt = 1.0 / 200.0
    R = rotation_from_wxyz(gt.q_wxyz[0]).as_matrix()
    v, p = gt.v_m_s[0].copy(), gt.p_m[0].copy()
    a_prev = R @ imu.accel_m_s2[0] + GRAVITY_WORLD
    pos_err, att_err = [], []
    for k in range(len(imu) - 1):
        w_mid = 0.5 * (imu.gyro_rad_s[k] + imu.gyro_rad_s[k + 1])
        R = R @ Rotation.from_rotvec(w_mid * dt).as_matrix()
        a_next = R @ imu.accel_m_s2[k + 1] + GRAVITY_WORLD
        p = p + v * dt + (2 * a_prev + a_next) / 6 * dt * dt
        v = v + 0.5 * (a_prev + a_next) * dt
        a_prev = a_next
        pos_err.append(np.linalg.norm(p - gt.p_m[k + 1]))
        R_true = rotation_from_wxyz(gt.q_wxyz[k + 1]).as_matrix()
        att_err.append(np.linalg.norm(Rotation.from_matrix(R_true.T @ R).as_rotvec()))
    travelled = np.sum(np.linalg.norm(np.diff(gt.p_m, axis=0), axis=1))
    assert travelled > 3.0
    assert max(pos_err) < 0.01  # < 1 cm after 8 s of walking
    assert max(att_err) < np.radians(0.05)
    assert np.linalg.norm(v - gt.v_m_s[-1]) < 0.005
