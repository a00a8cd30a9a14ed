"""Floor edges inside a walking window: a POI whose floor point crosses from one material to
another sees its whole signal scaled by the albedo ratio (issue 5, materials-walk).

A POI's intensity is x(t) = a(t) E(t): the floor's albedo under the patch times the LEDs'
irradiance E(t) = E0(t) + sum_k A_k cos(w_k t + phi_k) (paper eq. 3-5: only the ratios A_k / E0
between LEDs at one POI carry geometry, the POI gain absorbs a constant albedo).  Walking at
1 m/s the floor point slides ~0.5-1 m per 1-s window; where it crosses a zone edge a(t) steps
(white mat 0.80 -> black mat 0.06: a factor 13), and the step leaks into every DFT bin, most into
the lowest (LED 0 aliases to 1 Hz at 50 fps).  On materials-walk seed 0 (tracker receiver,
oracle fixtures) the POIs whose true floor material changes inside their window had a median
floor-point error of 1.46 m, against 0.32 m for the same POIs and instants of the same walk
simulated without zones (out/s6-materials/SUMMARY.md).

``fit_floor_steps`` finds the step per POI from the window's own samples (no pose, no map): the
residual of a least-squares fit of a polynomial level and the known tones (the LEDs' aliased
frequencies and the noise bins) against one more regressor, a unit step at frame j, scanned
over j (closed form per j: the step's component orthogonal to the base design, Frisch-Waugh);
the best j's step relative to the level just before it is the albedo ratio minus one.
``step_corrected_tones`` divides the samples after the step by the ratio, leaves out the
``transition_frames`` around it (the patch straddles the edge there) and fits the tones and the
level again by weighted least squares: the amplitudes are then those of the floor before the
edge (the POI's gain absorbs the albedo).

Measured on materials-walk seed 0 (out/s6-materials/SUMMARY.md): the step fit separates mixed
POIs only partly (precision / recall ~0.65 / 0.8: a walking POI's level drifts by ~25 % anyway),
and neither correcting nor dropping the flagged POIs gives better fixes (2-6 and 20 accepted
windows with p50 0.8 m, against 6 with p50 0.18 m), so ``GatingConfig.floor_edges`` is off.
What helps is ``robust_floor_pose``: the mixed POIs' floor points are outliers to the pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datasets.errors import ConfigError

EDGE_MODES = ("correct", "drop")


@dataclass(frozen=True)
class EdgeConfig:
    """Floor-edge handling of ``vlp.gated.GatedVlpEstimator`` (``GatingConfig.floor_edges``).

    - ``mode``: ``"correct"`` (undo the step, ``step_corrected_tones``) or ``"drop"`` (gate the
      POI's pairs, reason ``"material"``).
    - ``min_step_rel``: |ratio - 1| above which a fitted step counts as a floor edge.
    - ``min_snr``: the step's least-squares amplitude over its std (from the fit's residual).
    - ``level_order``: degree of the polynomial level in time (the smooth illumination drift).
    - ``edge_margin_frames``: steps are searched between this frame and N - this frame.
    - ``transition_frames``: frames on each side of the step left out of the corrected fit.
    - ``ratio_rounds``: fits of the step on the samples divided by the current ratio (the step
      scales the tones too, which one additive fit reads into the ratio: 0.57 for a true 0.5).
    """

    mode: str = "correct"
    min_step_rel: float = 0.15
    min_snr: float = 8.0
    level_order: int = 2
    edge_margin_frames: int = 4
    transition_frames: int = 3
    ratio_rounds: int = 4

    def __post_init__(self) -> None:
        if self.mode not in EDGE_MODES:
            raise ConfigError(f"floor edge mode must be one of {EDGE_MODES}, got {self.mode!r}")
        if not self.min_step_rel > 0 or not self.min_snr >= 0:
            raise ConfigError("min_step_rel must be > 0 and min_snr >= 0")
        if not 0 <= self.level_order <= 3:
            raise ConfigError(f"level_order must be 0..3, got {self.level_order}")
        if self.edge_margin_frames < 2 or self.transition_frames < 0 or self.ratio_rounds < 1:
            raise ConfigError("edge_margin_frames must be >= 2 and transition_frames >= 0")


@dataclass(frozen=True)
class FloorSteps:
    """Per POI (P,): the step's first frame (index into the window), the albedo ratio after /
    before, its SNR and whether it counts as a floor edge."""

    index: np.ndarray
    ratio: np.ndarray
    snr: np.ndarray
    edge: np.ndarray


def tone_design(tau_s: np.ndarray, omegas: np.ndarray, level_order: int) -> np.ndarray:
    """(N, level_order + 1 + 2 M) columns: (tau / span)^j, then cos, sin of each angular
    frequency (rad/s) at the instants ``tau_s`` (centred for the polynomial)."""
    tau = np.asarray(tau_s, float)
    tc = tau - tau.mean()
    span = max(float(np.ptp(tc)), 1e-9)
    cols = [(tc / span) ** j for j in range(level_order + 1)]
    wt = np.outer(tau, np.asarray(omegas, float))
    return np.column_stack(cols + [np.cos(wt), np.sin(wt)])


def fit_floor_steps(xs: np.ndarray, tau_s: np.ndarray, omegas: np.ndarray, config: EdgeConfig = EdgeConfig()) -> FloorSteps:
    """One step per POI column of ``xs`` (N, P) at the instants ``tau_s`` (module docstring)."""
    x = np.asarray(xs, float)
    N, P = x.shape
    A = tone_design(tau_s, omegas, config.level_order)
    Q, _ = np.linalg.qr(A)
    r = x - Q @ (Q.T @ x)  # residual of the base fit (N, P)
    m = config.edge_margin_frames
    js = np.arange(m, N - m + 1)
    if not len(js):
        z = np.zeros(P)
        return FloorSteps(np.zeros(P, int), np.ones(P), z, np.zeros(P, bool))
    H = (np.arange(N)[:, None] >= js[None, :]).astype(float)  # (N, J) unit steps
    Ht = H - Q @ (Q.T @ H)  # their part orthogonal to the base design
    hh = np.maximum(np.einsum("nj,nj->j", Ht, Ht), 1e-12)
    c = Ht.T @ r  # (J, P)
    gain = c * c / hh[:, None]  # residual sum of squares removed by each step
    best = np.argmax(gain, axis=0)
    cols = np.arange(P)
    beta = c[best, cols] / hh[best]
    dof = max(N - A.shape[1] - 2, 1)
    s2 = np.maximum((np.einsum("np,np->p", r, r) - gain[best, cols]) / dof, 1e-300)
    snr = np.abs(beta) * np.sqrt(hh[best]) / np.sqrt(s2)
    # the level just before the step: the base fit's polynomial there, from the fit with the step
    j = js[best]
    ratio = np.ones(P)
    for jj in np.unique(j):
        sel = cols[j == jj]
        step = (np.arange(N) >= jj).astype(float)
        As = np.column_stack([A, step])
        r_sel = np.ones(len(sel))
        for _ in range(config.ratio_rounds):  # the step also scales the tones: iterate on the divided samples
            y = x[:, sel] / (1.0 + (r_sel[None, :] - 1.0) * step[:, None])
            coef, *_ = np.linalg.lstsq(As, y, rcond=None)
            level_before = A[jj - 1, :config.level_order + 1] @ coef[:config.level_order + 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                r_sel = r_sel * np.where(level_before > 0, 1.0 + coef[-1] / level_before, np.nan)
            if not np.all(np.isfinite(r_sel) & (r_sel > 0)):
                break
        ratio[sel] = r_sel
    edge = np.isfinite(ratio) & (np.abs(ratio - 1.0) >= config.min_step_rel) & (snr >= config.min_snr) & (ratio > 0)
    return FloorSteps(j.astype(int), ratio, snr, edge)


def step_corrected_tones(xs: np.ndarray, tau_s: np.ndarray, omegas: np.ndarray, steps: FloorSteps,
                         config: EdgeConfig = EdgeConfig()) -> np.ndarray:
    """(P, M) complex B of each tone, x ~ level + sum 2 Re(B e^{j w t}) (the sliding DFT's
    convention), fitted on the samples with each edge POI's step divided out and its
    ``transition_frames`` left out (module docstring); other POIs by the plain fit."""
    x = np.asarray(xs, float)
    N, P = x.shape
    A = tone_design(tau_s, omegas, config.level_order)
    M = len(omegas)
    d = config.level_order + 1
    coef = np.linalg.lstsq(A, x, rcond=None)[0]  # (d + 2M, P)
    for i in np.nonzero(steps.edge)[0]:
        j = int(steps.index[i])
        n = np.arange(N)
        keep = np.abs(n - j + 0.5) > config.transition_frames
        y = np.where(n >= j, x[:, i] / steps.ratio[i], x[:, i])
        if np.sum(keep) > A.shape[1] + 2:
            coef[:, i] = np.linalg.lstsq(A[keep], y[keep], rcond=None)[0]
    ab = coef[d:].reshape(2, M, P)  # [cos, sin]
    return (0.5 * (ab[0] - 1j * ab[1])).T


def robust_floor_pose(result, camera, pixels_undist_px: np.ndarray, vlp_config, *, target_rms_px: float = 30.0,
                      min_pois: int = 8):
    """A two-stage result whose PnP was rejected, solved again without its worst POIs: the POI
    with the largest reprojection residual is dropped until the refined RMS is at most
    ``target_rms_px`` with at least ``min_pois`` POIs left (each POI's floor point is its own
    fit, eq. 9, so one whose window crossed a floor edge or saw a wall's bounce light is an
    outlier the others outvote; greedy, so several metre-sized outliers can pull the first
    fits so far that a good POI is dropped first).  Returns the accepted result (``poi_valid`` the POIs kept) or
    ``result`` unchanged.  materials-walk seed 0 offline (oracle fixtures): 6 -> 15 accepted
    windows, horizontal error p50 / p90 0.18 / 0.87 -> 0.19 / 0.32 m (out/s6-materials)."""
    from dataclasses import replace

    from .pose import project_body, solve_pnp

    if result.accepted or result.method != "paper" or result.floor_points_m is None:
        return result
    keep = np.array(result.poi_valid, bool).copy()
    F, C = np.asarray(result.floor_points_m, float), np.asarray(result.floor_cov_xy, float)
    uv = np.asarray(pixels_undist_px, float)
    while keep.sum() >= min_pois:
        idx = np.nonzero(keep)[0]
        fit = solve_pnp(camera, F[idx], uv[idx], floor_cov_xy=C[idx], method=vlp_config.pnp_method,
                        pixel_sigma_px=vlp_config.pixel_sigma_px, max_rms_px=target_rms_px, undistorted=True,
                        refine_iterations=vlp_config.pnp_refine_iterations)
        if fit is None:
            return result
        res = np.linalg.norm(project_body(camera, fit.p_m, fit.R_world_from_body, F[idx]) - uv[idx], axis=1)
        if np.sqrt(np.mean(res * res)) <= target_rms_px:
            if not (fit.accepted and np.all(np.isfinite(fit.cov))):
                return result
            return replace(result, p_m=fit.p_m, R_world_from_body=fit.R_world_from_body, cov=fit.cov,
                           reprojection_rms_px=fit.reprojection_rms_px, accepted=True, poi_valid=keep, two_stage=fit)
        keep[idx[np.argmax(res)]] = False
    return result
