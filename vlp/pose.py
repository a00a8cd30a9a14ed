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

Speed (issue 3: <= 1 ms per frame for the whole pipeline): at 4-16 points numpy's per-call
overhead, not arithmetic, is the cost, so each pose evaluation is one ``cv2.projectPoints`` call
(residuals and d r / d[rotation, translation] in C++) mapped to [dp, dtheta] by one 6 x 6
product (``_Projection``); the weighted normal equations, gradient and chi-square come from one
7 x 7 product; the 6 x 6 solves and the covariance inverse are Cholesky (cv2) with a numpy
fallback.  The iterations, step control and results are those of the plain formulas above
(tests/test_vlp_pose_fast.py compares them to rounding).  Session 8: the points are rotated
about the body origin before ``cv2.projectPoints`` (``_Projection``: three numpy calls fewer per
evaluation), the 2 x 2 pixel-noise term, the regularised normal matrix and the step's rotation
are built with fewer calls (the same values; tests/test_vlp_latency_fastpaths.py).

``pnp_setup(camera)`` holds those constants for many solves (``VlpEstimator`` builds it once).

Session 9 (latency): ``solve_pnp`` refines in cv2's own coordinates (``_refine_cam``: the map T
between them is orthogonal, so the same steps, chi-square values and covariance in exact
arithmetic, with fewer numpy calls per evaluation), and, when the optional ``numba`` is
installed, as one compiled loop kernel (``_refine_kernel``, ``_jit_refine``: the projection and
its Jacobian written out, 9 points x 6 parameters in plain loops; ~8 us against ~160 us per
window).  Every unusual case (no single SQPNP solution, non-finite residuals, a failed Cholesky
factorisation) goes back to the numpy path, which decides as before; REFREC_JIT=0 turns the
kernel off.  tests/test_vlp_latency_jit.py compares the three forms.

The reprojection check is ours: the unweighted RMS of the refined pixel residuals; a pose above
``max_rms_px`` is returned with ``accepted`` False.

Warm start (``solve_pnp(start=)``, opt-in, ``VlpEstimator(pnp_warm_start=True)``): the refinement
runs from a given pose (the previous window's) and SQPNP is skipped when it converges.  Because
the weights are frozen at the start pose, the two starts do not end at the same point: on the
bench's static scene the warm fixes sit 0.2-0.3 sigma from the SQPNP-started ones (covariances
within ~15 %), and were no better against the truth (out/s4-vlpfast/warm_eval.txt), so the
default keeps SQPNP in every window.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from datasets.frames import euler_ypr_from_matrix
from datasets.records import CameraModel

from .jit import compile_kernel
from .pose_kernel import _refine_kernel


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


# Skew map: [v]_x = reshape(v @ _SKEW, (3, 3)) for a row vector v (3,) (Sola 2017 eq. 9).
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2], _SKEW[0, 5] = -1.0, 1.0, -1.0
_SKEW[2, 3], _SKEW[1, 6], _SKEW[0, 7] = 1.0, -1.0, 1.0
_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class _Projection:
    """The camera's constants of the hot loop, built once per ``solve_pnp`` / ``refine_pose``.

    Residuals and Jacobians come from one ``cv2.projectPoints`` call per pose (pinhole, no
    distortion: the pixels are undistorted), on the points already rotated into the camera about
    the body origin, Y''_i = R_cw (P_w,i - p) with R_cw = R_cb R^T, and t = -c (c = R_cb t_bc),
    so X_c = Exp(psi) Y'' + t at psi = 0 and cv2 returns d r / d psi (a left perturbation of R_cw
    about the body origin) and d r / d t.  The body perturbation p + dp, R Exp(dtheta) (Sola 2017
    eq. 169) gives X_c = R_cb Exp(-dtheta) R^T (P_w - p - dp) - c = Exp(-R_cb dtheta) (Y'' - R_cw dp) - c,
    i.e. psi = -R_cb dtheta and t = -c - R_cw dp, so
        d r / d[dp, dtheta] = [d r / d psi, d r / d t] T,
        T = [[0, -R_cb], [-R_cw, 0]]   (6 x 6),
    and d r / d P_w = d r / d t R_cw = -d r / d dp (the floor point moves the other way).
    (Until session 8 the points were rotated about the camera's world origin, t = -R_cw p - c,
    which added a [R_cw p]_x R_cb block to T: the same Jacobian, three more numpy calls.)
    """

    K: np.ndarray  # (3, 3)
    R_cb: np.ndarray  # (3, 3) R_camera_from_body
    c_m: np.ndarray  # (3,) R_cb t_bc
    neg_skew_R_cb: np.ndarray  # (3, 9): v -> vec(-[v]_x R_cb) (unused since session 8, kept for pickles)
    T_template: np.ndarray  # (6, 6) the constant blocks of T
    neg_c_m: np.ndarray | None = None  # (3,) -c_m
    T_body_from_camera: np.ndarray | None = None  # (4, 4) of the camera it was built for

    @staticmethod
    def of(camera: CameraModel) -> "_Projection":
        T_bc = np.asarray(camera.T_body_from_camera, float)
        R_cb = T_bc[:3, :3].T.copy()
        T = np.zeros((6, 6))
        T[:3, 3:] = -R_cb
        c = R_cb @ T_bc[:3, 3]
        return _Projection(camera.K, R_cb, c, -(_SKEW.reshape(3, 3, 3) @ R_cb).reshape(3, 9), T, -c, T_bc)


def pnp_setup(camera: CameraModel) -> _Projection:
    """What ``solve_pnp`` derives from the camera alone (intrinsics, body-camera transform), to
    build once and pass as ``solve_pnp(..., setup=)`` when solving many windows of one camera."""
    return _Projection.of(camera)


def _terms(pr: _Projection, p_m: np.ndarray, R_wb: np.ndarray, Pw: np.ndarray, uv_flat: np.ndarray) -> np.ndarray:
    """Jr (2P, 7), rows (u_0, v_0, u_1, ...): [d r / d[dp, dtheta] | r] with the pixel
    residuals r = pi(X_c) - uv (``uv_flat`` (2P,) undistorted pixels); see ``_Projection``."""
    A = pr.R_cb @ R_wb.T  # R_cw
    neg_c = pr.neg_c_m if pr.neg_c_m is not None else -pr.c_m
    img, jac = cv2.projectPoints((Pw - p_m) @ A.T, _ZERO3, neg_c, pr.K, None)  # Y'' = R_cw (P_w - p), t = -c
    T = pr.T_template.copy()
    np.negative(A, out=T[3:, :3])
    Jr = np.empty((len(uv_flat), 7))
    np.matmul(jac[:, :6], T, out=Jr[:, :6])
    np.subtract(img.reshape(-1), uv_flat, out=Jr[:, 6])
    return Jr


def _residuals_jacobians(camera, p_m, R_wb, Pw, uv):
    """Pixel residuals (P, 2), d r / d[dp, dtheta] (P, 2, 6), d r / d floor xy (P, 2, 2), depth."""
    Pw, p_m, R_wb = np.asarray(Pw, float), np.asarray(p_m, float), np.asarray(R_wb, float)
    Jr = _terms(_Projection.of(camera), p_m, R_wb, Pw, np.asarray(uv, float).reshape(-1)).reshape(-1, 2, 7)
    depth = _camera_points(camera, p_m, R_wb, Pw)[0][:, 2]
    return Jr[:, :, 6].copy(), Jr[:, :, :6].copy(), -Jr[:, :, :2], depth


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula Exp(phi) (Sola 2017 eq. 77) on floats: I + a [phi]_x + b [phi]_x^2,
    [phi]_x^2 = phi phi^T - |phi|^2 I (hot loop; numpy and scipy are slower at 3 x 3)."""
    x, y, z = np.asarray(phi, dtype=float).ravel().tolist()
    return _so3_exp_xyz(x, y, z)


def _so3_exp_xyz(x: float, y: float, z: float) -> np.ndarray:
    """``so3_exp`` of the rotation vector (x, y, z) given as Python floats."""
    t2 = x * x + y * y + z * z
    th = math.sqrt(t2)
    if th < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / t2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array([[1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y],
                     [bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x],
                     [bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)]])


_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])
_EYE2, _EYE6 = np.eye(2), np.eye(6)
_PNP_FLAGS = {"sqpnp": cv2.SOLVEPNP_SQPNP, "iterative": cv2.SOLVEPNP_ITERATIVE, "ippe": cv2.SOLVEPNP_IPPE}


def _inv2(S: np.ndarray) -> np.ndarray:
    """Closed-form inverse of (P, 2, 2) symmetric positive definite matrices: [[c, -b], [-b, a]] /
    (a c - b^2).

    A row whose determinant is not clearly positive against a c (a floor point with a huge,
    near rank-1 covariance: J Sigma J^T ~ 1e15 cancels to det 0, or a non-finite one) gets weight
    0 instead of inf / NaN weights (the soak's live solver met one such window in session 6).
    That is conservative: the direction such a covariance does bound is dropped too (the
    Woodbury form of ``weights`` would keep it; not done, the case is rare)."""
    ac = S[:, 0, 0] * S[:, 1, 1]
    det = ac - S[:, 0, 1] * S[:, 0, 1]
    ok = det > 1e-12 * ac  # (False for NaN)
    if np.logical_and.reduce(ok):
        return S[:, ::-1, ::-1] * (_ADJ_SIGN / det[:, None, None])
    out = np.zeros_like(S)
    out[ok] = S[ok][:, ::-1, ::-1] * (_ADJ_SIGN / det[ok][:, None, None])
    return out


def _solve_spd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """H x = g for the 6 x 6 normal matrix (Cholesky by cv2: numpy.linalg.solve's call overhead
    is most of its cost at this size); numpy when H is not finite / not positive definite."""
    if math.isfinite(float(np.add.reduce(H, axis=None))):
        ok, x = cv2.solve(H, g[:, None], flags=cv2.DECOMP_CHOLESKY)
        if ok:
            return x[:, 0]
    return np.linalg.solve(H, g)


def _inv_spd(H: np.ndarray) -> np.ndarray:
    """H^-1 as ``_solve_spd`` (raises numpy.linalg.LinAlgError when singular)."""
    if math.isfinite(float(np.add.reduce(H, axis=None))):
        ok, Hi = cv2.invert(H, flags=cv2.DECOMP_CHOLESKY)
        if ok:
            return Hi
    return np.linalg.inv(H)


def refine_pose(camera: CameraModel, p_m: np.ndarray, R_world_from_body: np.ndarray,
                floor_points_m: np.ndarray, pixels_undist_px: np.ndarray,
                floor_cov_xy: np.ndarray | None = None, pixel_sigma_px: float = 1.0,
                iterations: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted Gauss-Newton on the body pose; returns (p, R, cov 6x6, residuals_px)."""
    pr = _Projection.of(camera)
    Pw = np.ascontiguousarray(floor_points_m, dtype=np.float64)
    uv_flat = np.asarray(pixels_undist_px, float).reshape(-1)
    p, R = np.asarray(p_m, float).copy(), np.asarray(R_world_from_body, float).copy()
    return _refine(pr, p, R, Pw, uv_flat, _terms(pr, p, R, Pw, uv_flat), floor_cov_xy, pixel_sigma_px,
                   iterations)


def _refine(pr: _Projection, p: np.ndarray, R: np.ndarray, Pw: np.ndarray, uv_flat: np.ndarray,
            Jr: np.ndarray, floor_cov_xy, pixel_sigma_px: float, iterations: int,
            status: list | None = None):
    """``refine_pose`` from ``Jr`` = ``_terms`` at (p, R).

    With Jr = [J | r], one product Jr^T W Jr = [[H, g], [g^T, chi2]] gives the normal matrix
    H = J^T W J, the gradient g = J^T W r and chi2 = r^T W r together (W block-diagonal, 2 x 2
    per POI).  ``status`` (a list) gets whether the iterations converged: a step gained at most
    the stopping tolerance, 1e-2 + 1e-6 chi2 (or the full step changed chi2 by no more than that
    and no shorter step lowered it: already at the minimum).
    """
    converged = False
    n = len(Pw)
    covF = None if floor_cov_xy is None else np.asarray(floor_cov_xy, float)
    s2 = float(pixel_sigma_px) ** 2
    s2_eye = s2 * _EYE2

    def weights(Jr):
        # W_i = (J_F,i Sigma_F,i J_F,i^T + sigma_px^2 I)^-1 with J_F = d r / d floor xy = -d r / d dp_xy
        if covF is None:
            S = np.zeros((n, 2, 2))
        else:
            J_F = Jr[:, :2].reshape(n, 2, 2)  # the sign cancels in J_F Sigma J_F^T
            S = J_F @ covF @ J_F.transpose(0, 2, 1)
        S += s2_eye  # sigma_px^2 on the diagonal of each 2 x 2 (+ 0 elsewhere: the same values)
        return _inv2(S)

    def normal(Jr, W):  # (7, 7) [[H, g], [g^T, chi2]]
        return Jr.T @ (W @ Jr.reshape(n, 2, 7)).reshape(-1, 7)

    # The weights are frozen during the iterations (re-evaluated at the end): letting them
    # follow the pose turns Gauss-Newton into a slow fixed-point iteration.
    W = weights(Jr)
    N = normal(Jr, W)
    chi2 = float(N[6, 6])
    for _ in range(iterations):
        H = N[:6, :6]
        tr = float(np.add.reduce(N.reshape(49)[0:41:8]))  # = H.trace(), the same sum (N is (7, 7))
        Hr = H + (1e-9 * (tr / 6.0 + 1e-12)) * _EYE6  # H + reg I, reg = 1e-9 (tr H / 6 + 1e-12)
        try:
            step = -_solve_spd(Hr, N[:6, 6])
        except np.linalg.LinAlgError:
            break
        tol = 1e-2 + 1e-6 * chi2  # chi-square units: further gains are noise
        for _halving in range(6):  # backtracking: large floor-point noise makes the problem curved
            p2, R2 = p + step[:3], R @ _so3_exp_xyz(*step[3:].tolist())
            Jr2 = _terms(pr, p2, R2, Pw, uv_flat)
            N2 = normal(Jr2, W)
            chi2_2 = float(N2[6, 6])
            if chi2_2 <= chi2:
                break
            if _halving == 0:
                converged = abs(chi2_2 - chi2) <= tol
            step = 0.5 * step
        if not chi2_2 <= chi2:
            break
        converged = done = chi2 - chi2_2 <= tol
        p, R, Jr, N, chi2 = p2, R2, Jr2, N2, chi2_2
        if done:
            break
    # information with the weights at the solution
    H = normal(Jr, weights(Jr))[:6, :6]
    try:
        cov = _inv_spd(np.ascontiguousarray(H))
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    cov = 0.5 * (cov + cov.T)
    if status is not None:
        status.append(converged)
    return p, R, cov, Jr[:, 6].reshape(n, 2)


def _eval_cam(pr: _Projection, A: np.ndarray, p: np.ndarray, Pw: np.ndarray, uv_flat: np.ndarray) -> np.ndarray:
    """``cv2.projectPoints``' (2P, 15) Jacobian at the pose (R_cw = ``A``, body origin ``p``) with
    its column 6 (d r / d fx, unused) overwritten by the residuals r = pi(X_c) - uv: columns
    0:7 = G = [d r / d psi | d r / d t | r] in cv2's coordinates (``_Projection``)."""
    neg_c = pr.neg_c_m if pr.neg_c_m is not None else -pr.c_m
    img, jac = cv2.projectPoints((Pw - p) @ A.T, _ZERO3, neg_c, pr.K, None)
    np.subtract(img.reshape(-1), uv_flat, out=jac[:, 6])
    return jac


def _refine_cam(pr: _Projection, A: np.ndarray, p: np.ndarray, Pw: np.ndarray, uv_flat: np.ndarray,
                jac: np.ndarray, floor_cov_xy, pixel_sigma_px: float, iterations: int):
    """``_refine`` (the same weighted Gauss-Newton, the same iterates in exact arithmetic) solved
    in cv2's coordinates (session 9, latency): the pose as (R_cw = ``A``, p), ``jac`` =
    ``_eval_cam`` at it.  Returns (p, R_world_from_body, cov over [dp_world, dtheta_body],
    residuals (P, 2)).

    Why it is the same: d r / d[dp, dtheta] = G' T with G' = [d r / d psi, d r / d t] and the
    constant-structure T = [[0, -R_cb], [-R_cw, 0]] (``_Projection``), which is orthogonal
    (T^T T = I).  So H = T^T H' T, g = T^T g', tr H = tr H', H + reg I = T^T (H' + reg I) T, and
    the step is dx = T^T dx' with dx' = -(H' + reg I)^-1 g': dtheta = -R_cb^T dpsi,
    dp = -R_cw^T dt.  The update p + dp, R Exp(dtheta) is R_cw Exp(dpsi) on the camera side
    (R_cb Exp(-dtheta) R^T = Exp(-R_cb dtheta) R_cw, Sola 2017 eq. 169 and Exp(R v) = R Exp(v) R^T),
    chi-square values and weights are invariant (J_F = d r / d P_w,xy = (d r / d t) R_cw[:, :2]),
    and cov = H^-1 = T^T H'^-1 T.  Per evaluation this saves the 6 x 6 map of the Jacobian and
    the (2P, 7) assembly (r is written into the Jacobian's unused column 6).
    """
    n = len(Pw)
    covF = None if floor_cov_xy is None else np.asarray(floor_cov_xy, float)
    s2_eye = (float(pixel_sigma_px) ** 2) * _EYE2

    def weights(jac, A):
        # W_i = (J_F,i Sigma_F,i J_F,i^T + sigma_px^2 I)^-1, J_F = d r / d P_w,xy = (d r / d t) R_cw[:, :2]
        if covF is None:
            S = np.zeros((n, 2, 2))
        else:
            J_F = (jac[:, 3:6] @ A[:, :2]).reshape(n, 2, 2)
            S = J_F @ covF @ J_F.transpose(0, 2, 1)
        S += s2_eye
        return _inv2(S)

    def normal(jac, W):  # (7, 7) [[H', g'], [g'^T, chi2]]
        G = jac[:, :7]
        return G.T @ (W @ G.reshape(n, 2, 7)).reshape(-1, 7)

    W = weights(jac, A)
    N = normal(jac, W)
    chi2 = float(N[6, 6])
    for _ in range(iterations):
        tr = float(np.add.reduce(N.reshape(49)[0:41:8]))  # tr H' = tr H
        Hr = N[:6, :6] + (1e-9 * (tr / 6.0 + 1e-12)) * _EYE6
        try:
            step = -_solve_spd(Hr, N[:6, 6])  # [dpsi, dt]
        except np.linalg.LinAlgError:
            break
        tol = 1e-2 + 1e-6 * chi2
        for _halving in range(6):
            A2 = _so3_exp_xyz(*step[:3].tolist()) @ A  # R_cw Exp(dpsi) on the left: R Exp(dtheta)
            p2 = p - step[3:] @ A  # p + dp, dp = -R_cw^T dt
            jac2 = _eval_cam(pr, A2, p2, Pw, uv_flat)
            N2 = normal(jac2, W)
            chi2_2 = float(N2[6, 6])
            if chi2_2 <= chi2:
                break
            step = 0.5 * step
        if not chi2_2 <= chi2:
            break
        done = chi2 - chi2_2 <= tol
        p, A, jac, N, chi2 = p2, A2, jac2, N2, chi2_2
        if done:
            break
    H = normal(jac, weights(jac, A))[:6, :6]
    T = pr.T_template.copy()
    np.negative(A, out=T[3:, :3])
    try:
        cov = T.T @ _inv_spd(np.ascontiguousarray(H)) @ T
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)  # (as ``_refine``: not mapped by T, where inf x 0 is NaN)
    cov = 0.5 * (cov + cov.T)
    return p, A.T @ pr.R_cb, cov, jac[:, 6].reshape(n, 2)


@functools.lru_cache(maxsize=None)
def _jit_refine():
    """``_refine_kernel`` compiled by numba (optional dependency; compiled once per machine and
    cached on disk, loaded on first use), or None when numba is not installed or the environment
    sets REFREC_JIT=0 (then ``solve_pnp`` uses the numpy ``_refine_cam``: the same numbers)."""
    return compile_kernel(_refine_kernel)


def solve_pnp(camera: CameraModel, floor_points_m: np.ndarray, pixels_px: np.ndarray, *,
              floor_cov_xy: np.ndarray | None = None, method: str = "sqpnp",
              pixel_sigma_px: float = 1.0, max_rms_px: float = 60.0,
              undistorted: bool = False, refine_iterations: int = 10,
              setup: _Projection | None = None,
              start: tuple[np.ndarray, np.ndarray] | None = None) -> PoseFit | None:
    """eq. (10-12) + refinement + reprojection check; None with fewer than 4 points or no solution.

    ``pixels_px`` are raw (distorted) pixels unless ``undistorted``; ``setup``: ``pnp_setup(camera)``
    built once (else derived from ``camera`` here).

    ``start`` (p_m, R_world_from_body), e.g. the previous window's pose of a static receiver:
    the refinement runs from it first, and its result is returned when the iterations converge
    (``_refine``'s stopping rule), the camera is above the floor and the reprojection check
    passes; otherwise (and without ``start``) SQPNP / ITERATIVE gives the start as usual.  The
    weights are frozen at the start pose, so the two starts end a fraction of sigma apart (module
    docstring).
    """
    Pw = np.ascontiguousarray(np.asarray(floor_points_m, dtype=np.float64).reshape(-1, 3))
    n = len(Pw)
    if n < 4:
        return None
    uv = np.asarray(pixels_px, float) if undistorted else undistort_pixels(camera, pixels_px)
    flag = _PNP_FLAGS[method]
    pr = setup if setup is not None else _Projection.of(camera)
    T_bc = pr.T_body_from_camera if pr.T_body_from_camera is not None else camera.T_body_from_camera
    centre = np.add.reduce(Pw, axis=0) / n  # centred object points: better conditioned
    centre[2] = 0.0  # (x, y only)
    Pc = Pw - centre
    img = np.ascontiguousarray(uv.reshape(-1, 1, 2))
    uv_flat = img.reshape(-1)
    if start is not None and refine_iterations > 0:
        fit = _refine_from(pr, T_bc, np.asarray(start[0], float), np.asarray(start[1], float), Pw, uv_flat,
                           floor_cov_xy, pixel_sigma_px, refine_iterations, max_rms_px)
        if fit is not None:
            return fit
    kernel = _jit_refine()
    if kernel is not None and refine_iterations >= 0:
        fit = _solve_jit(kernel, pr, flag, Pw, Pc, centre, img, uv_flat, floor_cov_xy, pixel_sigma_px,
                         refine_iterations, max_rms_px)
        if fit is not None:
            return fit
    candidates = []
    for f in (flag, cv2.SOLVEPNP_IPPE):  # IPPE (planar, both solutions) when the first one fails
        try:
            count, rvecs, tvecs, _ = cv2.solvePnPGeneric(Pc, img, pr.K, None, flags=f)
        except cv2.error:
            continue
        for rv, tv in zip(rvecs[:count], tvecs[:count]):
            R_cw = cv2.Rodrigues(rv)[0]
            c_w = centre - tv.reshape(3) @ R_cw  # centre - R_wc t
            if not c_w[2] > 0:
                continue  # a mirror below the floor
            p = c_w - pr.c_m @ R_cw  # the body origin: c_w - R_wb t_bc = c_w - R_cw^T c
            jac = _eval_cam(pr, R_cw, p, Pw, uv_flat)
            rms0 = _rms(jac[:, 6])
            if math.isfinite(rms0):
                candidates.append((rms0, p, R_cw, jac))
        if candidates:
            break
    if not candidates:
        return None
    _, p0, A0, jac0 = candidates[0] if len(candidates) == 1 else min(candidates, key=lambda c: c[0])
    p, R, cov, r = _refine_cam(pr, A0, p0, Pw, uv_flat, jac0, floor_cov_xy, pixel_sigma_px, refine_iterations)
    rms = _rms(r.reshape(-1))
    ok = bool(math.isfinite(rms) and rms <= max_rms_px and _all_finite(cov))
    return PoseFit(p, R, cov, rms, r, ok, n)


def _solve_jit(kernel, pr, flag, Pw, Pc, centre, img, uv_flat, floor_cov_xy, pixel_sigma_px, iterations,
               max_rms_px):
    """``solve_pnp``'s usual case by the compiled refinement: one SQPNP solution, above the floor,
    finite residuals, every Cholesky factorisation fine (else None: the numpy path decides, from
    scratch, as before)."""
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(Pc, img, pr.K, None, flags=flag)
    except cv2.error:
        return None
    if count != 1:
        return None
    R_cw = cv2.Rodrigues(rvecs[0])[0]
    c_w = centre - tvecs[0].reshape(3) @ R_cw
    if not c_w[2] > 0:
        return None
    n = len(Pw)
    covF = (np.zeros((0, 2, 2)) if floor_cov_xy is None
            else np.ascontiguousarray(floor_cov_xy, dtype=np.float64).reshape(n, 2, 2))
    K = pr.K
    p, A, cov, r = np.empty(3), np.empty((3, 3)), np.empty((6, 6)), np.empty(2 * n)
    status = kernel(Pw, uv_flat, covF, float(pixel_sigma_px) ** 2, float(K[0, 0]),
                    float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), pr.R_cb, pr.c_m, R_cw, c_w - pr.c_m @ R_cw,
                    int(iterations), p, A, cov, r)
    if status != 0:
        return None
    rms = _rms(r)
    ok = bool(math.isfinite(rms) and rms <= max_rms_px)  # (cov is finite: the kernel checked it)
    return PoseFit(p, A.T @ pr.R_cb, cov, rms, r.reshape(n, 2), ok, n)


def _refine_from(pr, T_bc, p0, R0, Pw, uv_flat, floor_cov_xy, pixel_sigma_px, iterations, max_rms_px):
    """``solve_pnp``'s warm path: the refinement from (p0, R0); the fit when it converged with
    the camera above the floor and an accepted reprojection RMS, else None."""
    Jr0 = _terms(pr, p0, R0, Pw, uv_flat)
    if not math.isfinite(_rms(Jr0[:, 6])):
        return None
    status: list = []
    p, R, cov, r = _refine(pr, p0, R0, Pw, uv_flat, Jr0, floor_cov_xy, pixel_sigma_px, iterations, status)
    rms = _rms(r.reshape(-1))
    camera_z = p[2] + R[2] @ T_bc[:3, 3]
    if status[0] and camera_z > 0 and math.isfinite(rms) and rms <= max_rms_px and _all_finite(cov):
        return PoseFit(p, R, cov, rms, r, True, len(Pw))
    return None


def _all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all() without ndarray.all's Python-level wrapper."""
    return bool(np.logical_and.reduce(np.isfinite(a), axis=None))


def _rms(r_flat: np.ndarray) -> float:
    """sqrt(mean_i |r_i|^2) of the (2P,) pixel residuals (u_0, v_0, u_1, ...)."""
    return math.sqrt(float(r_flat @ r_flat) / (len(r_flat) // 2))
