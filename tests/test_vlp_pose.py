"""vlp.pose: PnP of eq. (10-12), refinement, reprojection check, covariance."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.frames import rotation_error_deg, so3_log
from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import (_residuals_jacobians, body_from_camera_pose, camera_from_body_pose, project_body,
                      refine_pose, so3_exp, solve_pnp, undistort_pixels)
from vlp.synthetic import paper_camera, pose_from_ypr_deg

DIST = (0.08, -0.05, 0.001, -0.0007)


def scene(yaw=45.0, pitch=8.0, roll=-6.0, p=(1.0, 0.5, 1.15), distortion=DIST):
    cam = paper_camera((640, 360), distortion=distortion, lever_arm_m=(0.01, 0.04, -0.003))
    pb, R = pose_from_ypr_deg(p, yaw, pitch, roll)
    px = layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px
    pts, hits = floor_points_from_pose(cam, pb, R, undistort_pixels(cam, px))
    assert np.all(hits)
    return cam, pb, R, px, pts


def test_body_camera_round_trip_and_projection():
    cam, p, R, px, pts = scene()
    c, R_wc = camera_from_body_pose(p, R, cam.T_body_from_camera)
    p2, R2 = body_from_camera_pose(R_wc, c, cam.T_body_from_camera)
    np.testing.assert_allclose(p2, p, atol=1e-15)
    np.testing.assert_allclose(R2, R, atol=1e-15)
    # the floor points project back to the undistorted POI pixels
    np.testing.assert_allclose(project_body(cam, p, R, pts), undistort_pixels(cam, px), atol=1e-9)
    # at the identity the rear camera looks down: optical axis = -z of the room
    c0, R0 = camera_from_body_pose(np.zeros(3), np.eye(3), cam.T_body_from_camera)
    np.testing.assert_allclose(R0[:, 2], [0, 0, -1], atol=1e-15)


def test_jacobians_match_finite_differences():
    cam, p, R, px, pts = scene()
    uv = undistort_pixels(cam, px)
    r, J, J_F, _ = _residuals_jacobians(cam, p, R, pts, uv)
    h = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        rp = _residuals_jacobians(cam, p + d[:3], R @ so3_exp(d[3:]), pts, uv)[0]
        rm = _residuals_jacobians(cam, p - d[:3], R @ so3_exp(-d[3:]), pts, uv)[0]
        np.testing.assert_allclose(J[:, :, j], (rp - rm) / (2 * h), rtol=1e-5, atol=1e-4)
    for j in range(2):
        d = np.zeros(3)
        d[j] = h
        rp = _residuals_jacobians(cam, p, R, pts + d, uv)[0]
        rm = _residuals_jacobians(cam, p, R, pts - d, uv)[0]
        np.testing.assert_allclose(J_F[:, :, j], (rp - rm) / (2 * h), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(so3_exp(np.array([0.3, -0.2, 0.5])),
                               __import__("datasets.frames", fromlist=["so3_exp"]).so3_exp(np.array([0.3, -0.2, 0.5])),
                               atol=1e-14)


@pytest.mark.parametrize("method", ["sqpnp", "iterative", "ippe"])
def test_pnp_recovers_known_pose_from_exact_correspondences(method):
    cam, p, R, px, pts = scene()
    fit = solve_pnp(cam, pts, px, method=method, max_rms_px=1.0)
    assert fit is not None and fit.accepted
    np.testing.assert_allclose(fit.p_m, p, atol=1e-8)
    assert rotation_error_deg(R, fit.R_world_from_body) < 1e-7
    assert fit.reprojection_rms_px < 1e-6
    np.testing.assert_allclose(np.degrees(fit.ypr_rad), [45.0, 8.0, -6.0], atol=1e-6)


def test_pnp_reprojection_check_rejects_inconsistent_points():
    cam, p, R, px, pts = scene()
    bad = pts.copy()
    bad[[0, 4, 8], :2] += np.array([[0.4, -0.3], [-0.5, 0.2], [0.3, 0.5]])  # three gross floor-point errors
    fit = solve_pnp(cam, bad, px, max_rms_px=5.0)
    assert fit is not None
    assert fit.reprojection_rms_px > 5.0 and not fit.accepted
    good = solve_pnp(cam, pts, px, max_rms_px=5.0)
    assert good.accepted
    assert solve_pnp(cam, pts[:3], px[:3]) is None  # fewer than 4 points


def test_covariance_is_spd_and_matches_monte_carlo():
    """Floor points perturbed by their stated covariance: the 6x6 covariance over
    [dp_world, dtheta_body] predicts the spread of the refined poses (local attitude error)."""
    cam, p, R, px, pts = scene(distortion=(0, 0, 0, 0))
    rng = np.random.default_rng(42)
    n = len(pts)
    A = rng.normal(size=(n, 2, 2)) * 0.005
    cov_f = A @ np.transpose(A, (0, 2, 1)) + np.eye(2) * 1e-5  # ~5 mm, correlated
    L = np.linalg.cholesky(cov_f)
    uv = undistort_pixels(cam, px)
    errs, covs = [], []
    for _ in range(400):
        noisy = pts.copy()
        noisy[:, :2] += (L @ rng.standard_normal((n, 2, 1)))[..., 0]
        pe, Re, cov, _ = refine_pose(cam, p, R, noisy, uv, cov_f, pixel_sigma_px=1e-3)
        errs.append(np.concatenate([pe - p, so3_log(R.T @ Re)]))
        covs.append(cov)
    errs = np.array(errs)
    cov = np.mean(covs, axis=0)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    ratio = np.std(errs, axis=0) / np.sqrt(np.diag(cov))
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    # normalised estimation error squared: mean 6 for a consistent covariance
    nees = np.einsum("ni,ij,nj->n", errs, np.linalg.inv(cov), errs)
    assert 5.2 < np.mean(nees) < 6.9
