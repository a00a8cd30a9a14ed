"""Fast path of ``vlp.joint.fit_joint``: the 6-parameter pose fit with an analytic Jacobian.

Same problem as the scipy path (per-POI log gains projected out in closed form, the gravity
prior residual appended, z bounded to [lo, hi]), solved by a hand-written trust-region
Gauss-Newton that follows the rules of scipy's ``trf`` (Jacobian-norm scaling, ``x_scale="jac"``;
radius updates; tolerances and nfev budget; Nocedal & Wright 2006, 4 and 10.3), so that it takes
the same path from the same start.  A robust loss is handled as scipy's ``least_squares`` does
(scipy/optimize/_lsq/common.py ``scale_for_robust_loss_function``; Triggs et al. 2000, 4.3):
with z = (f / C)^2 and rho(z) the loss, the cost is 0.5 C^2 sum rho(z_i), its gradient
J^T (rho'(z) f) and the Gauss-Newton matrix J^T diag(rho' + 2 rho'' f^2 / C^2) J.

Parameters: x = [p (3), dtheta (3)], R = R_cur Exp(dtheta) (local attitude increment, re-based
after every accepted step, Sola 2017 eq. 44).  Jacobian of a floor point (camera centre
c = p + R t_bc, world ray v = R b with b the body-frame ray, point q = c - c_z v / v_z):
d c / d p = I, d c / d dtheta = -R [t_bc]x, d v / d dtheta = -R [b]x (Sola 2017 eq. 73),
d q_xy = d c_xy - (d c_z) v_xy / v_z - c_z (d v_xy / v_z - v_xy d v_z / v_z^2).
Projected residual r_ik = w_ik (e_ik - lg_i), lg_i = sum_k w2_ik e_ik / sum_k w2_ik, e = y - f(q):
d r_ik = w_ik (d e_ik - sum_k w2_ik d e_ik / sum_k w2_ik) (the gain is re-solved at each pose,
the variable projection of Golub & Pereyra 1973).  Gravity residual (R^T e_z - up) / sigma:
d / d dtheta = [R^T e_z]x / sigma (Sola 2017 eq. 77).  A ray that misses the floor has the
constant residual penalty * w (zero derivative), as ``_projected_residuals``.

Session 9 (replayspeed, issue 6): with the optional ``numba`` installed the whole loop of a
Lambertian model runs compiled (``_solve_kernel``, 6 x 6 eigen-decomposition by Jacobi
rotations, ``_jacobi_eigh``): about 0.1 against 2-3.7 ms a call on the replay's windows, the same
solution to 6e-15 m (bench walk) / 3e-11 m (demo walk), the same iteration counts
(tests/test_replayspeed_kernels.py).  ``solve_pose(jit=False)`` or REFREC_JIT=0: the numpy loop.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from datasets.records import CameraModel

from .jit import compile_kernel
from .joint_kernel import _solve_kernel
from .ranging import LOG_2PI, LedModel, dlog_dxy, log_model_xy

_TINY = 1e-300
_EPS = float(np.finfo(float).eps)
FAST_LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


@dataclass(frozen=True)
class FastSolution:
    p_m: np.ndarray
    R_world_from_body: np.ndarray
    cost: float  # 0.5 C^2 sum rho((f / C)^2), scipy's ``cost``
    converged: bool
    jac: np.ndarray  # (n_res, 6) raw (non-robust) Jacobian at the solution, local attitude
    n_eval: int


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, Exp(phi) = I + sin(a)/a K + (1 - cos a)/a^2 K^2 (Sola 2017 eq. 77)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-16:
        s, c = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = math.sqrt(a2)
        s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    return np.array([[1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
                     [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
                     [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)]])


def _loss_rho(loss: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rho(z), rho'(z), rho''(z) of scipy's string losses (scipy/optimize/_lsq/least_squares.py)."""
    if loss == "linear":
        return z, np.ones_like(z), np.zeros_like(z)
    if loss == "soft_l1":
        t = 1.0 + z
        s = np.sqrt(t)
        return 2.0 * (s - 1.0), 1.0 / s, -0.5 / (t * s)
    if loss == "huber":
        mask = z <= 1.0
        sz = np.sqrt(np.where(mask, 1.0, z))
        return (np.where(mask, z, 2.0 * sz - 1.0), np.where(mask, 1.0, 1.0 / sz),
                np.where(mask, 0.0, -0.5 / (sz * sz * sz)))
    if loss == "cauchy":
        t = 1.0 + z
        return np.log1p(z), 1.0 / t, -1.0 / (t * t)
    t = 1.0 + z * z  # arctan
    return np.arctan(z), 1.0 / t, -2.0 * z / (t * t)


class _Problem:
    """Residuals and Jacobian of one window (the inputs fixed, the pose varying)."""

    def __init__(self, model: LedModel, y: np.ndarray, w: np.ndarray, camera: CameraModel,
                 uv: np.ndarray, up: np.ndarray | None, up_sigma_rad: float, penalty: float = 10.0):
        self.model = model
        self.y, self.w = y, w
        self.w2 = w * w
        self.w2n = self.w2 / np.maximum(self.w2.sum(-1), _TINY)[:, None]
        fx, fy, cx, cy = camera.intrinsics
        rays_c = np.column_stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))])
        T = np.asarray(camera.T_body_from_camera, float)
        self.b = rays_c @ T[:3, :3].T  # (P, 3) rays in the body frame
        self.t_bc = T[:3, 3].copy()
        self.up, self.up_sigma = up, float(up_sigma_rad)
        self.penalty = penalty
        self.lam = model.lambertian_terms  # fast closed form when Lambertian without multipath
        self.n_res = y.size + (0 if up is None else 3)
        self.led_x, self.led_y = model.led_xy_m[:, 0].copy(), model.led_xy_m[:, 1].copy()
        self.mw = -w

    def residuals(self, p: np.ndarray, R: np.ndarray, jac: bool):
        """(residuals (n_res,), Jacobian (n_res, 6) or None, hits (P,)) at pose (p, R)."""
        c = p + R @ self.t_bc
        v = self.b @ R.T  # (P, 3) world rays
        vz = v[:, 2]
        hits = (vz < -1e-9) & (c[2] > 0)
        all_hit = bool(hits.all())
        vz_safe = vz if all_hit else np.where(hits, vz, -1.0)
        s = -c[2] / vz_safe
        dx = (c[0] + s * v[:, 0])[:, None] - self.led_x  # (P, K) floor point - LED foot
        dy = (c[1] + s * v[:, 1])[:, None] - self.led_y
        d2 = dx * dx + dy * dy
        if self.lam is not None:
            c0, hm3, h2 = self.lam
            D2 = d2 + h2
            f = c0 - hm3 * np.log(D2)
        else:
            q = np.column_stack([dx[:, 0], dy[:, 0]]) + self.model.led_xy_m[0]
            f = log_model_xy(self.model, q, np.sqrt(d2))
        e = self.y - f
        r = self.w * (e - (self.w2n * e).sum(1)[:, None])
        if not all_hit:
            r = np.where(hits[:, None], r, self.penalty * self.w)
        rr = r.ravel()
        if self.up is not None:
            rr = np.concatenate([rr, (R[2] - self.up) / self.up_sigma])
        if not jac:
            return rr, None, hits
        # d q / d p = m_j = e_j - (v_j / v_z) e_z and d q / d dtheta = a x (R^T m_j), a = t_bc + s b the
        # floor point in the body frame (the chain rule of the module docstring, rows combined);
        # with g = d f / d q_xy: d e / d p = -G, G = g_x m_x + g_y m_y, d e / d dtheta = -a x R^T G.
        G = np.empty((6,) + d2.shape)
        if self.lam is not None:
            k = (-2.0 * hm3) / D2
            G[0], G[1] = k * dx, k * dy
        else:
            g = dlog_dxy(self.model, np.stack([dx, dy], axis=-1), np.sqrt(d2), q)
            G[0], G[1] = g[..., 0], g[..., 1]
        G[2] = -(G[0] * (v[:, 0] / vz_safe)[:, None] + G[1] * (v[:, 1] / vz_safe)[:, None])
        H = np.tensordot(R.T, G[:3], axes=1)  # (3, P, K) rows R^T G
        a = self.t_bc[None, :] + s[:, None] * self.b  # (P, 3)
        a0, a1, a2 = a[:, 0:1], a[:, 1:2], a[:, 2:3]
        G[3] = a1 * H[2] - a2 * H[1]
        G[4] = a2 * H[0] - a0 * H[2]
        G[5] = a0 * H[1] - a1 * H[0]
        # r = w (e - lg): d r = -w (G - sum_k w2n G)
        dr = (G - (G * self.w2n).sum(2)[..., None]) * self.mw
        if not all_hit:
            dr[:, ~hits] = 0.0
        J = dr.reshape(6, -1).T
        if self.up is not None:
            Jg = np.zeros((3, 6))
            Jg[:, 3:] = _skew(R[2]) / self.up_sigma
            J = np.concatenate([J, Jg])
        return rr, J, hits


def _tr_step(A: np.ndarray, g: np.ndarray, delta: float) -> np.ndarray:
    """argmin g.s + s.A.s / 2 subject to |s| <= delta (A symmetric PSD, 6 x 6): the Gauss-Newton
    step if inside, else s(alpha) = -(A + alpha I)^-1 g with |s(alpha)| = delta, alpha by Newton
    on 1/|s| (More 1978; scipy's ``solve_lsq_trust_region`` does the same on the SVD of J)."""
    lam, Q = np.linalg.eigh(A)
    qg = Q.T @ g
    lam = np.maximum(lam, 1e-14 * max(float(lam[-1]), 1e-300))
    s = -qg / lam
    if float(np.sqrt(s @ s)) <= delta:
        return Q @ s
    alpha = 0.0
    for _ in range(30):
        d = lam + alpha
        n2 = float(np.sum(qg * qg / (d * d)))
        n = np.sqrt(n2)
        phi = 1.0 / delta - 1.0 / n
        dn = -float(np.sum(qg * qg / (d * d * d))) / n
        alpha = max(alpha - phi * n2 / dn, 0.0)  # d(1/n)/d alpha = -dn / n^2
        if abs(n - delta) < 1e-3 * delta:
            break
    return Q @ (-qg / (lam + alpha))


def solve_pose(problem: _Problem, p0: np.ndarray, R0: np.ndarray, *, z_lo: float, z_hi: float,
               loss: str = "soft_l1", f_scale: float = 3.0, max_nfev: int = 100,
               xtol: float = 1e-10, ftol: float = 1e-10, gtol: float = 1e-10,
               jit: bool = True) -> FastSolution | None:
    """Trust-region Gauss-Newton from (p0, R0), z kept in [z_lo, z_hi] (a step is clipped to the
    bound; an active bound whose gradient points outward fixes z), following scipy's ``trf``:
    variables scaled by the Jacobian's column norms (kept at their running maximum, x_scale
    "jac"), first radius |x0 scaled| with x0 = [p0, 0] (scipy's x0), radius x 1/4 of the step
    below a gain ratio of 1/4 and x 2 above 3/4 on the boundary, a step accepted when the
    cost falls, and scipy's ftol / xtol / gtol tests and nfev budget.

    ``jit`` (default True): with numba installed (and REFREC_JIT not 0), a Lambertian model runs
    the same loop compiled (``_solve_kernel``); False: the numpy loop always."""
    kernel = _jit_solve() if jit else None
    if kernel is not None:
        out = _solve_jit(kernel, problem, p0, R0, z_lo, z_hi, loss, f_scale, max_nfev, xtol, ftol, gtol)
        if out is not None:
            return out or None
    C2 = float(f_scale) ** 2
    p = np.array(p0, float)
    p[2] = min(max(p[2], z_lo + 1e-6), z_hi - 1e-6)
    R = np.array(R0, float)

    def cost_of(f):
        rho = _loss_rho(loss, f * f / C2)
        return 0.5 * C2 * float(rho[0].sum()), rho

    f, J, _ = problem.residuals(p, R, True)
    if not (np.isfinite(f).all() and np.isfinite(J).all()):
        return None
    cost, rho = cost_of(f)
    n_eval, converged = 1, False
    js0 = np.sqrt(np.maximum(rho[1] + (2.0 / C2) * rho[2] * f * f, _EPS))
    scale_inv = np.sqrt(np.einsum("ij,ij->j", J * js0[:, None], J * js0[:, None]))
    scale_inv[scale_inv == 0] = 1.0
    x_norm = float(np.linalg.norm(np.concatenate([p, np.zeros(3)]) * scale_inv))
    delta = x_norm if x_norm > 0 else 1.0
    while n_eval < max_nfev:
        js = np.maximum(rho[1] + (2.0 / C2) * rho[2] * f * f, _EPS)
        Js = J * np.sqrt(js)[:, None]
        A = Js.T @ Js
        grad = J.T @ (rho[1] * f)
        scale_inv = np.maximum(scale_inv, np.sqrt(A.diagonal()))
        d = 1.0 / scale_inv
        fix_z = (p[2] <= z_lo + 1e-9 and grad[2] > 0) or (p[2] >= z_hi - 1e-9 and grad[2] < 0)
        gs = grad * d
        if fix_z:
            gs[2] = 0.0
        if float(np.max(np.abs(gs))) < gtol:
            converged = True
            break
        As = A * np.outer(d, d)
        if fix_z:
            As[2, :] = 0.0
            As[:, 2] = 0.0
            As[2, 2] = 1.0
        stepped = False
        while n_eval < max_nfev:
            ss = _tr_step(As, gs, delta)
            dx = ss * d
            p_new = p + dx[:3]
            p_new[2] = min(max(p_new[2], z_lo), z_hi)
            dx[2] = p_new[2] - p[2]
            ss = dx * scale_inv
            R_new = R @ _exp(dx[3:])
            f_new, J_new, _ = problem.residuals(p_new, R_new, True)
            n_eval += 1
            cost_new, rho_new = cost_of(f_new)
            step_norm = float(np.sqrt(ss @ ss))
            if not np.isfinite(cost_new):
                delta = 0.25 * step_norm
                continue
            pred = -(gs @ ss) - 0.5 * (ss @ As @ ss)
            actual = cost - cost_new
            ratio = actual / pred if pred > 0 else (1.0 if pred == actual == 0 else 0.0)
            if ratio < 0.25:
                delta = 0.25 * step_norm
            elif ratio > 0.75 and step_norm > 0.95 * delta:
                delta *= 2.0
            if actual > 0:
                stepped = True
                break
        if not stepped:
            break
        dx_norm = float(np.sqrt(dx @ dx))
        small_f = actual < ftol * cost_new and ratio > 0.25
        small_x = dx_norm < xtol * (xtol + float(np.sqrt(p @ p)))
        p, R, f, J, cost, rho = p_new, R_new, f_new, J_new, cost_new, rho_new
        if small_f or small_x:
            converged = True
            break
    return FastSolution(p, R, cost, converged, J, n_eval)


# ---------------------------------------------------------------------------------------------
# Session 9 (replayspeed): ``solve_pose`` as one loop kernel for numba.  The same residuals,
# Jacobian, trust-region rules and tests as ``_Problem.residuals`` / ``_tr_step`` / the loop above,
# written as scalar loops (the numpy path's ~30 array calls per evaluation are most of its cost);
# equal to the numpy path up to the summation order (~1e-16 relative per step).  Lambertian
# models only (with or without the multipath correction of ``vlp.multipath``); others, and
# machines without numba or with REFREC_JIT=0, take the numpy path.
_LOSS_CODES = {name: k for k, name in enumerate(FAST_LOSSES)}


@functools.lru_cache(maxsize=None)
def _jit_solve():
    """``_solve_kernel`` compiled by numba (optional dependency, cached on disk as
    ``vlp.pose._jit_refine``), or None without numba or with REFREC_JIT=0 (then ``solve_pose``
    runs the numpy loop).  The scalar helpers are compiled with it (a copy of the kernel whose
    globals name their compiled forms; the module's plain-Python functions stay as they are)."""
    return compile_kernel(_solve_kernel, helpers=("_bspline_s", "_bspline_ds", "_rho1", "_js", "_exp_s",
                                                  "_jacobi_eigh"), error_model="numpy")


def _kernel_args(problem: _Problem):
    """The kernel's per-window inputs (None for a model the kernel does not cover: sech)."""
    model = problem.model
    if model.kind != "lambertian":
        return None
    m, h = np.asarray(model.shape, float), np.asarray(model.height_m, float)
    if problem.lam is not None:
        c0, hm3, h2 = problem.lam
    else:  # ``log_model``'s Lambertian law, the same expressions as ``LedModel.lambertian_terms``
        c0 = np.log(model.scale) + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h)
        hm3, h2 = 0.5 * (m + 3.0), h * h
    K = problem.y.shape[1]
    corr = model.correction
    if corr is None:
        coef, origin, step = np.zeros((K, 0, 0)), np.zeros(2), 1.0
    else:
        coef = np.ascontiguousarray(corr.log_coef, dtype=float)
        origin, step = np.asarray(corr.origin_xy_m, float), float(corr.step_m)
    f64 = lambda x: np.array(x, dtype=float, order="C")  # noqa: E731  (writeable copies: one signature)
    up = np.zeros(0) if problem.up is None else f64(problem.up)
    return (f64(problem.y), f64(problem.w), f64(problem.w2n), f64(problem.b), f64(problem.t_bc),
            f64(problem.led_x), f64(problem.led_y), f64(np.broadcast_to(c0, (K,))), f64(np.broadcast_to(hm3, (K,))),
            f64(np.broadcast_to(h2, (K,))), problem.lam is None, coef, origin, step, up, float(problem.up_sigma),
            float(problem.penalty))


def _solve_jit(kernel, problem: _Problem, p0, R0, z_lo, z_hi, loss, f_scale, max_nfev, xtol, ftol, gtol):
    """``solve_pose`` through the compiled kernel (None where the kernel does not apply: the
    caller runs the numpy loop instead)."""
    args = problem.__dict__.get("_kernel_args", False)
    if args is False:
        args = problem._kernel_args = _kernel_args(problem)
    if args is None:
        return None
    p_out, R_out, J_out = np.empty(3), np.empty((3, 3)), np.empty((problem.n_res, 6))
    status, n_eval, cost = kernel(*args, np.array(p0, float), np.ascontiguousarray(R0, dtype=float),
                                  float(z_lo), float(z_hi), _LOSS_CODES[loss], float(f_scale) ** 2, int(max_nfev),
                                  float(xtol), float(ftol), float(gtol), p_out, R_out, J_out)
    if status < 0:
        return False
    return FastSolution(p_out, R_out, float(cost), bool(status == 1), J_out, int(n_eval))
