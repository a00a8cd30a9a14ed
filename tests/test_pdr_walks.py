"""PDR on synthetic walks: step count, standing detection, the PDR-only track.

The walk is built here, sample by sample, from a known script: standing, walking bouts with a
vertical bounce (one cycle per step, cadence varying around 1.8 Hz, second harmonic, noise),
turns while walking, a phone held flat with small pitch/roll sway.  The specific force is
R^T (a_world + g e_z) and the gyro the exact body rate of the scripted attitude.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.records import ImuData
from pdr.config import PdrConfig, StepDetectorConfig, StepLengthConfig
from pdr.length import StepLengthModel
from pdr.steps import detect_steps
from pdr.tracker import displacement_covariance, run_pdr, standing_intervals, step_displacements, zero_velocity

G = 9.80665


def synthetic_walk(rng: np.random.Generator, script, rate_hz: float = 100.0, amplitude: float = 2.2,
                   accel_noise: float = 0.15, gyro_noise: float = 0.01):
    """script: list of ("stand", duration_s) | ("walk", n_steps, turn_deg).

    A walk segment has exactly n_steps bounce cycles; its turn (if any) is spread over the
    middle third.  Returns (ImuData, true step times (s), true yaw per IMU sample, standing mask).
    """
    dt = 1.0 / rate_hz
    t_list, yaw_rate, bounce, forward, standing_truth = [], [], [], [], []
    step_times = []
    t = 0.0
    for seg in script:
        if seg[0] == "stand":
            n = int(round(seg[1] * rate_hz))
            for _ in range(n):
                t_list.append(t); yaw_rate.append(0.0); bounce.append(0.0); forward.append(0.0)
                standing_truth.append(True)
                t += dt
            continue
        _, n_steps, turn_deg = seg
        cadence = 1.8 + 0.2 * rng.uniform(-1, 1)
        duration = n_steps / cadence
        n = int(round(duration * rate_hz))
        f_local = n_steps / (n * dt)  # exactly n_steps cycles
        turn = np.radians(turn_deg)
        amp = amplitude * rng.uniform(0.85, 1.15)
        for i in range(n):
            phase = f_local * i * dt
            frac = i / n
            rate = turn / (duration / 3.0) if 1.0 / 3.0 <= frac < 2.0 / 3.0 else 0.0
            # Peak of each cycle at phase k + 0.5 (cos(2 pi phase) = -1 -> -(-1) = +1).
            b = amp * (-np.cos(2 * np.pi * phase) + 0.3 * np.cos(4 * np.pi * phase + 0.4))
            t_list.append(t); yaw_rate.append(rate); bounce.append(b)
            forward.append(0.4 * amp * np.sin(2 * np.pi * phase)); standing_truth.append(False)
            t += dt
        for k in range(n_steps):
            step_times.append(t - duration + (k + 0.5) / f_local)
    t_s = np.array(t_list)
    n = len(t_s)
    yaw_rate = np.array(yaw_rate)
    yaw_t = np.concatenate([[0.0], np.cumsum(yaw_rate[:-1]) * dt])
    pitch = np.radians(20.0) + np.radians(2.0) * np.sin(2 * np.pi * 0.3 * t_s)
    roll = np.radians(3.0) * np.sin(2 * np.pi * 0.2 * t_s + 1.0)
    R = Rotation.from_euler("ZXY", np.column_stack([yaw_t, pitch, roll]))
    heading_dir = np.column_stack([-np.sin(yaw_t), np.cos(yaw_t)])
    a_world = np.zeros((n, 3))
    a_world[:, :2] = np.array(forward)[:, None] * heading_dir
    a_world[:, 2] = np.array(bounce)
    f_body = R.inv().apply(a_world + np.array([0.0, 0.0, G]))
    # Exact body rate from finite differences of the scripted attitude (central, on the grid).
    rotvec = (R[:-1].inv() * R[1:]).as_rotvec() / dt
    w_mid = np.vstack([rotvec[:1], rotvec])  # rate over [k-1, k]
    w_body = 0.5 * (w_mid + np.vstack([rotvec, rotvec[-1:]]))
    t_ns = np.round(t_s * 1e9).astype(np.int64) + 1_000_000_000
    imu = ImuData(
        t_ns=t_ns,
        gyro_rad_s=w_body + gyro_noise * rng.standard_normal((n, 3)),
        accel_m_s2=f_body + accel_noise * rng.standard_normal((n, 3)),
    )
    return imu, np.array(step_times), yaw_t, np.array(standing_truth)


SCRIPT = [("stand", 3.0), ("walk", 40, 0.0), ("walk", 30, 90.0), ("stand", 4.0), ("walk", 50, -90.0),
          ("walk", 20, 180.0), ("stand", 2.5), ("walk", 45, 45.0), ("stand", 3.0)]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_step_count_within_two_percent(seed):
    imu, true_t, _, _ = synthetic_walk(np.random.default_rng(seed), SCRIPT)
    steps = detect_steps(imu.t_ns, imu.accel_m_s2)
    n_true = len(true_t)
    assert n_true == 185
    assert abs(len(steps) - n_true) <= 0.02 * n_true
    # Every detected step sits on a true one (the zero-phase filter keeps the timing).
    t_det = (steps.t_ns - imu.t_ns[0]) / 1e9
    nearest = np.min(np.abs(t_det[:, None] - true_t[None, :]), axis=1)
    assert np.percentile(nearest, 95) < 0.06
    # Peak-to-peak of the filtered magnitude: the bounce swing (about 2 * amplitude) survives
    # the 3 Hz low-pass largely.
    assert 2.5 < np.median(steps.accel_peak_to_peak) < 6.0


def test_no_steps_while_standing():
    rng = np.random.default_rng(7)
    imu, _, _, _ = synthetic_walk(rng, [("stand", 20.0)])
    assert len(detect_steps(imu.t_ns, imu.accel_m_s2)) == 0


def test_step_count_at_50_hz_and_higher_noise():
    imu, true_t, _, _ = synthetic_walk(np.random.default_rng(11), SCRIPT, rate_hz=50.0, accel_noise=0.4)
    steps = detect_steps(imu.t_ns, imu.accel_m_s2)
    assert abs(len(steps) - len(true_t)) <= 0.02 * len(true_t)


def test_zero_velocity_on_standing_segments():
    imu, _, _, standing_truth = synthetic_walk(np.random.default_rng(4), SCRIPT)
    standing = zero_velocity(imu)
    # Inside the standing stretches (away from their edges by half a second) all is "standing";
    # during walking nothing is.
    t = (imu.t_ns - imu.t_ns[0]) / 1e9
    intervals = standing_intervals(imu.t_ns, standing_truth)
    core = np.zeros(len(t), dtype=bool)
    for a, b in intervals:
        core |= (imu.t_ns >= a + 500_000_000) & (imu.t_ns <= b - 500_000_000)
    assert standing[core].mean() == 1.0
    assert standing[~standing_truth].mean() < 0.01
    detected = standing_intervals(imu.t_ns, standing)
    assert len(detected) == 4 == len(intervals)
    # Detected stretches agree with the true ones to within 0.4 s at both ends.
    assert np.max(np.abs(detected - intervals)) < 0.4e9


def test_pdr_square_closes_and_legs_point_right():
    """A square walk (4 legs of 30 steps, 90 deg left turns) must close and keep its headings."""
    script = [("stand", 2.0)] + [("walk", 30, 90.0)] * 4 + [("stand", 2.0)]
    imu, _, yaw_t, _ = synthetic_walk(np.random.default_rng(5), script, rate_hz=100.0)
    result = run_pdr(imu, np.array([1.0, 2.0, 0.0]), 0.0)
    log = result.log
    assert abs(len(log) - 120) <= 2
    total = float(np.sum(log.length_m))
    closure = np.linalg.norm(log.p_m[-1, :2] - np.array([1.0, 2.0]))
    assert closure < 0.03 * total
    # Steps on the straight parts of each leg (no turning within 0.5 s) have the scripted
    # heading within 2 deg (the pitch/roll sway alone tilts the phone's x axis by ~1 deg).
    yaw_at = np.interp(log.t_ns, imu.t_ns, yaw_t)
    turning = np.abs(np.gradient(yaw_t)) > 0
    near_turn = np.array([turning[(imu.t_ns > t - 500_000_000) & (imu.t_ns <= t + 100_000_000)].any() for t in log.t_ns])
    assert (~near_turn).sum() >= 60
    err = np.degrees(np.angle(np.exp(1j * (log.heading_rad - yaw_at))))
    assert np.max(np.abs(err[~near_turn])) < 2.0
    # Trajectory rows: start pose plus one per step; z held at the start height.
    assert len(result.trajectory) == len(log) + 1
    assert np.all(result.trajectory.p_m[:, 2] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(np.diff(result.trajectory.p_m[:, :2], axis=0), axis=1), log.length_m, rtol=1e-12)


def test_pdr_start_yaw_rotates_the_track():
    script = [("stand", 2.0), ("walk", 30, 0.0), ("stand", 1.0)]
    imu, _, _, _ = synthetic_walk(np.random.default_rng(6), script)
    a = run_pdr(imu, np.zeros(2), 0.0).log.p_m[-1, :2]
    b = run_pdr(imu, np.zeros(2), np.pi / 2).log.p_m[-1, :2]
    # Heading 0 walks along +Y; heading +90 deg (counter-clockwise) walks along -X.
    assert a[1] > 10.0 and abs(a[0]) < 0.3
    np.testing.assert_allclose(b, [-a[1], a[0]], atol=1e-6)


def test_calibrated_length_model_scales_the_track():
    script = [("stand", 2.0), ("walk", 40, 0.0), ("stand", 1.0)]
    imu, _, _, _ = synthetic_walk(np.random.default_rng(8), script)
    cfg = PdrConfig()
    base = run_pdr(imu, np.zeros(2), 0.0, cfg)
    model = StepLengthModel(StepLengthConfig(weinberg_k=2 * cfg.length.weinberg_k, max_length_m=5.0))
    doubled = run_pdr(imu, np.zeros(2), 0.0, cfg, length_model=model)
    np.testing.assert_allclose(doubled.log.length_m, 2 * base.log.length_m, rtol=1e-12)


def test_causal_detector_counts_the_same_steps_with_a_lag():
    imu, true_t, _, _ = synthetic_walk(np.random.default_rng(9), SCRIPT)
    steps = detect_steps(imu.t_ns, imu.accel_m_s2, StepDetectorConfig(causal=True))
    assert abs(len(steps) - len(true_t)) <= 0.02 * len(true_t)
    t_det = (steps.t_ns - imu.t_ns[0]) / 1e9
    lag = t_det[:, None] - true_t[None, :]
    nearest = lag[np.arange(len(t_det)), np.argmin(np.abs(lag), axis=1)]
    # A 2nd-order 3 Hz Butterworth delays the bounce by roughly 0.1 s; always after the truth.
    assert 0.05 < np.median(nearest) < 0.1


def test_displacement_covariance_matches_monte_carlo():
    rng = np.random.default_rng(12)
    L, psi, sl, sp = np.array([0.7]), np.array([0.8]), 0.05, np.radians(4.0)
    cov = displacement_covariance(L, psi, sl, sp)[0]
    n = 200_000
    Ls = L[0] + sl * rng.standard_normal(n)
    ps = psi[0] + sp * rng.standard_normal(n)
    d = step_displacements(Ls, ps)
    mc = np.cov(d.T)
    np.testing.assert_allclose(cov, mc, atol=2e-5)
    # Closed form along / across the walking direction: sigma_L^2 and (L sigma_psi)^2.
    u = np.array([-np.sin(0.8), np.cos(0.8)])
    v = np.array([-np.cos(0.8), -np.sin(0.8)])
    assert u @ cov @ u == pytest.approx(sl**2, rel=1e-12)
    assert v @ cov @ v == pytest.approx((0.7 * sp) ** 2, rel=1e-12)
    assert u @ cov @ v == pytest.approx(0.0, abs=1e-15)


def test_standing_only_recording_gives_the_start_pose():
    imu, _, _, _ = synthetic_walk(np.random.default_rng(13), [("stand", 10.0)])
    result = run_pdr(imu, np.array([1.5, -2.0, 0.3]), 0.7)
    assert len(result.steps) == 0 and len(result.log) == 0
    np.testing.assert_allclose(result.trajectory.p_m, [[1.5, -2.0, 0.3]])
    assert result.standing.mean() == 1.0


def test_configs_reject_bad_values():
    from datasets.errors import ConfigError
    from pdr.config import AhrsConfig, ZeroVelocityConfig

    with pytest.raises(ConfigError, match="steps.min_step_interval_s"):
        StepDetectorConfig(min_step_interval_s=0.0)
    with pytest.raises(ConfigError, match="steps.max_step_interval_s"):
        StepDetectorConfig(min_step_interval_s=1.0, max_step_interval_s=0.5)
    with pytest.raises(ConfigError, match="ahrs.kp_rad_s"):
        AhrsConfig(kp_rad_s=float("nan"))
    with pytest.raises(ConfigError, match="zupt.window_s"):
        ZeroVelocityConfig(window_s=-1.0)
    with pytest.raises(ConfigError, match="right_axis_body"):
        PdrConfig(right_axis_body=(0.0, 0.0, 0.0))


def test_gyro_bias_from_standing_pools_quiet_stretches_only():
    from pdr.tracker import gyro_bias_from_standing

    rng = np.random.default_rng(14)
    rate = 100.0
    n = int(14 * rate)
    t_ns = (np.arange(n) * 1e9 / rate).astype(np.int64)
    bias = np.array([0.004, -0.003, 0.006])
    gyro = bias + 0.002 * rng.standard_normal((n, 3))
    accel = np.tile([0.0, 0.0, G], (n, 1)) + 0.02 * rng.standard_normal((n, 3))
    moving = (t_ns >= 3e9) & (t_ns < 8e9)
    accel[moving, 2] += 2.5 * np.sin(2 * np.pi * 1.8 * t_ns[moving] / 1e9)  # walking
    turning = (t_ns >= 8e9) & (t_ns < 11e9)
    gyro[turning, 2] += 0.2  # standing but turning slowly on the spot: not a bias
    imu = ImuData(t_ns, gyro, accel)
    standing = zero_velocity(imu)
    assert standing[~moving].mean() > 0.9 and standing[moving].mean() < 0.05
    est = gyro_bias_from_standing(imu, standing)
    # Pooled over ~6 s of quiet standing at 100 Hz: noise 0.002 / sqrt(600) ~ 1e-4 per axis.
    np.testing.assert_allclose(est, bias, atol=4e-4)
    assert np.all(gyro_bias_from_standing(imu, np.zeros(n, dtype=bool)) == 0.0)
