"""Per-LED parameters from a calibration walk with known poses (issue 3, Build item 4).

The true pose of every window (ground truth, interpolated to the window centre) puts each
POI's pixel ray on the floor, hence gives the true horizontal distance d_i^k to each LED.  With
the POI gain of every (window, POI) free (projected out in closed form: the gain is linear in
log A), the per-LED parameters of both attenuation models are fitted by least squares on the
whitened log amplitudes (``vlp.floorpoint``'s residual):

- sech (eq. 5):   log A = log g + log C'_k - log(2 cosh(pi sigma_k d / 2))
- lambertian:     log A = log g + log P_k + log((m_k + 1) / 2 pi) + (m_k + 1) log h_k
                          - (m_k + 3) / 2 log(d^2 + h_k^2)

The parameters describe the fixtures, not the camera: exposure, ISO, resolution, POI size,
albedo and lens shading all multiply every LED at a POI alike and are absorbed by the free
gains, and the per-LED exposure sinc is removed beforehand (``vlp.spectrum``).  So scales are
stored relative to LED 0 (``*_rel``: LED 0 is 1).

room.yaml: each LED's ``calibration`` mapping holds
    sech_c_rel            C'_k / C'_0 of eq. (5, 7)          (dimensionless)
    sech_sigma_per_m      sigma_k of eq. (5)                 (1/m)
    lambertian_power_rel  P_k / P_0                          (dimensionless)
    lambertian_m          generalised Lambertian order m_k   (dimensionless)
    sech_rms              RMS whitened residual of the sech fit over the walk
    lambertian_rms        RMS whitened residual of the Lambertian fit
    preferred_model       the model with the smaller RMS ("sech" | "lambertian")
    samples               (window, POI) samples used
and, from this session on (optional: older files read as no correction, no model error),
    multipath_origin_xy_m, multipath_step_m, sech_multipath_log_coef,
    lambertian_multipath_log_coef   the learnt per-LED multipath factor c_k(x, y) of each law
                                    (``vlp.multipath``: cubic B-spline grid of log A)
    sech_log_sigma_model, lambertian_log_sigma_model
                                    std of log A the law (with c_k) leaves on the walk's
                                    slowest windows: the model error the estimator adds to
                                    the amplitude noise (``vlp.ranging.inflate_sigma``)
and, with ``refrec calibrate --bounce`` (``fit_models(multipath=BounceFitConfig())``, optional),
    multipath_model       "bounce": the ``*_multipath_log_coef`` keys hold the physical
                          one-bounce wall term c_k = log(1 + rho R_k) of ``vlp.multipath``
                          (absent: the learnt P-spline)
    multipath_wall_albedo rho, the fitted albedo of the walls (one per room)
``vlp.ranging.models_from_calibration`` reads them back (the two bounce keys are information
only: the correction reads as any other).

Motion-aware samples (``calibrate_recording``): a walking window's POI sweeps a path of floor
points, and its DFT amplitude is (to first order in the envelope's variation) the mean of the
light along that path, so the model of a sample is log mean_t A_k(path_t) over ``path_samples``
instants of the window, not A_k at the window centre.  Every window is then usable, not only
the few where the phone stands still (the old ``max_motion_m`` filter, still available).

The fit alternates (``fit_models``): the law's per-LED parameters with the current correction
as an offset, then the correction (P-spline, ``vlp.multipath.fit_floor_correction``) on the
law's residuals, then the weights (amplitude noise plus a per-LED model-error floor that grows
with the window's motion, ``_error_floor``).  Samples whose floor path leaves the room's floor
bounds are dropped (the POI would see a wall), and walking windows' amplitudes are fitted with
a polynomial trend (``detrended_amplitudes``).

Measured on the simulated paper room (paper-calib seed 0, tracker layout spread:5x3, 2156
samples), against the simulator's own direct + one-bounce light (diagnostic only): the law fitted
this way is within 0.017 rms of the truth in log A over the LED square (session 1's still-window
calibration: 0.018), fixture powers 1 / 0.85 / 0.79 / 0.92 against the hidden 1 / 0.90 / 0.81 /
1.01; the law plus the learnt correction is worse (0.029): the walk's residuals carry
position-dependent per-LED errors that are not the room's light.  Hence the estimator ignores the
correction unless ``VlpConfig.multipath_correction`` is set.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from datasets.errors import ConfigError
from datasets.records import CameraModel, Recording, Room, Trajectory

from .config import VlpConfig
from .multipath import (BounceFitConfig, FloorCorrection, MultipathFitConfig, bounce_correction, bounce_map,
                        empty_correction, fit_floor_correction)
from .estimator import batch_amplitudes, window_setup
from .calibration_windows import (detrended_amplitudes, path_extent_m, saturation_masked_means,  # noqa: F401
                                  still_window_mask)  # (public here too)
from .floorpoint import amplitude_weights
from .intensity import linearisation_lut, patch_index, poi_means
from .joint import floor_points_from_pose
from .poi import layout_from_config
from .pose import undistort_pixels
from .ranging import LOG_2PI

_TINY = 1e-300


def layout_name(config: VlpConfig, poi_layout: str | None) -> str:
    return f"{poi_layout or config.poi_layout}, {config.poi_size_px} px"


@dataclass(frozen=True)
class LedCalibration:
    """Fitted per-LED parameters of both models (arrays (K,), LED order of room.leds)."""

    sech_c_rel: np.ndarray
    sech_sigma_per_m: np.ndarray
    lambertian_power_rel: np.ndarray
    lambertian_m: np.ndarray
    sech_rms: float
    lambertian_rms: float
    samples: int
    sech_correction: FloorCorrection | None = None
    lambertian_correction: FloorCorrection | None = None
    sech_log_sigma_model: float = 0.0
    lambertian_log_sigma_model: float = 0.0
    info: dict | None = None  # fit diagnostics (cross-validated lambdas, RMS before / after)

    @property
    def preferred_model(self) -> str:
        return "sech" if self.sech_rms <= self.lambertian_rms else "lambertian"


def true_distances(camera: CameraModel, poses: list[tuple[np.ndarray, np.ndarray]],
                   pixels_undist_px: np.ndarray, room: Room) -> tuple[np.ndarray, np.ndarray]:
    """(W, P, K) horizontal distances POI floor point -> LED foot, and (W, P) ray hits floor."""
    led_xy = room.led_positions_m[:, :2]
    d, ok = [], []
    for p, R in poses:
        pts, hits = floor_points_from_pose(camera, p, R, pixels_undist_px)
        d.append(np.linalg.norm(pts[:, None, :2] - led_xy[None], axis=-1))
        ok.append(hits)
    return np.array(d), np.array(ok)


def _log_sech(d, c_log, sigma):
    x = np.abs(0.5 * np.pi * sigma * d)
    return c_log - np.log(2.0) - (x + np.log1p(np.exp(-2.0 * x)) - np.log(2.0))


def _log_lamb(d, p_log, m, h):
    return p_log + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h) - 0.5 * (m + 3.0) * np.log(d * d + h * h)


def _path_log_model(kind, d, scale_log, shape, h, offset):
    """log mean_t exp(f(d_t) + offset_t) over the path axis -2 of (S, T, K) (T = 1: f + offset)."""
    f = _log_sech(d, scale_log, shape) if kind == "sech" else _log_lamb(d, scale_log, shape, h)
    if offset is not None:
        f = f + offset
    if f.shape[-2] == 1:
        return f[..., 0, :]
    fm = f.max(axis=-2, keepdims=True)
    return (fm + np.log(np.mean(np.exp(f - fm), axis=-2, keepdims=True)))[..., 0, :]


def _fit_law(amp, amp_sigma, d_m, height_m, kind, *, min_snr, loss, f_scale, offset, log_sigma_floor,
             bounce=None, albedo_max=0.95, albedo_prior=None, weight_amp=None):
    """``fit_led_parameters``' fit; ``bounce`` (S[, T], K): the unit-albedo bounce-to-direct ratio
    R_k of ``vlp.multipath`` at each sample's floor path, whose wall albedo rho (one per room,
    rho = albedo_max / (1 + e^-z)) is then fitted with the law: offset + log(1 + rho R);
    ``albedo_prior`` (mean, std): one more residual (rho - mean) / std (``BounceFitConfig``).
    ``weight_amp`` (S, K): the amplitudes the weights and the ``min_snr`` selection are computed
    from (None: the measured ones; ``_fit_models_bounce`` passes the previous round's model
    prediction, ``BounceFitConfig.model_weights``).
    Returns (scale_rel, shape, rms, rho or None)."""
    a = np.asarray(amp, float)
    aw = a if weight_amp is None else np.asarray(weight_amp, float)
    s_amp = np.asarray(amp_sigma, float)
    if np.any(log_sigma_floor):
        s_amp = np.sqrt(s_amp * s_amp + (log_sigma_floor * aw) ** 2)
    w = np.where(a > 0, amplitude_weights(aw, s_amp, min_snr), 0.0)
    y = np.log(np.maximum(a, _TINY))
    d = np.asarray(d_m, float)
    if d.ndim == 2:
        d = d[:, None, :]
    off = None if offset is None else np.asarray(offset, float).reshape(d.shape)
    rb = None if bounce is None else np.asarray(bounce, float).reshape(d.shape)
    h = np.asarray(height_m, float)
    K = a.shape[1]
    keep = np.sum(w > 0, axis=1) >= 2
    a, w, y, d = a[keep], w[keep], y[keep], d[keep]
    off = None if off is None else off[keep]
    rb = None if rb is None else rb[keep]
    if len(a) < K:
        raise ConfigError(f"calibration needs more samples: {len(a)} usable (window, POI) pairs")
    w2 = w * w

    def unpack(x):
        scale_log = np.concatenate([[0.0], x[: K - 1]])
        return scale_log, np.exp(x[K - 1:2 * K - 1])

    def offset_of(x):
        if rb is None:
            return off
        c = np.log1p(albedo_max / (1.0 + np.exp(-x[-1])) * rb)
        return c if off is None else off + c

    def fun(x):
        scale_log, shape = unpack(x)
        e = y - _path_log_model(kind, d, scale_log, shape, h, offset_of(x))
        lg = (w2 * e).sum(1) / np.maximum(w2.sum(1), _TINY)
        r = (w * (e - lg[:, None])).ravel()
        if rb is not None and albedo_prior is not None:
            r = np.append(r, (albedo_max / (1.0 + np.exp(-x[-1])) - albedo_prior[0]) / albedo_prior[1])
        return r

    best = None
    scan = np.geomspace(0.1, 5.0, 15) if kind == "sech" else np.geomspace(0.3, 20.0, 15)
    for sc in scan:  # common spread first: the cost is not convex in it
        x0 = np.concatenate([np.zeros(K - 1), np.full(K, np.log(sc))] + ([[0.0]] if rb is not None else []))
        c = float(np.sum(fun(x0) ** 2))
        if best is None or c < best[0]:
            best = (c, x0)
    sol = least_squares(fun, best[1], method="trf", x_scale="jac", loss=loss, f_scale=f_scale,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    scale_log, shape = unpack(sol.x)
    n_used = max(int(np.sum(w > 0)) - len(a) - (2 * K - 1) - (rb is not None), 1)
    res = sol.fun[:-1] if (rb is not None and albedo_prior is not None) else sol.fun
    rms = float(np.sqrt(np.sum(res**2) / n_used))
    rho = None if rb is None else float(albedo_max / (1.0 + np.exp(-sol.x[-1])))
    return np.exp(scale_log), shape, rms, rho


def fit_led_parameters(amp: np.ndarray, amp_sigma: np.ndarray, d_m: np.ndarray, height_m: np.ndarray,
                       kind: str, *, min_snr: float = 2.0, loss: str = "linear", f_scale: float = 3.0,
                       offset: np.ndarray | None = None, log_sigma_floor: float | np.ndarray = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """(scale_rel (K,), shape (K,), rms) of one model from (S, K) samples, one free gain per row.

    ``d_m``: (S, K) distances, or (S, T, K) along each sample's path (the model is then the
    path mean, module docstring); ``offset``: log-amplitude term added to the law at each
    (sample[, instant], LED), e.g. the multipath correction; ``log_sigma_floor``: model-error
    std (scalar or (S, K)) added to the noise of log A in the weights.
    ``loss``/``f_scale``: scipy ``least_squares`` robust loss on the whitened residuals
    (``"soft_l1"`` for real walks with shadows and smeared windows; ``"linear"`` is exact on
    noiseless data).
    """
    return _fit_law(amp, amp_sigma, d_m, height_m, kind, min_snr=min_snr, loss=loss, f_scale=f_scale,
                    offset=offset, log_sigma_floor=log_sigma_floor)[:3]


@dataclass(frozen=True)
class CalibrationSamples:
    """(window, POI) samples with known geometry: amplitudes (S, K) and their noise, each
    sample's floor path (S, T, 2) and LED distances along it (S, T, K), and how far its floor
    point moved over the window (S,) (0 for static samples)."""

    amplitude: np.ndarray
    amplitude_sigma: np.ndarray
    path_xy_m: np.ndarray
    path_d_m: np.ndarray
    motion_m: np.ndarray
    window: np.ndarray | None = None  # (S,) window index of each sample (cross-validation groups)

    def subset(self, mask: np.ndarray) -> "CalibrationSamples":
        return CalibrationSamples(self.amplitude[mask], self.amplitude_sigma[mask], self.path_xy_m[mask],
                                  self.path_d_m[mask], self.motion_m[mask],
                                  None if self.window is None else self.window[mask])


def _log_sigma_model(y_res: np.ndarray, rel_noise: np.ndarray, used: np.ndarray, K: int) -> float:
    """Robust std of the unwhitened gain-projected log residuals beyond the amplitude noise."""
    r = y_res[used]
    if r.size < 8:
        return 0.0
    var = (1.4826 * np.median(np.abs(r))) ** 2 * K / max(K - 1, 1)  # the gain absorbs 1 of K
    return float(np.sqrt(max(var - float(np.median(rel_noise[used] ** 2)), 0.0)))


def _error_floor(res: np.ndarray, rel_noise: np.ndarray, used: np.ndarray, motion_m: np.ndarray,
                 n_bins: int = 6) -> np.ndarray:
    """(S, K) model-error std of log A per LED as a step function of the window's floor motion
    (quantile bins): a walking window smears the footprint and leaks the moving DC level into
    the low LED bins (LED 0's aliased 1 Hz above all), so its error grows with the motion."""
    S, K = res.shape
    edges = np.quantile(motion_m, np.linspace(0.0, 1.0, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, motion_m, side="right") - 1, 0, n_bins - 1)
    out = np.zeros((S, K))
    for b in range(n_bins):
        rows = idx == b
        for k in range(K):
            u = used[rows, k]
            r = res[rows, k][u]
            if r.size < 8:
                continue
            var = (1.4826 * np.median(np.abs(r))) ** 2 * K / max(K - 1, 1)
            out[rows, k] = np.sqrt(max(var - float(np.median(rel_noise[rows, k][u] ** 2)), 1e-6))
    return out


def fit_models(samples: CalibrationSamples, room: Room, *, min_snr: float = 2.0, loss: str = "linear",
               multipath: MultipathFitConfig | None = MultipathFitConfig(), rounds: int = 2,
               still_m: float = 0.15) -> LedCalibration:
    """Both laws' per-LED parameters, each with its multipath correction and model error.

    ``multipath`` None: the laws only (the pre-correction calibration); a
    ``vlp.multipath.BounceFitConfig``: the physical one-bounce wall term instead of the learnt
    P-spline (``_fit_models_bounce``).  ``still_m``: the model
    error is measured on samples whose floor point moved less than this (the estimator's case
    for a phone held still; walking windows also carry the smearing of the motion).
    """
    if isinstance(multipath, BounceFitConfig):
        return _fit_models_bounce(samples, room, multipath, min_snr=min_snr, loss=loss, rounds=rounds,
                                  still_m=still_m)
    a, s = samples.amplitude, samples.amplitude_sigma
    h = room.led_positions_m[:, 2]
    K = a.shape[1]
    y = np.log(np.maximum(a, _TINY))
    rel = np.asarray(s, float) / np.maximum(a, _TINY)
    out, info = {}, {}
    for kind in ("sech", "lambertian"):
        corr, sigma_floor, offset, kinfo = None, 0.0, None, {}
        grid = None if multipath is None else empty_correction(room.floor_bounds_m, K, multipath.step_m)
        n_rounds = max(1, rounds)
        for it in range(n_rounds):
            scale, shape, rms = fit_led_parameters(a, s, samples.path_d_m, h, kind, min_snr=min_snr, loss=loss,
                                                   offset=offset, log_sigma_floor=sigma_floor)
            scale_log = np.log(scale)
            f_t = (_log_sech(samples.path_d_m, scale_log, shape) if kind == "sech"
                   else _log_lamb(samples.path_d_m, scale_log, shape, h))  # (S, T, K)
            if multipath is not None:
                s_in = np.sqrt(s * s + (sigma_floor * a) ** 2)
                w = amplitude_weights(a, s_in, min_snr)
                fbar = _path_log_model(kind, samples.path_d_m, scale_log, shape, h, None)
                pi = np.exp(f_t - f_t.max(axis=1, keepdims=True))
                pi /= pi.sum(axis=1, keepdims=True)  # (S, T, K) weights along the path
                rows = grid.design(samples.path_xy_m)  # (S, T, nb)
                phi = np.einsum("stk,stb->skb", pi, rows)
                if multipath.max_motion_m is not None:
                    w = w * (samples.motion_m < multipath.max_motion_m)[:, None]
                corr, kinfo = fit_floor_correction(y - fbar, w, phi, grid, multipath, groups=samples.window)
                offset = corr.log_factor(samples.path_xy_m)  # (S, T, K)
            pred = _path_log_model(kind, samples.path_d_m, scale_log, shape, h, offset)
            w = amplitude_weights(a, s, min_snr)
            used = (w > 0) & (np.sum(w > 0, axis=1, keepdims=True) >= 2)
            e = np.where(used, y - pred, 0.0)
            # gain projected out with the noise weights of this round
            s_in = np.sqrt(s * s + (sigma_floor * a) ** 2)
            ww = amplitude_weights(a, s_in, min_snr) ** 2
            lg = (ww * e).sum(1) / np.maximum(ww.sum(1), _TINY)
            res = e - lg[:, None]
            still = (samples.motion_m < still_m)[:, None] & used
            sigma_all = _log_sigma_model(res, rel, used, K)
            sigma_still = _log_sigma_model(res, rel, still, K) if np.sum(still) >= 8 else sigma_all
            sigma_floor = _error_floor(res, rel, used, samples.motion_m)  # the weights of the next round
        wn = amplitude_weights(a, s, min_snr) * used
        n_used = max(int(np.sum(wn > 0)) - int(np.sum(np.any(wn > 0, axis=1))) - (2 * K - 1), 1)
        rms = float(np.sqrt(np.sum((wn * res) ** 2) / n_used))  # whitened by the noise alone
        kinfo = dict(kinfo, rms=rms, log_sigma_all=sigma_all, log_sigma_still=sigma_still,
                     still_samples=int(np.sum(np.any(still, axis=1))))
        out[kind] = (scale, shape, rms, corr, sigma_still)
        info[kind] = kinfo
    (c, sig, rs, cs, ss), (pw, m, rl, cl, sl) = out["sech"], out["lambertian"]
    return LedCalibration(c, sig, pw, m, rs, rl, int(len(a)), cs, cl, ss, sl, info)


def _residual_stats(kind, samples, scale, shape, h, offset, sigma_floor, min_snr, still_m):
    """Gain-projected log residuals of one fitted law and the model-error figures of
    ``fit_models``: (rms whitened by the noise alone, log_sigma over all / still samples, the
    next round's error floor (S, K), used (S, K))."""
    a, s = samples.amplitude, samples.amplitude_sigma
    K = a.shape[1]
    y = np.log(np.maximum(a, _TINY))
    rel = np.asarray(s, float) / np.maximum(a, _TINY)
    pred = _path_log_model(kind, samples.path_d_m, np.log(scale), shape, h, offset)
    w = amplitude_weights(a, s, min_snr)
    used = (w > 0) & (np.sum(w > 0, axis=1, keepdims=True) >= 2)
    e = np.where(used, y - pred, 0.0)
    ww = amplitude_weights(a, np.sqrt(s * s + (sigma_floor * a) ** 2), min_snr) ** 2
    res = e - ((ww * e).sum(1) / np.maximum(ww.sum(1), _TINY))[:, None]
    still = (samples.motion_m < still_m)[:, None] & used
    sigma_all = _log_sigma_model(res, rel, used, K)
    sigma_still = _log_sigma_model(res, rel, still, K) if np.sum(still) >= 8 else sigma_all
    wn = w * used
    n_used = max(int(np.sum(wn > 0)) - int(np.sum(np.any(wn > 0, axis=1))) - (2 * K - 1), 1)
    rms = float(np.sqrt(np.sum((wn * res) ** 2) / n_used))
    return rms, sigma_all, sigma_still, _error_floor(res, rel, used, samples.motion_m), int(np.sum(np.any(still, axis=1)))


def predicted_amplitudes(kind: str, samples: CalibrationSamples, scale: np.ndarray, shape: np.ndarray,
                         h: np.ndarray, offset: np.ndarray | None, min_snr: float) -> np.ndarray:
    """(S, K) the fitted law's amplitude of every sample and LED, each sample's gain being the
    weighted mean log residual over its LEDs (weights from the measured amplitudes).

    The weights of log A are A / s; computed from the measured A they grow with the noise's own
    upward excursions (and the ``min_snr`` cut keeps a low-SNR sample only when its noise pushed
    it up), so a weighted fit leans toward the weak, far amplitudes' positive errors.  Weights
    from the model's prediction do not (iteratively reweighted least squares)."""
    a, s = samples.amplitude, samples.amplitude_sigma
    pred = _path_log_model(kind, samples.path_d_m, np.log(scale), shape, h, offset)
    w2 = amplitude_weights(a, s, min_snr) ** 2
    e = np.where(w2 > 0, np.log(np.maximum(a, _TINY)) - pred, 0.0)
    gain = (w2 * e).sum(1) / np.maximum(w2.sum(1), _TINY)
    return np.exp(pred + gain[:, None])


def _fit_models_bounce(samples: CalibrationSamples, room: Room, config: BounceFitConfig, *, min_snr: float,
                       loss: str, rounds: int, still_m: float) -> LedCalibration:
    """``fit_models`` with the one-bounce wall term of ``vlp.multipath`` (one wall albedo rho for
    the room).  The Lambertian law first: per round the ratio map R_k for the current orders m_k
    (``bounce_map``), then (P_k, m_k, rho) fitted together (``_fit_law``), then the weights' error
    floor.  The stored correction c_k = log(1 + rho R_k) (``bounce_correction``) is then the
    offset of the sech law (a sech 'fixture' has no radiation pattern to light the walls with,
    so it borrows the Lambertian one).  Both laws' ``*_correction`` hold that c_k, so the
    estimator applies it when ``VlpConfig.multipath_correction`` is on."""
    if config.max_motion_m is not None:
        samples = samples.subset(samples.motion_m < config.max_motion_m)
    a, s = samples.amplitude, samples.amplitude_sigma
    led = room.led_positions_m
    h = led[:, 2]
    wall_h = float(config.wall_height_m or room.ceiling_height_m)
    bounds = np.asarray(room.floor_bounds_m, float)
    _, m, _ = fit_led_parameters(a, s, samples.path_d_m, h, "lambertian", min_snr=min_snr, loss=loss)
    sigma_floor, rho, history, a_weight = 0.0, 0.0, [], None
    for _ in range(max(1, rounds)):
        bmap = bounce_map(led, m, bounds, wall_h, config.map_step_m, config.patch_m)
        pw, m, _, rho = _fit_law(a, s, samples.path_d_m, h, "lambertian", min_snr=min_snr, loss=loss, f_scale=3.0,
                                 offset=None, log_sigma_floor=sigma_floor, bounce=bmap(samples.path_xy_m),
                                 albedo_max=config.albedo_max, albedo_prior=config.albedo_prior, weight_amp=a_weight)
        offset = np.log1p(rho * bmap(samples.path_xy_m))
        _, _, _, sigma_floor, _ = _residual_stats("lambertian", samples, pw, m, h, offset, sigma_floor, min_snr, still_m)
        if config.model_weights:
            a_weight = predicted_amplitudes("lambertian", samples, pw, m, h, offset, min_snr)
        history.append(round(rho, 4))
    bmap = bounce_map(led, m, bounds, wall_h, config.map_step_m, config.patch_m)
    corr = bounce_correction(bmap, rho, bounds, config.spline_step_m)
    offset = corr.log_factor(samples.path_xy_m)
    out, info = {}, {}
    for kind in ("lambertian", "sech"):
        sf = sigma_floor
        if kind == "lambertian":
            scale, shape = pw, m
        else:
            sf = 0.0
            for _ in range(max(1, rounds)):
                scale, shape, _ = fit_led_parameters(a, s, samples.path_d_m, h, "sech", min_snr=min_snr, loss=loss,
                                                     offset=offset, log_sigma_floor=sf)
                _, _, _, sf, _ = _residual_stats("sech", samples, scale, shape, h, offset, sf, min_snr, still_m)
        rms, s_all, s_still, _, n_still = _residual_stats(kind, samples, scale, shape, h, offset, sf, min_snr, still_m)
        out[kind] = (scale, shape, rms, corr, s_still)
        info[kind] = {"rms": rms, "log_sigma_all": s_all, "log_sigma_still": s_still, "still_samples": n_still}
    info["bounce"] = {"wall_albedo": rho, "wall_height_m": wall_h, "albedo_per_round": history,
                      "patch_m": config.patch_m, "spline_step_m": config.spline_step_m,
                      "albedo_prior": None if config.albedo_prior is None else list(config.albedo_prior)}
    (c, sig, rs, cs, ss), (pw, m, rl, cl, sl) = out["sech"], out["lambertian"]
    return LedCalibration(c, sig, pw, m, rs, rl, int(len(a)), cs, cl, ss, sl, info)


def calibrate_from_amplitudes(amp: np.ndarray, amp_sigma: np.ndarray,
                              poses: list[tuple[np.ndarray, np.ndarray]], camera: CameraModel,
                              pixels_undist_px: np.ndarray, room: Room, *, min_snr: float = 2.0,
                              sample_mask: np.ndarray | None = None, loss: str = "linear",
                              multipath: MultipathFitConfig | None = MultipathFitConfig()) -> LedCalibration:
    """Both models' per-LED parameters (and multipath corrections) from (W, P, K) amplitudes at
    W known static body poses."""
    d, hits = true_distances(camera, poses, pixels_undist_px, room)
    mask = hits if sample_mask is None else hits & sample_mask
    xy = np.array([floor_points_from_pose(camera, p, R, pixels_undist_px)[0][:, :2] for p, R in poses])
    samples = CalibrationSamples(np.asarray(amp, float)[mask], np.asarray(amp_sigma, float)[mask],
                                 xy[mask][:, None, :], d[mask][:, None, :], np.zeros(int(mask.sum())),
                                 np.nonzero(mask)[0])
    return fit_models(samples, room, min_snr=min_snr, loss=loss, multipath=multipath)


def calibrated_room(room: Room, cal: LedCalibration) -> Room:
    """A copy of ``room`` whose LEDs carry ``cal`` under their ``calibration`` key."""
    leds = []
    for k, led in enumerate(room.leds):
        entry = {
            "sech_c_rel": float(cal.sech_c_rel[k]),
            "sech_sigma_per_m": float(cal.sech_sigma_per_m[k]),
            "lambertian_power_rel": float(cal.lambertian_power_rel[k]),
            "lambertian_m": float(cal.lambertian_m[k]),
            "sech_rms": float(cal.sech_rms),
            "lambertian_rms": float(cal.lambertian_rms),
            "preferred_model": cal.preferred_model,
            "samples": int(cal.samples),
        }
        for kind in ("sech", "lambertian"):
            corr = getattr(cal, f"{kind}_correction")
            if corr is not None:
                entry.update(corr.led_entry(k, kind))
            entry[f"{kind}_log_sigma_model"] = round(float(getattr(cal, f"{kind}_log_sigma_model")), 5)
        bounce = (cal.info or {}).get("bounce")
        if bounce is not None:  # the correction is the physical one-bounce term (vlp.multipath)
            entry["multipath_model"] = "bounce"
            entry["multipath_wall_albedo"] = round(float(bounce["wall_albedo"]), 5)
        leds.append(replace(led, calibration=entry))
    return replace(room, leds=tuple(leds))


def _interpolate_poses(gt, t_ns: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    t = gt.t_ns.astype(float)
    tq = np.clip(np.asarray(t_ns, float), t[0], t[-1])
    p = np.column_stack([np.interp(tq, t, gt.p_m[:, i]) for i in range(3)])
    rots = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]])
    R = Slerp(t, rots)(tq).as_matrix()
    return [(p[i], R[i]) for i in range(len(tq))]


def calibration_samples(recording: Recording, config: VlpConfig = VlpConfig(), *, room: Room | None = None,
                        hop: int | None = None, poi_layout: str | None = None,
                        path_samples: int = 11, detrend_degree: int | None = 2,
                        saturation_mask: bool = False, poses: Trajectory | None = None,
                        span_slack_ns: int | None = None, logged_means: np.ndarray | None = None) -> CalibrationSamples:
    """Every (window, POI) sample of a walk with ground truth whose ray hits the floor inside the
    room's floor bounds throughout the window, with its floor path at ``path_samples`` instants (module docstring).

    Windows every ``hop`` frames (default N / 2); ``poi_layout`` overrides ``config.poi_layout``
    (the calibration may use more POIs than the tracker: more floor per window);
    ``detrend_degree``: polynomial trend fitted with the sinusoids (``detrended_amplitudes``;
    None: the estimator's own ``batch_amplitudes``); ``saturation_mask``: each window's POI means
    over the pixels that never reach the top code in that window (``saturation_masked_means``;
    with ``detrend_degree`` None the fit is then ``detrended_amplitudes`` of degree 0).
    ``poses``: the body poses to use instead of the recording's ground truth (a tracker's
    trajectory with attitude: self-calibration, module docstring).  Like the ground truth,
    its end poses hold before its first and after its last stamp; ``span_slack_ns`` (with
    ``poses``) leaves out instead the windows more than that outside its span.
    ``logged_means``: the (frames, POIs) means of every frame taken with this layout, POI size and
    linearisation (a log's: ``tools.pipeline.logged_poi_intensities``); the frames are then not
    decoded (and ``saturation_mask``, which needs their pixels, is refused).
    """
    room = room if room is not None else recording.room
    cam, frames = recording.camera, recording.frames
    gt = recording.groundtruth if poses is None else poses
    if room is None or cam is None or frames is None:
        raise ConfigError("calibration needs cam0 and a room")
    if poses is not None and poses.q_wxyz is None:
        raise ConfigError(f"calibration poses {poses.name!r}: a position-only trajectory (the rays need the attitude)")
    if gt is None or len(gt) < 2:
        raise ConfigError("calibration needs state_groundtruth_estimate0 (known poses)" if poses is None
                          else f"calibration poses {poses.name!r}: fewer than two poses")
    if path_samples < 1:
        raise ConfigError(f"path_samples must be >= 1, got {path_samples}")
    N = config.window_frames
    hop = hop or max(1, N // 2)
    layout = layout_from_config(poi_layout or config.poi_layout, config.poi_size_px, cam.resolution)
    lut = None
    x = np.empty((len(frames), len(layout)))
    patches, index, max_code = None, None, 255
    if logged_means is not None:
        if saturation_mask:
            raise ConfigError("the saturation mask needs the frames' pixels, not logged POI means")
        x = np.asarray(logged_means, dtype=float)
        if x.shape != (len(frames), len(layout)):
            raise ConfigError(f"logged POI means of shape {x.shape}: expected {(len(frames), len(layout))} "
                              f"(frames, POIs of {layout_name(config, poi_layout)})")
    for i in range(len(frames) if logged_means is None else 0):
        fr = frames.load(i)
        if config.linearize and lut is None:
            lut = linearisation_lut(8 if fr.dtype == np.uint8 else 16, cam.tone_curve)
        x[i] = poi_means(fr, layout, lut if config.linearize else None)
        if saturation_mask:
            if patches is None:
                index = patch_index(layout, fr.shape[1])
                patches = np.empty((len(frames),) + index.shape, fr.dtype)
                max_code = int(np.iinfo(fr.dtype).max)
            patches[i] = np.ravel(fr).take(index)
    if saturation_mask:
        ends = window_setup(room, cam, config, len(x), hop)[-1]
        wx, _ = saturation_masked_means(patches, ends, N, max_code, lut if config.linearize else None)
        amp, sig, ends = detrended_amplitudes(x, frames.t_ns, room, cam, config, hop, detrend_degree or 0, window_x=wx)
    elif detrend_degree is None:
        amp, sig, ends = batch_amplitudes(x, frames.t_ns, room, cam, config, hop)
    else:
        amp, sig, ends = detrended_amplitudes(x, frames.t_ns, room, cam, config, hop, detrend_degree)
    t = frames.t_ns.astype(np.int64)
    exp_ns = int(round((cam.exposure_s or 0.0) * 1e9))
    rows_ns = layout.patch_centers_px[:, 1] * cam.line_time_s * 1e9  # rolling shutter, per POI
    uv = undistort_pixels(cam, layout.patch_centers_px)
    led_xy = room.led_positions_m[:, :2]
    W, P = len(ends), len(layout)
    frac = np.linspace(0.0, 1.0, path_samples) if path_samples > 1 else np.array([0.5])
    # instants across each window: first .. last frame's mid-exposure (mean POI row)
    t_first, t_last = t[ends - N + 1].astype(float), t[ends].astype(float)
    tq = (t_first[:, None] + frac[None] * (t_last - t_first)[:, None] + exp_ns / 2
          + float(np.mean(rows_ns))).ravel()
    pose_list = _interpolate_poses(gt, tq)
    pts = np.empty((W * path_samples, P, 2))
    hits = np.empty((W * path_samples, P), dtype=bool)
    for i, (p, R) in enumerate(pose_list):
        f, hh = floor_points_from_pose(cam, p, R, uv)
        pts[i], hits[i] = f[:, :2], hh
    pts = pts.reshape(W, path_samples, P, 2).transpose(0, 2, 1, 3)  # (W, P, T, 2)
    lo, hi = np.asarray(room.floor_bounds_m, float)
    inside = np.all((pts >= lo) & (pts <= hi), axis=-1)  # (W, P, T): a ray past the walls sees a wall
    hits = hits.reshape(W, path_samples, P).transpose(0, 2, 1).all(axis=-1) & inside.all(axis=-1)  # (W, P)
    if poses is not None and span_slack_ns is not None:  # only windows within the track's span (+- the slack)
        shift = exp_ns / 2 + float(np.mean(rows_ns))  # (tq's own offset)
        spanned = ((t_first + shift >= float(gt.t_ns[0]) - span_slack_ns)
                   & (t_last + shift <= float(gt.t_ns[-1]) + span_slack_ns))
        hits &= spanned[:, None]
    motion = np.linalg.norm(pts[:, :, -1] - pts[:, :, 0], axis=-1)
    d = np.linalg.norm(pts[..., None, :] - led_xy[None, None, None], axis=-1)  # (W, P, T, K)
    return CalibrationSamples(amp[hits], sig[hits], pts[hits], d[hits], motion[hits], np.nonzero(hits)[0])


def calibrate_recording(recording: Recording, config: VlpConfig = VlpConfig(), *,
                        room: Room | None = None, hop: int | None = None,
                        max_motion_m: float | None = None, loss: str = "soft_l1",
                        poi_layout: str | None = None, path_samples: int = 11, detrend_degree: int | None = 2,
                        multipath: MultipathFitConfig | None = MultipathFitConfig(),
                        saturation_mask: bool = False, max_extent_m: float | None = None,
                        poses: Trajectory | None = None, span_slack_ns: int | None = None,
                        logged_means: np.ndarray | None = None) -> LedCalibration:
    """``refrec calibrate``: per-LED parameters from a walk with ground truth (or with ``poses``,
    a trajectory used in its place: ``calibration_samples``).

    ``calibration_samples`` (motion-aware: every window is used) then ``fit_models``.
    ``max_motion_m``: keep only samples whose true floor point moves less than this over the
    window (None: all; the pre-motion-aware calibration needed 0.15-0.3 m on walks).
    ``multipath`` None fits the attenuation laws alone (no correction).  ``max_extent_m``: only
    the static windows (``still_window_mask``: every POI's floor path within this diameter), for
    stop-and-go walks (``paper-calib-stops``).
    """
    room = room if room is not None else recording.room
    samples = calibration_samples(recording, config, room=room, hop=hop, poi_layout=poi_layout,
                                  path_samples=path_samples, detrend_degree=detrend_degree,
                                  saturation_mask=saturation_mask, poses=poses,
                                  span_slack_ns=span_slack_ns, logged_means=logged_means)
    if max_motion_m is not None:
        samples = samples.subset(samples.motion_m < max_motion_m)
    if max_extent_m is not None:
        samples = samples.subset(still_window_mask(samples.path_xy_m, samples.window, max_extent_m))
    return fit_models(samples, room, min_snr=config.min_snr, loss=loss, multipath=multipath)


def write_calibrated_room(path: str | Path, room: Room, cal: LedCalibration) -> Path:
    """Write ``calibrated_room(room, cal)`` as room.yaml (``datasets.recording.write_room_yaml``)."""
    from datasets.recording import write_room_yaml  # the I/O edge; imported only when writing

    out = Path(path)
    write_room_yaml(out, calibrated_room(room, cal))
    return out
