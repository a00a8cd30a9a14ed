"""A learnt per-LED correction of log amplitude over the floor (wall multipath and the rest).

The attenuation laws of ``vlp.ranging`` (sech eq. 5, generalised Lambertian) describe the direct
light of a fixture only.  In a room the walls add diffusely reflected light of the same LED
(the paper's Section 5.2.4), so the amplitude of LED k seen at floor point (x, y) is
    A_k(x, y) = g_i A_k^direct(d) (1 + b_k(x, y)),    b_k = bounce / direct,
and log A gains the term c_k(x, y) = log(1 + b_k(x, y)).  We do not model the bounce (the
walls' albedo, the fixtures' hidden patterns): c_k is *learnt* from the calibration walk with
known poses (``vlp.calibration``), as any other fixture parameter.

Representation: c_k(x, y) = sum_ij C_kij B(u - j) B(v - i), a tensor product of uniform cubic
B-splines (u = (x - x0) / step, v = (y - y0) / step) over the floor bounds, fitted as a
P-spline (Eilers & Marx 1996, "Flexible smoothing with B-splines and penalties", Stat. Sci. 11):
least squares with a second-difference penalty lambda |D C_k|^2 on each axis and a small ridge
mu |C_k|^2 that pins the level where the walk saw nothing (the gain absorbs any c common to all
LEDs, the LED scale any per-LED constant).  Why this and not a one-bounce term with a few
parameters: the correction then also absorbs whatever else differs from the law (the fixtures'
real radiation patterns, obstacles' reflections) without the estimator assuming a wall model;
and why not a low-order polynomial: b_k grows steeply near the walls far from LED k (up to
~40 % against 8-20 % in the open floor, docs/simulator.md), which a quartic fits poorly while
1 m knots follow it (0.5 m knots fitted the paper-calib walk no better and extrapolated worse).  Outside the spline grid c_k is held at its border value (gradient 0).

The fit is linear in C once the base law f_k(d) is fixed, and the per-sample gain is projected
out in closed form (as in ``vlp.floorpoint``).  A sample may cover a path of floor points (a
walking window): its basis row is then the weighted mean of the rows along the path, weights
proportional to the direct-light model (first order in c: log mean exp(f + c) ~ log mean exp f
+ sum pi_t c_t, pi_t ~ exp f_t).  lambda is chosen by two-fold cross-validation over blocks of
samples (``fit_floor_correction``), and the correction is dropped (c = 0) when no lambda beats
"no correction" on the held-out fold by ``min_cv_gain``.

room.yaml (each LED's ``calibration`` mapping, written by ``vlp.calibration``; optional, a room
file without them reads as no correction):
    multipath_origin_xy_m        [x0, y0] of spline coefficient [0, 0] (m)
    multipath_step_m             knot spacing (m)
    sech_multipath_log_coef      ny rows of nx coefficients of c_k for the sech law (natural log)
    lambertian_multipath_log_coef  the same for the generalised Lambertian law
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from datasets.errors import ConfigError


def _bspline(t: np.ndarray) -> np.ndarray:
    """Cardinal cubic B-spline B(t), support [-2, 2], partition of unity on integer shifts."""
    a = np.abs(t)
    return np.where(a < 1.0, 2.0 / 3.0 - a * a + 0.5 * a ** 3, np.where(a < 2.0, (2.0 - a) ** 3 / 6.0, 0.0))


def _bspline_d(t: np.ndarray) -> np.ndarray:
    """dB/dt."""
    a = np.abs(t)
    return np.where(a < 1.0, -2.0 * t + 1.5 * t * a, np.where(a < 2.0, -0.5 * np.sign(t) * (2.0 - a) ** 2, 0.0))


@dataclass(frozen=True)
class FloorCorrection:
    """c_k(x, y) of the module docstring: coefficients (K, ny, nx) on knots origin + step (j, i)."""

    origin_xy_m: np.ndarray  # (2,)
    step_m: float
    log_coef: np.ndarray  # (K, ny, nx)

    def __post_init__(self) -> None:
        c = np.asarray(self.log_coef)
        if c.ndim != 3 or c.shape[1] < 4 or c.shape[2] < 4 or not np.all(np.isfinite(c)):
            raise ConfigError(f"multipath_log_coef must be finite, (ny >= 4) x (nx >= 4) per LED, got {c.shape}")
        if not self.step_m > 0:
            raise ConfigError(f"multipath_step_m must be > 0, got {self.step_m}")

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.log_coef.shape[1]), int(self.log_coef.shape[2])

    def _uv(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ny, nx = self.shape
        u = (np.asarray(xy[..., 0], float) - self.origin_xy_m[0]) / self.step_m
        v = (np.asarray(xy[..., 1], float) - self.origin_xy_m[1]) / self.step_m
        uc, vc = np.clip(u, 1.0, nx - 2.0), np.clip(v, 1.0, ny - 2.0)  # border value outside
        return uc, vc, (u == uc), (v == vc)

    def basis(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Bx (..., nx), By (..., ny)): the 1-D factors of the tensor basis at ``xy`` (..., 2)."""
        ny, nx = self.shape
        uc, vc, _, _ = self._uv(xy)
        return _bspline(uc[..., None] - np.arange(nx)), _bspline(vc[..., None] - np.arange(ny))

    def log_factor(self, xy: np.ndarray) -> np.ndarray:
        """c_k at floor points ``xy`` (..., 2) -> (..., K)."""
        bx, by = self.basis(xy)
        return np.einsum("...i,kij,...j->...k", by, self.log_coef, bx)

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """d c_k / d (x, y) at ``xy`` (..., 2) -> (..., K, 2); zero outside the grid."""
        ny, nx = self.shape
        uc, vc, inu, inv = self._uv(xy)
        bx, by = _bspline(uc[..., None] - np.arange(nx)), _bspline(vc[..., None] - np.arange(ny))
        dbx = _bspline_d(uc[..., None] - np.arange(nx)) * (inu[..., None] / self.step_m)
        dby = _bspline_d(vc[..., None] - np.arange(ny)) * (inv[..., None] / self.step_m)
        gx = np.einsum("...i,kij,...j->...k", by, self.log_coef, dbx)
        gy = np.einsum("...i,kij,...j->...k", dby, self.log_coef, bx)
        return np.stack([gx, gy], axis=-1)

    def design(self, xy: np.ndarray) -> np.ndarray:
        """(..., ny * nx) tensor basis rows at ``xy`` (..., 2): c_k = design @ log_coef[k].ravel()."""
        bx, by = self.basis(xy)
        return (by[..., :, None] * bx[..., None, :]).reshape(*bx.shape[:-1], -1)

    def led_entry(self, k: int, kind: str) -> dict[str, Any]:
        """LED k's room.yaml keys for law ``kind`` (module docstring), coefficients to 1e-5."""
        return {"multipath_origin_xy_m": [float(v) for v in self.origin_xy_m],
                "multipath_step_m": float(self.step_m),
                f"{kind}_multipath_log_coef": np.round(self.log_coef[k], 5).tolist()}


def correction_from_calibration(entries: list[Mapping[str, Any]], kind: str) -> FloorCorrection | None:
    """The correction of law ``kind`` stored in the LEDs' ``calibration`` mappings, or None when
    no LED has one (older room files).  All LEDs must share the grid."""
    key = f"{kind}_multipath_log_coef"
    have = [key in e for e in entries]
    if not any(have):
        return None
    if not all(have):
        raise ConfigError(f"room.yaml: some LEDs carry {key} and some do not (run `refrec calibrate` again)")
    try:
        origin = np.array(entries[0]["multipath_origin_xy_m"], float)
        step = float(entries[0]["multipath_step_m"])
        coef = np.array([np.array(e[key], float) for e in entries])
    except KeyError as exc:
        raise ConfigError(f"room.yaml LED calibration lacks key {exc.args[0]!r}") from None
    except ValueError:
        raise ConfigError(f"room.yaml: {key} must be equal-sized grids of numbers for every LED") from None
    for e in entries[1:]:
        if (not np.allclose(np.array(e["multipath_origin_xy_m"], float), origin)
                or float(e["multipath_step_m"]) != step):
            raise ConfigError("room.yaml: every LED's multipath grid must share origin and step")
    if origin.shape != (2,):
        raise ConfigError("room.yaml: multipath_origin_xy_m must be [x0, y0]")
    return FloorCorrection(origin, step, coef)


@dataclass(frozen=True)
class MultipathFitConfig:
    """Knobs of ``fit_floor_correction``.

    - ``step_m``: knot spacing (m); the grid covers the floor bounds plus one knot.
    - ``lambdas``: second-difference penalties tried (cross-validated; in whitened chi-square
      units per unit squared second difference of c).
    - ``ridge``: mu, the pull of every coefficient toward 0 (same units).
    - ``cv_blocks``: samples are cut into this many consecutive blocks, alternately assigned to
      two folds (neighbouring windows of a walk are correlated).
    - ``min_cv_gain``: the correction is kept only if it lowers the held-out cost by at least
      this fraction (else c = 0: a walk without multipath must not learn its noise).
    - ``max_motion_m``: only samples whose floor point moved less than this over the window
      enter the correction (``vlp.calibration.fit_models``; None: all).  Fast windows carry
      per-LED errors that depend on the walk (speed, direction) rather than on the room.
    """

    step_m: float = 1.0
    lambdas: tuple[float, ...] = (1.0, 10.0, 100.0, 1000.0)
    ridge: float = 1.0
    cv_blocks: int = 20
    min_cv_gain: float = 0.02
    max_motion_m: float | None = None

    def __post_init__(self) -> None:
        if not self.step_m > 0:
            raise ConfigError(f"step_m must be > 0, got {self.step_m}")
        if not self.lambdas or any(not lam > 0 for lam in self.lambdas):
            raise ConfigError("lambdas must be a non-empty tuple of positive penalties")
        if not self.ridge > 0:
            raise ConfigError(f"ridge must be > 0, got {self.ridge}")
        if self.cv_blocks < 2:
            raise ConfigError(f"cv_blocks must be >= 2, got {self.cv_blocks}")


def empty_correction(floor_bounds_m: np.ndarray, n_leds: int, step_m: float) -> FloorCorrection:
    """A zero correction whose grid covers ``floor_bounds_m`` with one knot of margin."""
    lo, hi = np.asarray(floor_bounds_m, float)
    n = np.ceil((hi - lo) / step_m).astype(int) + 3  # knots lo - step .. hi + step
    return FloorCorrection(lo - step_m, float(step_m), np.zeros((n_leds, int(n[1]), int(n[0]))))


def _penalty(ny: int, nx: int) -> np.ndarray:
    """D^T D of second differences along both axes of an (ny, nx) coefficient grid."""
    def d2(n):
        return np.diff(np.eye(n), n=2, axis=0)
    Dx = np.kron(np.eye(ny), d2(nx))
    Dy = np.kron(d2(ny), np.eye(nx))
    return Dx.T @ Dx + Dy.T @ Dy


def _normal_equations(phi: np.ndarray, e: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(A^T A, A^T b, b^T b) of the gain-projected whitened problem r = W M (e - Phi c)."""
    S, K, nb = phi.shape
    w2 = w * w
    pi = w2 / np.maximum(w2.sum(1, keepdims=True), 1e-300)  # (S, K)
    b = w * (e - (pi * e).sum(1, keepdims=True))  # (S, K)
    AtA = np.zeros((K * nb, K * nb))
    Atb = np.zeros(K * nb)
    for s0 in range(0, S, 512):
        sl = slice(s0, s0 + 512)
        ph, ww, pp = phi[sl], w[sl], pi[sl]
        n = len(ph)
        # A[s, k, k', :] = w_sk (delta_kk' - pi_sk') phi_sk'
        A = (ww[:, :, None, None] * (np.eye(K)[None, :, :, None] - pp[:, None, :, None]) * ph[:, None, :, :])
        A = A.reshape(n * K, K * nb)
        AtA += A.T @ A
        Atb += A.T @ b[sl].ravel()
    return AtA, Atb, float(np.sum(b * b))


def fit_floor_correction(e: np.ndarray, w: np.ndarray, phi: np.ndarray, grid: FloorCorrection,
                         config: MultipathFitConfig = MultipathFitConfig(),
                         groups: np.ndarray | None = None) -> tuple[FloorCorrection, dict]:
    """P-spline fit of c (module docstring) to log residuals of the base law.

    ``e`` (S, K): log A - f_k(d) per sample (window, POI) and LED; ``w`` (S, K) weights (inverse
    std of log A, 0 = unused); ``phi`` (S, K, ny * nx): each sample's basis row per LED
    (``FloorCorrection.design`` at its floor point, or the path mean); ``grid``: the knots
    (``empty_correction``); ``groups`` (S,): samples sharing a value (the POIs of one window)
    stay in one cross-validation fold (default: each sample alone).  Returns (correction, info) with the cross-validated lambda and the
    whitened RMS before / after.
    """
    S, K = e.shape
    ny, nx = grid.shape
    nb = ny * nx
    e = np.where(w > 0, e, 0.0)
    pen1 = _penalty(ny, nx)
    pen = np.kron(np.eye(K), pen1)
    ridge = config.ridge * np.eye(K * nb)
    # two folds over consecutive blocks
    g = np.arange(S) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    n_groups = int(g.max()) + 1 if S else 1
    block = (g * config.cv_blocks) // max(n_groups, 1)  # consecutive groups form a block
    fold = block % 2
    parts = [_normal_equations(phi[fold == f], e[fold == f], w[fold == f]) for f in (0, 1)]
    cv = {}
    for lam in config.lambdas:
        total = 0.0
        for f in (0, 1):
            AtA, Atb, _ = parts[f]
            c = np.linalg.solve(AtA + lam * pen + ridge, Atb)
            AtA_o, Atb_o, btb_o = parts[1 - f]
            total += btb_o - 2.0 * c @ Atb_o + c @ AtA_o @ c
        cv[lam] = float(total)
    cv_zero = float(parts[0][2] + parts[1][2])  # held-out cost of no correction at all
    lam = min(cv, key=cv.get)
    AtA = parts[0][0] + parts[1][0]
    Atb = parts[0][1] + parts[1][1]
    btb = parts[0][2] + parts[1][2]
    c = np.linalg.solve(AtA + lam * pen + ridge, Atb)
    if cv[lam] > (1.0 - config.min_cv_gain) * cv_zero:  # the data do not support a correction: c = 0
        c = np.zeros_like(c)
    after = btb - 2.0 * c @ Atb + c @ AtA @ c
    n_res = max(int(np.sum(w > 0)) - int(np.sum(np.any(w > 0, axis=1))), 1)
    info = {"lambda": float(lam), "cv_cost": {str(k): v for k, v in cv.items()}, "cv_cost_no_correction": cv_zero,
            "used": bool(cv[lam] <= (1.0 - config.min_cv_gain) * cv_zero),
            "rms_before": float(np.sqrt(btb / n_res)), "rms_after": float(np.sqrt(max(after, 0.0) / n_res))}
    return FloorCorrection(grid.origin_xy_m.copy(), grid.step_m, c.reshape(K, ny, nx)), info


# ---------------------------------------------------------------------------------------------
# The physical alternative: one diffuse bounce off the room's walls (``refrec calibrate --bounce``)
#
# The walls stand on room.yaml's ``floor_bounds_m`` up to ``ceiling_height_m`` (what a room file
# says about the room; the estimator assumes nothing else).  A wall patch W of area dA, normal
# n_W into the room, receives from LED k (generalised Lambertian, ``vlp.ranging``)
#     E_W = (m_k + 1) / (2 pi) cos^m_k(phi) cos(psi_W) / |L - W|^2   (per unit power),
# reflects it diffusely with albedo rho (radiance rho E_W / pi), and a floor point F receives
#     dE_F = (rho E_W / pi) cos(theta_W) cos(theta_F) / |F - W|^2 dA
# (the radiosity form factor of a small patch; Cohen & Wallace 1993 eq. 4.6; Barry et al. 1993).
# Divided by the direct irradiance at F the power P_k cancels:
#     A_k = A_k^direct (1 + rho R_k(x, y)),   c_k = log(1 + rho R_k),
# R_k the unit-albedo bounce-to-direct ratio, which depends on the LED position, its order m_k
# and the room's walls only.  One unknown per room (rho, fitted by ``vlp.calibration``), against
# the P-spline's hundreds per LED.  c_k is stored as a ``FloorCorrection`` (the same room.yaml
# keys, ``vlp.calibration``), projected by least squares on a finer knot grid.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BounceFitConfig:
    """Knobs of the one-bounce wall term (``vlp.calibration.fit_models(multipath=...)``).

    - ``patch_m``: wall patch size of the quadrature (m; midpoint rule);
    - ``map_step_m``: spacing of the floor map of R_k the calibration interpolates (m);
    - ``spline_step_m``: knot spacing of the stored correction (m);
    - ``wall_height_m``: height of the walls (None: the room's ceiling height);
    - ``albedo_max``: upper bound of the fitted wall albedo;
    - ``max_motion_m``: fit only samples whose floor point moved less than this over the window
      (None: all).
    - ``albedo_prior``: (mean, std) of a Gaussian prior on rho, an explicit input about the
      room's walls (None: none; rho then only bounded by ``albedo_max``).  Added to the whitened
      cost as ((rho - mean) / std)^2: rho and the orders m_k are partly degenerate on a walk
      (a higher m_k steepens the direct falloff, a higher rho lifts the far floor back up), so
      the data alone may fix rho only weakly (``tools.experiments.static6dof_rows``'s profile).
    - ``model_weights``: after the first round, compute the weights of log A and the SNR cut
      from the fitted model's amplitudes instead of the measured ones
      (``vlp.calibration.predicted_amplitudes``: measured-amplitude weights favour the weak
      samples' upward noise, which lifts the far floor and with it rho).
    """

    patch_m: float = 0.1
    map_step_m: float = 0.1
    spline_step_m: float = 0.25
    wall_height_m: float | None = None
    albedo_max: float = 0.95
    max_motion_m: float | None = None
    albedo_prior: tuple[float, float] | None = None
    model_weights: bool = False

    def __post_init__(self) -> None:
        for key in ("patch_m", "map_step_m", "spline_step_m"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"{key} must be > 0, got {getattr(self, key)}")
        if self.wall_height_m is not None and not self.wall_height_m > 0:
            raise ConfigError(f"wall_height_m must be > 0, got {self.wall_height_m}")
        if not 0.0 < self.albedo_max < 1.0:
            raise ConfigError(f"albedo_max must be in (0, 1), got {self.albedo_max}")
        if self.albedo_prior is not None:
            mean, std = self.albedo_prior
            if not (0.0 < mean < self.albedo_max and std > 0):
                raise ConfigError(f"albedo_prior (mean, std) needs 0 < mean < albedo_max and std > 0, got {self.albedo_prior}")


def wall_patches(floor_bounds_m: np.ndarray, height_m: float, patch_m: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The four walls on the floor bounds cut into patches: centres (Q, 3), unit normals into the
    room (Q, 3), areas (Q,)."""
    (x0, y0), (x1, y1) = np.asarray(floor_bounds_m, float)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    centre = corners.mean(axis=0)
    cs, ns, areas = [], [], []
    for i in range(4):
        p0, p1 = corners[i], corners[(i + 1) % 4]
        along = p1 - p0
        length = float(np.hypot(*along))
        nu, nz = max(1, int(np.ceil(length / patch_m))), max(1, int(np.ceil(height_m / patch_m)))
        u = (np.arange(nu) + 0.5) / nu
        z = (np.arange(nz) + 0.5) * (height_m / nz)
        uu, zz = np.meshgrid(u, z, indexing="ij")
        xy = p0 + uu.reshape(-1, 1) * along
        n = np.array([-along[1], along[0]]) / length
        if np.dot(centre - p0, n) < 0:
            n = -n
        cs.append(np.column_stack([xy, zz.ravel()]))
        ns.append(np.tile([n[0], n[1], 0.0], (len(xy), 1)))
        areas.append(np.full(len(xy), length / nu * height_m / nz))
    return np.concatenate(cs), np.concatenate(ns), np.concatenate(areas)


def bounce_ratio(led_positions_m: np.ndarray, lambertian_m: np.ndarray, floor_bounds_m: np.ndarray,
                 wall_height_m: float, xy_m: np.ndarray, patch_m: float = 0.1, chunk: int = 1024) -> np.ndarray:
    """R_k (..., K): unit-albedo one-bounce irradiance over direct irradiance of each LED at floor
    points ``xy_m`` (..., 2) (block comment above; midpoint rule over ``patch_m`` patches)."""
    W, n, area = wall_patches(floor_bounds_m, wall_height_m, patch_m)
    xy = np.asarray(xy_m, float)
    pts = xy.reshape(-1, 2)
    led = np.asarray(led_positions_m, float)
    m = np.broadcast_to(np.asarray(lambertian_m, float), (len(led),))
    out = np.empty((len(pts), len(led)))
    for k in range(len(led)):
        v = led[k] - W
        dist = np.linalg.norm(v, axis=1)
        cos_phi = np.clip(v[:, 2] / dist, 0.0, 1.0)
        cos_psi = np.clip(np.einsum("qi,qi->q", v, n) / dist, 0.0, 1.0)
        radiance_area = (m[k] + 1.0) / (2.0 * np.pi) * cos_phi ** m[k] * cos_psi / (dist * dist) * area / np.pi
        h = led[k, 2]
        for s0 in range(0, len(pts), chunk):
            p = pts[s0:s0 + chunk]
            rx = p[:, None, 0] - W[None, :, 0]
            ry = p[:, None, 1] - W[None, :, 1]
            r2 = rx * rx + ry * ry + W[None, :, 2] ** 2
            # cos(theta_W) cos(theta_F) / r^2 = ((F - W).n_W / r) (W_z / r) / r^2
            g = np.clip(rx * n[None, :, 0] + ry * n[None, :, 1], 0.0, None) * W[None, :, 2] / (r2 * r2)
            D2 = (p[:, 0] - led[k, 0]) ** 2 + (p[:, 1] - led[k, 1]) ** 2 + h * h
            direct = (m[k] + 1.0) / (2.0 * np.pi) * h ** (m[k] + 1.0) / D2 ** (0.5 * (m[k] + 3.0))
            out[s0:s0 + chunk, k] = (g @ radiance_area) / direct
    return out.reshape(*xy.shape[:-1], len(led))


@dataclass(frozen=True)
class BounceMap:
    """R_k on a regular floor grid (bilinear interpolation; border value outside)."""

    origin_xy_m: np.ndarray  # (2,) grid point [0, 0]
    step_m: float
    ratio: np.ndarray  # (K, ny, nx)

    def __call__(self, xy_m: np.ndarray) -> np.ndarray:
        """R_k at ``xy_m`` (..., 2) -> (..., K)."""
        _, ny, nx = self.ratio.shape
        u = np.clip((np.asarray(xy_m[..., 0], float) - self.origin_xy_m[0]) / self.step_m, 0.0, nx - 1.0)
        v = np.clip((np.asarray(xy_m[..., 1], float) - self.origin_xy_m[1]) / self.step_m, 0.0, ny - 1.0)
        i0, j0 = np.minimum(v.astype(int), ny - 2), np.minimum(u.astype(int), nx - 2)
        fv, fu = (v - i0)[..., None], (u - j0)[..., None]
        r = np.moveaxis(self.ratio, 0, -1)  # (ny, nx, K)
        return ((1 - fv) * ((1 - fu) * r[i0, j0] + fu * r[i0, j0 + 1])
                + fv * ((1 - fu) * r[i0 + 1, j0] + fu * r[i0 + 1, j0 + 1]))


def bounce_map(led_positions_m: np.ndarray, lambertian_m: np.ndarray, floor_bounds_m: np.ndarray,
               wall_height_m: float, step_m: float = 0.1, patch_m: float = 0.1) -> BounceMap:
    """``bounce_ratio`` on a grid over the floor bounds (grid points on the bounds)."""
    (x0, y0), (x1, y1) = np.asarray(floor_bounds_m, float)
    xs = np.linspace(x0, x1, int(np.ceil((x1 - x0) / step_m)) + 1)
    ys = np.linspace(y0, y1, int(np.ceil((y1 - y0) / step_m)) + 1)
    xx, yy = np.meshgrid(xs, ys)
    r = bounce_ratio(led_positions_m, lambertian_m, floor_bounds_m, wall_height_m, np.stack([xx, yy], -1), patch_m)
    return BounceMap(np.array([x0, y0]), float(xs[1] - xs[0]), np.moveaxis(r, -1, 0))


def bounce_correction(bmap: BounceMap, albedo: float, floor_bounds_m: np.ndarray,
                      spline_step_m: float = 0.25, smooth: float = 1e-3) -> FloorCorrection:
    """c_k = log(1 + albedo R_k) as a ``FloorCorrection``: cubic B-spline coefficients fitted by
    least squares to the map's grid values, with a small second-difference penalty ``smooth``
    (in units of the grid points' squared error; it stops the border coefficients, constrained
    by a strip of map only, from oscillating where R_k rises steeply toward a wall)."""
    grid = empty_correction(floor_bounds_m, bmap.ratio.shape[0], spline_step_m)
    _, ny, nx = bmap.ratio.shape
    xs = bmap.origin_xy_m[0] + bmap.step_m * np.arange(nx)
    ys = bmap.origin_xy_m[1] + bmap.step_m * np.arange(ny)
    xx, yy = np.meshgrid(xs, ys)
    X = grid.design(np.stack([xx, yy], -1).reshape(-1, 2))  # (n_pts, nb)
    target = np.log1p(float(albedo) * bmap.ratio.reshape(len(bmap.ratio), -1)).T  # (n_pts, K)
    A = X.T @ X + smooth * _penalty(gy := grid.shape[0], grid.shape[1]) + 1e-8 * np.eye(X.shape[1])
    coef = np.linalg.solve(A, X.T @ target).T  # (K, nb)
    gx = grid.shape[1]
    return FloorCorrection(grid.origin_xy_m.copy(), grid.step_m, coef.reshape(-1, gy, gx))
