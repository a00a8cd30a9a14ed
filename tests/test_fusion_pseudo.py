"""Pseudo-measurements: Jacobians against finite differences, and PDR step speed (pdr API)
bridging a fix outage."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.records import ImuModel
from fusion.config import FusionConfig, InitConfig, StepSpeedConfig
from fusion.run import run_fused
from fusion.state import ERROR_DIM, FilterState, NominalState, inject
from fusion.synthetic import pose_fixes, simulate_walk
from fusion.update import horizontal_speed_model, nonholonomic_model, zero_velocity_model
from pdr.config import StepLengthConfig

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)


def _jacobian_fd(model, nominal):
    """d h / d dx by central differences, h(x) = z - y(x) for a zero measurement."""
    base = FilterState(nominal, np.eye(ERROR_DIM))
    y0, H = model(base)
    eps = 1e-7
    num = np.empty_like(H)
    for j in range(ERROR_DIM):
        dx = np.zeros(ERROR_DIM)
        dx[j] = eps
        yp, _ = model(FilterState(inject(nominal, dx), base.P))
        ym, _ = model(FilterState(inject(nominal, -dx), base.P))
        num[:, j] = -(yp - ym) / (2 * eps)  # y = z - h(x)
    return H, num


def test_pseudo_measurement_jacobians():
    R = Rotation.from_euler("ZXY", [0.4, 0.2, -0.1]).as_matrix()
    nom = NominalState(0, np.zeros(3), np.array([0.3, -0.8, 0.05]), R, np.zeros(3), np.zeros(3))
    for model in (nonholonomic_model, zero_velocity_model,
                  lambda s: horizontal_speed_model(s, 0.7)):
        H, num = _jacobian_fd(model, nom)
        np.testing.assert_allclose(H, num, atol=1e-7)
    y, _ = horizontal_speed_model(FilterState(nom, np.eye(15)), 0.7)
    np.testing.assert_allclose(y, [0.7 - np.hypot(0.3, -0.8)], atol=1e-15)


def test_step_speed_bridges_a_fix_outage():
    """Fixes for 8 s, then 12 s of IMU only with a 0.05 m/s^2 accelerometer bias: the PDR step
    speed (Weinberg K set for this walk: 0.44 m per step at 1.8 Hz) holds the along-track
    speed; without it the position drifts by ~0.4 m (measured 0.40 vs 0.036 m)."""
    rng = np.random.default_rng(31)
    imu, gt = simulate_walk(20.0, imu_model=MODEL, rng=rng, accel_bias_m_s2=(0.05, -0.04, 0.0))
    fixes = [f for f in pose_fixes(gt, 0.25, sigma_p_m=0.01, sigma_theta_rad=0.01, rng=rng)
             if f.t_ns < gt.t_ns[0] + 8_000_000_000]
    end_err = {}
    for enabled in (False, True):
        cfg = FusionConfig(init=InitConfig(sigma_p_m=0.01), step_speed=StepSpeedConfig(
            enabled=enabled, sigma_m_s=0.05, length=StepLengthConfig(weinberg_k=0.275)))
        res = run_fused(imu, MODEL, fixes, cfg)
        idx = np.searchsorted(gt.t_ns, res.trajectory.t_ns)
        end_err[enabled] = float(np.linalg.norm(res.trajectory.p_m[-1, :2] - gt.p_m[idx[-1], :2]))
        if enabled:
            ok, gated = res.pseudo_counts["step_speed"]
            assert ok == 36 and gated == 0  # 1.8 steps/s over 20 s, all accepted
    assert end_err[True] < 0.08
    assert end_err[False] > 4.0 * end_err[True]
