"""Magnetometer-aided heading with disturbance detection (pdr.magnetic) against closed forms."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from pdr.config import MagHeadingConfig
from pdr.heading import Attitude, heading_from_attitude
from pdr.magnetic import mag_aided_attitude, magnetic_yaw_correction

RATE_HZ = 50.0
EARTH_UT = np.array([0.0, 30.0, -40.0])  # magnetic north = +Y, dip -53 deg, 50 uT


def scene(drift_rad_s: float = 0.02, disturbed=(8.0, 12.0)):
    """True yaw sweeping, phone tilted (returns the true phone heading, pdr.heading); the AHRS yaw = true yaw + 0.5 rad + drift t; a field
    disturbance (+15 uT east, +10 uT up) during ``disturbed`` seconds."""
    n = int(20 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    yaw = 0.8 * np.sin(2 * np.pi * t / 10.0)
    tilt = np.column_stack([np.radians(15.0) * np.ones(n), np.radians(5.0) * np.sin(t)])
    R_true = Rotation.from_euler("ZXY", np.column_stack([yaw, tilt]))
    R_ahrs = Rotation.from_euler("ZXY", np.column_stack([yaw + 0.5 + drift_rad_s * t, tilt]))
    field = np.tile(EARTH_UT, (n, 1))
    bad = (t >= disturbed[0]) & (t < disturbed[1])
    field[bad] += [15.0, 0.0, 10.0]
    mag_body = R_true.inv().apply(field)
    t_ns = np.round(t * 1e9).astype(np.int64)
    psi_true = np.unwrap(heading_from_attitude(R_true.as_matrix()))  # = yaw only where the roll is zero
    return t, t_ns, psi_true, Attitude(t_ns, R_ahrs.as_quat()[:, [3, 0, 1, 2]]), mag_body, bad


def test_fast_filter_restores_the_true_heading_and_holds_through_a_disturbance():
    t, t_ns, yaw, ahrs, mag, bad = scene()
    cfg = MagHeadingConfig(time_constant_s=1e-6, max_norm_deviation_uT=3.0, max_dip_deviation_deg=3.0)
    corr = magnetic_yaw_correction(ahrs, t_ns, mag, cfg)
    np.testing.assert_array_equal(corr.used, ~bad)  # the disturbance moves norm and dip: rejected
    np.testing.assert_allclose(corr.norm_uT[~bad], 50.0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(corr.dip_rad[~bad]), np.degrees(np.arcsin(-0.8)), atol=1e-9)
    psi = np.unwrap(heading_from_attitude(mag_aided_attitude(ahrs, t_ns, mag, cfg).R_world_from_body))
    err = psi - yaw
    err -= 2 * np.pi * np.round(err / (2 * np.pi))
    np.testing.assert_allclose(err[~bad], 0.0, atol=1e-9)  # gain 1: the magnetic heading exactly
    # Held while disturbed: the gyro drift (0.02 rad/s) accumulates from the last good sample.
    last_good = int(np.flatnonzero(~bad & (t < 8.0))[-1])
    np.testing.assert_allclose(err[bad], 0.02 * (t[bad] - t[last_good]), atol=1e-9)
    # The tilt is untouched.
    R0, R1 = ahrs.R_world_from_body, mag_aided_attitude(ahrs, t_ns, mag, cfg).R_world_from_body
    np.testing.assert_allclose(R1[:, 2, :], R0[:, 2, :], atol=1e-12)


def test_first_order_response_to_a_heading_step():
    # No drift, no disturbance; the AHRS yaw jumps by 0.2 rad at t = 5 s: the correction
    # approaches the new target as 1 - exp(-(t - 5) / tau) on the sample grid.
    t, t_ns, yaw, ahrs, mag, _ = scene(drift_rad_s=0.0, disturbed=(99.0, 99.0))
    jump = np.where(t >= 5.0, 0.2, 0.0)
    R = Rotation.from_euler("z", jump[:, None]) * Rotation.from_quat(ahrs.q_wxyz[:, [1, 2, 3, 0]])
    stepped = Attitude(t_ns, R.as_quat()[:, [3, 0, 1, 2]])
    tau = 2.0
    corr = magnetic_yaw_correction(stepped, t_ns, mag, MagHeadingConfig(time_constant_s=tau))
    assert corr.used.all()
    k5 = int(np.searchsorted(t, 5.0))
    expected = -0.5 - 0.2 * (1.0 - np.exp(-(np.arange(len(t)) - k5 + 1) / (RATE_HZ * tau)))
    expected[:k5] = -0.5
    np.testing.assert_allclose(corr.c_rad, expected, atol=1e-9)


def test_no_usable_field_means_no_correction_and_bad_config_raises():
    t, t_ns, yaw, ahrs, mag, _ = scene()
    corr = magnetic_yaw_correction(ahrs, t_ns, mag * 0.0)
    assert not corr.used.any() and np.all(corr.c_rad == 0.0)
    with pytest.raises(ConfigError, match="time_constant_s"):
        MagHeadingConfig(time_constant_s=0.0)
    with pytest.raises(ConfigError, match="max_dip_deviation_deg"):
        MagHeadingConfig(max_dip_deviation_deg=-1.0)
    with pytest.raises(ValueError, match="field samples"):
        magnetic_yaw_correction(ahrs, t_ns[:5], mag[:4])
