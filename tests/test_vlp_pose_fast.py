"""vlp.pose hot path (issue 3 latency): the cv2.projectPoints Jacobian, the closed-form helpers
and the refinement against a plain numpy reference of the same weighted Gauss-Newton."""
from __future__ import annotations

import warnings

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import (_inv2, _residuals_jacobians, _solve_spd, refine_pose, so3_exp, solve_pnp,
                      undistort_pixels)
from vlp.synthetic import paper_camera, pose_from_ypr_deg


def _scene(yaw=45.0, pitch=8.0, roll=-6.0, p=(1.0, 0.5, 1.15)):
    cam = paper_camera((640, 360), lever_arm_m=(0.01, 0.04, -0.003))
    pb, R = pose_from_ypr_deg(p, yaw, pitch, roll)
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    pts, hits = floor_points_from_pose(cam, pb, R, uv)
    assert np.all(hits)
    return cam, pb, R, uv, pts


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _reference_jacobians(cam, p, R, Pw, uv):
    """Point by point: X_c = R_cb (R^T (P_w - p) - t_bc), d X_c / d[dp, dtheta] = [-R_cb R^T, R_cb [Y]_x]."""
    R_bc, t_bc = cam.T_body_from_camera[:3, :3], cam.T_body_from_camera[:3, 3]
    fx, fy, cx, cy = cam.intrinsics
    r, J, J_F = np.zeros((len(Pw), 2)), np.zeros((len(Pw), 2, 6)), np.zeros((len(Pw), 2, 2))
    for i, P in enumerate(Pw):
        Y = R.T @ (P - p)
        X = R_bc.T @ (Y - t_bc)
        D = np.array([[fx / X[2], 0.0, -fx * X[0] / X[2] ** 2], [0.0, fy / X[2], -fy * X[1] / X[2] ** 2]])
        r[i] = [fx * X[0] / X[2] + cx - uv[i, 0], fy * X[1] / X[2] + cy - uv[i, 1]]
        J[i] = D @ np.hstack([-R_bc.T @ R.T, R_bc.T @ _skew(Y)])
        J_F[i] = (D @ R_bc.T @ R.T)[:, :2]
    return r, J, J_F


def _reference_refine(cam, p, R, Pw, uv, covF, sigma_px, iterations):
    """The weighted Gauss-Newton of vlp.pose written plainly (numpy.linalg, scipy rotations)."""
    def evaluate(p, R, W):
        r, J, _ = _reference_jacobians(cam, p, R, Pw, uv)
        Wr = np.einsum("nij,nj->ni", W, r)
        H = np.einsum("nki,nkl,nlj->ij", J, W, J)
        return H, np.einsum("nki,nk->i", J, Wr), float(np.sum(r * Wr))

    def weights(p, R):
        J_F = _reference_jacobians(cam, p, R, Pw, uv)[2]
        return np.linalg.inv(J_F @ covF @ np.transpose(J_F, (0, 2, 1)) + sigma_px ** 2 * np.eye(2))

    W = weights(p, R)
    H, g, chi2 = evaluate(p, R, W)
    for _ in range(iterations):
        step = -np.linalg.solve(H + 1e-9 * (np.trace(H) / 6.0 + 1e-12) * np.eye(6), g)
        for _halving in range(6):
            p2, R2 = p + step[:3], R @ Rotation.from_rotvec(step[3:]).as_matrix()
            H2, g2, chi2_2 = evaluate(p2, R2, W)
            if chi2_2 <= chi2:
                break
            step = 0.5 * step
        if not chi2_2 <= chi2:
            break
        done = chi2 - chi2_2 <= 1e-2 + 1e-6 * chi2
        p, R, H, g, chi2 = p2, R2, H2, g2, chi2_2
        if done:
            break
    W = weights(p, R)
    H = evaluate(p, R, W)[0]
    return p, R, np.linalg.inv(H)


def test_projectpoints_jacobian_equals_the_pointwise_formula():
    for yaw, pitch, roll in ((45.0, 8.0, -6.0), (-120.0, -15.0, 20.0), (170.0, 3.0, 2.0)):
        cam, p, R, uv, pts = _scene(yaw, pitch, roll)
        uv_off = uv + np.random.default_rng(3).normal(0.0, 4.0, uv.shape)  # non-zero residuals
        r, J, J_F, depth = _residuals_jacobians(cam, p, R, pts, uv_off)
        r0, J0, J_F0 = _reference_jacobians(cam, p, R, pts, uv_off)
        np.testing.assert_allclose(r, r0, atol=1e-9)
        np.testing.assert_allclose(J, J0, rtol=0, atol=1e-10 * np.abs(J0).max())
        np.testing.assert_allclose(J_F, J_F0, rtol=0, atol=1e-10 * np.abs(J_F0).max())
        assert np.all(depth > 0.5)


def test_so3_exp_matches_rotvec_on_both_branches():
    rng = np.random.default_rng(4)
    for phi in list(rng.normal(0.0, 1.0, (20, 3))) + [np.array([3e-9, -1e-9, 2e-9]), np.array([0.0, 0.0, np.pi])]:
        np.testing.assert_allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(), atol=2e-15)
    assert np.array_equal(so3_exp(np.zeros(3)), np.eye(3))


def test_closed_form_2x2_inverse_and_spd_solve_with_fallback():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(30, 2, 2))
    S = A @ np.transpose(A, (0, 2, 1)) + 0.1 * np.eye(2)
    np.testing.assert_allclose(_inv2(S), np.linalg.inv(S), rtol=1e-12)
    # a floor point with a huge, rank-1 covariance (J Sigma J^T ~ 1e15 plus the pixel noise: the
    # determinant cancels to ~0) or a NaN one gets weight 0, the others their exact inverse, and
    # no warning
    bad = S.copy()
    u = np.array([0.6, 0.8])
    bad[3] = 1e15 * np.outer(u, u) + 0.0625 * np.eye(2)
    bad[7] = np.full((2, 2), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        W = _inv2(bad)
    assert np.all(W[3] == 0.0) and np.all(W[7] == 0.0)
    keep = np.setdiff1d(np.arange(30), [3, 7])
    np.testing.assert_allclose(W[keep], np.linalg.inv(S[keep]), rtol=1e-12)
    M = rng.normal(size=(6, 6))
    H = M @ M.T + np.eye(6)
    g = rng.normal(size=6)
    np.testing.assert_allclose(_solve_spd(H, g), np.linalg.solve(H, g), rtol=1e-12)
    indefinite = H - 8.0 * np.eye(6)  # Cholesky fails: numpy's LU answers
    assert np.min(np.linalg.eigvalsh(indefinite)) < 0
    np.testing.assert_allclose(_solve_spd(indefinite, g), np.linalg.solve(indefinite, g), rtol=1e-10)


def test_refinement_equals_the_plain_reference_on_noisy_floor_points():
    """Seeded cm-level floor-point noise with correlated covariances: pose, covariance and
    residuals equal the plain implementation to rounding (the hot path changed only the
    arithmetic), for 1, 3 and 10 iterations."""
    cam, p, R, uv, pts = _scene()
    rng = np.random.default_rng(6)
    n = len(pts)
    for trial in range(4):
        A = rng.normal(size=(n, 2, 2)) * 0.02
        covF = A @ np.transpose(A, (0, 2, 1)) + np.eye(2) * 1e-4
        noisy = pts.copy()
        noisy[:, :2] += (np.linalg.cholesky(covF) @ rng.standard_normal((n, 2, 1)))[..., 0]
        p0 = p + rng.normal(0.0, 0.05, 3)
        R0 = R @ Rotation.from_rotvec(rng.normal(0.0, 0.03, 3)).as_matrix()
        for iterations in (1, 3, 10):
            pe, Re, cov, res = refine_pose(cam, p0, R0, noisy, uv, covF, 0.25, iterations=iterations)
            pr, Rr, covr = _reference_refine(cam, p0, R0, noisy, uv, covF, 0.25, iterations)
            np.testing.assert_allclose(pe, pr, atol=1e-9)
            np.testing.assert_allclose(Re, Rr, atol=1e-9)
            sd = np.sqrt(np.diag(covr))
            np.testing.assert_allclose(cov / np.outer(sd, sd), covr / np.outer(sd, sd), atol=1e-8)
            np.testing.assert_allclose(res, _reference_jacobians(cam, pe, Re, noisy, uv)[0], atol=1e-8)
            if iterations == 10:
                assert np.abs(pe - p0).max() > 1e-3  # the refinement did move the pose


def test_solve_pnp_is_sqpnp_plus_the_reference_refinement():
    cam, p, R, uv, pts = _scene(yaw=-60.0, pitch=5.0, roll=4.0)
    rng = np.random.default_rng(8)
    n = len(pts)
    covF = np.tile(np.diag([4e-4, 2e-4]), (n, 1, 1))
    noisy = pts.copy()
    noisy[:, :2] += rng.normal(0.0, 0.02, (n, 2))
    fit = solve_pnp(cam, noisy, uv, floor_cov_xy=covF, pixel_sigma_px=0.25, undistorted=True,
                    refine_iterations=3)
    centre = np.array([noisy[:, 0].mean(), noisy[:, 1].mean(), 0.0])
    _, rv, tv, _ = cv2.solvePnPGeneric(noisy - centre, uv.reshape(-1, 1, 2), cam.K, None, flags=cv2.SOLVEPNP_SQPNP)
    R_wc = cv2.Rodrigues(rv[0])[0].T
    c_w = centre - R_wc @ tv[0].reshape(3)
    R_bc, t_bc = cam.T_body_from_camera[:3, :3], cam.T_body_from_camera[:3, 3]
    R0 = R_wc @ R_bc.T
    p_ref, R_ref, cov_ref = _reference_refine(cam, c_w - R0 @ t_bc, R0, noisy, uv, covF, 0.25, 3)
    np.testing.assert_allclose(fit.p_m, p_ref, atol=1e-9)
    np.testing.assert_allclose(fit.R_world_from_body, R_ref, atol=1e-9)
    np.testing.assert_allclose(fit.cov, cov_ref, rtol=1e-6, atol=1e-12)
    rms = np.sqrt(np.mean(np.sum(_reference_jacobians(cam, p_ref, R_ref, noisy, uv)[0] ** 2, axis=1)))
    assert abs(fit.reprojection_rms_px - rms) < 1e-8 and fit.accepted
    assert 0.02 < np.abs(fit.p_m - p).max() < 0.3  # the noise moved it, the refinement kept it near
