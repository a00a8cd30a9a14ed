"""Tracker-aided, motion-aware VLP: one window's pose fitted with the filter's help (issue 3-5).

A walking phone moves ~1.2 m during a 1-s DFT window (N = 50 frames at 50 fps; the 101 Hz LED
aliases to 1 cycle per window, so the window cannot be much shorter).  The static estimators
(``vlp.estimator``) fit each window as if the phone stood at the window's centre.  Here the
filter (``fusion.pdr_filter.PdrFilter``) supplies what it knows well over one second, the
*relative* motion, and the fit estimates the centre pose:

- motion (``WindowMotion``): at T instants t_j of the window, the displacement
  dp_j = p(t_j) - p(t_c) (world frame, from the filter's step states) and the body rotation
  dR_j = R(t_c)^T R(t_j) (from the AHRS: gyro integration is good to well below a degree over 1 s);
  the pose at t_j is then (p_c + Q dp_j, R_c dR_j), Q = R_c R_pred^T the correction of the
  predicted attitude (so a corrected heading turns the path with it);
- window model (as ``vlp.calibration`` models a moving window for the calibration): POI i's
  amplitude of LED k is its gain g_i times the mean of the LED's light along the POI's floor
  path, log A_ik = log g_i + log sum_j w_j A_k(d_ijk), w_j = 1 / T (a rectangular DFT window's
  coefficient of a slowly varying envelope is the envelope's mean over the window, to first
  order; ``vlp.calibration._path_log_model``); the gains are projected out in closed form
  (variable projection, as ``vlp.joint``);
- prior (``PosePrior``): the filter's predicted centre pose is the start (no mirror or
  yaw-rotated starts: the prior sits in the right basin), the AHRS gravity direction a residual
  (R_c^T e_z - up) / sigma_up (the tilt), and optionally the predicted position a residual with
  its covariance.  With the position prior in the fit the fix handed to the filter is the
  *equivalent measurement* z = x + I_data^-1 I_prior (x - x_prior) with covariance I_data^-1
  (information form: the filter must not receive its own prediction back); without it
  (default) the fix is the data-and-gravity fit started from the prediction.

``fit_aided`` (pure) returns an ``AidedFit`` with the 6 x 6 covariance over [dp_world,
dtheta_body] (Gauss-Newton at the solution, scaled by the reduced chi-square when above 1), the
whitened residuals and the innovation's NIS against the prediction (optionally gated:
``AidedConfig.gate_probability``); a fit whose std exceeds ``AidedConfig.max_sigma_m`` is not
accepted.  ``AidedVlpEstimator`` runs it per window inside ``vlp.gated.run_gated_fusion``
(``aided=AidedConfig()``; ``refrec replay --config`` with ``{"fused_vlp": "aided"}``),
``FilterAid`` asks the filter for the prior and the motion.

Measured on the demo walk (paper-walk seed 1, the demo's calibrated room, tracker layout
spread:5x3, every 5th frame; scripts under out/aided/, not part of the package):
- with the TRUE centre pose as start and the true relative motion, per window (563): horizontal
  error p50 / p90 0.379 / 1.162 m, yaw p50 9.3 deg with this model; 0.441 / 1.249 m, 11.6 deg
  with a static window (``path_samples=1``); with the simulator's true fixtures instead of the
  calibration 0.437 m (static 0.472).  Session 5 took that apart (out/s5-walkvlp/SUMMARY.md,
  25 s of seed 1 re-rendered with one simulator effect off at a time): no physical effect
  explains it (any one off: 0.33-0.38 m p50), the motion ALONE does (every other effect off,
  noise-free: 1.10 / 1.92 m).  The cause was the spectrum's per-frame timing correction, which
  compares each new frame with the window's mean level and tones and reads a walking POI's
  drift as timing offsets (0.8 ms rms error against 0.22 ms of jitter);
  ``VlpConfig.timing_model="envelope"`` gives 0.160 / 0.700 m there (all effects) and
  0.254 / 1.117 m over the whole demo walk (seed 2: 0.259 / 1.078);
- in the loop (``refrec replay`` with ``{"fused_vlp": "aided"}``, handheld filter with
  ``fix_knots`` and the heading update): the loop's fixes have p90 0.40 m (unaided VLP 1.24 m),
  but the fused horizontal p90 / yaw p90 on seeds 1, 2, 3 is 0.505 / 4.79, 0.623 / 3.46,
  0.651 / 4.85 against 0.476 / 4.59, 0.422 / 2.37, 0.484 / 5.92 for the same loop with the
  unaided solve (``"loop"``): the aided fixes' errors are correlated over seconds and lean on
  the filter's own prediction, so more fixes do not help.  Hence the replay's default is
  ``fused_vlp="loop"``, not "aided".
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from datasets.errors import ConfigError
from datasets.frames import so3_exp
from datasets.records import CameraModel, PoseMeasurement

from .estimator import VlpResult
from .floorpoint import amplitude_weights
from .gated import FilterPredictor, GatedVlpEstimator, GatingConfig
from .ranging import LedModel, inflate_sigma, log_model_xy

_TINY = 1e-300


@dataclass(frozen=True)
class AidedConfig:
    """The aided solve and when it is used (units in the names).  The defaults of
    ``cov_scale``, ``max_sigma_m``, ``fallback_unaided`` and ``gate_probability`` were chosen
    on paper-walk seeds 1-2 with the demo's calibrated room (``vlp.gated.run_gated_fusion``
    with the handheld filter and ``fix_knots``).

    - ``path_samples``: instants T along each window (the calibration's 11).
    - ``up_sigma_rad``: std of the AHRS gravity direction in the fit (rad).
    - ``position_prior``: put the predicted position into the fit (then the fix is the
      equivalent measurement, module doc); ``z_sigma_m`` is the prior's height std.
    - ``height_prior``: a residual (z - z_pred) / z_sigma_m alone (the phone's height above
      the floor varies little while walking; it is part of the fix's information, unlike the
      horizontal prediction, which stays out of the fit).
    - ``max_prediction_sigma_m``: no aid from a filter whose horizontal std sqrt(tr P_xy) is
      larger (the window is then solved unaided, as before the first fix).
    - ``gate_probability``: chi-square (2 dof) gate on the horizontal innovation of the fit
      against the prediction; beyond it the fit is not accepted (left the prior's basin).
      None (default): the NIS is only reported (``AidedFit.nis``), the filter's own gate
      decides.  A gate here confirms the filter's errors: fits that disagree with a wrong
      prediction are dropped and those that agree are kept (paper-walk seed 2, fused p90
      0.795 m with a 0.999 gate, 0.605 m without; ``fix_knots``, fix floor 0.2 m).
    - ``loss`` / ``f_scale``: scipy robust loss on the whitened amplitude residuals.
    - ``max_nfev``: iterations of ``least_squares``; ``min_pois``: POIs with >= 2 LEDs needed.
    - ``detrend_order``: polynomial in time fitted with the tones (``vlp.gated``; 2 as the
      calibration's amplitudes, ``vlp.calibration.detrended_amplitudes``).
    - ``scale_cov``: multiply the covariance by the reduced chi-square when it exceeds 1.
    - ``wall_margin_m``: a POI whose floor path at the prior leaves the floor bounds by more
      than this is not used (``fit_aided``'s ``floor_bounds_m``).
    - ``cov_scale``: factor on the fit's covariance (its Gauss-Newton covariance ignores the
      model error's correlation over the floor: with the true prior and motion on the demo
      walk the median horizontal error was 0.38 m against a median sigma of 0.20 m).
    - ``max_sigma_m``: a fit whose horizontal std sqrt(tr cov_xy) (after ``cov_scale``)
      exceeds this is not accepted (reason "sigma"); None keeps every fit.
    - ``fallback_unaided``: a window whose fit is not accepted gets the unaided estimate
      (else no fix from that window).
    """

    path_samples: int = 11
    up_sigma_rad: float = 0.03
    position_prior: bool = False
    z_sigma_m: float = 0.3
    height_prior: bool = False
    max_prediction_sigma_m: float = 0.6
    gate_probability: float | None = None
    loss: str = "soft_l1"
    f_scale: float = 3.0
    max_nfev: int = 60
    min_pois: int = 4
    detrend_order: int = 2
    scale_cov: bool = True
    wall_margin_m: float = 0.0
    cov_scale: float = 4.0
    max_sigma_m: float | None = 0.3
    fallback_unaided: bool = False

    def __post_init__(self) -> None:
        if self.path_samples < 1:
            raise ConfigError(f"AidedConfig.path_samples must be >= 1, got {self.path_samples}")
        for name in ("up_sigma_rad", "z_sigma_m", "max_prediction_sigma_m", "f_scale", "cov_scale"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"AidedConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.gate_probability is not None and not 0 < self.gate_probability < 1:
            raise ConfigError("AidedConfig.gate_probability must lie in (0, 1) or be None")
        if self.loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise ConfigError(f"AidedConfig.loss: unknown scipy loss {self.loss!r}")
        if self.min_pois < 3 or self.max_nfev < 1:
            raise ConfigError("AidedConfig.min_pois must be >= 3 and max_nfev >= 1")
        if self.max_sigma_m is not None and not self.max_sigma_m > 0:
            raise ConfigError(f"AidedConfig.max_sigma_m must be > 0 or None, got {self.max_sigma_m!r}")
        if not 0 <= self.detrend_order <= 3:
            raise ConfigError(f"AidedConfig.detrend_order must be 0..3, got {self.detrend_order}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class WindowMotion:
    """Relative motion over one window at T instants (module doc): ``dp_world_m`` (T, 3)
    p(t_j) - p(t_c), ``dR_body`` (T, 3, 3) R(t_c)^T R(t_j), ``weights`` (T,) summing to 1."""

    dp_world_m: np.ndarray
    dR_body: np.ndarray
    weights: np.ndarray

    @classmethod
    def static(cls) -> "WindowMotion":
        return cls(np.zeros((1, 3)), np.eye(3)[None], np.ones(1))

    @classmethod
    def from_poses(cls, p_m: np.ndarray, R_world_from_body: np.ndarray, p_centre_m: np.ndarray,
                   R_centre: np.ndarray) -> "WindowMotion":
        """From absolute poses (T, 3), (T, 3, 3) at the instants and the centre pose."""
        p = np.asarray(p_m, float) - np.asarray(p_centre_m, float)
        dR = np.einsum("ji,tjk->tik", np.asarray(R_centre, float), np.asarray(R_world_from_body, float))
        return cls(p, dR, np.full(len(p), 1.0 / len(p)))


@dataclass(frozen=True)
class PosePrior:
    """The filter's prediction at the window centre: position and attitude, the position's
    (3, 3) covariance and the gravity direction in the body frame (None: no tilt prior)."""

    p_m: np.ndarray
    R_world_from_body: np.ndarray
    cov_p: np.ndarray
    up_in_body: np.ndarray | None = None


@dataclass(frozen=True)
class AidedFit:
    p_m: np.ndarray
    R_world_from_body: np.ndarray
    cov: np.ndarray  # (6, 6) [dp_world, dtheta_body], the amplitudes' and gravity's information only
    residuals: np.ndarray  # (P, K) whitened amplitude residuals, NaN unused
    log_gain: np.ndarray  # (P,)
    floor_points_m: np.ndarray  # (P, 3) at the window centre
    hits: np.ndarray  # (P,) every path instant's ray hits the floor
    cost: float
    rms: float  # RMS whitened amplitude residual
    nis: float  # horizontal innovation against the prior
    threshold: float
    accepted: bool
    reason: str  # "accepted" | "innovation" | "sigma" | "failed"

    def measurement(self, t_ns: int, arrival_t_ns: int) -> PoseMeasurement | None:
        if not self.accepted:
            return None
        return PoseMeasurement(int(t_ns), int(arrival_t_ns), self.p_m.copy(), self.R_world_from_body.copy(),
                               self.cov.copy(), source="vlp_aided")


def floor_points_batch(camera: CameraModel, p_m: np.ndarray, R_world_from_body: np.ndarray,
                       pixels_undist_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``vlp.joint.floor_points_from_pose`` for T poses at once: ((T, P, 3) points, (T, P) hits)."""
    p = np.asarray(p_m, float).reshape(-1, 3)
    R = np.asarray(R_world_from_body, float).reshape(-1, 3, 3)
    T_bc = camera.T_body_from_camera
    c_w = p + R @ T_bc[:3, 3]  # (T, 3)
    R_wc = R @ T_bc[:3, :3]
    fx, fy, cx, cy = camera.intrinsics
    uv = np.asarray(pixels_undist_px, float)
    rays_c = np.column_stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))])
    rays_w = np.einsum("tij,pj->tpi", R_wc, rays_c)  # (T, P, 3)
    dz = rays_w[..., 2]
    hits = (dz < -1e-9) & (c_w[:, 2:3] > 0)
    s = np.where(hits, -c_w[:, 2:3] / np.where(hits, dz, -1.0), 0.0)
    return c_w[:, None, :] + s[..., None] * rays_w, hits


def window_log_model(model: LedModel, camera: CameraModel, pixels_undist_px: np.ndarray, p_c: np.ndarray,
                     R_c: np.ndarray, motion: WindowMotion, Q_world: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log mean_j w_j A_k(path_ij) (P, K) at unit gain, hits (P,), centre floor points (P, 3)).

    The pose at instant j is (p_c + Q dp_j, R_c dR_j) (module doc; ``Q_world`` default I)."""
    dp = motion.dp_world_m if Q_world is None else motion.dp_world_m @ np.asarray(Q_world, float).T
    p = np.asarray(p_c, float)[None] + dp
    R = np.einsum("ij,tjk->tik", np.asarray(R_c, float), motion.dR_body)
    pts, hits = floor_points_batch(camera, p, R, pixels_undist_px)  # (T, P, 3)
    d = np.linalg.norm(pts[..., None, :2] - model.led_xy_m[None, None], axis=-1)  # (T, P, K)
    f = log_model_xy(model, pts[..., :2], d) + np.log(motion.weights)[:, None, None]
    fm = f.max(axis=0)
    out = fm + np.log(np.sum(np.exp(f - fm[None]), axis=0))
    centre = floor_points_batch(camera, p_c, R_c, pixels_undist_px)[0][0]
    return out, hits.all(axis=0), centre


def _on_floor(camera: CameraModel, pixels_undist_px: np.ndarray, prior: PosePrior, motion: WindowMotion,
              floor_bounds_m: np.ndarray, margin_m: float) -> np.ndarray:
    """(P,) bool: every instant's floor point of the POI at the prior lies within the floor
    bounds grown by ``margin_m`` (and its ray hits the floor)."""
    p = np.asarray(prior.p_m, float)[None] + motion.dp_world_m
    R = np.einsum("ij,tjk->tik", np.asarray(prior.R_world_from_body, float), motion.dR_body)
    pts, hits = floor_points_batch(camera, p, R, pixels_undist_px)
    lo, hi = np.asarray(floor_bounds_m, float)
    inside = np.all((pts[..., :2] >= lo - margin_m) & (pts[..., :2] <= hi + margin_m), axis=-1)
    return np.all(inside & hits, axis=0)


def _align_up(R0: np.ndarray, up_in_body: np.ndarray) -> np.ndarray:
    """R0 Q with the smallest body rotation Q making (R0 Q)^T e_z = up_in_body (Rodrigues)."""
    a = np.asarray(R0, float)[2]
    v = np.cross(up_in_body, a)
    s, c = np.linalg.norm(v), float(np.dot(up_in_body, a))
    if s < 1e-12:
        return np.asarray(R0, float).copy()
    return np.asarray(R0, float) @ so3_exp(v / s * np.arctan2(s, c))


def fit_aided(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray, camera: CameraModel,
              pixels_undist_px: np.ndarray, prior: PosePrior, motion: WindowMotion,
              config: AidedConfig = AidedConfig(), *, min_snr: float = 2.0, penalty: float = 10.0,
              floor_bounds_m: np.ndarray | None = None) -> AidedFit | None:
    """The window's centre pose from its (P, K) amplitudes, the relative motion and the prior
    (module doc).  ``amplitude_sigma`` is the measured noise (the model's ``log_sigma_model`` is
    added here, ``vlp.ranging.inflate_sigma``).  ``floor_bounds_m`` ((2, 2) lo, hi): POIs whose
    floor path at the prior leaves the floor by more than ``config.wall_margin_m`` are not used
    (their ray sees a wall, whose light the model does not describe).  None when fewer than
    ``config.min_pois`` POIs carry >= 2 LEDs above ``min_snr``."""
    a = np.asarray(amplitude, float)
    s = inflate_sigma(model, a, np.asarray(amplitude_sigma, float))
    w = amplitude_weights(a, s, min_snr)
    if floor_bounds_m is not None:
        w = w * _on_floor(camera, pixels_undist_px, prior, motion, floor_bounds_m, config.wall_margin_m)[:, None]
    if int(np.sum(np.sum(w > 0, axis=1) >= 2)) < config.min_pois:
        return None
    y = np.log(np.maximum(a, _TINY))
    uv = np.asarray(pixels_undist_px, float)
    w2 = w * w
    up = None
    R_pred = np.asarray(prior.R_world_from_body, float)
    if prior.up_in_body is not None:
        up = np.asarray(prior.up_in_body, float)
        up = up / np.linalg.norm(up)
    R_ref = R_pred if up is None else _align_up(R_pred, up)
    p_pred = np.asarray(prior.p_m, float)
    cov_prior = np.asarray(prior.cov_p, float)
    if config.position_prior:
        L_prior = np.linalg.cholesky(np.linalg.inv(cov_prior))  # I_prior = L L^T

    def data(x):
        p, R = x[:3], R_ref @ so3_exp(x[3:6])
        Q = R @ R_pred.T
        f, hits, _ = window_log_model(model, camera, uv, p, R, motion, Q)
        e = y - f
        lg = (w2 * e).sum(-1) / np.maximum(w2.sum(-1), _TINY)
        r = np.where(hits[:, None], w * (e - lg[:, None]), penalty * w)
        out = [r.ravel()]
        if up is not None:
            out.append((R[2] - up) / config.up_sigma_rad)
        if config.height_prior:
            out.append(np.array([(x[2] - p_pred[2]) / config.z_sigma_m]))
        return np.concatenate(out), lg, hits

    def fun(x):
        r = data(x)[0]
        if not config.position_prior:
            return r
        return np.concatenate([r, L_prior.T @ (x[:3] - p_pred)])

    x0 = np.concatenate([p_pred, np.zeros(3)])
    height = float(np.max(model.height_m))
    lo = np.array([-np.inf, -np.inf, 0.02, -np.pi, -np.pi, -np.pi])
    hi = np.array([np.inf, np.inf, height - 0.02, np.pi, np.pi, np.pi])
    x0 = np.clip(x0, lo + 1e-6, hi - 1e-6)
    try:
        sol = least_squares(fun, x0, loss=config.loss, f_scale=config.f_scale, x_scale="jac", bounds=(lo, hi),
                            xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=config.max_nfev)
    except ValueError:
        return None
    p, R = sol.x[:3], R_ref @ so3_exp(sol.x[3:6])
    r_data, lg, hits = data(sol.x)
    n_amp = a.size
    r_amp = r_data[:n_amp].reshape(a.shape)
    used = (w > 0) & hits[:, None]
    n_used = int(np.sum(used))
    dof = max(n_used - int(np.sum(np.any(used, axis=1))) - 6, 1)
    rms = float(np.sqrt(np.sum(r_amp[used] ** 2) / max(n_used, 1)))
    chi2_red = float(np.sum(r_amp[used] ** 2) / dof)

    def local(dx):  # the data residuals around the solution, attitude error local (R Exp(dtheta))
        p2, R2 = p + dx[:3], R @ so3_exp(dx[3:6])
        Q = R2 @ R_pred.T
        f, hh, _ = window_log_model(model, camera, uv, p2, R2, motion, Q)
        e = y - f
        g = (w2 * e).sum(-1) / np.maximum(w2.sum(-1), _TINY)
        rr = [np.where(hh[:, None], w * (e - g[:, None]), penalty * w).ravel()]
        if up is not None:
            rr.append((R2[2] - up) / config.up_sigma_rad)
        if config.height_prior:
            rr.append(np.array([(p2[2] - p_pred[2]) / config.z_sigma_m]))
        return np.concatenate(rr)

    J = np.empty((len(r_data), 6))
    for j in range(6):
        h = 1e-6
        dp_, dm_ = np.zeros(6), np.zeros(6)
        dp_[j], dm_[j] = h, -h
        J[:, j] = (local(dp_) - local(dm_)) / (2 * h)
    try:
        cov_data = np.linalg.inv(J.T @ J)  # the information of the fit's own weights
    except np.linalg.LinAlgError:
        cov_data = np.full((6, 6), np.inf)
    p_out = p.copy()
    if config.position_prior and np.all(np.isfinite(cov_data)):
        # equivalent measurement (module doc): z = x + I_data^-1 I_prior (x - x_prior), position block
        I_prior = np.zeros((6, 6))
        I_prior[:3, :3] = L_prior @ L_prior.T
        dx = np.concatenate([p - p_pred, np.zeros(3)])
        p_out = p + (cov_data @ (I_prior @ dx))[:3]
    cov = cov_data * (chi2_red if (config.scale_cov and chi2_red > 1.0) else 1.0) * config.cov_scale
    cov = 0.5 * (cov + cov.T)
    threshold = float("inf") if config.gate_probability is None else float(chi2.ppf(config.gate_probability, df=2))
    S = cov[:2, :2] + np.asarray(prior.cov_p, float)[:2, :2]
    innov = p_out[:2] - p_pred[:2]
    finite = bool(np.all(np.isfinite(cov)) and np.all(np.isfinite(p_out)))
    nis = float(innov @ np.linalg.solve(S, innov)) if finite else float("inf")
    if not (finite and np.all(hits | ~np.any(w > 0, axis=1)) and sol.status > 0):  # unused POIs may miss
        reason = "failed"
    elif nis > threshold:
        reason = "innovation"
    elif config.max_sigma_m is not None and not np.sqrt(max(float(np.trace(cov[:2, :2])), 0.0)) <= config.max_sigma_m:
        reason = "sigma"
    else:
        reason = "accepted"
    _, _, centre = window_log_model(model, camera, uv, p, R, WindowMotion.static())
    residuals = np.where(used, r_amp, np.nan)
    return AidedFit(p_out, R, cov, residuals, lg, centre, hits, float(sol.cost), rms, nis, threshold,
                    reason == "accepted", reason)


def window_instants_ns(t_first_ns: int, t_last_ns: int, camera: CameraModel, mean_row: float, n: int) -> np.ndarray:
    """``n`` instants from the first to the last frame's mid-exposure at the mean POI row (as
    ``vlp.calibration.calibration_samples`` places a window's path)."""
    exp_ns = (camera.exposure_s or 0.0) * 1e9
    frac = np.linspace(0.0, 1.0, n) if n > 1 else np.array([0.5])
    t = t_first_ns + frac * (t_last_ns - t_first_ns) + exp_ns / 2 + mean_row * camera.line_time_s * 1e9
    return np.round(t).astype(np.int64)


# -------------------------------------------------------------------------------------------
# the stateful shells: the filter's prior, the estimator per window


class FilterAid:
    """Prior and relative motion of a window from a ``fusion.pdr_filter.PdrFilter`` (set
    ``filter`` once it exists).  ``window(t_centre_ns, t_instants_ns)`` -> (PosePrior,
    WindowMotion), or None before the filter starts, while it is less sure than
    ``max_sigma_m`` (sqrt tr P_xy), off the floor bounds, or without a pose at every instant.
    Its ``__call__`` is the gate's predictor (``vlp.gated.FilterPredictor``)."""

    def __init__(self, max_sigma_m: float = 0.6, bounds_m: np.ndarray | None = None, z_sigma_m: float = 0.3) -> None:
        self._predictor = FilterPredictor(max_sigma_m, bounds_m)
        self.z_sigma_m = float(z_sigma_m)

    @property
    def filter(self):
        return self._predictor.filter

    @filter.setter
    def filter(self, value) -> None:
        self._predictor.filter = value

    def __call__(self, t_ns: int):
        return self._predictor(t_ns)

    def window(self, t_centre_ns: int, t_instants_ns: np.ndarray) -> tuple[PosePrior, WindowMotion] | None:
        if self.filter is None or self._predictor(int(t_centre_ns)) is None:
            return None
        pc, *poses = self.filter.poses_at([int(t_centre_ns)] + [int(t) for t in t_instants_ns])
        if pc is None:
            return None
        if any(q is None for q in poses):
            return None
        cov = np.zeros((3, 3))
        cov[:2, :2] = pc.cov_xy
        cov[2, 2] = self.z_sigma_m**2
        R_c = np.asarray(pc.R_world_from_body, float)
        prior = PosePrior(np.asarray(pc.p_m, float), R_c, cov, R_c[2].copy())
        motion = WindowMotion.from_poses(np.array([q.p_m for q in poses]),
                                         np.array([q.R_world_from_body for q in poses]), pc.p_m, R_c)
        return prior, motion


class AidedVlpEstimator(GatedVlpEstimator):
    """``vlp.gated.GatedVlpEstimator`` whose windows are solved by ``fit_aided`` when
    ``aid.window`` gives a prior (module doc), else (before the filter starts, an unsure
    filter, a calibration-free model, too few POIs) by the unaided estimate.  A fit beyond
    the innovation gate is replaced by the unaided estimate of the same window (the
    filter's own gate and re-anchoring then decide; a filter that went wrong can recover).
    ``fits``: (window centre, AidedFit | None) per aided window."""

    def __init__(self, room, camera, config, gating: GatingConfig, aid: FilterAid,
                 aided: AidedConfig = AidedConfig()):
        from dataclasses import replace

        super().__init__(room, camera, config, replace(gating, detrend_order=aided.detrend_order),
                         predictor=aid if (gating.predict or gating.materials) else None)
        self.aid = aid
        self.aided = aided
        self.fits: list[tuple[int, AidedFit | None]] = []

    def _solve(self, amp, amp_sigma, sel, phases_rad, centre, arrival, frames_ns):
        if self.calibration_free:
            return super()._solve(amp, amp_sigma, sel, phases_rad, centre, arrival, frames_ns)
        t_inst = window_instants_ns(frames_ns[0], frames_ns[1], self.camera, self._mean_row,
                                    self.aided.path_samples)
        w = self.aid.window(int(centre), t_inst)
        if w is None:
            return super()._solve(amp, amp_sigma, sel, phases_rad, centre, arrival, frames_ns)
        fit = fit_aided(self.model, amp, amp_sigma, self.camera, self.pixels_undist_px[sel], w[0], w[1],
                        self.aided, min_snr=self.config.min_snr, floor_bounds_m=self.room.floor_bounds_m)
        self.fits.append((int(centre), fit))
        if fit is None or not fit.accepted:
            if self.aided.fallback_unaided:
                return super()._solve(amp, amp_sigma, sel, phases_rad, centre, arrival, frames_ns)
            P = len(sel)
            return VlpResult(t_ns=int(centre), arrival_t_ns=int(arrival), method="aided", amplitudes=amp,
                             amplitude_sigma=amp_sigma, phases_rad=phases_rad,
                             floor_points_m=np.full((P, 3), np.nan), floor_cov_xy=np.full((P, 2, 2), np.nan),
                             poi_valid=np.zeros(P, bool), residuals=np.full(amp.shape, np.nan), p_m=None,
                             R_world_from_body=None, cov=None, reprojection_rms_px=float("nan"), accepted=False)
        P = len(sel)
        return VlpResult(t_ns=int(centre), arrival_t_ns=int(arrival), method="aided", amplitudes=amp,
                         amplitude_sigma=amp_sigma, phases_rad=phases_rad, floor_points_m=fit.floor_points_m,
                         floor_cov_xy=np.full((P, 2, 2), np.nan), poi_valid=fit.hits, residuals=fit.residuals,
                         p_m=fit.p_m, R_world_from_body=fit.R_world_from_body, cov=fit.cov,
                         reprojection_rms_px=float("nan"), accepted=True)
