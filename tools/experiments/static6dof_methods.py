"""static6dof, part 2: per-method estimation on shared windows, covariance checks and the
Cramer-Rao figures (split from ``static6dof``; names re-exported there).

``BEYOND`` lists the beyond-the-paper rows (layout, window length, gravity prior, model-error
weights, common-mode noise); ``_Runner`` resolves each method's room, model and floor grid once;
``_run_method`` runs one method over the windows of one rendering and ``_method_figures`` /
``consistency`` turn its errors and covariances into the JSON figures (module docstring of
``static6dof``)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from vlp.config import VlpConfig
from vlp.estimator import batch_amplitudes, estimate_from_amplitudes, resolve_led_model
from vlp.floorpoint import make_floor_grid
from vlp.joint import common_mode_from_subwindows, fit_joint, pose_crb
from vlp.ranging import inflate_sigma

from vlp.calibration import saturation_masked_means

from .common import AXES, T0_NS, StaticScene, p90_axes, pose_error, pose_from_ypr_deg


GRAVITY_NOISE_RAD = 0.01  # ~0.6 deg: a phone accelerometer averaged over a 1 s window at rest
COMMON_MODE_SUBWINDOWS = 4  # sub-windows per window for the common-mode estimate (200 -> 4 x 50 frames)
# beyond the paper's receiver: (poi_layout, window_frames, gravity prior, model-error weights,
# common-mode noise modelled)
BEYOND = {"joint_calibrated_spread5x3": ("spread:5x3", 50, False, True, False),
          "joint_calibrated_gravity_spread5x3": ("spread:5x3", 50, True, True, False),
          "joint_calibrated_spread5x3_n200": ("spread:5x3", 200, False, True, False),
          "joint_calibrated_gravity_spread5x3_n200": ("spread:5x3", 200, True, True, False),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights": ("spread:5x3", 200, True, False, False),
          "joint_calibrated_gravity_spread5x3_n200_common_mode": ("spread:5x3", 200, True, True, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode": ("spread:5x3", 200, True, False, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_me_cov":
              ("spread:5x3", 200, True, False, True),
          # the room calibrated with the one-bounce wall term (``bounce_calibration``), applied
          "joint_calibrated_gravity_spread5x3_n200_common_mode_bounce": ("spread:5x3", 200, True, True, True),
          # the same with the test windows' POI means over the pixels that never clip (``_satmask``)
          "joint_calibrated_gravity_spread5x3_n200_common_mode_bounce_satmask": ("spread:5x3", 200, True, True, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce":
              ("spread:5x3", 200, True, False, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce_me_cov":
              ("spread:5x3", 200, True, False, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce_chi2cov":
              ("spread:5x3", 200, True, False, True)}


def method_uses(name: str, cfg: VlpConfig) -> dict:
    """What a method uses (JSON ``uses``): receiver layout, window and estimator settings."""
    return {"method": cfg.method, "ranging": cfg.ranging, "model": cfg.model if cfg.ranging != "calibration_free"
            else f"{cfg.model} (one fitted spread, eq. 8)", "poi_layout": cfg.poi_layout,
            "poi_size_px": cfg.poi_size_px, "window_frames": cfg.window_frames,
            "gravity_prior_rad": GRAVITY_NOISE_RAD if "_gravity" in name else None,
            "model_error_in_weights": bool(cfg.model_error) if cfg.ranging == "calibrated" else None,
            "common_mode_noise": (f"per-LED common mode, s_k from {COMMON_MODE_SUBWINDOWS} sub-windows "
                                  "(pooled in proportion to the noise-bin sigma)" if _is_common_mode(name) else None),
            "model_error_in_covariance_only": "_me_cov" in name,
            "covariance_scaled_by_reduced_chi2": "_chi2cov" in name,
            "wall_bounce": ("one-bounce wall term fitted by the calibration, applied"
                            + ("; test windows' POI means without the pixels that clip (255) in the window"
                               if _is_satmask(name) else "") if _is_bounce(name) else None),
            "room": "calibrated (paper-calib walk)" if "_calibrated" in name else "room.yaml (no calibration)"}


def _is_bounce(name: str) -> bool:
    return "_bounce" in name



def crb_std(model, amps: np.ndarray, cam, uv, p_true, R_true, up_sigma_rad: float | None = None) -> np.ndarray:
    """(6,) sqrt(diag CRB) [x, y, z m, dtheta rad] of the windows' measurements (module docstring)."""
    crb = pose_crb(model, amps.mean(axis=0), amps.std(axis=0, ddof=1), cam, uv, p_true, R_true,
                   up_sigma_rad=up_sigma_rad)
    return np.sqrt(np.clip(np.diag(crb), 0.0, None))


class _Runner:
    """Per-method (config, room, model, grid) resolved once; ``errors`` runs one window."""

    def __init__(self, cases: dict, cam, uv):
        self.cam, self.uv = cam, uv
        self.cases = {}
        for name, (cfg, room) in cases.items():
            model, cf = resolve_led_model(room, cfg)
            grid = None if cf else make_floor_grid(model, room.floor_bounds_m)
            self.cases[name] = (cfg, room, model, cf, grid)

    def estimate(self, name, a, s, up_in_body=None):
        cfg, room, model, cf, grid = self.cases[name]
        up = up_in_body if "_gravity" in name else None
        return estimate_from_amplitudes(a, s, self.uv, room, self.cam, cfg, model=model, calibration_free=cf,
                                        undistorted=True, grid=grid, up_in_body=up, up_sigma_rad=GRAVITY_NOISE_RAD)


def noisy_up(R_true: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) accelerometer-like up directions in the body frame: the true one, tilted by
    ``GRAVITY_NOISE_RAD`` rms about each body axis."""
    from datasets.frames import so3_exp

    return np.array([so3_exp(rng.normal(0.0, GRAVITY_NOISE_RAD, 3)).T @ R_true[2] for _ in range(n)])


def _is_common_mode(name: str) -> bool:
    return BEYOND.get(name, (None,) * 5)[4] is True


def _estimate_common_mode(runner, name, a, s, up_in_body, common_mode_rel, cov_log_sigma_extra=None):
    """``_Runner.estimate`` of a calibrated joint method with ``fit_joint``'s ``common_mode_rel``
    (and ``cov_log_sigma_extra``; ``_chi2cov`` rows: ``scale_cov_by_chi2``, the same estimate):
    the estimator's two-stage start and joint settings (``estimate_from_amplitudes``, joint
    branch), the generalised least-squares fit.  Returns the ``JointFit`` or None (rejected)."""
    cfg, room, model, cf, grid = runner.cases[name]
    two = estimate_from_amplitudes(a, s, runner.uv, room, runner.cam, replace(cfg, method="paper"), model=model,
                                   calibration_free=cf, undistorted=True, grid=grid)
    if two.two_stage is not None:
        starts = [(two.two_stage.p_m, two.two_stage.R_world_from_body)]
    else:
        valid = two.poi_valid
        xy = two.floor.xy_m[valid].mean(axis=0) if np.any(valid) else room.floor_bounds_m.mean(axis=0)
        starts = [pose_from_ypr_deg([xy[0], xy[1], 1.2], yaw) for yaw in (0.0, 90.0, 180.0, 270.0)]
    up = up_in_body if "_gravity" in name else None
    jf = fit_joint(model, a, inflate_sigma(model, a, s), runner.cam, runner.uv, starts, loss=cfg.joint_loss,
                   f_scale=cfg.joint_f_scale, min_snr=cfg.min_snr, n_starts=cfg.joint_starts, up_in_body=up,
                   up_sigma_rad=GRAVITY_NOISE_RAD, common_mode_rel=common_mode_rel,
                   cov_log_sigma_extra=cov_log_sigma_extra, scale_cov_by_chi2="_chi2cov" in name)
    if jf is None or not (jf.success and np.all(np.isfinite(jf.cov))):
        return None
    return jf


def _run_method(runner, name, amps, sigs, p_true, R_true, ups, cms=None):
    """``cms`` (W, K): per-window common-mode std for the ``_common_mode`` rows."""
    errs, covs = [], []
    extra = None
    if "_me_cov" in name:  # the calibration's model error, not zeroed by model_error=False
        cfg, room = runner.cases[name][:2]
        extra = resolve_led_model(room, replace(cfg, model_error=True))[0].log_sigma_model
    for i in range(len(amps)):
        if cms is not None and _is_common_mode(name):
            jf = _estimate_common_mode(runner, name, amps[i], sigs[i], ups[i], cms[i], extra)
            if jf is not None:
                errs.append(pose_error(p_true, R_true, jf.p_m, jf.R_world_from_body))
                covs.append(jf.cov)
            continue
        r = runner.estimate(name, amps[i], sigs[i], ups[i])
        if r.accepted and r.p_m is not None:
            errs.append(pose_error(p_true, R_true, r.p_m, r.R_world_from_body))
            covs.append(r.cov)
    return errs, covs


def _is_satmask(name: str) -> bool:
    return "_satmask" in name


def amplitudes_plain_and_masked(scene: StaticScene, room, cam, config: VlpConfig, n_windows: int,
                                rng: np.random.Generator, n_sub: int = COMMON_MODE_SUBWINDOWS):
    """One rendering, two receivers: ((a, s, cms) of ``amplitudes_with_common_mode`` -- the same
    frames and bit-identical POI means, as ``common.StaticScene.poi_series`` draws them -- and the
    same with each window's POI means over the pixels that never reach 255 in that window
    (``vlp.calibration.saturation_masked_means``; the ``_satmask`` rows)."""
    N = config.window_frames
    c = scene.world.cam
    T = n_windows * N
    batch = 50
    if N % batch:
        raise ValueError(f"window_frames {N} must be a multiple of {batch} here")
    jitter = rng.normal(0.0, c.frame_jitter_s, T) if c.frame_jitter_s > 0 else np.zeros(T)
    t_start = np.arange(T) / c.rate_hz + jitter
    tiles = scene._poi_tiles
    x = np.empty((T, len(tiles)))
    size = max((r1 - r0) * (c1 - c0) for _, r0, r1, c0, c1 in tiles)
    buf = np.zeros((N, len(tiles), size), np.uint8)
    wx = np.empty((n_windows, N, len(tiles)))
    for b0 in range(0, T, batch):
        stacks = scene.tile_batches(t_start[b0:b0 + batch], rng)
        for i, (ti, r0, r1, c0, c1) in enumerate(tiles):
            blk = stacks[ti][:, r0:r1, c0:c1]
            x[b0:b0 + batch, i] = scene._lin[blk].mean(axis=(1, 2))
            buf[b0 % N: b0 % N + batch, i, :blk[0].size] = blk.reshape(len(blk), -1)
        if (b0 + batch) % N == 0:
            wx[b0 // N] = saturation_masked_means(buf, np.array([N - 1]), N, 255, scene._lin)[0][0]
    t_ns = T0_NS + np.rint(np.arange(T) / c.rate_hz * 1e9).astype(np.int64)
    plain = _with_common_mode(x, t_ns, room, cam, config, n_windows, n_sub)
    sub = replace(config, window_frames=N // n_sub)
    a, s, cms = [], [], []
    for i in range(n_windows):
        tw = t_ns[i * N:(i + 1) * N]
        ai, si, _ = batch_amplitudes(wx[i], tw, room, cam, config, hop=N)
        a_s, s_s, _ = batch_amplitudes(wx[i], tw, room, cam, sub, hop=N // n_sub)
        a.append(ai[0])
        s.append(si[0])
        cms.append(common_mode_from_subwindows(a_s, s_s, min_snr=config.min_snr))
    return plain, (np.array(a), np.array(s), np.array(cms))


def _with_common_mode(x, t_ns, room, cam, config: VlpConfig, n_windows: int, n_sub: int):
    """The amplitudes of ``amplitudes_with_common_mode`` from a POI series ``x`` (T, P)."""
    N = config.window_frames
    a, s, _ = batch_amplitudes(x, t_ns, room, cam, config, hop=N)
    sub = replace(config, window_frames=N // n_sub)
    a_s, s_s, _ = batch_amplitudes(x, t_ns, room, cam, sub, hop=N // n_sub)
    shp = (n_windows, n_sub) + a_s.shape[1:]
    a_s, s_s = a_s[: n_windows * n_sub].reshape(shp), s_s[: n_windows * n_sub].reshape(shp)
    cms = np.array([common_mode_from_subwindows(a_s[i], s_s[i], min_snr=config.min_snr) for i in range(n_windows)])
    return a, s, cms


def amplitudes_with_common_mode(scene: StaticScene, room, cam, config: VlpConfig, n_windows: int,
                                rng: np.random.Generator, n_sub: int = COMMON_MODE_SUBWINDOWS):
    """``common.window_amplitudes`` (same frames for the same rng) plus each window's common-mode
    std from its ``n_sub`` sub-windows (``vlp.joint.common_mode_from_subwindows``).  Returns
    (amplitudes (W, P, K), sigma (W, P, K), common_mode_rel (W, K))."""
    t_ns, x = scene.poi_series(n_windows * config.window_frames, rng)
    return _with_common_mode(x, t_ns, room, cam, config, n_windows, n_sub)


def common_mode_across_windows(amps: np.ndarray) -> np.ndarray:
    """(K,) std over the static windows of each LED's common log factor (mean over POIs of
    log A_w - mean_w log A): the reference for the per-window estimate (includes the
    independent noise averaged over the POIs)."""
    y = np.log(np.maximum(amps, 1e-300))
    f = (y - y.mean(axis=0)).mean(axis=1)  # (W, K)
    return f.std(axis=0, ddof=1)


def consistency(errs: list, covs: list) -> dict | None:
    """Claimed std vs actual error (module docstring)."""
    if len(errs) < 2:
        return None
    e = np.array(errs).reshape(-1, 9)
    e6 = np.concatenate([e[:, :3], e[:, 6:]], axis=1)
    C = np.array(covs)
    sd = np.sqrt(np.clip(np.diagonal(C, axis1=1, axis2=2), 0.0, None))
    claimed = np.median(sd, axis=0)
    rms = np.sqrt(np.mean(e6 ** 2, axis=0))
    nees = []
    for ei, ci in zip(e6, C):
        try:
            nees.append(float(ei @ np.linalg.solve(ci, ei)))
        except np.linalg.LinAlgError:
            continue
    keys = ("x_m", "y_m", "z_m", "dtheta_x_deg", "dtheta_y_deg", "dtheta_z_deg")
    deg = np.array([1, 1, 1, *([np.degrees(1.0)] * 3)])
    return {"claimed_std_median": dict(zip(keys, (claimed * deg).tolist())),
            "rms_error": dict(zip(keys, (rms * deg).tolist())),
            "ratio_rms_error_over_claimed": dict(zip(keys, (rms / np.where(claimed > 0, claimed, np.nan)).tolist())),
            "nees_mean": float(np.mean(nees)) if nees else None,
            "nees_median": float(np.median(nees)) if nees else None}


def _method_figures(errs: list, n: int, seconds: float, covs: list | None = None) -> dict:
    e = np.array(errs).reshape(-1, 9)
    out = {"p90": p90_axes(e), "accepted": len(e) / n if n else None, "seconds_per_estimate": seconds / max(n, 1)}
    if len(e):
        out["std"] = {k: float(np.std(e[:, i])) for i, k in enumerate(AXES)}
        out["mean"] = {k: float(np.mean(e[:, i])) for i, k in enumerate(AXES)}
        if covs is not None:
            out["consistency"] = consistency(errs, covs)
    else:
        out["reason"] = "no accepted estimate"
    return out


_CRB_KEYS = ("x_m", "y_m", "z_m", "dtheta_x_deg", "dtheta_y_deg", "dtheta_z_deg")


def _crb_dict(sd: np.ndarray) -> dict:
    return dict(zip(_CRB_KEYS, [*sd[:3], *np.degrees(sd[3:])]))


def _ratio_dict(sd: np.ndarray, ref: np.ndarray) -> dict:
    return dict(zip(("x", "y", "z", "dtheta_x", "dtheta_y", "dtheta_z"),
                    (sd / np.where(ref > 0, ref, np.nan)).tolist()))
