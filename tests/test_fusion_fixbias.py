"""Time-correlated fix noise (Gauss-Markov fix-bias state), lever-arm NHC, causal ZUPT
detector and 2 m outliers: closed forms, finite differences and seeded synthetic runs."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuData, ImuModel, PoseMeasurement
from fusion.config import FixBiasConfig, FusionConfig, InitConfig, NonHolonomicConfig
from fusion.eskf import fix_bias_model, initial_state
from fusion.propagation import FixBiasModel, ProcessNoise, propagate_with_transition
from fusion.run import causal_standing, run_fused
from fusion.state import (AUGMENTED_DIM, DBFIX, ERROR_DIM, FilterState, NominalState,
                          difference, inject)
from fusion.synthetic import pose_fixes, simulate_walk
from fusion.update import nonholonomic_model, position_model
from pdr.config import ZeroVelocityConfig as StandingDetector

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)
NOISE = ProcessNoise(1.6e-3, 1.2e-4, 3e-4, 2e-5)
G = np.array([0.0, 0.0, -9.80665])


def _nominal(rng, fix_bias=None):
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix()
    return NominalState(0, rng.normal(size=3), rng.normal(size=3), R, rng.normal(size=3) * 0.01,
                        rng.normal(size=3) * 1e-3, fix_bias)


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T / n + np.eye(n) * 1e-3


def test_augmented_propagation_matches_gauss_markov_closed_form():
    rng = np.random.default_rng(3)
    b0 = np.array([0.1, -0.05, 0.0])
    nom = _nominal(rng, b0)
    P = _spd(rng, AUGMENTED_DIM)
    model = FixBiasModel(0.2, 4.0, (0, 1))
    omega, f = rng.normal(size=3) * 0.3, rng.normal(size=3) + [0, 0, 9.8]
    dt = 0.005
    out, F_aug = propagate_with_transition(FilterState(nom, P), omega, f, int(dt * 1e9), NOISE,
                                           G, model)
    ref, F = propagate_with_transition(FilterState(replace(nom, fix_bias_m=None),
                                                   P[:ERROR_DIM, :ERROR_DIM]),
                                       omega, f, int(dt * 1e9), NOISE, G)
    phi = np.exp(-dt / 4.0)
    # the 15-state block is the plain filter's; the bias decays by phi = exp(-dt / tau)
    np.testing.assert_allclose(out.P[:ERROR_DIM, :ERROR_DIM], ref.P, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(F_aug[:ERROR_DIM, :ERROR_DIM], F, atol=0.0)
    np.testing.assert_allclose(out.nominal.fix_bias_m, phi * b0, rtol=1e-15)
    np.testing.assert_allclose(out.P[:ERROR_DIM, DBFIX.slice],
                               F @ P[:ERROR_DIM, DBFIX.slice] * phi, rtol=1e-12, atol=1e-15)
    q = 0.2**2 * (1 - phi**2)
    expect_bb = phi**2 * P[DBFIX.slice, DBFIX.slice] + np.diag([q, q, q * 1e-8])
    np.testing.assert_allclose(out.P[DBFIX.slice, DBFIX.slice], expect_bb, rtol=1e-12)
    np.testing.assert_allclose(out.nominal.p_m, ref.nominal.p_m, atol=0.0)


def test_stationary_bias_variance_is_kept_over_many_steps():
    """From var = sigma^2 the discrete Gauss-Markov step keeps var = sigma^2 (stationary)."""
    rng = np.random.default_rng(4)
    nom = replace(_nominal(rng, np.zeros(3)), v_m_s=np.zeros(3))
    P = np.eye(AUGMENTED_DIM) * 1e-4
    P[DBFIX.slice, DBFIX.slice] = np.diag([0.15**2, 0.15**2, 0.15**2 * 1e-8])
    model = FixBiasModel(0.15, 2.0, (0, 1))
    s = FilterState(nom, P)
    for k in range(1, 401):  # 2 s
        s, _ = propagate_with_transition(s, np.zeros(3), -G, k * 5_000_000, NOISE, G, model)
    np.testing.assert_allclose(np.diag(s.P)[DBFIX.slice][:2], 0.15**2, rtol=1e-9)


def test_position_model_with_bias_jacobian_by_finite_differences():
    rng = np.random.default_rng(5)
    nom = _nominal(rng, np.array([0.2, -0.1, 0.0]))
    st = FilterState(nom, np.eye(AUGMENTED_DIM))
    z = np.array([1.0, 2.0, 0.3])
    y0, H = position_model(st, z)
    np.testing.assert_allclose(y0, z - nom.p_m - nom.fix_bias_m, atol=1e-15)
    eps = 1e-7
    num = np.empty_like(H)
    for j in range(AUGMENTED_DIM):
        dx = np.zeros(AUGMENTED_DIM)
        dx[j] = eps
        yp, _ = position_model(FilterState(inject(nom, dx), st.P), z)
        ym, _ = position_model(FilterState(inject(nom, -dx), st.P), z)
        num[:, j] = -(yp - ym) / (2 * eps)
    np.testing.assert_allclose(H, num, atol=1e-8)
    # box-minus inverts box-plus on all 18 components
    dx = rng.normal(size=AUGMENTED_DIM) * 0.01
    np.testing.assert_allclose(difference(inject(nom, dx), nom), dx, atol=1e-12)


def test_initial_covariance_of_the_bias():
    fix = PoseMeasurement(0, 0, np.array([1.0, 2.0, 0.3]), None, np.eye(3) * 0.1**2, "t")
    cfg = FusionConfig(fix_bias=FixBiasConfig(enabled=True, sigma_m=0.2))
    s = initial_state(fix, 0, np.array([0, 0, 9.8]), np.zeros(3), cfg)
    assert s.P.shape == (AUGMENTED_DIM, AUGMENTED_DIM)
    # from the first fix: var(p) = var(w) + sb^2, cov(p, b) = -sb^2
    assert s.P[0, 0] == pytest.approx(0.1**2 + 0.2**2, rel=1e-12)
    assert s.P[0, DBFIX.offset] == pytest.approx(-0.2**2, rel=1e-12)
    assert s.P[2, 2] == pytest.approx(0.1**2, rel=1e-6)  # horizontal only: z unbiased
    known = replace(cfg, init=InitConfig(initial_position_m=[5.0, 6.0, 0.3], sigma_p_m=0.02))
    s2 = initial_state(fix, 0, np.array([0, 0, 9.8]), np.zeros(3), known)
    np.testing.assert_allclose(s2.nominal.p_m, [5.0, 6.0, 0.3])
    assert s2.P[0, 0] == pytest.approx(0.02**2) and s2.P[0, DBFIX.offset] == 0.0
    assert known.init.initial_position_m == (5.0, 6.0, 0.3)
    with pytest.raises(ConfigError):
        FixBiasConfig(enabled=True, correlation_time_s=0.0)
    assert fix_bias_model(FusionConfig()) is None


def test_config_round_trips_through_the_replay_dict():
    from tools.pipeline import dataclass_from_dict
    from tools.real_vlp_eval import cart_config, start_position

    cfg = cart_config(start_position_m=start_position("B"))
    assert dataclass_from_dict(FusionConfig, cfg.to_dict()) == cfg
    import json

    assert dataclass_from_dict(FusionConfig, json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_lever_arm_nonholonomic_model():
    """A cart turning at w about z with the IMU l ahead of the rear axle: the IMU moves
    sideways at -w l, which the lever-arm constraint expects (zero innovation)."""
    rng = np.random.default_rng(6)
    w, l, speed = 0.4, 0.3, 0.25
    R = Rotation.from_euler("z", 0.7).as_matrix()
    v_body = np.array([-w * l, speed, 0.0])
    nom = NominalState(0, np.zeros(3), R @ v_body, R, np.zeros(3), np.array([0, 0, 1e-3]))
    st = FilterState(nom, np.eye(ERROR_DIM))
    omega = np.array([0.0, 0.0, w + 1e-3])  # measured = true rate + bias
    y, H = nonholonomic_model(st, omega, l)
    np.testing.assert_allclose(y, 0.0, atol=1e-15)
    y_plain, _ = nonholonomic_model(st)
    np.testing.assert_allclose(y_plain, [w * l, 0.0], atol=1e-15)
    nom2 = _nominal(rng)
    st2 = FilterState(nom2, np.eye(ERROR_DIM))
    omega2 = rng.normal(size=3)
    _, H2 = nonholonomic_model(st2, omega2, l)
    eps = 1e-7
    num = np.empty_like(H2)
    for j in range(ERROR_DIM):
        dx = np.zeros(ERROR_DIM)
        dx[j] = eps
        yp, _ = nonholonomic_model(FilterState(inject(nom2, dx), st2.P), omega2, l)
        ym, _ = nonholonomic_model(FilterState(inject(nom2, -dx), st2.P), omega2, l)
        num[:, j] = -(yp - ym) / (2 * eps)
    np.testing.assert_allclose(H2, num, atol=1e-7)
    with pytest.raises(ConfigError):
        NonHolonomicConfig(lever_forward_m=20.0)


def still_move_still(rng, jitter_ns: int = 0) -> ImuData:
    """9 s of a 200 Hz IMU: still, moving from 3 s to 6 s, still; stamps jittered by up to
    ``jitter_ns`` (drawn last, so the samples do not depend on it)."""
    n = 200 * 9
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(size=(n, 3)) * 0.003
    gyro = rng.normal(size=(n, 3)) * 1e-4
    moving = slice(600, 1200)  # 3 s .. 6 s
    acc[moving] += rng.normal(size=(600, 3)) * 0.3
    gyro[moving] += 0.05
    if jitter_ns:
        t = t + rng.integers(-jitter_ns, jitter_ns, n)
    return ImuData(t, gyro, acc)


def test_causal_standing_detector():
    rng = np.random.default_rng(7)
    imu = still_move_still(rng)
    det = StandingDetector(window_s=0.5, accel_std_max_m_s2=0.02, gyro_max_rad_s=0.005,
                           min_duration_s=1.0)
    mask = causal_standing(imu, det)
    t_s = (imu.t_ns - imu.t_ns[0]) * 1e-9
    # first flag after window (0.5 s) + 1 s of stillness; never while moving; back 1 s after
    first = t_s[np.argmax(mask)]
    assert 0.99 <= first <= 1.51
    assert not mask[(t_s >= 3.0) & (t_s < 6.0)].any()
    back = t_s[(t_s >= 6.0) & mask][0]
    assert 6.99 <= back <= 7.6
    assert mask[t_s > 7.6].all()
    # causal: the mask up to k does not change when the samples after k do
    k = 1500
    cut = ImuData(imu.t_ns[:k], imu.gyro_rad_s[:k], imu.accel_m_s2[:k])
    np.testing.assert_array_equal(causal_standing(cut, det), mask[:k])


def test_two_metre_outliers_are_gated_with_the_bias_state():
    """10 s walk, 1 Hz pose fixes (2 cm, 0.01 rad) and the fix-bias state on: five 2 m
    outliers injected between the fixes (``tools.real_vlp_eval.inject_outliers``, seeded) are
    all rejected by the gate and leave the trajectory unchanged (< 1e-6 m: a rejected fix
    only splits an IMU interval)."""
    from tools.real_vlp_eval import inject_outliers

    rng = np.random.default_rng(8)
    imu, gt = simulate_walk(10.0, imu_model=MODEL, rng=rng)
    fixes = pose_fixes(gt, 1.0, sigma_p_m=0.02, sigma_theta_rad=0.01, rng=rng)
    cfg = FusionConfig(init=InitConfig(sigma_v_m_s=1.0),
                       fix_bias=FixBiasConfig(enabled=True, sigma_m=0.1, correlation_time_s=5.0))
    res = run_fused(imu, MODEL, fixes, cfg)
    noisy, injected = inject_outliers(fixes, 5, np.random.default_rng(1), skip_first=2)
    assert len(noisy) == len(fixes) + 5 and len(injected) == 5
    for k in injected:  # 2 m off a real fix, 0.5 s later
        assert np.hypot(*(noisy[k].p_m[:2] - noisy[k - 1].p_m[:2])) == pytest.approx(2.0)
        assert noisy[k].t_ns - noisy[k - 1].t_ns == 500_000_000
    res_o = run_fused(imu, MODEL, noisy, cfg)
    assert [res_o.logs[k].reason for k in injected] == ["gate"] * 5
    assert all(res_o.logs[k].nis > 100 for k in injected)
    assert res.n_rejected == 0 and res_o.n_rejected == 5
    assert np.max(np.abs(res_o.trajectory.p_m - res.trajectory.p_m)) < 1e-6
    assert res_o.fix_bias_m is not None and res_o.fix_bias_m.shape == (len(res_o.trajectory), 3)
