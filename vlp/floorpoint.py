"""Floor point of each POI from its LED amplitudes (paper eq. 9, with the eq. 7 ranges).

The paper ranges each LED with eq. (7) and then solves eq. (9),
    min_{x, y} sum_k (sqrt((x - x_Lk)^2 + (y - y_Lk)^2) - d_i^k)^2.
With a per-POI gain g_i unknown (``vlp.ranging``), eq. (7) needs g_i, so we estimate
(x_i, y_i, log g_i) together.  We minimise the same objective written in the amplitude domain,
    r_ik = (A_ik / s_ik) (log A_ik - log g_i - log A_k(d_ik(x_i, y_i))),
which is eq. (9) with each range residual weighted by its inverse std (first order: a range
error delta d changes log A by (d log A / d d) delta d, and log A has std s / A), i.e. the
maximum-likelihood form; ranges with flat slopes (far LEDs, eq. 7's arccosh near d = 0) no
longer dominate.  ``ranges_m`` reports eq. (7) at the fitted gain, as the paper's ranging stage.

All POIs are solved at once: a coarse grid over the floor gives the start (the gain is linear in
log A, so its optimum is closed form at each grid point), then batched Levenberg-Marquardt with
an analytic Jacobian.  Covariance of (x, y): the (x, y) block of (J^T J)^-1 (residuals whitened).
Speed (issue 3): at 9 POIs x 4 LEDs numpy's per-call overhead is the cost, so each LM iteration
evaluates the stacked [J | r] once and takes J^T J, J^T r and the cost from one batched product
(``_lm``), the Lambertian law is written out without square roots (``_stacked``), and the final
J^T J is reused for the covariance; tests/test_vlp_floorpoint_fast.py compares this to a plain
per-POI LM to 1e-9.

``fit_calibration_free`` is eq. (8): equal C' for all LEDs, one spread (sigma, or the Lambertian
order m) shared by every LED and POI of the window, fitted together with every POI's floor point
and gain (an outer scan of the spread, then a joint least-squares refinement).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import least_squares

from .ranging import (LOG_2PI, LedModel, dlog_dd_over_d, dlog_dshape, dlog_dxy, log_model, log_model_xy,
                      range_from_amplitude)

_TINY = 1e-300


@dataclass(frozen=True)
class FloorFit:
    """Per-POI floor points; arrays (P, …).  ``residuals`` are whitened (units of noise std)."""

    xy_m: np.ndarray  # (P, 2)
    log_gain: np.ndarray  # (P,)
    cov_xy: np.ndarray  # (P, 2, 2)
    residuals: np.ndarray  # (P, K), NaN where an amplitude was not used
    valid: np.ndarray  # (P,) bool
    amplitude: np.ndarray  # (P, K) the amplitudes fitted
    model: LedModel  # the model the fit used (with the fitted spread if calibration-free)
    cost: np.ndarray  # (P,) sum of squared residuals
    shape_fit: float | None = None  # calibration-free spread (sigma [1/m] or m)
    shape_sigma: float | None = None

    @cached_property
    def ranges_m(self) -> np.ndarray:
        """(P, K) eq. (7) ranges at each POI's fitted gain (computed on first use); with a
        multipath correction the amplitudes are first divided by its factor at the fitted point."""
        a = self.amplitude
        if self.model.correction is not None:
            a = a * np.exp(-self.model.correction.log_factor(self.xy_m))
        return range_from_amplitude(self.model, a, np.exp(self.log_gain))

    @property
    def points_m(self) -> np.ndarray:
        """(P, 3) floor points p_poi_in_world with z = 0."""
        return np.column_stack([self.xy_m, np.zeros(len(self.xy_m))])


def amplitude_weights(amplitude: np.ndarray, amplitude_sigma: np.ndarray, min_snr: float) -> np.ndarray:
    """A / s (inverse std of log A), zero where A < min_snr s or A <= 0."""
    a = np.asarray(amplitude, float)
    s = np.maximum(np.asarray(amplitude_sigma, float), 1e-12 * np.max(np.abs(a)) + _TINY)
    w = a / s
    return np.where((a > 0) & (a >= min_snr * s), w, 0.0)


def _geometry(model: LedModel, xy: np.ndarray):
    diff = xy[:, None, :] - model.led_xy_m[None, :, :]  # (P, K, 2)
    d = np.sqrt(np.sum(diff * diff, axis=-1))
    return diff, d


def _residuals_jac(model: LedModel, y: np.ndarray, w: np.ndarray, theta: np.ndarray):
    """Whitened residuals r (P, K) and d r / d(x, y, log g) (P, K, 3) (views of ``_stacked``)."""
    M = _stacked(model, y, w, theta)
    return M[..., 3], M[..., :3]


def _lambertian_terms(model: LedModel) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(c, (m + 3) / 2, h^2) per LED of a Lambertian model without multipath term, else None:
    log A = c - (m + 3)/2 log(d^2 + h^2), c = log P + log(m + 1) - log 2 pi + (m + 1) log h."""
    if model.kind != "lambertian" or model.correction is not None:
        return None
    m, h = model.shape, model.height_m
    return np.log(model.scale) + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h), 0.5 * (m + 3.0), h * h


def _stacked(model: LedModel, y: np.ndarray, w: np.ndarray, theta: np.ndarray, lam_terms=None) -> np.ndarray:
    """M = [J | r] (P, K, 4): J = d r / d(x, y, log g), r = w (y - log g - f(x, y)).

    One array so that one batched product M^T M gives J^T J, J^T r and r^T r (``_lm``).  The
    Lambertian law without a multipath term (the bench's and the default nominal model) is
    written out: with q = |xy - xy_led|^2 + h^2, f = c - (m + 3)/2 log q and
    d f / d xy = -(m + 3) (xy - xy_led) / q, the formulas of ``vlp.ranging.log_model`` and
    ``dlog_dd_over_d`` without the square root (same values to rounding); ``lam_terms`` is
    ``_lambertian_terms(model)`` (computed here when None).
    """
    xy = theta[:, :2]
    M = np.empty(w.shape + (4,))
    np.negative(w, out=M[..., 2])
    lt = lam_terms if lam_terms is not None else _lambertian_terms(model)
    if lt is not None:
        c, half_m3, h2 = lt
        diff = xy[:, None, :] - model.led_xy_m
        q = np.square(diff).sum(axis=-1)
        q += h2
        f = c - half_m3 * np.log(q)
        np.multiply((w * (2.0 * half_m3) / q)[..., None], diff, out=M[..., :2])  # -w d f / d xy
    else:
        diff, d = _geometry(model, xy)
        f = log_model_xy(model, xy, d)
        np.multiply(-w[..., None], dlog_dxy(model, diff, d, xy), out=M[..., :2])
    np.multiply(w, (y - theta[:, 2:3]) - f, out=M[..., 3])
    return M


@dataclass(frozen=True)
class FloorGrid:
    """Start grid of ``solve_floor_points``: floor points (G, 2) and log A at unit gain (G, K)."""

    points_m: np.ndarray
    log_amplitude: np.ndarray


def make_floor_grid(model: LedModel, bounds_xy: np.ndarray, n_grid: int = 25, margin_m: float = 0.5) -> FloorGrid:
    """An n x n grid over the floor bounds (plus ``margin_m``) with the model evaluated on it."""
    lo = np.asarray(bounds_xy, float)[0] - margin_m
    hi = np.asarray(bounds_xy, float)[1] + margin_m
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n_grid), np.linspace(lo[1], hi[1], n_grid))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return FloorGrid(pts, log_model_xy(model, pts, _geometry(model, pts)[1]))


def _best_gain_cost(f: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form log gain and cost for candidate log-models f (P, G, K) or (G, K)."""
    w2 = (w * w)[:, None, :]
    e = y[:, None, :] - f
    sw = np.maximum(w2.sum(-1), _TINY)
    lg = (w2 * e).sum(-1) / sw
    return lg, (w2 * (e - lg[..., None]) ** 2).sum(-1)


def grid_start(model: LedModel, y: np.ndarray, w: np.ndarray, bounds_xy: np.ndarray,
               grid: FloorGrid | None = None, n_best: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``n_best`` best (xy, log g, cost) per POI on the floor grid, shaped (P, n_best, …);
    the gain at its closed-form optimum.  n_best = 1 drops that axis."""
    grid = grid if grid is not None else make_floor_grid(model, bounds_xy)
    lg, cost = _best_gain_cost(grid.log_amplitude[None], y, w)
    best = np.argsort(cost, axis=1)[:, :n_best]
    idx = np.arange(len(y))[:, None]
    xy, lgb, cb = grid.points_m[best], lg[idx, best], cost[idx, best]
    if n_best == 1:
        return xy[:, 0], lgb[:, 0], cb[:, 0]
    return xy, lgb, cb


def solve_floor_points(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray,
                       bounds_xy: np.ndarray, *, min_snr: float = 2.0, iterations: int = 12,
                       xy_init: np.ndarray | None = None, grid: FloorGrid | None = None,
                       n_starts: int = 3) -> FloorFit:
    """eq. (9) per POI with the model's calibrated (C'_k, spread_k) and a free gain per POI.

    ``amplitude``, ``amplitude_sigma``: (P, K) corrected amplitudes and their std.  The start is
    the best grid point (``grid``: a cached ``make_floor_grid`` for this model), or ``xy_init``
    (e.g. the previous window's solution) where that is better.
    """
    a = np.asarray(amplitude, float)
    w = amplitude_weights(a, amplitude_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    warm_ok = False
    if xy_init is not None:
        # the previous solution is kept when it already fits to within ~3 sigma per amplitude
        xy0 = np.asarray(xy_init, float).reshape(-1, 2)
        lt = _lambertian_terms(model)
        if lt is not None:  # the written-out law of ``_stacked``
            f0 = lt[0] - lt[1] * np.log(np.square(xy0[:, None, :] - model.led_xy_m).sum(axis=-1) + lt[2])
        else:
            f0 = log_model_xy(model, xy0, _geometry(model, xy0)[1])
        lg0, c0 = _best_gain_cost(f0[:, None, :], y, w)
        lg0, c0 = lg0[:, 0], c0[:, 0]
        warm_ok = bool(np.all(c0 <= 9.0 * np.maximum(np.sum(w > 0, axis=1), 1)))
    if warm_ok:
        theta, r, J, cost, JtJ = _lm(model, y, w, np.column_stack([xy0, lg0]), iterations)
        return _finish(model, a, w, theta, r, J, cost, JtJ=JtJ)
    # The grid's best points can sit in the wrong basin (steep falloff near an LED, coarse grid):
    # refine the best few (and the warm start) together and keep the lowest cost per POI.
    P = len(a)
    xy_g, lg_g, _ = grid_start(model, y, w, bounds_xy, grid, n_best=n_starts)
    starts = [np.concatenate([xy_g[:, j], lg_g[:, j, None]], axis=1) for j in range(n_starts)]
    if xy_init is not None:
        starts.append(np.column_stack([xy0, lg0]))
    S = len(starts)
    theta, r, J, cost, JtJ = _lm(model, np.tile(y, (S, 1)), np.tile(w, (S, 1)), np.concatenate(starts), iterations)
    pick = np.argmin(cost.reshape(S, P), axis=0) * P + np.arange(P)
    return _finish(model, a, w, theta[pick], r[pick], J[pick], cost[pick], JtJ=JtJ[pick])


def _lm(model: LedModel, y, w, theta, iterations):
    """Batched Levenberg-Marquardt over all POIs (rows of ``theta`` (P, 3) = x, y, log g).

    Per row: A = J^T J + (lam diag(J^T J) + 1e-12 (max diag + 1)) I, step = -A^-1 J^T r, kept
    when the cost does not rise (lam / 5) else lam x 10; a row stops once a trial changes its
    cost by <= 1e-3 + 1e-9 cost (chi-square units: far below the noise).  J^T J, J^T r and the
    cost come from one product N = M^T M of the stacked M = [J | r] (``_stacked``), kept for
    the accepted point.  Returns (theta, r, J, cost, J^T J).
    """
    lt = _lambertian_terms(model)
    M = _stacked(model, y, w, theta, lt)
    N = np.matmul(M.transpose(0, 2, 1), M)  # (P, 4, 4) [[J^T J, J^T r], [r^T J, r^T r]]
    cost = N[:, 3, 3]  # a view: N is replaced, never written, below
    lam = np.full(len(theta), 1e-3)
    done = np.zeros(len(theta), dtype=bool)
    eye = np.eye(3)
    for _ in range(iterations):
        diag = np.diagonal(N, axis1=1, axis2=2)[:, :3]
        A = N[:, :3, :3] + (lam[:, None] * diag + 1e-12 * (diag.max(axis=1, keepdims=True) + 1.0))[..., None] * eye
        trial = theta - np.linalg.solve(A, N[:, :3, 3:])[..., 0]
        M2 = _stacked(model, y, w, trial, lt)
        N2 = np.matmul(M2.transpose(0, 2, 1), M2)
        cost2 = N2[:, 3, 3]
        better = (cost2 <= cost) & ~done
        done |= np.abs(cost - cost2) <= 1e-3 + 1e-9 * cost
        theta = np.where(better[:, None], trial, theta)
        M = np.where(better[:, None, None], M2, M)
        N = np.where(better[:, None, None], N2, N)
        cost = N[:, 3, 3]
        lam = np.where(better, lam * 0.2, lam * 10.0)
        if done.all():
            break
    return theta, M[..., 3], M[..., :3], cost, N[:, :3, :3]


def _finish(model, a, w, theta, r, J, cost, shape_fit=None, shape_sigma=None, cov_xy=None, JtJ=None):
    n_used = np.sum(w > 0, axis=1)
    valid = n_used >= 3
    if cov_xy is None:
        if JtJ is None:
            JtJ = np.matmul(np.transpose(J, (0, 2, 1)), J)
        try:
            cov_xy = np.linalg.inv(JtJ)[:, :2, :2]
        except np.linalg.LinAlgError:  # some POI singular: one by one
            cov_xy = np.full((len(theta), 2, 2), np.inf)
            for i in np.flatnonzero(valid):
                try:
                    cov_xy[i] = np.linalg.inv(JtJ[i])[:2, :2]
                except np.linalg.LinAlgError:
                    valid[i] = False
    finite = np.all(np.isfinite(cov_xy.reshape(len(theta), -1)), axis=1)
    valid &= finite & np.all(np.isfinite(theta), axis=1)
    residuals = np.where(w > 0, r, np.nan)
    return FloorFit(theta[:, :2].copy(), theta[:, 2].copy(), cov_xy, residuals, valid, a,
                    model, cost, shape_fit, shape_sigma)


def fit_calibration_free(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray,
                         bounds_xy: np.ndarray, *, shape_init: float, min_snr: float = 2.0,
                         iterations: int = 12, scan: np.ndarray | None = None) -> FloorFit:
    """eq. (8) + (9): one spread for all LEDs (equal C'), per-POI floor point and gain.

    ``model`` supplies the kind, LED geometry and (ignored) parameters; its ``scale`` is set to 1.
    The spread is scanned over ``scan`` (default: a log grid around ``shape_init``), the best
    value refined jointly with all POIs by scipy ``least_squares``.
    """
    a = np.asarray(amplitude, float)
    w = amplitude_weights(a, amplitude_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    base = LedModel(model.kind, np.ones(len(model)), np.full(len(model), float(shape_init)),
                    model.height_m, model.led_xy_m)
    if scan is None:
        scan = shape_init * np.geomspace(0.25, 4.0, 13)
    best = None
    for s in scan:
        m = base.with_shape(s)
        fit = solve_floor_points(m, a, amplitude_sigma, bounds_xy, min_snr=min_snr, iterations=iterations)
        total = float(np.sum(fit.cost))
        if best is None or total < best[0]:
            best = (total, s, fit)
    _, s0, fit0 = best
    n_poi = len(a)
    x0 = np.concatenate([fit0.xy_m.ravel(), fit0.log_gain, [np.log(s0)]])
    K = len(model)

    def unpack(x):
        return x[: 2 * n_poi].reshape(n_poi, 2), x[2 * n_poi: 3 * n_poi], np.exp(x[-1])

    def fun(x):
        xy, lg, s = unpack(x)
        m = base.with_shape(s)
        _, d = _geometry(m, xy)
        return (w * (y - lg[:, None] - log_model(m, d))).ravel()

    def jac(x):
        xy, lg, s = unpack(x)
        m = base.with_shape(s)
        diff, d = _geometry(m, xy)
        g = dlog_dd_over_d(m, d)[..., None] * diff
        Jm = np.zeros((n_poi, K, 3 * n_poi + 1))
        idx = np.arange(n_poi)
        Jm[idx, :, 2 * idx] = -w * g[..., 0]
        Jm[idx, :, 2 * idx + 1] = -w * g[..., 1]
        Jm[idx, :, 2 * n_poi + idx] = -w
        Jm[..., -1] = -w * dlog_dshape(m, d) * s  # chain rule through log s
        return Jm.reshape(n_poi * K, -1)

    sol = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    xy, lg, s = unpack(sol.x)
    J = sol.jac
    try:
        cov = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((J.shape[1], J.shape[1]), np.inf)
    cov_xy = np.stack([cov[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] for i in range(n_poi)])
    m = base.with_shape(s)
    theta = np.column_stack([xy, lg])
    r = sol.fun.reshape(n_poi, K)
    return _finish(m, a, w, theta, r, None, np.sum(r * r, axis=1), float(s),
                   float(s * np.sqrt(max(cov[-1, -1], 0.0))), cov_xy)
