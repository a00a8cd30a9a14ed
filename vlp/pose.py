"""6DoF pose from POI pixels and their floor points (paper eq. 10-12).

eq. (10)  s p = M [R | t] P: the pixels p of eq. (11) (undistorted with the camera model,
cv2.undistortPoints) and the floor points P of eq. (12) (z = 0) give the camera pose by PnP
(cv2 SOLVEPNP_SQPNP or ITERATIVE; every solution cv2.solvePnPGeneric offers is tried and the one
with the camera above the floor and the smallest reprojection error kept).

Refinement: Gauss-Newton on the *body* pose, perturbed as p + dp, R_world_from_body Exp(dtheta)
(attitude error local, CONVENTIONS.md; Sola 2017 eq. 169 for the right perturbation), weighting
each POI by W_i = (J_F,i Sigma_F,i J_F,i^T + sigma_px^2 I)^-1: the floor point's covariance
(from ``vlp.floorpoint``) pushed into the image plus pixel noise.  The covariance of
[dp_world, dtheta_body] is (sum_i J_i^T W_i J_i)^-1 at the solution.

Camera point of a floor point P_w: X_c = R_cam_from_body (R_world_from_body^T (P_w - p) - t_bc),
with T_body_from_camera = [R_bc | t_bc]; dX_c/ddp = -R_cb R^T, dX_c/ddtheta = R_cb [Y]_x with
Y = R^T (P_w - p) (the point in the body frame), dX_c/dP_w = R_cb R^T.

The reprojection check is ours: the unweighted RMS of the refined pixel residuals; a pose above
``max_rms_px`` is returned with ``accepted`` False.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from datasets.frames import euler_ypr_from_matrix
from datasets.records import CameraModel


@dataclass(frozen=True)
class PoseFit:
    p_m: np.ndarray  # (3,) body origin in the room frame
    R_world_from_body: np.ndarray  # (3, 3)
    cov: np.ndarray  # (6, 6) over [dp_world, dtheta_body]
    reprojection_rms_px: float
    residuals_px: np.ndarray  # (P, 2) undistorted-pixel residuals at the solution
    accepted: bool
    n_points: int

    @property
    def ypr_rad(self) -> np.ndarray:
        """(yaw, pitch, roll), R = Rz(yaw) Rx(pitch) Ry(roll) (CONVENTIONS.md)."""
        return euler_ypr_from_matrix(self.R_world_from_body)


def undistort_pixels(camera: CameraModel, pixels_px: np.ndarray) -> np.ndarray:
    """(P, 2) distorted pixels -> undistorted pixels (same K) via cv2.undistortPoints."""
    pts = np.asarray(pixels_px, dtype=np.float64).reshape(-1, 1, 2)
    dist = np.asarray(camera.distortion, dtype=np.float64)
    if not np.any(dist):
        return pts.reshape(-1, 2).copy()
    K = camera.K
    return cv2.undistortPoints(pts, K, dist, P=K).reshape(-1, 2)


def body_from_camera_pose(R_world_from_camera: np.ndarray, p_camera_in_world: np.ndarray,
                          T_body_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T_world_from_body = T_world_from_camera T_camera_from_body."""
    R_bc, t_bc = T_body_from_camera[:3, :3], T_body_from_camera[:3, 3]
    R_wb = R_world_from_camera @ R_bc.T
    return p_camera_in_world - R_wb @ t_bc, R_wb


def camera_from_body_pose(p_m: np.ndarray, R_world_from_body: np.ndarray,
                          T_body_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p_camera_in_world, R_world_from_camera) of a body pose."""
    R_bc, t_bc = T_body_from_camera[:3, :3], T_body_from_camera[:3, 3]
    return p_m + R_world_from_body @ t_bc, R_world_from_body @ R_bc


def project_body(camera: CameraModel, p_m: np.ndarray, R_world_from_body: np.ndarray,
                 points_world: np.ndarray) -> np.ndarray:
    """Undistorted pixels (P, 2) of world points seen from the body pose (pinhole of eq. 10)."""
    Xc = _camera_points(camera, p_m, R_world_from_body, points_world)[0]
    fx, fy, cx, cy = camera.intrinsics
    return np.column_stack([fx * Xc[:, 0] / Xc[:, 2] + cx, fy * Xc[:, 1] / Xc[:, 2] + cy])


def _camera_points(camera, p_m, R_wb, Pw):
    R_bc, t_bc = camera.T_body_from_camera[:3, :3], camera.T_body_from_camera[:3, 3]
    Y = (np.asarray(Pw, float) - p_m) @ R_wb  # rows: R^T (P_w - p)
    Xc = (Y - t_bc) @ R_bc  # rows: R_cb (Y - t_bc), R_cb = R_bc^T
    return Xc, Y, R_bc.T


def _residuals_jacobians(camera, p_m, R_wb, Pw, uv):
    """Pixel residuals (P, 2), d r / d[dp, dtheta] (P, 2, 6), d r / d floor xy (P, 2, 2), depth."""
    Xc, Y, R_cb = _camera_points(camera, p_m, R_wb, Pw)
    fx, fy, cx, cy = camera.intrinsics
    iz = 1.0 / Xc[:, 2]
    xn, yn = Xc[:, 0] * iz, Xc[:, 1] * iz
    r = np.column_stack([fx * xn + cx - uv[:, 0], fy * yn + cy - uv[:, 1]])
    # M = d pi / d X_c  R_cb  (P, 2, 3); rows of d pi / d X_c: f/z [1, 0, -x/z], f/z [0, 1, -y/z]
    M = np.empty((len(Pw), 2, 3))
    M[:, 0, :] = (fx * iz)[:, None] * (R_cb[0] - xn[:, None] * R_cb[2])
    M[:, 1, :] = (fy * iz)[:, None] * (R_cb[1] - yn[:, None] * R_cb[2])
    J = np.empty((len(Pw), 2, 6))
    MRt = M @ R_wb.T  # d r / d P_w
    J[:, :, :3] = -MRt  # d X_c / d dp = -R_cb R^T
    # m^T [Y]_x = (m x Y)^T per row m of M
    y0, y1, y2 = Y[:, None, 0], Y[:, None, 1], Y[:, None, 2]
    J[:, :, 3] = M[:, :, 1] * y2 - M[:, :, 2] * y1
    J[:, :, 4] = M[:, :, 2] * y0 - M[:, :, 0] * y2
    J[:, :, 5] = M[:, :, 0] * y1 - M[:, :, 1] * y0
    return r, J, MRt[:, :, :2], Xc[:, 2]


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula Exp(phi) (Sola 2017 eq. 77), numpy only (hot loop; scipy is slower)."""
    phi = np.asarray(phi, float)
    th = float(np.sqrt(phi @ phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / th**2) * (K @ K)


def _inv2(S: np.ndarray) -> np.ndarray:
    """Closed-form inverse of (P, 2, 2) symmetric matrices."""
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    det = a * c - b * b
    out = np.empty_like(S)
    out[:, 0, 0], out[:, 1, 1] = c / det, a / det
    out[:, 0, 1] = out[:, 1, 0] = -b / det
    return out


def refine_pose(camera: CameraModel, p_m: np.ndarray, R_world_from_body: np.ndarray,
                floor_points_m: np.ndarray, pixels_undist_px: np.ndarray,
                floor_cov_xy: np.ndarray | None = None, pixel_sigma_px: float = 1.0,
                iterations: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted Gauss-Newton on the body pose; returns (p, R, cov 6x6, residuals_px)."""
    Pw = np.asarray(floor_points_m, float)
    uv = np.asarray(pixels_undist_px, float)
    n = len(Pw)
    covF = np.zeros((n, 2, 2)) if floor_cov_xy is None else np.asarray(floor_cov_xy, float)
    p, R = np.asarray(p_m, float).copy(), np.asarray(R_world_from_body, float).copy()
    eye2 = np.eye(2) * pixel_sigma_px**2

    def normal(p, R, W=None):
        r, J, J_F, _ = _residuals_jacobians(camera, p, R, Pw, uv)
        if W is None:
            W = _inv2(J_F @ covF @ np.transpose(J_F, (0, 2, 1)) + eye2)
        J2 = J.reshape(-1, 6)
        WJ = (W @ J).reshape(-1, 6)  # (2P, 6)
        Wr = (W @ r[:, :, None]).reshape(-1)
        return r, J2.T @ WJ, J2.T @ Wr, float(r.reshape(-1) @ Wr), W, (J, J_F)

    # The weights are frozen during the iterations (re-evaluated at the end): letting them
    # follow the pose turns Gauss-Newton into a slow fixed-point iteration.
    r, H, g, chi2, W, jacs = normal(p, R)
    reg = 1e-9 * np.eye(6)
    for _ in range(iterations):
        try:
            step = -np.linalg.solve(H + reg * (np.trace(H) / 6.0 + 1e-12), g)
        except np.linalg.LinAlgError:
            break
        for _halving in range(6):  # backtracking: large floor-point noise makes the problem curved
            p2, R2 = p + step[:3], R @ so3_exp(step[3:])
            r2, H2, g2, chi2_2, _, jacs2 = normal(p2, R2, W)
            if chi2_2 <= chi2:
                break
            step = 0.5 * step
        if not chi2_2 <= chi2:
            break
        done = chi2 - chi2_2 <= 1e-2 + 1e-6 * chi2  # chi-square units: further gains are noise
        p, R, r, H, g, chi2, jacs = p2, R2, r2, H2, g2, chi2_2, jacs2
        if done:
            break
    J, J_F = jacs  # information with the weights at the solution
    W = _inv2(J_F @ covF @ np.transpose(J_F, (0, 2, 1)) + eye2)
    H = J.reshape(-1, 6).T @ (W @ J).reshape(-1, 6)
    try:
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    cov = 0.5 * (cov + cov.T)
    return p, R, cov, r


def solve_pnp(camera: CameraModel, floor_points_m: np.ndarray, pixels_px: np.ndarray, *,
              floor_cov_xy: np.ndarray | None = None, method: str = "sqpnp",
              pixel_sigma_px: float = 1.0, max_rms_px: float = 60.0,
              undistorted: bool = False, refine_iterations: int = 10) -> PoseFit | None:
    """eq. (10-12) + refinement + reprojection check; None with fewer than 4 points or no solution.

    ``pixels_px`` are raw (distorted) pixels unless ``undistorted``.
    """
    Pw = np.asarray(floor_points_m, dtype=np.float64).reshape(-1, 3)
    n = len(Pw)
    if n < 4:
        return None
    uv = np.asarray(pixels_px, float) if undistorted else undistort_pixels(camera, pixels_px)
    flag = {"sqpnp": cv2.SOLVEPNP_SQPNP, "iterative": cv2.SOLVEPNP_ITERATIVE,
            "ippe": cv2.SOLVEPNP_IPPE}[method]
    K = camera.K
    centre = np.array([Pw[:, 0].mean(), Pw[:, 1].mean(), 0.0])  # centred object points: better conditioned
    Pc = np.ascontiguousarray(Pw - centre)
    img = np.ascontiguousarray(uv.reshape(-1, 1, 2))
    candidates = []
    for f in (flag, cv2.SOLVEPNP_IPPE):  # IPPE (planar, both solutions) when the first one fails
        try:
            count, rvecs, tvecs, _ = cv2.solvePnPGeneric(Pc, img, K, None, flags=f)
        except cv2.error:
            continue
        for rv, tv in zip(rvecs[:count], tvecs[:count]):
            R_cw = cv2.Rodrigues(rv)[0]
            R_wc = R_cw.T
            c_w = -R_wc @ tv.reshape(3) + centre
            if not c_w[2] > 0:
                continue  # a mirror below the floor
            p, R = body_from_camera_pose(R_wc, c_w, camera.T_body_from_camera)
            with np.errstate(all="ignore"):
                res = project_body(camera, p, R, Pw) - uv
            rms0 = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
            if np.isfinite(rms0):
                candidates.append((rms0, p, R))
        if candidates:
            break
    if not candidates:
        return None
    _, p0, R0 = min(candidates, key=lambda c: c[0])
    p, R, cov, r = refine_pose(camera, p0, R0, Pw, uv, floor_cov_xy, pixel_sigma_px,
                               iterations=refine_iterations)
    rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
    ok = bool(np.isfinite(rms) and rms <= max_rms_px and np.all(np.isfinite(cov)))
    return PoseFit(p, R, cov, rms, r, ok, n)
