"""Session 3: the step length's turn term and ``detect_steps(..., rate_hz=)``."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from pdr.config import PdrConfig, StepLengthConfig
from pdr.length import StepLengthModel, rotation_factor, step_length_feature, step_rotation_rate, weinberg_root
from pdr.steps import StepEvents, detect_steps
from pdr.tracker import run_pdr
from test_pdr_walks import SCRIPT, synthetic_walk


def _steps(n: int, period_ns: int = 500_000_000, t0_ns: int = 10_000_000_000) -> StepEvents:
    t = t0_ns + period_ns * np.arange(1, n + 1, dtype=np.int64)
    p2p = np.linspace(1.0, 16.0, n)
    return StepEvents(t, t - period_ns, p2p, 10.0 + p2p / 2, 10.0 - p2p / 2)


def test_step_rotation_rate_is_the_window_mean_of_the_gyro_norm():
    # 100 Hz gyro whose norm ramps linearly: |w|(t) = 0.1 + 0.2 t (rad/s), split over three axes.
    t_ns = 10_000_000_000 + 10_000_000 * np.arange(400, dtype=np.int64)
    t_s = (t_ns - t_ns[0]) / 1e9
    norm = 0.1 + 0.2 * t_s
    gyro = norm[:, None] * np.array([2.0, -1.0, 2.0]) / 3.0  # unit direction (2, -1, 2)/3
    steps = _steps(6)
    w = step_rotation_rate(t_ns, gyro, steps)
    # Samples inside [start, peak], both ends included: the mean of a ramp is its midpoint value.
    mid_s = ((steps.start_t_ns + steps.t_ns) / 2 - t_ns[0]) / 1e9
    np.testing.assert_allclose(w, 0.1 + 0.2 * mid_s, rtol=1e-12)
    # A step entirely after the record falls back to the last sample.
    late = StepEvents(np.array([t_ns[-1] + 10**9]), np.array([t_ns[-1] + 5 * 10**8]), np.ones(1), np.ones(1), np.ones(1))
    np.testing.assert_allclose(step_rotation_rate(t_ns, gyro, late), [norm[-1]], rtol=1e-12)


def test_turn_term_closed_form_and_default_off():
    steps = _steps(5)
    w = np.array([0.0, 0.5, 1.0, 2.0, 5.0])
    cfg = StepLengthConfig(weinberg_k=0.4, rotation_coef_s_per_rad=0.25)
    x = weinberg_root(steps.accel_peak_to_peak)
    np.testing.assert_allclose(rotation_factor(w, 0.25), [1.0, 0.875, 0.75, 0.5, 0.0], rtol=1e-15)
    feat = step_length_feature(steps.with_rotation_rate(w), cfg)
    np.testing.assert_allclose(feat, x * np.array([1.0, 0.875, 0.75, 0.5, 0.0]), rtol=1e-15)
    lengths = StepLengthModel(cfg).lengths(steps.with_rotation_rate(w))
    np.testing.assert_allclose(lengths, np.clip(0.4 * feat, cfg.min_length_m, cfg.max_length_m), rtol=1e-15)
    # Default c = 0: the feature ignores the rotation rate and needs none.
    np.testing.assert_array_equal(step_length_feature(steps, StepLengthConfig()), x)
    np.testing.assert_array_equal(step_length_feature(steps.with_rotation_rate(w), StepLengthConfig()), x)
    with pytest.raises(ValueError, match="rotation_rate_rad_s"):
        step_length_feature(steps, cfg)
    with pytest.raises(ConfigError, match="rotation_coef_s_per_rad"):
        StepLengthConfig(rotation_coef_s_per_rad=-0.1)
    with pytest.raises(ValueError, match="one rotation rate per step"):
        steps.with_rotation_rate(np.zeros(3))
    # select() keeps the rates with their steps.
    np.testing.assert_array_equal(steps.with_rotation_rate(w).select(np.array([False, True, False, True, False])).rotation_rate_rad_s, [0.5, 2.0])


def test_run_pdr_shortens_the_steps_of_turns_only():
    imu, _, _, _ = synthetic_walk(np.random.default_rng(5), SCRIPT)
    plain = run_pdr(imu, np.zeros(2), 0.0, PdrConfig())
    c = 0.3
    turn = run_pdr(imu, np.zeros(2), 0.0, PdrConfig(length=StepLengthConfig(rotation_coef_s_per_rad=c)))
    np.testing.assert_array_equal(turn.steps.t_ns, plain.steps.t_ns)
    w = turn.steps.rotation_rate_rad_s
    np.testing.assert_allclose(w, step_rotation_rate(imu.t_ns, imu.gyro_rad_s, turn.steps), rtol=0, atol=0)
    # Headings are untouched; lengths follow the closed form (before clipping).
    np.testing.assert_array_equal(turn.log.heading_rad, plain.log.heading_rad)
    cfg = StepLengthConfig()
    expected = np.clip(cfg.weinberg_k * weinberg_root(plain.steps.accel_peak_to_peak) * (1 - c * w), cfg.min_length_m, cfg.max_length_m)
    np.testing.assert_allclose(turn.log.length_m, expected, rtol=1e-12)
    # The script turns 90-180 deg over a third of a bout: those steps rotate at > 0.3 rad/s,
    # straight steps (sway and noise only) at < 0.15 rad/s.
    assert np.percentile(w, 25) < 0.15 and w.max() > 0.3
    ratio = turn.log.length_m / plain.log.length_m
    assert np.all(ratio <= 1.0) and np.median(ratio) > 0.96 and ratio.min() < 0.9


def test_detect_steps_rate_hz_keyword():
    imu, true_t, _, _ = synthetic_walk(np.random.default_rng(3), SCRIPT, rate_hz=50.0)
    default = detect_steps(imu.t_ns, imu.accel_m_s2)
    # None is the default; the true nominal rate gives the same steps as the estimated one.
    for kw in ({"rate_hz": None}, {"rate_hz": 50.0}):
        same = detect_steps(imu.t_ns, imu.accel_m_s2, **kw)
        np.testing.assert_array_equal(same.t_ns, default.t_ns)
        np.testing.assert_array_equal(same.accel_peak_to_peak, default.accel_peak_to_peak)
    # Jittered timestamps: intervals 18, 18, 24 ms repeating (mean 20 ms, every sample within
    # 4 ms of its true time) make the median-interval estimate 55.6 Hz instead of 50.
    pattern = np.array([18_000_000, 18_000_000, 24_000_000], dtype=np.int64)
    jitter = imu.t_ns[0] + np.concatenate([[0], np.cumsum(np.resize(pattern, len(imu.t_ns) - 1))])
    assert np.max(np.abs(jitter - imu.t_ns)) <= 4_000_000
    est = detect_steps(jitter, imu.accel_m_s2)
    given = detect_steps(jitter, imu.accel_m_s2, rate_hz=50.0)
    # Given the nominal rate, the filters act exactly as on the clean clock: the same peak
    # samples and the same swings; only the time stamps carry the jitter.
    np.testing.assert_array_equal(np.searchsorted(jitter, given.t_ns), np.searchsorted(imu.t_ns, default.t_ns))
    np.testing.assert_allclose(given.accel_peak_to_peak, default.accel_peak_to_peak, rtol=1e-12)
    # With the rate estimated from the jittered stamps the low-pass is another filter.
    assert len(est) != len(given) or not np.allclose(est.accel_peak_to_peak, given.accel_peak_to_peak, rtol=1e-6)
    assert abs(len(given) - len(true_t)) <= 0.02 * len(true_t)
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate_hz"):
            detect_steps(imu.t_ns, imu.accel_m_s2, rate_hz=bad)
