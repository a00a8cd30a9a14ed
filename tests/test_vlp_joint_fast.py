"""vlp.joint_fast: the analytic-Jacobian trust-region path of fit_joint against scipy's."""
from __future__ import annotations

import numpy as np
import pytest

import vlp.joint as joint
from datasets.frames import matrix_from_euler_ypr, rotation_error_deg
from vlp.joint import fit_joint, floor_points_from_pose
from vlp.joint_fast import _loss_rho, _Problem
from vlp.floorpoint import amplitude_weights
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, model_amplitude
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]
LAMB = LedModel("lambertian", np.array([1.0, 0.7, 1.2, 0.9]), np.array([1.0, 2.0, 1.5, 3.0]), np.full(4, 2.6), LED_XY)
SECH = LedModel("sech", np.array([1.0, 0.8, 1.3, 0.9]), np.array([0.5, 0.7, 0.6, 0.9]), np.full(4, 2.6), LED_XY)
CAM = paper_camera((640, 360), distortion=(0.05, -0.02, 0.0, 0.0))
UV = undistort_pixels(CAM, layout_from_config("paper3x3", 32, CAM.resolution).patch_centers_px)


def window(model, p, R, seed, rel_noise=0.0, n_outliers=0):
    """(P, K) amplitudes at pose (p, R) with POI gains, relative noise and gross outliers, and sigma."""
    rng = np.random.default_rng(seed)
    pts, hits = floor_points_from_pose(CAM, p, R, UV)
    assert np.all(hits)
    d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
    a = model_amplitude(model, d, rng.uniform(0.5, 2.0, size=len(UV)))
    sigma = np.maximum(rel_noise, 1e-4) * a
    a = a * (1.0 + rel_noise * rng.standard_normal(a.shape))
    idx = rng.choice(a.size, size=n_outliers, replace=False)
    a.flat[idx] *= rng.choice([0.6, 1.6], size=n_outliers)
    return a, sigma


def assert_same_fit(fast, ref, tol_m=1e-6, tol_deg=1e-5, tol_cov=1e-6):
    assert fast is not None and ref is not None
    assert np.linalg.norm(fast.p_m - ref.p_m) < tol_m
    assert rotation_error_deg(ref.R_world_from_body, fast.R_world_from_body) < tol_deg
    assert fast.cost <= ref.cost * (1.0 + 1e-9)
    assert fast.cost == pytest.approx(ref.cost, rel=1e-7)
    sd = np.sqrt(np.diag(ref.cov))
    np.testing.assert_array_less(np.abs(fast.cov - ref.cov) / np.outer(sd, sd), tol_cov)
    assert fast.chi2_reduced == pytest.approx(ref.chi2_reduced, rel=1e-6)
    np.testing.assert_allclose(fast.log_gain, ref.log_gain, atol=1e-6)
    assert fast.success == ref.success and fast.starts_tried == ref.starts_tried


@pytest.mark.parametrize("model", [LAMB, SECH], ids=["lambertian", "sech"])
def test_analytic_jacobian_matches_central_differences(model):
    p, R = pose_from_ypr_deg([1.3, 0.9, 1.1], 30.0, 8.0, -5.0)
    a, s = window(model, p, R, seed=1, rel_noise=0.02)
    w = amplitude_weights(a, s, 2.0)
    up = R[2] + np.array([0.01, -0.02, 0.0])
    prob = _Problem(model, np.log(a), w, CAM, UV, up / np.linalg.norm(up), 0.02)
    p1, R1 = p + np.array([0.1, -0.05, 0.08]), R @ matrix_from_euler_ypr(0.1, -0.05, 0.03)
    _, J, _ = prob.residuals(p1, R1, True)
    Jn = np.empty_like(J)
    for j in range(6):
        h = 1e-6
        dx = np.zeros(6)
        dx[j] = h
        rp = prob.residuals(p1 + dx[:3], R1 @ joint.so3_exp(dx[3:]), False)[0]
        rm = prob.residuals(p1 - dx[:3], R1 @ joint.so3_exp(-dx[3:]), False)[0]
        Jn[:, j] = (rp - rm) / (2 * h)
    np.testing.assert_allclose(J, Jn, rtol=1e-6, atol=1e-6 * np.abs(Jn).max())


def test_loss_derivatives_match_finite_differences():
    z = np.array([0.0, 0.3, 0.9, 1.5, 7.0, 40.0])
    for loss in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
        r0, r1, r2 = _loss_rho(loss, z)
        h = 1e-6
        zp, zm = z + h, np.maximum(z - h, 0.0)
        np.testing.assert_allclose(r1, (_loss_rho(loss, zp)[0] - _loss_rho(loss, zm)[0]) / (zp - zm), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(r2, (_loss_rho(loss, zp)[1] - _loss_rho(loss, zm)[1]) / (zp - zm), rtol=1e-5, atol=2e-6)
    np.testing.assert_allclose(_loss_rho("soft_l1", np.array([3.0]))[0], [2.0])  # 2 (sqrt(1 + z) - 1)


def test_noiseless_recovers_the_pose_without_calling_scipy(monkeypatch):
    def no_scipy(*args, **kwargs):
        raise AssertionError("scipy least_squares called on the fast path")

    monkeypatch.setattr(joint, "least_squares", no_scipy)
    p, R = pose_from_ypr_deg([1.4, 1.1, 1.15], 45.0, 6.0, -4.0)
    a, s = window(LAMB, p, R, seed=4)
    start = (p + np.array([0.25, -0.2, 0.1]), R @ matrix_from_euler_ypr(*np.radians([12.0, -5.0, 4.0])))
    fit = fit_joint(LAMB, a, s, CAM, UV, [start], n_starts=1, up_in_body=R[2], up_sigma_rad=0.02)
    assert fit is not None and fit.success
    assert np.linalg.norm(fit.p_m - p) < 1e-3
    assert rotation_error_deg(R, fit.R_world_from_body) < 0.01
    assert fit.chi2_reduced < 1e-6


@pytest.mark.parametrize("loss,f_scale", [("soft_l1", 3.0), ("cauchy", 2.0), ("linear", 1.0)])
def test_robust_fit_with_outliers_equals_scipy(loss, f_scale):
    p, R = pose_from_ypr_deg([0.9, 1.4, 1.2], -70.0, -7.0, 9.0)
    a, s = window(LAMB, p, R, seed=7, rel_noise=0.03, n_outliers=4)
    start = (p + np.array([0.15, 0.1, -0.1]), R @ matrix_from_euler_ypr(*np.radians([8.0, 3.0, -3.0])))
    kw = dict(loss=loss, f_scale=f_scale, n_starts=1, up_in_body=R[2] + np.array([0.004, 0.0, 0.0]))
    fast = fit_joint(LAMB, a, s, CAM, UV, [start], **kw)
    ref = fit_joint(LAMB, a, s, CAM, UV, [start], fast=False, **kw)
    assert_same_fit(fast, ref, tol_m=1e-5, tol_deg=1e-4)
    # the outliers matter: the robust solution differs from the least-squares one by > 1 mm
    if loss != "linear":
        ls = fit_joint(LAMB, a, s, CAM, UV, [start], **{**kw, "loss": "linear"})
        assert np.linalg.norm(ls.p_m - fast.p_m) > 1e-3


def test_several_starts_and_no_gravity_equal_scipy():
    p, R = pose_from_ypr_deg([1.0, 0.6, 1.1], 120.0, 10.0, 5.0)
    a, s = window(SECH, p, R, seed=11, rel_noise=0.02, n_outliers=2)
    start = (p + np.array([-0.2, 0.1, 0.05]), R)
    fast = fit_joint(SECH, a, s, CAM, UV, [start], n_starts=4)
    ref = fit_joint(SECH, a, s, CAM, UV, [start], n_starts=4, fast=False)
    assert_same_fit(fast, ref, tol_m=1e-5, tol_deg=1e-4, tol_cov=1e-5)


def test_lower_z_bound_active():
    """Truth at z = 0.005 m, below fit_joint's bound 0.02 (noiseless, so that the minimum is
    below it): both paths stop on the bound."""
    p, R = pose_from_ypr_deg([1.2, 1.0, 0.005], 20.0, 3.0, 2.0)
    a, s = window(LAMB, p, R, seed=3)
    start = (np.array([1.3, 1.05, 0.3]), R)
    kw = dict(n_starts=1, up_in_body=R[2])
    fast = fit_joint(LAMB, a, s, CAM, UV, [start], **kw)
    ref = fit_joint(LAMB, a, s, CAM, UV, [start], fast=False, **kw)
    assert fast.p_m[2] == pytest.approx(0.02, abs=1e-9)
    assert ref.p_m[2] == pytest.approx(0.02, abs=1e-4)
    assert np.linalg.norm(fast.p_m - ref.p_m) < 2e-4
    assert fast.cost <= ref.cost * (1.0 + 1e-6)


def test_gravity_prior_pulls_the_tilt_to_the_given_up():
    """A tight prior with an up 1 deg off the truth: the fitted R^T e_z follows it, as scipy's."""
    p, R = pose_from_ypr_deg([1.1, 1.2, 1.15], 10.0, 4.0, -6.0)
    a, s = window(LAMB, p, R, seed=5, rel_noise=0.02)
    up = matrix_from_euler_ypr(0.0, np.radians(1.0), 0.0).T @ R[2]  # 1 deg of tilt off
    kw = dict(n_starts=1, up_in_body=up, up_sigma_rad=1e-4)
    fast = fit_joint(LAMB, a, s, CAM, UV, [(p, R)], **kw)
    ref = fit_joint(LAMB, a, s, CAM, UV, [(p, R)], fast=False, **kw)
    assert np.degrees(np.arccos(np.clip(fast.R_world_from_body[2] @ up, -1, 1))) < 0.02
    free = fit_joint(LAMB, a, s, CAM, UV, [(p, R)], n_starts=1)
    assert np.degrees(np.arccos(np.clip(free.R_world_from_body[2] @ up, -1, 1))) > 0.5
    assert_same_fit(fast, ref, tol_m=1e-5, tol_deg=1e-4, tol_cov=1e-5)
    # the prior's information: the variance of the tilt ([g]x dtheta, g = R^T e_z) is <= sigma^2
    g = fast.R_world_from_body[2]
    G = np.array([[0.0, -g[2], g[1]], [g[2], 0.0, -g[0]], [-g[1], g[0], 0.0]])
    assert np.linalg.eigvalsh(G @ fast.cov[3:, 3:] @ G.T).max() < 1.01e-8


def test_other_options_keep_the_scipy_path_bitwise():
    p, R = pose_from_ypr_deg([1.0, 1.0, 1.1], 0.0, 5.0, 5.0)
    a, s = window(LAMB, p, R, seed=9, rel_noise=0.02)
    kw = dict(n_starts=1, common_mode_rel=0.01)
    f1 = fit_joint(LAMB, a, s, CAM, UV, [(p, R)], **kw)
    f2 = fit_joint(LAMB, a, s, CAM, UV, [(p, R)], fast=False, **kw)
    np.testing.assert_array_equal(f1.p_m, f2.p_m)
    np.testing.assert_array_equal(f1.cov, f2.cov)
