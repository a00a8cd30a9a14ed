"""Inverted-pendulum step length (Zijlstra & Hof 2003) and the external-attitude path of run_pdr."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfreqz
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuData
from pdr.config import PdrConfig, StepLengthConfig
from pdr.heading import Attitude
from pdr.length import (StepLengthModel, initial_k, inverted_pendulum_chord, step_length_feature, vertical_bounce_m,
                        vertical_position_m)
from pdr.steps import StepEvents
from pdr.tracker import run_pdr

G = 9.80665


def band_gain(f_hz: float, rate_hz: float, band=(0.7, 3.0)) -> float:
    """|H_bp(f)|^2 |H_hp(f)|^4: the zero-phase band-pass once and the high-pass twice of vertical_position_m."""
    bp = butter(2, list(band), btype="bandpass", fs=rate_hz, output="sos")
    hp = butter(2, band[0], btype="highpass", fs=rate_hz, output="sos")
    _, h_bp = sosfreqz(bp, worN=[f_hz], fs=rate_hz)
    _, h_hp = sosfreqz(hp, worN=[f_hz], fs=rate_hz)
    return float(np.abs(h_bp[0]) ** 2 * np.abs(h_hp[0]) ** 4)


def bouncing_phone(rate_hz=100.0, duration_s=30.0, f_hz=1.8, amp_m=0.02, R_world_from_body=np.eye(3)):
    """A phone moving up and down as z(t) = A sin(2 pi f t), specific force in its body frame."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    w = 2 * np.pi * f_hz
    f_world = np.zeros((len(t), 3))
    f_world[:, 2] = G - amp_m * w * w * np.sin(w * t)  # z'' plus gravity (specific force, CONVENTIONS.md)
    accel_body = f_world @ np.asarray(R_world_from_body)  # R^T f per row
    return (t * 1e9).astype(np.int64), accel_body


def test_pendulum_chord_closed_form():
    l = 0.9
    theta = np.radians([0.0, 5.0, 15.0, 25.0, 40.0])
    h = l * (1 - np.cos(theta))
    np.testing.assert_allclose(inverted_pendulum_chord(h, l), 2 * l * np.sin(theta), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(inverted_pendulum_chord(np.array([-0.1, 2.0]), l), [0.0, 2 * l])  # clipped to [0, l]
    # 3 cm of bounce with a 0.9 m leg: 2 sqrt(0.054 - 0.0009) = 0.4608 m.
    assert inverted_pendulum_chord(np.array([0.03]), l)[0] == pytest.approx(2 * np.sqrt(2 * 0.9 * 0.03 - 0.03**2), rel=1e-12)


@pytest.mark.parametrize("pitch_deg", [0.0, 35.0])
def test_vertical_position_recovers_a_sinusoid_through_the_filters(pitch_deg):
    rate, f, amp = 100.0, 1.8, 0.02
    R = Rotation.from_euler("ZXY", [0.4, np.radians(pitch_deg), 0.1]).as_matrix()
    t_ns, accel = bouncing_phone(rate, 30.0, f, amp, R)
    z = vertical_position_m(t_ns, accel, np.broadcast_to(R, (len(t_ns), 3, 3)))
    mid = slice(int(5 * rate), int(25 * rate))  # away from the filters' edge transients
    t = (t_ns - t_ns[0]) / 1e9
    w = 2 * np.pi * f
    # Least-squares amplitude and phase of the output at f: zero-phase filters keep the phase.
    A = np.column_stack([np.sin(w * t[mid]), np.cos(w * t[mid])])
    (s, c), *_ = np.linalg.lstsq(A, z[mid], rcond=None)
    expected = amp * band_gain(f, rate)
    assert 0.7 < band_gain(f, rate) < 1.0
    assert s == pytest.approx(expected, rel=0.01)
    assert abs(c) < 0.01 * expected
    # ... and the bounce of a step lasting one period is the peak-to-peak, 2 A gain.
    period_ns = int(round(1e9 / f))
    starts = np.arange(t_ns[0] + 6 * 10**9, t_ns[0] + 24 * 10**9, period_ns)
    steps = StepEvents(starts + period_ns, starts, np.ones(len(starts)), np.ones(len(starts)), np.zeros(len(starts)))
    h = vertical_bounce_m(t_ns, accel, np.broadcast_to(R, (len(t_ns), 3, 3)), steps)
    np.testing.assert_allclose(h, 2 * expected, rtol=0.015)


def test_length_model_is_linear_in_k_for_the_pendulum():
    cfg = StepLengthConfig(model="inverted-pendulum", pendulum_k=0.95, leg_length_m=0.9, k_sigma=0.1,
                           reference_sigma_m=0.1, reference_sigma_fraction=0.0, min_length_m=0.01)
    h = np.array([0.02, 0.03, 0.04, 0.05])
    steps = StepEvents(np.arange(4, dtype=np.int64), np.arange(4, dtype=np.int64), np.ones(4), np.ones(4), np.zeros(4), h)
    x = inverted_pendulum_chord(h, 0.9)
    model = StepLengthModel(cfg)
    assert model.k == initial_k(cfg) == 0.95
    np.testing.assert_allclose(model.lengths(steps), 0.95 * x, rtol=1e-12)
    np.testing.assert_allclose(step_length_feature(steps, cfg), x, rtol=1e-12)
    # One scalar Kalman update with d = 1.1 * sum(x): K+ = K + P h (d - K h) / (h^2 P + r).
    hsum = x.sum()
    d = 1.1 * hsum
    up = model.update(d, steps)
    expected = 0.95 + 0.01 * hsum * (d - 0.95 * hsum) / (hsum**2 * 0.01 + 0.01)
    assert up.accepted and model.k == pytest.approx(expected, rel=1e-12)
    # Steps without a bounce cannot feed the pendulum model.
    with pytest.raises(ValueError, match="vertical_bounce_m"):
        model.lengths(StepEvents(steps.t_ns, steps.start_t_ns, np.ones(4), np.ones(4), np.zeros(4)))
    # select keeps the bounce with its step.
    np.testing.assert_array_equal(steps.select(np.array([False, True, False, True])).vertical_bounce_m, h[[1, 3]])


def test_config_rejects_unknown_model_and_bad_band():
    with pytest.raises(ConfigError, match="length.model"):
        StepLengthConfig(model="kim")
    with pytest.raises(ConfigError, match="bounce_band_hz"):
        StepLengthConfig(bounce_band_hz=(3.0, 0.7))
    with pytest.raises(ConfigError, match="leg_length_m"):
        StepLengthConfig(leg_length_m=0.0)


def flat_walker(rate_hz=100.0, duration_s=20.0, f_hz=1.8, amp_m=0.02, yaw_rate_rad_s=0.0):
    """A phone lying flat, bouncing vertically once per step, turning at a constant yaw rate."""
    t_ns, accel = bouncing_phone(rate_hz, duration_s, f_hz, amp_m)
    gyro = np.zeros_like(accel)
    gyro[:, 2] = yaw_rate_rad_s
    return ImuData(t_ns=t_ns, gyro_rad_s=gyro, accel_m_s2=accel)


def test_run_pdr_with_the_pendulum_on_a_bouncing_phone():
    f, amp, rate = 1.8, 0.02, 100.0
    imu = flat_walker(rate, 20.0, f, amp)
    cfg = PdrConfig(length=StepLengthConfig(model="inverted-pendulum", pendulum_k=1.0, leg_length_m=0.9))
    res = run_pdr(imu, np.zeros(2), 0.3, cfg)
    # One step per bounce period.
    assert len(res.steps) == pytest.approx(20.0 * f, abs=2)
    h_expected = 2 * amp * band_gain(f, rate)
    inner = res.steps.select((res.steps.t_ns > 4e9) & (res.steps.t_ns < 16e9))
    np.testing.assert_allclose(inner.vertical_bounce_m, h_expected, rtol=0.02)
    L = res.log.length_m[(res.log.t_ns > 4e9) & (res.log.t_ns < 16e9)]
    np.testing.assert_allclose(L, inverted_pendulum_chord(np.array([h_expected]), 0.9)[0], rtol=0.02)
    # No rotation: every step goes along the start heading 0.3 rad, (-sin, cos).
    np.testing.assert_allclose(res.log.heading_rad, 0.3, atol=1e-9)


def test_run_pdr_uses_an_external_attitude_yawed_to_the_start():
    imu = flat_walker(100.0, 12.0, 1.8, 0.02)
    # The external attitude turns at 0.1 rad/s from yaw 1.0; the gyro says nothing turns.
    t_ext = imu.t_ns[::5]
    yaw = 1.0 + 0.1 * (t_ext - t_ext[0]) / 1e9
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()[:, [3, 0, 1, 2]]
    res = run_pdr(imu, np.zeros(2), 0.0, PdrConfig(), attitude=Attitude(t_ext, q))
    t_mid = 0.5 * (res.steps.start_t_ns + res.steps.t_ns) / 1e9 - imu.t_ns[0] / 1e9
    # Heading per step = circular mean over the step of 0.1 t (yawed so that it starts at 0).
    np.testing.assert_allclose(res.log.heading_rad[1:], 0.1 * t_mid[1:], atol=2e-3)
    ahrs = run_pdr(imu, np.zeros(2), 0.0, PdrConfig())
    np.testing.assert_allclose(ahrs.log.heading_rad, 0.0, atol=1e-9)
    # heading_delay_s takes each step's window that much later: + 0.1 rad/s * 0.4 s here.
    late = run_pdr(imu, np.zeros(2), 0.0, PdrConfig(heading_delay_s=0.4), attitude=Attitude(t_ext, q))
    inner = late.log.t_ns < imu.t_ns[-1] - 10**9  # windows that stay inside the record
    np.testing.assert_allclose((late.log.heading_rad - res.log.heading_rad)[inner][1:], 0.04, atol=2e-3)
    with pytest.raises(ConfigError, match="heading_delay_s"):
        PdrConfig(heading_delay_s=float("nan"))
