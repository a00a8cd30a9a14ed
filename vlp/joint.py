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
Without common mode, free shape or ``cov_log_sigma_extra`` the same fit runs on ``vlp.joint_fast``
(analytic Jacobian, scipy's trust-region rules; ~5x less CPU).

``free_shape=True`` adds one spread shared by all LEDs (the calibration-free variant, equal C').
The covariance is 6 x 6 over [dp_world, dtheta_body] (attitude error local).

With a learnt multipath correction (``vlp.multipath``) the model is log_model_xy: the direct law
plus c_k at each POI's floor point.  ``up_in_body`` (optional): the world's up direction seen in
the body frame, e.g. the normalised accelerometer of a phone at rest (specific force
R^T (0, 0, +g)); it adds the prior residual (R^T e_z - up_in_body) / up_sigma_rad (three
components, rank two: pitch and roll), which removes the tilt-shift ambiguity of the floor
plane and the mirror solution; the covariance then includes it.

Correlated noise (``common_mode_rel``, off by default): a factor (1 + n_k) common to every POI's
amplitude of LED k (the per-frame LED intensity fluctuation after the DFT, to first order) makes
the log-amplitude noise Sigma = D + sum_k s_k^2 1_k 1_k^T.  The fit is then generalised least
squares: K per-LED log offsets c_k with prior residuals c_k / s_k are projected out with the
gains (``common_mode_nuisance``; marginalising c_k is the Sherman-Morrison form of Sigma^-1 per
LED block), and ``pose_crb`` gives the bound with the same Sigma.  s_k from the window's own
sub-windows: ``common_mode_from_subwindows``.  ``cov_log_sigma_extra``: errors in the data but
not in the weights (the calibration's model error), propagated into the covariance only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from datasets.frames import euler_ypr_from_matrix, matrix_from_euler_ypr, so3_exp
from datasets.errors import ConfigError
from datasets.records import CameraModel

from .floorpoint import amplitude_weights
from .joint_fast import FAST_LOSSES, _Problem, solve_pose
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
    led_common_log: np.ndarray | None = None  # (K,) fitted per-LED common log offsets c_k (common_mode_rel)
    chi2_reduced: float | None = None  # whitened chi-square per degree of freedom (data + offset priors)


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


def _projected_residuals(model, y, w, camera, p, R, uv, penalty=10.0, inv_common_var=None):
    """Whitened residuals with the gains projected out; a ray that misses the floor costs its
    amplitudes a log error of ``penalty`` (a factor e^10), more than any real mismatch.

    ``inv_common_var`` (K,) = 1 / s_k^2: the per-LED common-mode term (``common_mode_nuisance``);
    then also returns the LED offsets c and their prior residuals c_k / s_k, else None, None."""
    pts, hits = floor_points_from_pose(camera, p, R, uv)
    d = np.linalg.norm(pts[:, None, :2] - model.led_xy_m[None], axis=-1)
    e = y - log_model_xy(model, pts[:, :2], d)
    w2 = w * w
    if inv_common_var is None:
        lg = (w2 * e).sum(-1) / np.maximum(w2.sum(-1), _TINY)
        r = w * (e - lg[:, None])
        c = prior = None
    else:
        lg, c = common_mode_nuisance(e, w2, inv_common_var)
        r = w * (e - lg[:, None] - c[None, :])
        prior = c * np.sqrt(inv_common_var)
    r = np.where(hits[:, None], r, penalty * w)
    return r, lg, pts, hits, c, prior


def common_mode_nuisance(e: np.ndarray, w2: np.ndarray, inv_common_var: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Per-POI log gains lg (P,) and per-LED common log offsets c (K,) minimising
        sum_ik w2_ik (e_ik - lg_i - c_k)^2 + sum_k c_k^2 / s_k^2,
    the generalised least squares of e with Sigma = diag(1 / w2) + sum_k s_k^2 1_k 1_k^T (the
    per-LED block D_k + s_k^2 1 1^T: marginalising c_k ~ N(0, s_k^2) is that GLS exactly, the
    Sherman-Morrison identity per LED block).  Normal equations, lg eliminated (Schur complement
    on the K x K offset block): lg_i = sum_k w2_ik (e_ik - c_k) / a_i, a_i = sum_k w2_ik;
    (diag(b) - W2^T diag(1/a) W2) c = W2e col-sums - W2^T (W2e row-sums / a), b_k = sum_i w2_ik + 1/s_k^2.
    """
    a = np.maximum(w2.sum(-1), _TINY)
    re = (w2 * e).sum(-1)
    W2a = w2 / a[:, None]
    S = np.diag(w2.sum(0) + inv_common_var) - w2.T @ W2a
    c = np.linalg.solve(S, (w2 * e).sum(0) - W2a.T @ re)
    lg = (re - w2 @ c) / a
    return lg, c


def _inv_common_var(common_mode_rel, k: int) -> np.ndarray | None:
    """1 / s_k^2 (K,) from a scalar or (K,) relative common-mode std; None if off.  s_k = 0: no
    common mode for that LED (a huge prior weight pins its offset at 0)."""
    if common_mode_rel is None:
        return None
    s = np.broadcast_to(np.asarray(common_mode_rel, float), (k,))
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise ConfigError(f"common_mode_rel must be finite and >= 0, got {s.tolist()}")
    return 1.0 / np.maximum(s * s, 1e-24)


def common_mode_from_subwindows(amp_sub: np.ndarray, amp_sigma_sub: np.ndarray, *, min_snr: float = 2.0,
                                pool: str = "noise") -> np.ndarray:
    """(K,) relative std s_k of the per-LED common amplitude factor of a whole window, estimated
    from that window's own M sub-windows (M, P, K) (amplitudes and their noise-bin sigma of M
    consecutive N/M-frame windows; a static receiver).

    Per sub-window m and LED k the common log factor f_mk is the weighted mean over POIs of
    log A_mik - mean_m log A_mik (weights (A/s)^2; POIs below ``min_snr`` in any sub-window left
    out).  Its variance over m, less the part the independent noise (s/A)^2 explains after the
    averaging over POIs, is the sub-window common-mode variance v_k; the whole window's
    amplitude is the mean of its sub-windows', so s_k^2 = v_k / M.  With M - 1 degrees of
    freedom per LED the single-LED value is noisy, so ``pool``:
    - "noise" (default): s_k proportional to LED k's median noise-bin relative sigma r_k, one
      factor for all LEDs, kappa^2 = mean_k v_k / r_k^2.  Measured at the paper pose, the common
      factor's spread over static windows follows r_k (0.7-1.1 r_k for all four LEDs while r_k
      spans 0.7-3.7 %): in LED k's bin the other LEDs' per-frame fluctuation leaks through their
      DC level, the same at every POI, and that is also what the noise bins measure;
    - "equal": one s for all LEDs (mean of the v_k; the fixtures share one driver);
    - "none": per LED.
    Nothing of the simulator is read: only the window's amplitudes.
    """
    if pool not in ("noise", "equal", "none"):
        raise ConfigError(f"pool must be 'noise', 'equal' or 'none', got {pool!r}")
    a = np.asarray(amp_sub, float)
    s = np.asarray(amp_sigma_sub, float)
    M = a.shape[0]
    if M < 2:
        raise ConfigError(f"common_mode_from_subwindows needs >= 2 sub-windows, got {M}")
    ok = np.all((a > 0) & (a >= min_snr * s), axis=0)  # (P, K)
    led_ok = ok.any(axis=0)
    rel2 = np.mean(np.where(ok[None], (s / np.where(a > 0, a, 1.0)) ** 2, 0.0), axis=0)  # (P, K)
    w = np.where(ok, 1.0 / np.where(ok, rel2, 1.0), 0.0)
    wn = w / np.maximum(w.sum(0), _TINY)
    y = np.log(np.where(ok[None], a, 1.0))
    f = np.einsum("mpk,pk->mk", y - y.mean(axis=0), wn)
    var_sub = np.where(led_ok, np.var(f, axis=0, ddof=1) - np.einsum("pk,pk->k", wn ** 2, rel2), 0.0)
    if pool == "equal" and led_ok.any():
        var_sub = np.where(led_ok, np.mean(var_sub[led_ok]), 0.0)
    elif pool == "noise" and led_ok.any():
        r2 = np.array([np.median(rel2[ok[:, k], k]) if led_ok[k] else np.nan for k in range(a.shape[2])])
        kappa2 = np.mean(var_sub[led_ok] / r2[led_ok])
        var_sub = np.where(led_ok, kappa2 * np.nan_to_num(r2), 0.0)
    return np.sqrt(np.clip(var_sub, 0.0, None) / M)


def mirror_pose(p_m: np.ndarray, R_world_from_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same position and yaw, tilt (pitch, roll) negated: the other planar-PnP minimum."""
    yaw, pitch, roll = euler_ypr_from_matrix(R_world_from_body)
    return np.asarray(p_m, float).copy(), matrix_from_euler_ypr(yaw, -pitch, -roll)


SHAPE_RANGE = 20.0  # a calibration-free joint fit keeps its shared spread within this factor of the start


def fit_joint(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray,
              camera: CameraModel, pixels_undist_px: np.ndarray,
              starts: list[tuple[np.ndarray, np.ndarray]], *, loss: str = "soft_l1",
              f_scale: float = 3.0, min_snr: float = 2.0, free_shape: bool = False,
              shape_init: float | None = None, n_starts: int = 4,
              up_in_body: np.ndarray | None = None, up_sigma_rad: float = 0.02,
              common_mode_rel: np.ndarray | float | None = None,
              cov_log_sigma_extra: np.ndarray | float | None = None,
              scale_cov_by_chi2: bool = False, fast: bool = True) -> JointFit | None:
    """Fit (p, R[, shared spread]) to the (P, K) amplitudes from the given and derived starts.

    ``starts``: [(p_m, R_world_from_body), ...], e.g. the two-stage pose; for each of the first
    one the mirror, the level pose and yaw + 90/180/270 deg copies are added up to ``n_starts``
    starts per given start.

    ``common_mode_rel`` (scalar or (K,), default None = off): relative std s_k of a factor
    (1 + n_k) common to every POI's amplitude of LED k in this window (e.g. the per-frame LED
    intensity fluctuation after the DFT; ``common_mode_from_subwindows`` estimates it from the
    data).  The log-amplitude noise is then Sigma = D + sum_k s_k^2 1_k 1_k^T (generalised least
    squares, ``common_mode_nuisance``): K offsets c_k with prior residuals c_k / s_k are
    projected out with the gains, and the covariance includes them.

    ``cov_log_sigma_extra`` (scalar or (P, K), default None): std of log A present in the data
    but left out of the weights, e.g. the calibration's model error ``LedModel.log_sigma_model``
    when ``amplitude_sigma`` is the measured noise alone; the covariance is then the sandwich of
    ``_covariance`` over those independent errors (the weights, and so the estimate, unchanged).

    ``scale_cov_by_chi2`` (default False): multiply the covariance by max(1, chi2 / dof), the
    window's own reduced chi-square of the whitened amplitude residuals (with the common-mode
    priors), dof = used amplitudes - POIs - 6 (- 1 with ``free_shape``): when the noise model
    under-states the scatter the fit sees, the covariance grows with it (the Birge ratio; e.g.
    Press et al., Numerical Recipes 3rd ed., 15.1, 15.6).  ``JointFit.chi2_reduced`` holds the
    ratio either way.

    ``fast`` (default True): without common mode, free shape or ``cov_log_sigma_extra`` and with
    one of scipy's string losses, solve with ``vlp.joint_fast`` (trust-region Gauss-Newton, analytic
    Jacobian, scipy's trust-region rules and tolerances: the same minimum, covariance and fields
    at ~1/5 of the CPU; scipy as well when it does not converge); False: scipy always.
    """
    a = np.asarray(amplitude, float)
    w = amplitude_weights(a, amplitude_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    uv = np.asarray(pixels_undist_px, float)
    if np.sum(np.sum(w > 0, axis=1) >= 2) < 3 or not starts:
        return None
    s_init = float(np.mean(model.shape) if shape_init is None else shape_init)
    icv = _inv_common_var(common_mode_rel, a.shape[1])
    n_prior = 0 if icv is None else a.shape[1]
    up = None
    if up_in_body is not None:
        up = np.asarray(up_in_body, float)
        up = up / np.linalg.norm(up)
        starts = [(p0, _align_up(R0, up)) for p0, R0 in starts]
    all_starts = []
    for p0, R0 in starts:
        all_starts += _derived_starts(p0, R0, max(1, n_starts))

    # the free shape (log) within a factor SHAPE_RANGE of its start: unbounded, a poor window's
    # fit can run it to exp() = 0 or inf, which is no model (ConfigError in LedModel.with_shape)
    log_s = np.log(s_init)
    lo = np.array([-np.inf, -np.inf, 0.02, -np.inf, -np.inf, -np.inf]
                  + ([log_s - np.log(SHAPE_RANGE)] if free_shape else []))
    hi = np.array([np.inf, np.inf, float(np.max(model.height_m)) - 0.02, np.inf, np.inf, np.inf]
                  + ([log_s + np.log(SHAPE_RANGE)] if free_shape else []))

    def make_fun(R_ref, y=y):
        def fun(x):
            p, R = x[:3], R_ref @ so3_exp(x[3:6])
            m = model.with_shape(np.exp(x[6])) if free_shape else model
            r, _, _, _, _, prior = _projected_residuals(m, y, w, camera, p, R, uv, inv_common_var=icv)
            r = r.ravel() if prior is None else np.concatenate([r.ravel(), prior])
            if up is None:
                return r
            return np.concatenate([r, (R[2] - up) / up_sigma_rad])  # R^T e_z = third row of R
        return fun

    used = w > 0
    dof = int(used.sum()) - int(np.sum(used.any(axis=1))) - 6 - (1 if free_shape else 0)

    def scipy_fit():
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
        shape_x = float(np.exp(sol.x[6])) if free_shape else None
        # Covariance: re-linearise at the solution with the local attitude error (central differences).
        x_star = np.concatenate([p, np.zeros(3), sol.x[6:]])
        extra = None
        if cov_log_sigma_extra is not None:
            extra = _data_sensitivity(make_fun, R, x_star, y, w, cov_log_sigma_extra)
        cov = _covariance(make_fun(R), x_star, a.size + n_prior + (0 if up is None else 3), extra)
        return p, R, float(sol.cost), bool(sol.success), shape_x, cov

    if fast and icv is None and not free_shape and cov_log_sigma_extra is None and loss in FAST_LOSSES:
        # Same problem, trust-region Gauss-Newton with the analytic Jacobian (vlp.joint_fast);
        # where it does not converge within scipy's budget scipy runs too and the lower cost wins.
        problem = _Problem(model, y, w, camera, uv, up, up_sigma_rad)
        fbest = None
        for p0, R0 in all_starts:
            fs = solve_pose(problem, p0, R0, z_lo=float(lo[2]), z_hi=float(hi[2]), loss=loss, f_scale=f_scale)
            if fs is not None and (fbest is None or fs.cost < fbest.cost):
                fbest = fs
        out = None
        if fbest is not None:
            out = (fbest.p_m, fbest.R_world_from_body, fbest.cost, fbest.converged, None, _cov_from_jac(fbest.jac))
        if out is None or not out[3]:
            ref = scipy_fit()
            if ref is not None and (out is None or ref[2] < out[2]):
                out = ref
    else:
        out = scipy_fit()
    if out is None:
        return None
    p, R, cost, opt_ok, shape_x, cov = out
    m = model.with_shape(shape_x) if free_shape else model
    r, lg, pts, hits, c, prior = _projected_residuals(m, y, w, camera, p, R, uv, inv_common_var=icv)
    residuals = np.where(w > 0, r, np.nan)
    chi2 = float(np.sum(r[used] ** 2) + (0.0 if prior is None else np.sum(prior ** 2)))
    chi2_red = chi2 / dof if dof > 0 else None
    if scale_cov_by_chi2 and chi2_red is not None:
        cov = cov * max(1.0, chi2_red)
    return JointFit(p, R, cov, lg, pts, residuals, cost, shape_x, bool(opt_ok and np.all(hits)),
                    len(all_starts), c, chi2_red)


def _derived_starts(p0: np.ndarray, R0: np.ndarray, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first ``n`` of: the start, its mirror, the level pose, yaw + 180, + 90, - 90 deg."""
    if n <= 1:
        return [(p0, R0)]
    yaw, pitch, roll = euler_ypr_from_matrix(R0)
    derived = [(p0, R0), mirror_pose(p0, R0), (p0, matrix_from_euler_ypr(yaw, 0.0, 0.0))]
    derived += [(p0, matrix_from_euler_ypr(yaw + q, pitch, roll)) for q in (np.pi, np.pi / 2, -np.pi / 2)]
    return derived[:n]


def _cov_from_jac(J: np.ndarray) -> np.ndarray:
    """``_covariance``'s (J^T J)^-1 pose block from an analytic Jacobian (n_res, 6)."""
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)
    return 0.5 * (cov + cov.T)


def _data_sensitivity(make_fun, R, x_star: np.ndarray, y: np.ndarray, w: np.ndarray, log_sigma_extra):
    """(T (n_res, n_used), var (n_used,)) for ``_covariance``'s sandwich: the residuals are
    linear in y = log A (the gains and offsets are linear solves), so each column is an exact
    unit difference; only amplitudes with a weight enter."""
    var = np.broadcast_to(np.asarray(log_sigma_extra, float) ** 2, y.shape)
    used = np.flatnonzero((w > 0).ravel())
    r0 = make_fun(R)(x_star)
    T = np.empty((len(r0), len(used)))
    for col, j in enumerate(used):
        yj = y.copy().ravel()
        yj[j] += 1.0
        T[:, col] = make_fun(R, yj.reshape(y.shape))(x_star) - r0
    return T, var.ravel()[used]


def _align_up(R0: np.ndarray, up_in_body: np.ndarray) -> np.ndarray:
    """R0 @ Q with the smallest body rotation Q such that (R0 Q)^T e_z = up_in_body (Rodrigues)."""
    a = np.asarray(R0, float)[2]
    v = np.cross(up_in_body, a)
    s, c = np.linalg.norm(v), float(np.dot(up_in_body, a))
    if s < 1e-12:
        return np.asarray(R0, float).copy() if c > 0 else np.asarray(R0, float) @ np.diag([1.0, -1.0, -1.0])
    return np.asarray(R0, float) @ so3_exp(v / s * np.arctan2(s, c))


def _covariance(fun, x_star: np.ndarray, n_res: int, extra=None) -> np.ndarray:
    """(J^T J)^-1 of whitened residuals, pose block (6 x 6); J by central differences.

    ``extra`` (T, var): noise the weights leave out, var (n,) independent variances of the data
    entries and T (n_res, n) = d r / d data (the residuals are linear in the log amplitudes):
    the sandwich (J^T J)^-1 [J^T J + J^T T diag(var) T^T J] (J^T J)^-1 (first order: the
    Gauss-Newton step is -(J^T J)^-1 J^T r)."""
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
    if extra is not None:
        T, var = extra
        B = cov_full @ (J.T @ T)  # (n_par, n)
        cov_full = cov_full + (B * var[None, :]) @ B.T
    return 0.5 * (cov_full[:6, :6] + cov_full[:6, :6].T)


def pose_crb(model: LedModel, amplitude_true: np.ndarray, amplitude_sigma: np.ndarray,
             camera: CameraModel, pixels_undist_px: np.ndarray, p_m: np.ndarray,
             R_world_from_body: np.ndarray, *, up_sigma_rad: float | None = None,
             common_mode_rel: np.ndarray | float | None = None) -> np.ndarray:
    """Cramer-Rao bound (6 x 6 over [dp_world, dtheta_body]) of the pose from (P, K) amplitudes
    with independent Gaussian noise ``amplitude_sigma``, every POI gain a free nuisance parameter
    (first order in log A: Fisher information J^T J of the whitened, gain-projected residuals).

    ``up_sigma_rad``: add the information of ``fit_joint``'s gravity prior with that std: its
    residual (R Exp(dtheta))^T e_z - up = Exp(-dtheta) g - up ~ g + [g]_x dtheta - up with
    g = R^T e_z (Sola 2017 eq. 77, first order), i.e. [g]_x^T [g]_x / sigma^2 on the attitude
    block (rank two: pitch and roll, nothing about yaw).

    ``common_mode_rel`` (scalar or (K,)): the noise of log A is correlated, Sigma = D +
    sum_k s_k^2 1_k 1_k^T (``fit_joint``); the bound is then (J^T Sigma^-1 J)^-1 with the gains
    marginalised, computed as the Fisher information of the GLS-whitened residuals with the
    per-LED offsets projected out (``common_mode_nuisance``)."""
    a = np.asarray(amplitude_true, float)
    w = a / np.asarray(amplitude_sigma, float)
    y = np.log(a)
    uv = np.asarray(pixels_undist_px, float)
    R0 = np.asarray(R_world_from_body, float)
    p0 = np.asarray(p_m, float)
    icv = _inv_common_var(common_mode_rel, a.shape[1])
    n_res = a.size + (0 if icv is None else a.shape[1])

    def fun(x):
        r, _, _, _, _, prior = _projected_residuals(model, y, w, camera, p0 + x[:3], R0 @ so3_exp(x[3:6]), uv,
                                                    inv_common_var=icv)
        return r.ravel() if prior is None else np.concatenate([r.ravel(), prior])

    if up_sigma_rad is None:
        return _covariance(fun, np.zeros(6), n_res)
    g = R0[2]
    G = np.array([[0.0, -g[2], g[1]], [g[2], 0.0, -g[0]], [-g[1], g[0], 0.0]]) / float(up_sigma_rad)

    def fun_up(x):
        return np.concatenate([fun(x), G @ x[3:6]])

    return _covariance(fun_up, np.zeros(6), n_res + 3)
