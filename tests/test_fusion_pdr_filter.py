"""PDR-propagated filter (fusion.pdr_filter): motion model, gated updates, re-anchoring."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError

from fusion.pdr_filter import PdrFilterConfig, predict_step, update_position


def _numeric_jacobian(x, length, heading):
    cfg = PdrFilterConfig()
    P = np.zeros((4, 4))
    f0, _ = predict_step(x, P, length, heading, 0.5, cfg)
    J = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = 1e-7
        f1, _ = predict_step(x + dx, P, length, heading, 0.5, cfg)
        J[:, i] = (f1 - f0) / 1e-7
    return J


def test_step_moves_along_the_heading_and_scales_with_k() -> None:
    cfg = PdrFilterConfig()
    x = np.array([1.0, 2.0, 0.1, 1.2])
    x1, _ = predict_step(x, np.eye(4) * 1e-4, 0.7, 0.4, 0.5, cfg)
    psi = 0.5
    np.testing.assert_allclose(x1[:2], [1.0 - 0.84 * np.sin(psi), 2.0 + 0.84 * np.cos(psi)], atol=1e-12)
    np.testing.assert_array_equal(x1[2:], x[2:])


def test_covariance_propagation_uses_the_true_jacobian() -> None:
    cfg = PdrFilterConfig()
    x = np.array([0.3, -0.2, 0.25, 0.9])
    P = np.diag([0.01, 0.02, 0.05, 0.01])
    _, P1 = predict_step(x, P, 0.65, 1.1, 0.0, cfg)
    J = _numeric_jacobian(x, 0.65, 1.1)
    psi = 1.1 + x[2]
    u, n = np.array([-np.sin(psi), np.cos(psi)]), np.array([-np.cos(psi), -np.sin(psi)])
    step = 0.65 * x[3]
    Q = np.zeros((4, 4))
    Q[:2, :2] = (cfg.sigma_length_rel * step) ** 2 * np.outer(u, u) + (step * cfg.sigma_heading_step_rad) ** 2 * np.outer(n, n)
    Q[3, 3] = cfg.scale_walk_per_sqrt_step**2
    np.testing.assert_allclose(P1, J @ P @ J.T + Q, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(P1) > 0)


def test_update_pulls_toward_fix_and_gate_rejects_outlier() -> None:
    x = np.array([0.0, 0.0, 0.0, 1.0])
    P = np.diag([0.04, 0.04, 0.01, 0.01])
    R = np.eye(2) * 0.04
    x1, P1, nis, ok = update_position(x, P, np.array([0.2, 0.0]), R, threshold=13.8)
    assert ok and nis == pytest.approx(0.2**2 / 0.08)
    assert x1[0] == pytest.approx(0.1) and P1[0, 0] == pytest.approx(0.02)
    _, _, nis, ok = update_position(x, P, np.array([2.0, 0.0]), R, threshold=13.8)
    assert not ok and nis == pytest.approx(4.0 / 0.08)


def test_filter_recovers_heading_offset_and_scale_from_fixes(monkeypatch) -> None:
    """Steps with a wrong heading (0.3 rad) and 20% short lengths: fixes correct both."""
    from datasets.records import ImuData, PoseMeasurement
    from fusion import pdr_filter
    from pdr.heading import Attitude
    from pdr.steps import StepEvents
    from pdr.tracker import PdrResult, StepLog

    rng = np.random.default_rng(7)
    n_steps = 120
    step_t = (1_000_000_000 + 500_000_000 * np.arange(1, n_steps + 1)).astype(np.int64)
    true_heading = np.where(np.arange(n_steps) < 60, -np.pi / 2, np.pi / 2 + 0.0)  # east, then west
    true_len = np.full(n_steps, 0.7)
    d = np.stack([-np.sin(true_heading), np.cos(true_heading)], 1) * true_len[:, None]
    truth = np.vstack([[0.0, 0.0], np.cumsum(d, axis=0)])

    log = StepLog(step_t, true_len * 0.8, true_heading - 0.3, d, np.zeros((n_steps, 3)))
    t_imu = np.arange(0, 62_000_000_000, 5_000_000, dtype=np.int64) + 1_000_000_000
    att = Attitude(t_imu, np.tile([1.0, 0, 0, 0], (len(t_imu), 1)))
    fake = PdrResult(None, StepEvents(step_t, step_t, np.ones(n_steps), np.ones(n_steps), np.ones(n_steps)),
                     log, att, np.zeros(len(t_imu), bool))
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *a, **k: fake)

    fixes = []
    for k in range(0, n_steps, 4):  # a fix every 2 s, 0.1 m noise
        p = np.array([*truth[k], 1.1]) + np.r_[rng.normal(0, 0.1, 2), 0]
        fixes.append(PoseMeasurement(int(step_t[k] - 1), int(step_t[k]), p, None, np.eye(3) * 0.01))
    outlier = np.array([*truth[61] + [2.0, 0.0], 1.1])
    fixes.append(PoseMeasurement(int(step_t[61] - 1), int(step_t[61]), outlier, None, np.eye(3) * 0.01))
    imu = ImuData(t_imu, np.zeros((len(t_imu), 3)), np.zeros((len(t_imu), 3)))
    res = pdr_filter.run_pdr_fused(imu, fixes)
    assert res.step_state[-1, 2] == pytest.approx(0.3, abs=0.05)
    assert res.step_state[-1, 3] == pytest.approx(1.25, abs=0.06)
    err = np.linalg.norm(res.step_state[:, :2] - truth[1:], axis=1)
    assert np.percentile(err[80:], 90) < 0.12  # converged: heading and scale learnt
    gated = [log for log in res.logs if not log.accepted]
    assert len(gated) == 1 and gated[0].t_ns == int(step_t[61] - 1)
    assert np.all(np.diff(res.trajectory.t_ns) == 5_000_000)


def _fake_walk(rng_seed: int = 7):
    """A fake PDR result (steps with a 0.3 rad heading error and 20 % short lengths), the true
    positions after each step, and fixes every 4 steps (0.1 m noise, one 2 m outlier)."""
    from datasets.records import ImuData, PoseMeasurement
    from pdr.heading import Attitude
    from pdr.steps import StepEvents
    from pdr.tracker import PdrResult, StepLog

    rng = np.random.default_rng(rng_seed)
    n_steps = 120
    step_t = (1_000_000_000 + 500_000_000 * np.arange(1, n_steps + 1)).astype(np.int64)
    true_heading = np.where(np.arange(n_steps) < 60, -np.pi / 2, np.pi / 2)
    d = np.stack([-np.sin(true_heading), np.cos(true_heading)], 1) * 0.7
    truth = np.vstack([[0.0, 0.0], np.cumsum(d, axis=0)])
    log = StepLog(step_t, np.full(n_steps, 0.56), true_heading - 0.3, d, np.zeros((n_steps, 3)))
    t_imu = np.arange(0, 62_000_000_000, 5_000_000, dtype=np.int64) + 1_000_000_000
    att = Attitude(t_imu, np.tile([1.0, 0, 0, 0], (len(t_imu), 1)))
    fake = PdrResult(None, StepEvents(step_t, step_t, np.ones(n_steps), np.ones(n_steps), np.ones(n_steps)),
                     log, att, np.zeros(len(t_imu), bool))
    fixes = []
    for k in range(0, n_steps, 4):
        p = np.array([*truth[k], 1.1]) + np.r_[rng.normal(0, 0.1, 2), 0]
        # the fix describes 1 ms before step k and arrives 0.9 s later (two steps on)
        fixes.append(PoseMeasurement(int(step_t[k] - 1_000_000), int(step_t[k] + 900_000_000), p, None,
                                     np.eye(3) * 0.01))
    imu = ImuData(t_imu, np.zeros((len(t_imu), 3)), np.zeros((len(t_imu), 3)))
    return fake, truth, fixes, imu


def test_streaming_filter_with_late_fixes_equals_the_offline_run(monkeypatch) -> None:
    """Fixes applied at their arrival, two steps after the instant they describe (rollback),
    give exactly the states of ``run_pdr_fused``, which sees fixes and steps in time order."""
    from fusion import pdr_filter

    fake, truth, fixes, imu = _fake_walk()
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *a, **k: fake)
    offline = pdr_filter.run_pdr_fused(imu, fixes)
    pdr = pdr_filter.start_pdr(imu, fixes[0])
    filt = pdr_filter.PdrFilter(fixes[0], pdr.attitude)
    steps = pdr_filter.pdr_steps_after(pdr.log, fixes[0].t_ns)
    si, rolled_back = 0, 0
    for f in fixes[1:]:
        while si < len(steps) and steps[si].t_ns <= f.arrival_t_ns:
            filt.predict(steps[si])
            si += 1
        rolled_back += filt.t_last_step_ns > f.t_ns
        filt.update(f)
    for s in steps[si:]:
        filt.predict(s)
    online = filt.result(imu.t_ns)
    assert rolled_back == len(fixes) - 1  # every fix was older than the newest step
    np.testing.assert_array_equal(online.step_state, offline.step_state)
    np.testing.assert_array_equal(online.trajectory.p_m, offline.trajectory.p_m)
    assert online.logs == offline.logs
    err = np.linalg.norm(online.step_state[:, :2] - truth[1:], axis=1)
    assert np.percentile(err[80:], 90) < 0.12


def test_pose_at_interpolates_extrapolates_and_keeps_the_ahrs_tilt() -> None:
    from datasets.frames import euler_ypr_from_matrix, matrix_from_euler_ypr
    from datasets.records import PoseMeasurement
    from fusion.pdr_filter import PdrFilter, PdrStep
    from pdr.heading import Attitude
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = 0.4, np.radians(28.0), np.radians(-3.0)
    R_ahrs = matrix_from_euler_ypr(yaw, pitch, roll)
    q = Rotation.from_matrix(R_ahrs).as_quat()[[3, 0, 1, 2]]
    t_att = np.arange(0, 5_000_000_000, 10_000_000, dtype=np.int64)
    att = Attitude(t_att, np.tile(q, (len(t_att), 1)))
    first = PoseMeasurement(1_000_000_000, 1_000_000_000, np.array([1.0, 2.0, 1.2]), R_ahrs, np.eye(3) * 0.01)
    f = PdrFilter(first, att)
    assert f.pose_at(999_999_999) is None
    f.predict(PdrStep(1_500_000_000, 0.6, 0.0))  # heading 0: +y
    f.predict(PdrStep(2_000_000_000, 0.6, -np.pi / 2))  # then +x
    np.testing.assert_allclose(f.pose_at(1_500_000_000).p_m, [1.0, 2.6, 1.2], atol=1e-12)
    np.testing.assert_allclose(f.pose_at(1_750_000_000).p_m, [1.3, 2.6, 1.2], atol=1e-12)
    np.testing.assert_allclose(f.pose_at(1_250_000_000).p_m, [1.0, 2.3, 1.2], atol=1e-12)
    # after the last step: the last step's velocity (0.6 m in 0.5 s along +x), for <= 1 s
    np.testing.assert_allclose(f.pose_at(2_250_000_000).p_m, [1.9, 2.6, 1.2], atol=1e-12)
    assert f.pose_at(3_000_000_001) is None
    # a heading offset learnt from fixes turns the AHRS yaw and keeps its pitch and roll
    f._after[-1][0][2] = 0.1
    ypr = euler_ypr_from_matrix(f.pose_at(2_000_000_000).R_world_from_body)
    np.testing.assert_allclose(ypr, [yaw + 0.1, pitch, roll], atol=1e-9)
    cov = f.pose_at(2_000_000_000).cov_xy
    np.testing.assert_allclose(cov, f.P[:2, :2], atol=0)
    with pytest.raises(ConfigError, match="not after the first fix"):
        f.predict(PdrStep(900_000_000, 0.6, 0.0))


def _level_attitude(yaw_rad: float, n: int = 500):
    from pdr.heading import Attitude
    from scipy.spatial.transform import Rotation

    t = np.arange(n, dtype=np.int64) * 10_000_000
    q = Rotation.from_euler("z", yaw_rad).as_quat()[[3, 0, 1, 2]]
    return Attitude(t, np.tile(q, (n, 1)))


def test_tilt_check_drops_a_fix_and_heading_update_has_the_closed_form_gain() -> None:
    from datasets.frames import matrix_from_euler_ypr
    from datasets.records import PoseMeasurement
    from fusion.pdr_filter import PdrFilter, PdrStep

    att = _level_attitude(0.3)
    cfg = PdrFilterConfig(max_tilt_error_rad=np.radians(20.0), fix_heading_sigma_floor_rad=0.1)
    cov = np.eye(6) * 0.0
    cov[:3, :3] = np.eye(3) * 0.01
    first = PoseMeasurement(100_000_000, 100_000_000, np.array([1.0, 1.0, 1.1]), matrix_from_euler_ypr(0.3, 0, 0), cov)
    f = PdrFilter(first, att, cfg)
    f.predict(PdrStep(500_000_000, 0.6, 0.3))
    P22 = f.P[2, 2]
    tilted = PoseMeasurement(600_000_000, 600_000_000, np.r_[f.x[:2], 1.1],
                             matrix_from_euler_ypr(0.3, np.radians(25.0), 0.0), cov)
    log = f.update(tilted)
    assert log.reason == "tilt" and not log.accepted
    # a level fix at the filter's position whose heading is 0.2 rad left of the AHRS: the
    # position innovation is zero (the position update only shrinks P), then dpsi moves by
    # K y with K = P22 / (P22 + 0.1^2) on the position-updated P
    level = PoseMeasurement(700_000_000, 700_000_000, np.r_[f.x[:2], 1.1], matrix_from_euler_ypr(0.5, 0.0, 0.0), cov)
    x_before = f.x
    _, P1, _, _ = update_position(f.x, f.P, f.x[:2], np.eye(2) * (0.01 + 0.3**2), 1e9)
    p22 = P1[2, 2]
    assert p22 < P22
    log = f.update(level)
    assert log.reason == "accepted"
    # the whole state moves along the gain column P1[:, 2] / S (position through its
    # correlation with dpsi)
    np.testing.assert_allclose(f.x - x_before, P1[:, 2] / (p22 + 0.01) * 0.2, rtol=1e-9, atol=1e-14)
    assert f.x[2] - x_before[2] == pytest.approx(p22 / (p22 + 0.01) * 0.2, rel=1e-9)
    assert f.P[2, 2] == pytest.approx(p22 * 0.01 / (p22 + 0.01), rel=1e-9)


def test_start_pdr_sets_the_heading_at_the_first_fix_not_at_the_start() -> None:
    """The phone turns by 90 deg in the first second, then rests; the first fix comes at 1.5 s
    with yaw 0.4 rad: the AHRS heading at 1.5 s is the fix's, not 90 deg away from it."""
    from datasets.frames import euler_ypr_from_matrix, matrix_from_euler_ypr
    from datasets.records import ImuData, PoseMeasurement
    from fusion.pdr_filter import start_pdr
    from scipy.spatial.transform import Rotation

    t = np.arange(0, 3_000_000_000, 5_000_000, dtype=np.int64)
    gyro = np.zeros((len(t), 3))
    gyro[t < 1_000_000_000, 2] = np.pi / 2
    accel = np.tile([0.0, 0.0, 9.80665], (len(t), 1))
    imu = ImuData(t, accel, gyro)
    first = PoseMeasurement(1_500_000_000, 1_500_000_000, np.array([1.0, 1.0, 1.1]), matrix_from_euler_ypr(0.4, 0, 0),
                            np.eye(6) * 0.01)
    pdr = start_pdr(imu, first)
    i = int(np.searchsorted(pdr.attitude.t_ns, first.t_ns))
    R = Rotation.from_quat(pdr.attitude.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
    assert euler_ypr_from_matrix(R)[0] == pytest.approx(0.4, abs=np.radians(1.0))
    from pdr.tracker import run_pdr

    old = run_pdr(imu, first.p_m, 0.4)  # the fix's yaw set at the first IMU sample
    R_old = Rotation.from_quat(old.attitude.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
    assert abs(euler_ypr_from_matrix(R_old)[0] - 0.4) > np.radians(30.0)


def test_fix_knots_output_passes_through_each_accepted_fix_state(monkeypatch) -> None:
    """``PdrFilterConfig.fix_knots``: the output trajectory also has a knot at every accepted
    fix (the state after it), linear in between; the filter's states are the same as without
    it; ``poses_at`` equals ``pose_at`` instant by instant."""
    from dataclasses import replace

    from fusion import pdr_filter

    fake, truth, fixes, imu = _fake_walk()
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *a, **k: fake)
    base = pdr_filter.run_pdr_fused(imu, fixes)
    cfg = replace(PdrFilterConfig(), fix_knots=True)
    knots = pdr_filter.run_pdr_fused(imu, fixes, None, cfg)
    np.testing.assert_array_equal(knots.step_state, base.step_state)
    assert knots.logs == base.logs
    # rebuild the accepted fixes' states: run the filter by hand and read the state after each
    pdr = pdr_filter.start_pdr(imu, fixes[0])
    filt = pdr_filter.PdrFilter(fixes[0], pdr.attitude, cfg)
    steps = pdr_filter.pdr_steps_after(pdr.log, fixes[0].t_ns)
    after_fix = []
    fi = 1
    for s in steps:
        while fi < len(fixes) and fixes[fi].t_ns <= s.t_ns:
            log = filt.update(fixes[fi])
            if log.accepted:
                after_fix.append((fixes[fi].t_ns, filt.x[:2].copy()))
            fi += 1
        filt.predict(s)
    assert len(after_fix) >= 20
    # expected output: linear through the start, every step state and every accepted fix state
    kt = np.array([fixes[0].t_ns] + [t for t, _ in after_fix] + list(base.step_t_ns), dtype=np.int64)
    kx = np.vstack([fixes[0].p_m[:2]] + [xy for _, xy in after_fix] + list(base.step_state[:, :2]))
    order = np.argsort(kt, kind="stable")
    kt, kx = kt[order], kx[order]
    tr = knots.trajectory
    tt = (tr.t_ns - kt[0]).astype(float)
    expected = np.column_stack([np.interp(tt, (kt - kt[0]).astype(float), kx[:, c]) for c in range(2)])
    np.testing.assert_allclose(tr.p_m[:, :2], expected, atol=1e-9)
    assert np.max(np.linalg.norm(tr.p_m[:, :2] - base.trajectory.p_m[:, :2], axis=1)) > 0.01
    ts = [int(s.t_ns) for s in steps[:40]] + [int(steps[-1].t_ns) + 400_000_000]
    many = filt.poses_at(ts)
    for t, q in zip(ts, many):
        one = filt.pose_at(t)
        np.testing.assert_array_equal(one.p_m, q.p_m)
        np.testing.assert_array_equal(one.R_world_from_body, q.R_world_from_body)
