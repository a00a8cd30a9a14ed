"""The ESKF on analytic walks: tracking, covariance health, delayed updates, gating, config."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuModel, PoseMeasurement
from fusion.config import FusionConfig, InitConfig
from fusion.eskf import Eskf, attitude_from_gravity
from fusion.run import imu_inputs, run_fused, run_vlp_only
from fusion.state import FilterState, NominalState
from fusion.synthetic import pose_fixes, simulate_walk

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)


def _errors(traj, gt):
    idx = np.searchsorted(gt.t_ns, traj.t_ns)
    assert np.all(gt.t_ns[idx] == traj.t_ns)
    e_p = np.linalg.norm(traj.p_m - gt.p_m[idx], axis=1)
    Rt = Rotation.from_quat(gt.q_wxyz[idx][:, [1, 2, 3, 0]])
    Re = Rotation.from_quat(traj.q_wxyz[:, [1, 2, 3, 0]])
    e_deg = np.degrees((Rt.inv() * Re).magnitude())
    return e_p, e_deg


def test_noiseless_imu_with_exact_fixes_tracks_truth():
    imu, gt = simulate_walk(20.0)
    fixes = pose_fixes(gt, 0.5, sigma_p_m=1e-3, sigma_theta_rad=1e-3)
    cfg = FusionConfig(init=InitConfig(sigma_p_m=1e-3, sigma_v_m_s=1.0))
    res = run_fused(imu, MODEL, fixes, cfg)
    traj = res.trajectory
    # IMU rate, no gaps, from the first fix to the end
    assert len(traj) == len(imu)
    assert np.all(np.diff(traj.t_ns) == 5_000_000)
    e_p, e_deg = _errors(traj, gt)
    late = traj.t_ns >= gt.t_ns[0] + 5_000_000_000
    assert e_p[late].max() < 3e-3
    assert e_deg[late].max() < 0.05
    assert res.n_rejected == 0
    # velocity converges from the zero initial guess to the truth
    np.testing.assert_allclose(res.velocity_m_s[-1], gt.v_m_s[-1], atol=5e-3)


def test_gravity_alignment_recovers_roll_and_pitch():
    R = Rotation.from_euler("ZXY", [0.7, 0.2, -0.3]).as_matrix()
    f_body = R.T @ np.array([0.0, 0.0, 9.80665])
    R0 = attitude_from_gravity(f_body, 0.7)
    np.testing.assert_allclose(R0, R, atol=1e-12)


def test_covariance_stays_symmetric_positive_definite():
    rng = np.random.default_rng(11)
    imu, gt = simulate_walk(30.0, imu_model=MODEL, rng=rng, accel_bias_m_s2=(0.02, -0.01, 0.03),
                            gyro_bias_rad_s=(1e-3, -2e-3, 5e-4))
    fixes = pose_fixes(gt, 1.0, sigma_p_m=0.05, sigma_theta_rad=0.02, rng=rng, offset_s=1.0)
    R0 = Rotation.from_quat(gt.q_wxyz[0][[1, 2, 3, 0]]).as_matrix()
    start = NominalState(int(gt.t_ns[0]), gt.p_m[0], gt.v_m_s[0], R0, np.zeros(3), np.zeros(3))
    P0 = np.diag([0.05] * 3 + [0.1] * 3 + [0.02] * 3 + [0.05] * 3 + [0.002] * 3) ** 2
    cfg = FusionConfig()
    eskf = Eskf(MODEL, cfg, FilterState(start, P0))
    w, f = imu_inputs(imu, cfg.imu_input)
    t_fix = np.array([x.arrival_t_ns for x in fixes])
    j = 0
    worst_asym = 0.0
    min_eig = np.inf
    for k in range(1, len(imu)):
        hi = int(np.searchsorted(t_fix, imu.t_ns[k], side="right"))
        eskf.step(int(imu.t_ns[k]), w[k], f[k], fixes=fixes[j:hi])
        j = hi
        if k % 25 == 0:
            P = eskf.state.P
            worst_asym = max(worst_asym, float(np.abs(P - P.T).max() / np.abs(P).max()))
            min_eig = min(min_eig, float(np.linalg.eigvalsh(0.5 * (P + P.T)).min()))
    assert worst_asym < 1e-12
    assert min_eig > 0.0
    # the bias estimates stay within 3 sigma of the truth
    s = eskf.state
    sig = np.sqrt(np.diag(s.P))
    assert np.all(np.abs(s.nominal.gyro_bias_rad_s - [1e-3, -2e-3, 5e-4]) < 3 * sig[12:15])
    assert np.all(np.abs(s.nominal.accel_bias_m_s2 - [0.02, -0.01, 0.03]) < 3 * sig[9:12])


def _noisy_walk(seed: int, delay_s: float, duration_s: float = 12.0):
    rng = np.random.default_rng(seed)
    imu, gt = simulate_walk(duration_s, imu_model=MODEL, rng=rng,
                            accel_bias_m_s2=(0.03, 0.0, -0.02))
    # fixes describe instants between IMU samples (t + 2.5 ms) to exercise interval splits
    fixes = pose_fixes(gt, 0.5, sigma_p_m=0.05, sigma_theta_rad=0.02, rng=rng, delay_s=delay_s)
    shifted = [PoseMeasurement(x.t_ns + 2_500_000, x.arrival_t_ns + 2_500_000, x.p_m,
                               x.R_world_from_body, x.cov) for x in fixes]
    return imu, gt, shifted


def test_delayed_update_gives_the_in_order_state():
    imu, gt, fixes = _noisy_walk(21, 0.0)
    # every fix but the first (which starts both filters) arrives 0.3 s late
    late = fixes[:1] + [PoseMeasurement(x.t_ns, x.arrival_t_ns + 300_000_000, x.p_m,
                                        x.R_world_from_body, x.cov) for x in fixes[1:]]
    cfg = FusionConfig(init=InitConfig(sigma_p_m=0.05))
    a = run_fused(imu, MODEL, fixes, cfg)
    b = run_fused(imu, MODEL, late, cfg)
    sa, sb = a.final_state.nominal, b.final_state.nominal
    np.testing.assert_allclose(sb.p_m, sa.p_m, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sb.v_m_s, sa.v_m_s, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sb.R_world_from_body, sa.R_world_from_body, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sb.accel_bias_m_s2, sa.accel_bias_m_s2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.final_state.P, a.final_state.P, rtol=1e-8, atol=1e-14)
    assert [x.nis for x in b.logs] == pytest.approx([x.nis for x in a.logs], rel=1e-8, abs=1e-12)
    assert len(b.trajectory) == len(a.trajectory)
    # before the last arrival the real-time estimates differ (the late run had less data)
    assert np.abs(b.trajectory.p_m - a.trajectory.p_m).max() > 1e-4


def test_rollback_beats_applying_late_fixes_at_arrival():
    imu, gt, on_time = _noisy_walk(22, 0.0, duration_s=15.0)
    fixes = on_time[:1] + [PoseMeasurement(x.t_ns, x.arrival_t_ns + 400_000_000, x.p_m,
                                           x.R_world_from_body, x.cov) for x in on_time[1:]]
    cfg = FusionConfig(init=InitConfig(sigma_p_m=0.05))
    rb = run_fused(imu, MODEL, fixes, cfg)
    naive = run_fused(imu, MODEL, fixes, replace(cfg, oos_mode="at_arrival"))
    ideal = run_fused(imu, MODEL, on_time, cfg)
    settled = rb.trajectory.t_ns > gt.t_ns[0] + 2_000_000_000
    e_rb = _errors(rb.trajectory, gt)[0][settled]
    e_nv = _errors(naive.trajectory, gt)[0][settled]
    e_id = _errors(ideal.trajectory, gt)[0][settled]
    # real-time output: between a fix's instant and its arrival only the IMU predicts, so
    # rollback is a little worse than on-time fixes (measured 0.12 vs 0.09 m)...
    assert np.percentile(e_id, 90) < 0.11
    assert np.percentile(e_rb, 90) < 1.5 * np.percentile(e_id, 90)
    # ...while a fix 0.4 s old applied as current is ~0.3 m off at 0.8 m/s: the gate then
    # rejects good fixes and the track is lost for seconds
    assert np.percentile(e_nv, 90) > 5.0 * np.percentile(e_rb, 90)
    assert naive.n_rejected > 5 and rb.n_rejected == 0
    # VLP-only: 2 Hz with gaps; stamped at arrival it lags by 0.4 s
    vlp = run_vlp_only(fixes[1:], stamp="arrival")
    assert np.median(np.diff(vlp.t_ns)) == 500_000_000
    assert np.all(vlp.t_ns - np.array([x.t_ns for x in fixes[1:]]) == 400_000_000)


def test_two_metre_outlier_is_rejected_and_logged():
    imu, gt, fixes = _noisy_walk(23, 0.0)
    bad = 12
    x = fixes[bad]
    fixes[bad] = PoseMeasurement(x.t_ns, x.arrival_t_ns, x.p_m + np.array([2.0, 0.0, 0.0]),
                                 x.R_world_from_body, x.cov)
    res = run_fused(imu, MODEL, fixes, FusionConfig(init=InitConfig(sigma_p_m=0.05)))
    log = res.logs[bad]
    assert log.index == bad and log.t_ns == x.t_ns
    assert not log.accepted and log.reason == "gate"
    assert log.nis > 10.0 * log.threshold > 0
    assert res.n_rejected == 1
    others = [entry.nis for entry in res.logs if entry.reason == "ok"]
    assert len(others) == len(fixes) - 2 and res.logs[0].reason == "init"
    assert np.mean(others) < 12.0  # 6-dof innovations of good fixes stay plausible
    e_p, _ = _errors(res.trajectory, gt)
    near = np.abs(res.trajectory.t_ns - x.t_ns) < 1_000_000_000
    assert e_p[near].max() < 0.15
    # with the gate off, the same outlier drags the track
    off = run_fused(imu, MODEL, fixes, FusionConfig(gate_enabled=False,
                                                    init=InitConfig(sigma_p_m=0.05)))
    e_off, _ = _errors(off.trajectory, gt)
    assert e_off[near].max() > 0.5


def test_position_only_fixes_and_log_fields():
    imu, gt = simulate_walk(8.0)
    fixes = pose_fixes(gt, 1.0, sigma_p_m=0.01, sigma_theta_rad=0.01, position_only=True)
    res = run_fused(imu, MODEL, fixes, FusionConfig(init=InitConfig(
        initial_yaw_rad=float(Rotation.from_quat(gt.q_wxyz[0][[1, 2, 3, 0]]).as_euler("ZXY")[0]),
        sigma_p_m=0.01, sigma_v_m_s=1.0)))
    assert res.logs[0].reason == "init"
    assert {entry.kind for entry in res.logs} == {"position"}
    assert all(np.isfinite(entry.nis) and entry.threshold > 7.8 for entry in res.logs[1:])
    e_p, _ = _errors(res.trajectory, gt)
    assert e_p[-200:].max() < 0.02
    assert res.trajectory.cov_p.shape == (len(res.trajectory), 3, 3)


@pytest.mark.parametrize("kwargs", [
    {"gate_probability": 1.0}, {"oos_mode": "later"}, {"imu_input": "middle"},
    {"buffer_horizon_s": 0.0}, {"max_consecutive_rejections": 0},
])
def test_config_is_validated(kwargs):
    with pytest.raises(ConfigError):
        FusionConfig(**kwargs)
    with pytest.raises(ConfigError):
        InitConfig(sigma_yaw_rad=-1.0)
