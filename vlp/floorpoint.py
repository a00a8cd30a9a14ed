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
per-POI LM to 1e-9.  Since session 4 (the replay's 15 POIs x 3 grid starts): the grid costs are
three small products on centred log-amplitudes (``_grid_gain_cost``, not (P, G, K) arrays), the
best starts come from repeated argmin, rows that have stopped leave the LM's working set, and the
stacked 3 x 3 solves / inverses call numpy's LAPACK gufuncs without the wrapper (``_solve3``,
``_inv3``); tests/test_vlp_fast_paths.py compares each to the formulas it replaces.  Session 8
(the streaming warm start, one LM step per window on a static receiver): the warm-start test
and the LM's first [J | r] share one geometry evaluation, the damping stays a scalar until a
row's trial is rejected, an all-improved step is taken whole, and sums / all-tests call the
ufunc reductions without ndarray's Python wrappers (the same values; tests/test_vlp_latency_*).

Session 9 (latency): with the optional ``numba`` installed, the warm path of the written-out
Lambertian law runs as one compiled loop kernel (``_warm_kernel``, ``_jit_warm``: the weights,
the warm-start test, the LM row by row and the covariance; the same operations, summed in
another order); anything else (a rejected warm start, non-finite values, a singular system, other
models) takes the numpy path as before; REFREC_JIT=0 turns it off (tests/test_vlp_latency_jit.py).

``fit_calibration_free`` is eq. (8): equal C' for all LEDs, one spread (sigma, or the Lambertian
order m) shared by every LED and POI of the window, fitted together with every POI's floor point
and gain (an outer scan of the spread, then a joint least-squares refinement).
"""
from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import leastsq

from .ranging import (LedModel, dlog_dd_over_d, dlog_dshape, dlog_dxy, log_model, log_model_xy,
                      range_from_amplitude)
from .floorpoint_kernel import _warm_kernel
from .jit import compile_kernel

_TINY = 1e-300
try:  # the stacked LAPACK solvers behind numpy.linalg.solve / inv (no Python-level wrapper)
    from numpy.linalg import _umath_linalg

    _GUFUNC_SOLVE, _GUFUNC_INV = _umath_linalg.solve, _umath_linalg.inv
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _GUFUNC_SOLVE = _GUFUNC_INV = None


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
        """(P, 3) floor points p_poi_in_world with z = 0 (a new array per access)."""
        out = np.zeros((len(self.xy_m), 3))
        out[:, :2] = self.xy_m
        return out


def amplitude_weights(amplitude: np.ndarray, amplitude_sigma: np.ndarray, min_snr: float) -> np.ndarray:
    """A / s (inverse std of log A), zero where A < min_snr s or A <= 0."""
    a = np.asarray(amplitude, float)
    s = np.maximum(np.asarray(amplitude_sigma, float), 1e-12 * np.abs(a).max() + _TINY)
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
    log A = c - (m + 3)/2 log(d^2 + h^2), c = log P + log(m + 1) - log 2 pi + (m + 1) log h.
    Computed once per model (``LedModel.lambertian_terms``, cached)."""
    return model.lambertian_terms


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
    lt = lam_terms if lam_terms is not None else _lambertian_terms(model)
    if lt is not None:
        c, half_m3, h2 = lt
        diff = xy[:, None, :] - model.led_xy_m
        q = np.add.reduce(np.square(diff), axis=-1)
        q += h2
        return _stacked_lambertian(y, w, theta[:, 2:3], diff, q, c - half_m3 * np.log(q), half_m3)
    M = np.empty(w.shape + (4,))
    np.negative(w, out=M[..., 2])
    diff, d = _geometry(model, xy)
    f = log_model_xy(model, xy, d)
    np.multiply(-w[..., None], dlog_dxy(model, diff, d, xy), out=M[..., :2])
    np.multiply(w, (y - theta[:, 2:3]) - f, out=M[..., 3])
    return M


def _stacked_lambertian(y, w, log_gain_col, diff, q, f, half_m3) -> np.ndarray:
    """``_stacked`` of the written-out Lambertian law from its geometry: ``diff`` = xy - xy_led
    (P, K, 2), q = |diff|^2 + h^2, f = log A at unit gain (P, K), ``log_gain_col`` (P, 1)."""
    M = np.empty(w.shape + (4,))
    np.negative(w, out=M[..., 2])
    np.multiply((w * (2.0 * half_m3) / q)[..., None], diff, out=M[..., :2])  # -w d f / d xy
    np.multiply(w, (y - log_gain_col) - f, out=M[..., 3])
    return M


@dataclass(frozen=True)
class FloorGrid:
    """Start grid of ``solve_floor_points``: floor points (G, 2) and log A at unit gain (G, K)."""

    points_m: np.ndarray
    log_amplitude: np.ndarray

    @cached_property
    def centred(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(f'^T (K, G), (f'^2)^T (K, G), mean over LEDs (G,), f' (G, K)) with f' = log A minus
        its mean over the LEDs at each grid point: the terms of ``_grid_gain_cost`` (cached)."""
        f = np.asarray(self.log_amplitude, float)
        fbar = f.mean(axis=1)
        fc = f - fbar[:, None]
        return np.ascontiguousarray(fc.T), np.ascontiguousarray((fc * fc).T), fbar, fc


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


def _grid_gain_cost(grid: FloorGrid, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_best_gain_cost`` on the whole grid (P, G) by products instead of (P, G, K) arrays.

    A log gain absorbs a constant per POI and per grid point, so with y' = y - ybar (ybar the
    w^2-weighted mean of the POI's used log-amplitudes) and f' = f - mean_k f (small numbers:
    log-amplitude differences between LEDs), lg' = sum_k w^2 (y' - f') / sum_k w^2 and
    cost = sum w^2 y'^2 - 2 (w^2 y') f'^T + w^2 (f'^2)^T - sum w^2 lg'^2 (the same values to
    rounding; tests/test_vlp_fast_paths.py), lg = lg' + ybar - mean f.
    """
    fcT, fc2T, fbar, _ = grid.centred
    w2 = w * w
    sw = np.maximum(np.add.reduce(w2, axis=1), _TINY)[:, None]
    ybar = np.add.reduce(w2 * y, axis=1) / sw[:, 0]  # unused amplitudes (w = 0) do not shift it
    yc = y - ybar[:, None]
    w2y = w2 * yc
    lgc = (np.add.reduce(w2y, axis=1)[:, None] - w2 @ fcT) / sw
    cost = w2 @ fc2T
    cost -= 2.0 * (w2y @ fcT)
    cost += np.add.reduce(w2y * yc, axis=1)[:, None]
    cost -= sw * lgc * lgc
    np.maximum(cost, 0.0, out=cost)
    return lgc + (ybar[:, None] - fbar), cost


def grid_start(model: LedModel, y: np.ndarray, w: np.ndarray, bounds_xy: np.ndarray,
               grid: FloorGrid | None = None, n_best: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``n_best`` best (xy, log g, cost) per POI on the floor grid, shaped (P, n_best, …);
    the gain at its closed-form optimum.  n_best = 1 drops that axis."""
    grid = grid if grid is not None else make_floor_grid(model, bounds_xy)
    lg, cost = _grid_gain_cost(grid, y, w)
    idx = np.arange(len(y))[:, None]
    if n_best <= 4:  # the n_best smallest in order, by repeated argmin (a few (P, G) passes)
        best = np.empty((len(y), n_best), dtype=np.intp)
        c = cost.copy()
        for j in range(n_best):
            best[:, j] = k = c.argmin(axis=1)
            c[idx[:, 0], k] = np.inf
    else:
        best = np.argsort(cost, axis=1)[:, :n_best]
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
    if xy_init is not None:
        kernel = _jit_warm()
        if kernel is not None:
            fit = _solve_warm_jit(kernel, model, a, amplitude_sigma, min_snr, xy_init, iterations)
            if fit is not None:
                return fit
    w = amplitude_weights(a, amplitude_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    n_used = np.add.reduce(w > 0, axis=1)
    warm_ok = False
    if xy_init is not None:
        # the previous solution is kept when it already fits to within ~3 sigma per amplitude
        xy0 = np.asarray(xy_init, float).reshape(-1, 2)
        lt = _lambertian_terms(model)
        if lt is not None:  # the written-out law of ``_stacked``
            diff0 = xy0[:, None, :] - model.led_xy_m
            q0 = np.add.reduce(np.square(diff0), axis=-1)
            q0 += lt[2]
            f0 = lt[0] - lt[1] * np.log(q0)
        else:
            f0 = log_model_xy(model, xy0, _geometry(model, xy0)[1])
        # ``_best_gain_cost`` at one candidate per POI, on (P, K) arrays (the same sums)
        w2 = w * w
        sw = np.maximum(np.add.reduce(w2, axis=1), _TINY)
        lg0 = np.add.reduce(w2 * (y - f0), axis=1) / sw
        M0 = N0 = None
        if lt is not None:
            # the LM's first [J | r] from the same geometry (= ``_stacked`` at (xy0, lg0), bit for
            # bit), its r^T r the cost at the closed-form gain (the sum below to rounding)
            M0 = _stacked_lambertian(y, w, lg0[:, None], diff0, q0, f0, lt[1])
            N0 = np.matmul(M0.transpose(0, 2, 1), M0)
            c0 = N0[:, 3, 3]
        else:
            e = y - f0
            e -= lg0[:, None]
            c0 = np.add.reduce(w2 * (e * e), axis=1)
        warm_ok = bool(np.logical_and.reduce(c0 <= 9.0 * np.maximum(n_used, 1)))
    if warm_ok:
        theta0 = np.empty((len(xy0), 3))
        theta0[:, :2], theta0[:, 2] = xy0, lg0
        theta, r, J, cost, JtJ = _lm(model, y, w, theta0, iterations, M=M0, N=N0)
        return _finish(model, a, w, theta, r, J, cost, JtJ=JtJ, n_used=n_used)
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
    return _finish(model, a, w, theta[pick], r[pick], J[pick], cost[pick], JtJ=JtJ[pick], n_used=n_used)


def _vector(v, K: int) -> np.ndarray:
    """``v`` as a writable C-contiguous float64 (K,) array (one compiled signature)."""
    v = np.asarray(v, dtype=np.float64)
    return v if v.shape == (K,) and v.flags.c_contiguous and v.flags.writeable else np.broadcast_to(v, (K,)).copy()


@functools.lru_cache(maxsize=None)
def _jit_warm():
    """``_warm_kernel`` compiled by numba (optional, cached on disk like ``vlp.pose._jit_refine``),
    or None without numba or with REFREC_JIT=0 (the numpy path: the same numbers)."""
    return compile_kernel(_warm_kernel)


def _solve_warm_jit(kernel, model, a, amplitude_sigma, min_snr, xy_init, iterations) -> FloorFit | None:
    """The warm path by ``_warm_kernel`` when the model is the written-out Lambertian law and the
    kernel accepts the case (else None: the numpy path decides from scratch)."""
    lt = _lambertian_terms(model)
    if lt is None or a.ndim != 2:
        return None
    P, K = a.shape
    if P == 0 or K == 0:
        return None
    xy0 = np.ascontiguousarray(xy_init, dtype=np.float64)
    sig = np.ascontiguousarray(amplitude_sigma, dtype=np.float64)
    if xy0.shape != (P, 2) or sig.shape != (P, K):
        return None
    theta, cov, res, cost = np.empty((P, 3)), np.empty((P, 2, 2)), np.empty((P, K)), np.empty(P)
    valid = np.empty(P, dtype=np.bool_)
    c, half_m3, h2 = (_vector(v, K) for v in lt)
    status = kernel(np.ascontiguousarray(a), sig, float(min_snr), xy0, np.ascontiguousarray(model.led_xy_m, np.float64),
                    c, half_m3, h2, int(iterations), theta, cov, res, cost, valid)
    if status != 0:
        return None
    return FloorFit(theta[:, :2].copy(), theta[:, 2].copy(), cov, res, valid, a, model, cost)


def _lm(model: LedModel, y, w, theta, iterations, M=None, N=None):
    """Batched Levenberg-Marquardt over all POIs (rows of ``theta`` (P, 3) = x, y, log g).

    Per row: A = J^T J + (lam diag(J^T J) + 1e-12 (max diag + 1)) I, step = -A^-1 J^T r, kept
    when the cost does not rise (lam / 5) else lam x 10; a row stops once a trial changes its
    cost by <= 1e-3 + 1e-9 cost (chi-square units: far below the noise).  J^T J, J^T r and the
    cost come from one product N = M^T M of the stacked M = [J | r] (``_stacked``), kept for
    the accepted point.  Returns (theta, r, J, cost, J^T J).

    A stopped row never changes again, so it leaves the working set (rows still iterating are
    gathered, the stopped ones written to the output as they stop): the same iterates per row
    as iterating all rows to the last one's stop (tests/test_vlp_fast_paths.py).

    ``M``, ``N``: ``_stacked`` at ``theta`` and its product, when the caller has them already.
    Session 8 (latency): lam stays the scalar 1e-3 through the first iteration (the warm
    start's usual only one), and the trials are taken whole when every row improved (the same
    values as the per-row updates).
    """
    lt = _lambertian_terms(model)
    n = len(theta)
    theta = np.array(theta, dtype=float)
    if M is None or N is None:
        M = _stacked(model, y, w, theta, lt)
        N = np.matmul(M.transpose(0, 2, 1), M)  # (P, 4, 4) [[J^T J, J^T r], [r^T J, r^T r]]
    out = None  # (theta, M, N) of every row once some have stopped; ``rows``: the working rows
    rows = None
    lam = None  # 1e-3 in every row until the first update
    for _ in range(iterations):
        Nf = N.reshape(-1, 16)
        diag = Nf[:, 0:11:5]  # J^T J diagonal (a view)
        reg = 1e-3 * diag if lam is None else lam[:, None] * diag
        reg += 1e-12 * (np.maximum.reduce(diag, axis=1)[:, None] + 1.0)
        A = N[:, :3, :3].copy()
        A.reshape(-1, 9)[:, 0:9:4] += reg
        trial = theta - _solve3(A, N[:, :3, 3:])[..., 0]
        M2 = _stacked(model, y, w, trial, lt)
        N2 = np.matmul(M2.transpose(0, 2, 1), M2)
        cost, cost2 = Nf[:, 15], N2[:, 3, 3]
        better = cost2 <= cost
        stop = np.abs(cost - cost2) <= 1e-3 + 1e-9 * cost
        if np.logical_and.reduce(better):
            theta, M, N = trial, M2, N2
        else:
            np.copyto(theta, trial, where=better[:, None])
            np.copyto(M, M2, where=better[:, None, None])
            np.copyto(N, N2, where=better[:, None, None])
        if np.logical_and.reduce(stop):
            break
        lam = (1e-3 if lam is None else lam) * np.where(better, 0.2, 10.0)
        if stop.any():  # write the stopped rows out, keep iterating the others
            if out is None:
                out, rows = (theta.copy(), M.copy(), N.copy()), np.arange(n)
            else:
                out[0][rows], out[1][rows], out[2][rows] = theta, M, N
            keep = ~stop
            rows, theta, M, N, lam, y, w = rows[keep], theta[keep], M[keep], N[keep], lam[keep], y[keep], w[keep]
    if out is not None:
        out[0][rows], out[1][rows], out[2][rows] = theta, M, N
        theta, M, N = out
    return theta, M[..., 3], M[..., :3], N[:, 3, 3], N[:, :3, :3]


def _solve3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """numpy.linalg.solve on stacks of small systems (n, 3, 3), (n, 3, 1): the same LAPACK
    gufunc without the wrapper's per-call checks (a third of its cost at 9 POIs).  A singular
    system gives NaN (a rejected LM trial) instead of raising."""
    if _GUFUNC_SOLVE is None:
        return np.linalg.solve(A, b)
    with np.errstate(all="ignore"):
        return _GUFUNC_SOLVE(A, b, signature="dd->d")


def _inv3(A: np.ndarray) -> np.ndarray:
    """numpy.linalg.inv on a stack (n, 3, 3) as ``_solve3``; NaN for a singular matrix."""
    if _GUFUNC_INV is None:
        try:
            return np.linalg.inv(A)
        except np.linalg.LinAlgError:
            out = np.full(A.shape, np.nan)  # a singular POI keeps NaN (marked invalid by the caller)
            for i in range(len(A)):
                with contextlib.suppress(np.linalg.LinAlgError):
                    out[i] = np.linalg.inv(A[i])
            return out
    with np.errstate(all="ignore"):
        return _GUFUNC_INV(A, signature="d->d")


def _finish(model, a, w, theta, r, J, cost, shape_fit=None, shape_sigma=None, cov_xy=None, JtJ=None,
            n_used=None):
    """The ``FloorFit``; ``n_used``: the used amplitudes per POI when the caller has counted them."""
    used = w > 0
    valid = (np.add.reduce(used, axis=1) if n_used is None else n_used) >= 3
    if cov_xy is None:
        if JtJ is None:
            JtJ = np.matmul(np.transpose(J, (0, 2, 1)), J)
        cov_xy = _inv3(JtJ)[:, :2, :2]  # NaN where singular: not valid, reported as inf
    # every entry finite (the usual case): nothing to mark; else per POI
    if not (np.logical_and.reduce(np.isfinite(cov_xy), axis=None)
            and np.logical_and.reduce(np.isfinite(theta), axis=None)):
        finite = np.isfinite(cov_xy.reshape(len(theta), -1)).all(axis=1)
        if not finite.all():
            cov_xy = np.where(np.isnan(cov_xy), np.inf, cov_xy)
        valid &= finite & np.isfinite(theta).all(axis=1)
    residuals = np.where(used, r, np.nan)
    return FloorFit(theta[:, :2].copy(), theta[:, 2].copy(), cov_xy, residuals, valid, a,
                    model, cost, shape_fit, shape_sigma)


CF_LOG_SHAPE_SPAN = 30.0  # fit_calibration_free keeps log(spread) within this of log(shape_init) (e^30 ~ 1e13)


def fit_calibration_free(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray,
                         bounds_xy: np.ndarray, *, shape_init: float, min_snr: float = 2.0,
                         iterations: int = 12, scan: np.ndarray | None = None) -> FloorFit:
    """eq. (8) + (9): one spread for all LEDs (equal C'), per-POI floor point and gain.

    ``model`` supplies the kind, LED geometry and (ignored) parameters; its ``scale`` is set to 1.
    The spread is scanned over ``scan`` (default: a log grid around ``shape_init``), the best
    value refined jointly with all POIs by MINPACK's Levenberg-Marquardt (scipy ``leastsq``),
    its log held within ``CF_LOG_SHAPE_SPAN`` of log ``shape_init``.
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

    # log(spread) held within CF_LOG_SHAPE_SPAN of its start: unbounded, LM can run it to exp() = 0
    # on a window no spread explains, which is no LedModel (ConfigError in LedModel.with_shape: an
    # uncalibrated replay of office-walk seed 3 stopped on it, session 16).  The span is wide: a
    # Lambertian order near 0 (a uniform emitter) is a real LED's and stays recoverable.
    log_lo = min(np.log(shape_init) - CF_LOG_SHAPE_SPAN, float(np.log(np.min(scan))))
    log_hi = max(np.log(shape_init) + CF_LOG_SHAPE_SPAN, float(np.log(np.max(scan))))

    def unpack(x):
        return x[: 2 * n_poi].reshape(n_poi, 2), x[2 * n_poi: 3 * n_poi], np.exp(min(max(x[-1], log_lo), log_hi))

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
        if log_lo < x[-1] < log_hi:  # (at the bound the clipped spread does not move)
            Jm[..., -1] = -w * dlog_dshape(m, d) * s  # chain rule through log s
        return Jm.reshape(n_poi * K, -1)

    # MINPACK's lmder through ``leastsq``, the algorithm of ``least_squares(method="lm")``
    # (scipy >= 1.16: the same automatic scaling).  ``least_squares``' own LM path returned
    # different last bits for the same function, Jacobian and start depending on what freed
    # memory had held (session 11, docs/limits.md "Known limits"); ``leastsq`` returns the same bits.
    # (full_output: at the evaluation limit it returns its last point, as least_squares did,
    # without a warning)
    x_opt = leastsq(fun, x0, Dfun=jac, full_output=True, xtol=1e-12, ftol=1e-12, gtol=1e-12,
                    maxfev=200)[0]
    xy, lg, s = unpack(x_opt)
    J = jac(x_opt)
    r_opt = fun(x_opt)
    try:
        cov = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((J.shape[1], J.shape[1]), np.inf)
    cov_xy = np.stack([cov[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] for i in range(n_poi)])
    m = base.with_shape(s)
    theta = np.column_stack([xy, lg])
    r = r_opt.reshape(n_poi, K)
    return _finish(m, a, w, theta, r, None, np.sum(r * r, axis=1), float(s),
                   float(s * np.sqrt(max(cov[-1, -1], 0.0))), cov_xy)
