"""Walking direction from the horizontal acceleration (PCA, ``PdrConfig.heading_source="accel-pca"``)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuData
from pdr.config import PdrConfig
from pdr.heading import Attitude, heading_from_attitude, pca_walking_heading
from pdr.online import OnlinePdr
from pdr.tracker import run_pdr

G = 9.80665
RATE_HZ = 100.0
CADENCE_HZ = 2.0  # 50 samples per step, 100 per stride


def gait(rng: np.random.Generator, phone_yaw_offset_rad: float, *, turn_deg: float = 90.0, noise: float = 0.0):
    """A walk of 12 straight steps, a turn over 4 steps, 12 straight steps, phone yawed by a constant.

    World-frame acceleration of the phone: forward 1.5 sin(2 pi f t) along the walking direction
    (brake and push once per step), sideways 0.8 sin(pi f t) (sway once per stride), vertical
    bounce 2 (-cos 2 pi f t).  The phone's yaw is the walking direction plus
    ``phone_yaw_offset_rad``, pitched 20 deg.  Returns IMU, exact attitude, walking direction per
    sample and the step peak instants (ns).
    """
    n_steps = 28
    n = int(n_steps * RATE_HZ / CADENCE_HZ) + 1
    t = np.arange(n) / RATE_HZ
    step = t * CADENCE_HZ
    turn = np.radians(turn_deg) * np.clip((step - 12.0) / 4.0, 0.0, 1.0)
    psi_walk = 0.7 + turn
    fwd = np.column_stack([-np.sin(psi_walk), np.cos(psi_walk)])
    left = np.column_stack([-np.cos(psi_walk), -np.sin(psi_walk)])
    a_w = np.zeros((n, 3))
    a_w[:, :2] = 1.5 * np.sin(2 * np.pi * step)[:, None] * fwd + 0.8 * np.sin(np.pi * step)[:, None] * left
    a_w[:, 2] = 2.0 * -np.cos(2 * np.pi * step)
    R = Rotation.from_euler("ZXY", np.column_stack([psi_walk + phone_yaw_offset_rad, np.full(n, np.radians(20.0)), np.zeros(n)]))
    f_body = R.inv().apply(a_w + [0.0, 0.0, G])
    rotvec = (R[:-1].inv() * R[1:]).as_rotvec() * RATE_HZ
    gyro = np.vstack([rotvec, rotvec[-1:]])
    t_ns = np.round(t * 1e9).astype(np.int64) + 1_000_000_000
    imu = ImuData(t_ns=t_ns, gyro_rad_s=gyro + noise * rng.standard_normal((n, 3)),
                  accel_m_s2=f_body + noise * rng.standard_normal((n, 3)))
    att = Attitude(t_ns, R.as_quat()[:, [3, 0, 1, 2]])
    peaks = t_ns[0] + np.round((np.arange(n_steps) + 1.0) / CADENCE_HZ * 1e9).astype(np.int64)
    return imu, att, psi_walk, peaks


def wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


@pytest.mark.parametrize("offset_deg", [0.0, 40.0, -75.0])
def test_pca_direction_does_not_depend_on_how_the_phone_is_yawed(offset_deg):
    rng = np.random.default_rng(0)
    imu, att, psi_walk, peaks = gait(rng, np.radians(offset_deg), turn_deg=0.0)
    R = att.R_world_from_body
    phone = heading_from_attitude(R)
    np.testing.assert_allclose(wrap(phone - psi_walk), np.radians(offset_deg), atol=1e-9)
    # Two-step (one stride) windows: the scatter of whole periods is diagonal in the walking frame,
    # so the leading axis is the walking direction (to the discretisation of the windows' ends).
    ends = peaks[2:-1]
    starts = ends - int(2e9 / CADENCE_HZ)
    ref = np.interp(ends, imu.t_ns, np.unwrap(phone))
    psi = pca_walking_heading(imu.t_ns, imu.accel_m_s2, R, starts, ends, ref)
    assert np.abs(wrap(psi - 0.7)).max() < np.radians(0.5)
    # The 180 deg ambiguity follows the reference: a reference pointing backwards flips the answer.
    back = pca_walking_heading(imu.t_ns, imu.accel_m_s2, R, starts, ends, ref + np.pi)
    np.testing.assert_allclose(wrap(back - psi - np.pi), 0.0, atol=1e-12)


def test_pca_window_scatter_matches_a_direct_eigen_decomposition():
    rng = np.random.default_rng(3)
    n = 400
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    accel = rng.normal(size=(n, 3)) * [2.0, 0.7, 1.0] + [0.3, -0.2, G]
    R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, n)[:, None]).as_matrix() @ Rotation.from_euler("x", 0.1).as_matrix()
    lo = rng.integers(0, n - 60, size=20)
    hi = lo + rng.integers(5, 60, size=20)
    ref = rng.uniform(-np.pi, np.pi, 20)
    psi = pca_walking_heading(t_ns, accel, R, t_ns[lo], t_ns[hi], ref)
    a_h = np.einsum("nij,nj->ni", R, accel)[:, :2]
    for k in range(20):
        w = a_h[lo[k]: hi[k] + 1]
        _, V = np.linalg.eigh(np.cov(w.T, bias=True))
        v = V[:, 1]
        expected = np.arctan2(-v[0], v[1])
        if np.cos(expected - ref[k]) < 0:
            expected += np.pi
        assert wrap(psi[k] - expected) == pytest.approx(0.0, abs=1e-9)
    # Windows with fewer than three samples keep the reference.
    np.testing.assert_array_equal(pca_walking_heading(t_ns, accel, R, t_ns[[5]], t_ns[[6]], np.array([0.25])), [0.25])


def test_run_pdr_with_accel_pca_walks_the_walking_direction_not_the_phone_heading():
    rng = np.random.default_rng(7)
    offset = np.radians(35.0)
    imu, att, psi_walk, peaks = gait(rng, offset, noise=0.02)
    start_yaw = float(heading_from_attitude(att.R_world_from_body[0]))
    phone = run_pdr(imu, np.zeros(2), start_yaw, PdrConfig(), attitude=att)
    pca = run_pdr(imu, np.zeros(2), start_yaw, PdrConfig(heading_source="accel-pca", pca_window_steps=2), attitude=att)
    assert len(pca.steps) == len(phone.steps) == 28
    np.testing.assert_array_equal(pca.log.length_m, phone.log.length_m)  # only the headings differ
    true = np.interp(pca.steps.t_ns, imu.t_ns, psi_walk)
    straight = np.r_[2:12, 19:28]  # whole two-step windows away from the turn (steps 12-16)
    np.testing.assert_allclose(wrap(phone.log.heading_rad[straight] - true[straight]), offset, atol=np.radians(1.5))
    assert np.abs(wrap(pca.log.heading_rad[straight] - true[straight])).max() < np.radians(2.0)


def test_heading_source_is_validated_and_offline_only():
    with pytest.raises(ConfigError, match="heading_source"):
        PdrConfig(heading_source="compass")
    with pytest.raises(ConfigError, match="pca_window_steps"):
        PdrConfig(pca_window_steps=0)
    with pytest.raises(ConfigError, match="offline only"):
        OnlinePdr(PdrConfig(heading_source="accel-pca"))
