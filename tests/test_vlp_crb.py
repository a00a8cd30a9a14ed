"""``vlp.joint.pose_crb``: the Cramer-Rao bound of the pose from POI x LED amplitudes, against
an independent Fisher information with the POI gains as explicit parameters, and its gravity
prior term against the closed form [g]_x^T [g]_x / sigma^2, and the bound with per-LED
common-mode noise against a Monte-Carlo of the linearised model."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.frames import so3_exp
from vlp.joint import floor_points_from_pose, pose_crb
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, log_model_xy, model_amplitude
from vlp.synthetic import paper_camera, pose_from_ypr_deg


def _setup(layout: str = "spread:5x3", pitch_deg: float = 8.0, roll_deg: float = -5.0):
    cam = paper_camera((640, 360))
    uv = undistort_pixels(cam, layout_from_config(layout, 16, cam.resolution).patch_centers_px)
    led_xy = np.array([[1.0, 0.5], [1.0, 3.0], [3.2, 0.5], [3.2, 3.0]])
    model = LedModel("lambertian", np.array([1.0, 0.9, 1.1, 0.95]), np.array([0.8, 1.0, 1.2, 0.9]),
                     np.full(4, 2.6), led_xy)
    p, R = pose_from_ypr_deg([1.9, 1.4, 1.15], 30.0, pitch_deg, roll_deg)
    pts, hits = floor_points_from_pose(cam, p, R, uv)
    assert hits.all()
    d = np.linalg.norm(pts[:, None, :2] - led_xy[None], axis=-1)
    gain = np.linspace(0.7, 1.3, len(uv))
    amp = model_amplitude(model, d) * gain[:, None]
    sigma = 0.01 * amp + 0.002 * amp.max()  # 1 % plus a floor: weak LEDs are noisier in log A
    return model, cam, uv, p, R, amp, sigma


def _explicit_gain_fisher(model, cam, uv, p, R, amp, sigma, h=1e-6):
    """F over [dp (3), dtheta (3), log g_i (P)] of y_ik = log A_ik ~ N(log g_i + log A_k(d_ik), (s/A)^2),
    by central differences of the unprojected model (no variable projection)."""
    J = _log_amplitude_jacobian(model, cam, uv, p, R, h) * (amp / sigma).ravel()[:, None]
    return J.T @ J


def _log_amplitude_jacobian(model, cam, uv, p, R, h=1e-6):
    """d(log A_ik) / d[dp (3), dtheta (3), log g_i (P)] by central differences (row i K + k)."""

    def pred(x):
        pts, _ = floor_points_from_pose(cam, p + x[:3], R @ so3_exp(x[3:6]), uv)
        d = np.linalg.norm(pts[:, None, :2] - model.led_xy_m[None], axis=-1)
        return (x[6:, None] + log_model_xy(model, pts[:, :2], d)).ravel()

    x0 = np.zeros(6 + len(uv))
    J = np.empty((len(uv) * len(model.led_xy_m), len(x0)))
    for j in range(len(x0)):
        e = np.zeros_like(x0)
        e[j] = h
        J[:, j] = (pred(x0 + e) - pred(x0 - e)) / (2 * h)
    return J


def test_pose_crb_equals_the_schur_complement_of_the_explicit_gain_fisher_information():
    model, cam, uv, p, R, amp, sigma = _setup()
    crb = pose_crb(model, amp, sigma, cam, uv, p, R)
    F = _explicit_gain_fisher(model, cam, uv, p, R, amp, sigma)
    crb_explicit = np.linalg.inv(F)[:6, :6]  # marginalising the gains = projecting them out
    sd, sd_explicit = np.sqrt(np.diag(crb)), np.sqrt(np.diag(crb_explicit))
    np.testing.assert_allclose(sd, sd_explicit, rtol=1e-5)
    np.testing.assert_allclose(crb, crb_explicit, rtol=1e-4, atol=1e-6 * np.abs(crb_explicit).max())
    # and it is a bound worth reporting: finite, positive, below a metre / 30 deg at 1 % noise
    assert np.all(sd > 0) and sd[:3].max() < 1.0 and np.degrees(sd[3:]).max() < 30.0


@pytest.mark.parametrize("pitch_deg, roll_deg", [(0.0, 0.0), (20.0, -12.0)])
def test_gravity_prior_adds_exactly_the_skew_information(pitch_deg, roll_deg):
    model, cam, uv, p, R, amp, sigma = _setup("paper3x3", pitch_deg, roll_deg)
    s_up = 0.01
    crb = pose_crb(model, amp, sigma, cam, uv, p, R)
    crb_up = pose_crb(model, amp, sigma, cam, uv, p, R, up_sigma_rad=s_up)
    g = R[2]  # R^T e_z
    G = np.array([[0.0, -g[2], g[1]], [g[2], 0.0, -g[0]], [-g[1], g[0], 0.0]])
    added = np.linalg.inv(crb_up) - np.linalg.inv(crb)
    expected = np.zeros((6, 6))
    expected[3:, 3:] = G.T @ G / s_up**2
    np.testing.assert_allclose(added, expected, atol=1e-6 * np.abs(expected).max())
    # information only adds: the bound shrinks in every direction (Loewner order) ...
    assert np.linalg.eigvalsh(crb - crb_up).min() >= -1e-9 * np.abs(crb).max()
    # ... and the tilt (rotations about the two body axes orthogonal to g) below the prior's std
    tilt_axes = np.linalg.svd(G)[2][:2]  # the two body directions orthogonal to g
    for v in tilt_axes:
        assert np.sqrt(v @ crb_up[3:, 3:] @ v) <= s_up * (1 + 1e-9)


def test_pose_crb_with_common_mode_matches_a_monte_carlo_of_the_linearised_model():
    """Noise Sigma = D + sum_k s_k^2 1_k 1_k^T on log A (D = (s/A)^2 per amplitude, s_k a factor
    common to every POI of LED k): 4000 seeded draws through the linearised model
    y = J [dpose, log g] + noise, each solved by generalised least squares with the dense
    Sigma^-1; the sample std of the pose agrees with sqrt(diag pose_crb(common_mode_rel=s)) to
    6 % (sampling error ~1.1 %), and lies between the bound of D alone and that of the same
    total variance taken as independent."""
    model, cam, uv, p, R, amp, sigma = _setup()
    P, K = amp.shape
    s_k = np.array([0.02, 0.03, 0.015, 0.025])
    crb = pose_crb(model, amp, sigma, cam, uv, p, R, common_mode_rel=s_k)
    crb_indep = pose_crb(model, amp, sigma, cam, uv, p, R)
    # the unwhitened Jacobian of y = log A over [dp, dtheta, log g] (row index i K + k)
    J = _log_amplitude_jacobian(model, cam, uv, p, R)
    D = ((sigma / amp) ** 2).ravel()
    L1 = np.kron(np.ones((P, 1)), np.eye(K))  # (P K, K): LED k's common factor on its P entries
    Sig = np.diag(D) + L1 @ np.diag(s_k ** 2) @ L1.T
    Si = np.linalg.inv(Sig)
    H = np.linalg.solve(J.T @ Si @ J, J.T @ Si)  # GLS estimator of the linearised model
    rng = np.random.default_rng(11)
    n = 4000
    noise = rng.standard_normal((n, amp.size)) * np.sqrt(D) + rng.standard_normal((n, K)) * s_k @ L1.T
    est = noise @ H.T
    sd_mc = est[:, :6].std(axis=0)
    np.testing.assert_allclose(np.sqrt(np.diag(crb)), sd_mc, rtol=0.06)
    # the GLS estimator's covariance is the bound exactly (the identity the MC samples)
    np.testing.assert_allclose(crb, np.linalg.inv(J.T @ Si @ J)[:6, :6], rtol=1e-4,
                               atol=1e-6 * np.abs(crb).max())
    # the common mode costs information against D alone (x, y: +11 %, +14 % measured) ...
    assert np.all(sd_mc[:2] > 1.05 * np.sqrt(np.diag(crb_indep))[:2])
    # ... but far less than the same total variance s^2 + s_k^2 taken as independent per
    # amplitude (the bound a diagonal model reports; measured ratio 0.54-0.62): a per-LED offset
    # is nearly orthogonal to the pose directions
    sig_total = amp * np.sqrt((sigma / amp) ** 2 + s_k[None, :] ** 2)
    crb_total = pose_crb(model, amp, sig_total, cam, uv, p, R)
    assert np.all(sd_mc < 0.7 * np.sqrt(np.diag(crb_total)))
