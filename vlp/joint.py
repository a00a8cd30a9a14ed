"""Beyond the paper: the pose fitted directly to every POI x LED amplitude.

The two-stage method (eq. 7-12) first fixes each POI's floor point from 3-4 amplitudes and then
fits a pose to the noisy points.  Here the unknowns are the body pose (p, R_world_from_body) and
one gain per POI; POI i's floor point is its pixel ray through the pose intersected with z = 0
(``floor_points_from_pose``), and the residuals are those of ``vlp.floorpoint``,
    r_ik = (A_ik / s_ik) (log A_ik - log g_i - log A_k(d_ik(pose))),
with the per-LED attenuation from the calibration (sech eq. 5 or the generalised Lambertian law,
``vlp.ranging``).  The per-POI log gains enter linearly and are projected out in closed form
(variable projection, Golub & Pereyra 1973: the Jacobian of the projected residual gives the
pose covariance with the gains marginalised).  scipy ``least_squares`` with a robust loss
(``soft_l1`` by default) runs from several starts: the two-stage pose, its mirror (tilt negated:
the floor-plane PnP ambiguity), a level pose and yaw-rotated copies; the lowest cost wins.

``free_shape=True`` adds one spread shared by all LEDs (the calibration-free variant, equal C').
The covariance is 6 x 6 over [dp_world, dtheta_body] (attitude error local).

With a learnt multipath correction (``vlp.multipath``) the model is log_model_xy: the direct law
plus c_k at each POI's floor point.  ``up_in_body`` (optional): the world's up direction seen in
the body frame, e.g. the normalised accelerometer of a phone at rest (specific force
R^T (0, 0, +g)); it adds the prior residual (R^T e_z - up_in_body) / up_sigma_rad (three
components, rank two: pitch and roll), which removes the tilt-shift ambiguity of the floor
plane and the mirror solution; the covariance then includes it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from datasets.frames import euler_ypr_from_matrix, matrix_from_euler_ypr, so3_exp
from datasets.records import CameraModel

from .floorpoint import amplitude_weights
from .pose import camera_from_body_pose
from .ranging import LedModel, log_model_xy

_TINY = 1e-300


@dataclass(frozen=True)
class JointFit:
    p_m: np.ndarray
    R_world_from_body: np.ndarray
    cov: np.ndarray  # (6, 6) [dp_world, dtheta_body]
    log_gain: np.ndarray  # (P,)
    floor_points_m: np.ndarray  # (P, 3) rays through the pose on z = 0
    residuals: np.ndarray  # (P, K) whitened, NaN where unused
    cost: float  # 0.5 sum rho(r^2) at the solution
    shape_fit: float | None
    success: bool
    starts_tried: int


def floor_points_from_pose(camera: CameraModel, p_m: np.ndarray, R_world_from_body: np.ndarray,
                           pixels_undist_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each undistorted pixel's ray through the camera, intersected with the floor z = 0.

    Returns ((P, 3) points, (P,) bool: the ray actually hits the floor in front of the camera).
    """
    c_w, R_wc = camera_from_body_pose(np.asarray(p_m, float), np.asarray(R_world_from_body, float),
                                      camera.T_body_from_camera)
    fx, fy, cx, cy = camera.intrinsics
    uv = np.asarray(pixels_undist_px, float)
    rays_c = np.column_stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))])
    rays_w = rays_c @ R_wc.T
    dz = rays_w[:, 2]
    hits = (dz < -1e-9) & (c_w[2] > 0)
    s = np.where(hits, -c_w[2] / np.where(hits, dz, -1.0), 0.0)
    return c_w[None, :] + s[:, None] * rays_w, hits


def _projected_residuals(model, y, w, camera, p, R, uv, penalty=10.0):
    """Whitened residuals with the gains projected out; a ray that misses the floor costs its
    amplitudes a log error of ``penalty`` (a factor e^10), more than any real mismatch."""
    pts, hits = floor_points_from_pose(camera, p, R, uv)
    d = np.linalg.norm(pts[:, None, :2] - model.led_xy_m[None], axis=-1)
    e = y - log_model_xy(model, pts[:, :2], d)
    w2 = w * w
    lg = (w2 * e).sum(-1) / np.maximum(w2.sum(-1), _TINY)
    r = w * (e - lg[:, None])
    r = np.where(hits[:, None], r, penalty * w)
    return r, lg, pts, hits


def mirror_pose(p_m: np.ndarray, R_world_from_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same position and yaw, tilt (pitch, roll) negated: the other planar-PnP minimum."""
    yaw, pitch, roll = euler_ypr_from_matrix(R_world_from_body)
    return np.asarray(p_m, float).copy(), matrix_from_euler_ypr(yaw, -pitch, -roll)


def fit_joint(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray,
              camera: CameraModel, pixels_undist_px: np.ndarray,
              starts: list[tuple[np.ndarray, np.ndarray]], *, loss: str = "soft_l1",
              f_scale: float = 3.0, min_snr: float = 2.0, free_shape: bool = False,
              shape_init: float | None = None, n_starts: int = 4,
              up_in_body: np.ndarray | None = None, up_sigma_rad: float = 0.02) -> JointFit | None:
    """Fit (p, R[, shared spread]) to the (P, K) amplitudes from the given and derived starts.

    ``starts``: [(p_m, R_world_from_body), ...], e.g. the two-stage pose; for each of the first
    one the mirror, the level pose and yaw + 90/180/270 deg copies are added up to ``n_starts``
    starts per given start.
    """
    a = np.asarray(amplitude, float)
    w = amplitude_weights(a, amplitude_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    uv = np.asarray(pixels_undist_px, float)
    if np.sum(np.sum(w > 0, axis=1) >= 2) < 3 or not starts:
        return None
    s_init = float(np.mean(model.shape) if shape_init is None else shape_init)
    up = None
    if up_in_body is not None:
        up = np.asarray(up_in_body, float)
        up = up / np.linalg.norm(up)
        starts = [(p0, _align_up(R0, up)) for p0, R0 in starts]
    all_starts = []
    for p0, R0 in starts:
        yaw, pitch, roll = euler_ypr_from_matrix(R0)
        derived = [(p0, R0), mirror_pose(p0, R0), (p0, matrix_from_euler_ypr(yaw, 0.0, 0.0))]
        derived += [(p0, matrix_from_euler_ypr(yaw + q, pitch, roll)) for q in (np.pi, np.pi / 2, -np.pi / 2)]
        all_starts += derived[:max(1, n_starts)]

    lo = np.array([-np.inf, -np.inf, 0.02, -np.inf, -np.inf, -np.inf] + ([-np.inf] if free_shape else []))
    hi = np.array([np.inf, np.inf, float(np.max(model.height_m)) - 0.02, np.inf, np.inf, np.inf]
                  + ([np.inf] if free_shape else []))

    def make_fun(R_ref):
        def fun(x):
            p, R = x[:3], R_ref @ so3_exp(x[3:6])
            m = model.with_shape(np.exp(x[6])) if free_shape else model
            r = _projected_residuals(m, y, w, camera, p, R, uv)[0].ravel()
            if up is None:
                return r
            return np.concatenate([r, (R[2] - up) / up_sigma_rad])  # R^T e_z = third row of R
        return fun

    best = None
    for p0, R0 in all_starts:
        x0 = np.concatenate([p0, np.zeros(3), [np.log(s_init)] if free_shape else []])
        x0 = np.clip(x0, lo + 1e-6, hi - 1e-6)
        fun = make_fun(R0)
        try:
            sol = least_squares(fun, x0, loss=loss, f_scale=f_scale, x_scale="jac", bounds=(lo, hi),
                                xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=100)
        except ValueError:
            continue
        if best is None or sol.cost < best[0].cost:
            best = (sol, R0)
    if best is None:
        return None
    sol, R0 = best
    p, R = sol.x[:3], R0 @ so3_exp(sol.x[3:6])
    m = model.with_shape(np.exp(sol.x[6])) if free_shape else model
    # Covariance: re-linearise at the solution with the local attitude error (central differences).
    cov = _covariance(make_fun(R), np.concatenate([p, np.zeros(3), sol.x[6:]]), a.size + (0 if up is None else 3))
    r, lg, pts, hits = _projected_residuals(m, y, w, camera, p, R, uv)
    residuals = np.where(w > 0, r, np.nan)
    return JointFit(p, R, cov, lg, pts, residuals, float(sol.cost),
                    float(np.exp(sol.x[6])) if free_shape else None,
                    bool(sol.success and np.all(hits)), len(all_starts))


def _align_up(R0: np.ndarray, up_in_body: np.ndarray) -> np.ndarray:
    """R0 @ Q with the smallest body rotation Q such that (R0 Q)^T e_z = up_in_body (Rodrigues)."""
    a = np.asarray(R0, float)[2]
    v = np.cross(up_in_body, a)
    s, c = np.linalg.norm(v), float(np.dot(up_in_body, a))
    if s < 1e-12:
        return np.asarray(R0, float).copy() if c > 0 else np.asarray(R0, float) @ np.diag([1.0, -1.0, -1.0])
    return np.asarray(R0, float) @ so3_exp(v / s * np.arctan2(s, c))


def _covariance(fun, x_star: np.ndarray, n_res: int) -> np.ndarray:
    """(J^T J)^-1 of whitened residuals, pose block (6 x 6); J by central differences."""
    J = np.empty((n_res, len(x_star)))
    for j in range(len(x_star)):
        h = 1e-6 * max(1.0, abs(x_star[j]))
        xp, xm = x_star.copy(), x_star.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (fun(xp) - fun(xm)) / (2.0 * h)
    try:
        cov_full = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)
    return 0.5 * (cov_full[:6, :6] + cov_full[:6, :6].T)


def pose_crb(model: LedModel, amplitude_true: np.ndarray, amplitude_sigma: np.ndarray,
             camera: CameraModel, pixels_undist_px: np.ndarray, p_m: np.ndarray,
             R_world_from_body: np.ndarray, *, up_sigma_rad: float | None = None) -> np.ndarray:
    """Cramer-Rao bound (6 x 6 over [dp_world, dtheta_body]) of the pose from (P, K) amplitudes
    with independent Gaussian noise ``amplitude_sigma``, every POI gain a free nuisance parameter
    (first order in log A: Fisher information J^T J of the whitened, gain-projected residuals).

    ``up_sigma_rad``: add the information of ``fit_joint``'s gravity prior with that std: its
    residual (R Exp(dtheta))^T e_z - up = Exp(-dtheta) g - up ~ g + [g]_x dtheta - up with
    g = R^T e_z (Sola 2017 eq. 77, first order), i.e. [g]_x^T [g]_x / sigma^2 on the attitude
    block (rank two: pitch and roll, nothing about yaw)."""
    a = np.asarray(amplitude_true, float)
    w = a / np.asarray(amplitude_sigma, float)
    y = np.log(a)
    uv = np.asarray(pixels_undist_px, float)
    R0 = np.asarray(R_world_from_body, float)
    p0 = np.asarray(p_m, float)

    def fun(x):
        return _projected_residuals(model, y, w, camera, p0 + x[:3], R0 @ so3_exp(x[3:6]), uv)[0].ravel()

    if up_sigma_rad is None:
        return _covariance(fun, np.zeros(6), a.size)
    g = R0[2]
    G = np.array([[0.0, -g[2], g[1]], [g[2], 0.0, -g[0]], [-g[1], g[0], 0.0]]) / float(up_sigma_rad)

    def fun_up(x):
        return np.concatenate([fun(x), G @ x[3:6]])

    return _covariance(fun_up, np.zeros(6), a.size + 3)
