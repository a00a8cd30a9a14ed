"""Monte-Carlo comparison of the VLP methods on identical synthetic data (issue 3, item 7).

The static scene is rendered once without noise on the POI pixels (``vlp.synthetic``:
generalised-Lambertian LEDs, exposure integral, rolling shutter, textured floor); each trial adds
white noise to the POI mean sequences (``poi_noise``: std of one POI mean, in the linear units of
the frames, i.e. pixel noise / POI side; ``full_scale``: irradiance at the top code, 0.12 puts
the brightest POIs near half scale) and runs every method on the *same* noisy window.  The
Cramer-Rao bound of the same measurements comes from ``vlp.joint.pose_crb`` with the true model.

``calibrate_synthetic`` performs the calibration walk of ``vlp.calibration`` on the same
simulator (static stops at known poses), so "calibrated" methods use fitted, not true, LED
parameters.  This is a study helper for the experiments; the project simulator
(``datasets.sim``) is the reference for the paper's experiments.
"""
from __future__ import annotations

import numpy as np

from datasets.frames import euler_ypr_from_matrix, so3_log, wrap_angle_deg
from datasets.records import CameraModel, Room

from .calibration import LedCalibration, calibrate_from_amplitudes
from .config import VlpConfig
from .estimator import batch_amplitudes, estimate_from_amplitudes, resolve_led_model
from .joint import pose_crb
from .poi import layout_from_config
from .pose import undistort_pixels
from .ranging import nominal_lambertian_model
from .synthetic import render_poi_series

AXES = ("x_m", "y_m", "z_m", "pitch_deg", "roll_deg", "yaw_deg")


def window_amplitudes(x: np.ndarray, room: Room, camera: CameraModel, config: VlpConfig):
    """(amplitudes, sigma) (P, K) of the first N-frame window of POI sequences ``x`` (T, P),
    computed as the streaming estimator does (``vlp.estimator.batch_amplitudes``)."""
    N = config.window_frames
    t_ns = np.round(np.arange(N) * 1e9 / camera.rate_hz).astype(np.int64)
    a, s, _ = batch_amplitudes(x[:N], t_ns, room, camera, config, hop=N)
    return a[0], s[0]


def calibrate_synthetic(room: Room, camera: CameraModel, poses, rng: np.random.Generator, *,
                        poi_noise: float, config: VlpConfig = VlpConfig(), albedo_texture: float = 0.2,
                        full_scale: float = 0.12) -> LedCalibration:
    """The calibration walk on the synthetic renderer: one noisy window per known pose."""
    layout = layout_from_config(config.poi_layout, config.poi_size_px, camera.resolution)
    amps, sigs = [], []
    for p, R in poses:
        _, x = render_poi_series(room, camera, p, R, layout, config.window_frames, rng,
                                 albedo_texture=albedo_texture, full_scale=full_scale)
        x = x + poi_noise * rng.standard_normal(x.shape)
        a, s = window_amplitudes(x, room, camera, config)
        amps.append(a)
        sigs.append(s)
    uv = undistort_pixels(camera, layout.patch_centers_px)
    return calibrate_from_amplitudes(np.array(amps), np.array(sigs), list(poses), camera, uv, room,
                                     min_snr=config.min_snr)


def pose_errors(p_true, R_true, p_est, R_est) -> np.ndarray:
    """|error| per AXES (position m, Euler angles deg wrapped), plus local dtheta (rad, 3)."""
    e_ypr = wrap_angle_deg(np.degrees(euler_ypr_from_matrix(R_est) - euler_ypr_from_matrix(R_true)))
    return np.concatenate([p_est - p_true, [e_ypr[1], e_ypr[2], e_ypr[0]], so3_log(R_true.T @ R_est)])


def static_monte_carlo(room: Room, camera: CameraModel, p_m, R_world_from_body,
                       cases: dict[str, tuple[VlpConfig, Room]], n_trials: int, rng: np.random.Generator,
                       *, poi_noise: float, albedo_texture: float = 0.2, full_scale: float = 0.12) -> dict:
    """p90 absolute errors per method and the spread / CRB ratio per axis.

    ``cases``: name -> (config, room as the method sees it, e.g. a calibrated copy).  All cases
    must share the POI layout and window.  Returns {"methods": {name: {"p90": {...}, "std": {...},
    "accepted": fraction}}, "crb_std": {...}, "ratio_std_over_crb": {name: {...}}}.
    """
    p = np.asarray(p_m, float)
    R = np.asarray(R_world_from_body, float)
    config0 = next(iter(cases.values()))[0]
    layout = layout_from_config(config0.poi_layout, config0.poi_size_px, camera.resolution)
    uv = undistort_pixels(camera, layout.patch_centers_px)
    _, x0 = render_poi_series(room, camera, p, R, layout, config0.window_frames, rng,
                              albedo_texture=albedo_texture, full_scale=full_scale)
    a_true, _ = window_amplitudes(x0, room, camera, config0)
    models = {name: resolve_led_model(r, c) for name, (c, r) in cases.items()}
    errs: dict[str, list] = {name: [] for name in cases}
    sig_all = []
    for _ in range(n_trials):
        x = x0 + poi_noise * rng.standard_normal(x0.shape)
        a, s = window_amplitudes(x, room, camera, config0)
        sig_all.append(s)
        for name, (cfg, r) in cases.items():
            model, cf = models[name]
            res = estimate_from_amplitudes(a, s, uv, r, camera, cfg, model=model, calibration_free=cf,
                                           undistorted=True)
            if res.accepted and res.p_m is not None:
                errs[name].append(pose_errors(p, R, res.p_m, res.R_world_from_body))
    crb = pose_crb(nominal_lambertian_model(room), a_true, np.mean(sig_all, axis=0), camera, uv, p, R)
    crb_std = np.sqrt(np.diag(crb))
    out = {"methods": {}, "crb_std": {"x_m": crb_std[0], "y_m": crb_std[1], "z_m": crb_std[2],
                                      "dtheta_x_deg": np.degrees(crb_std[3]), "dtheta_y_deg": np.degrees(crb_std[4]),
                                      "dtheta_z_deg": np.degrees(crb_std[5])},
           "ratio_std_over_crb": {}, "n_trials": n_trials, "poi_noise": poi_noise}
    for name, e in errs.items():
        e = np.array(e).reshape(-1, 9)
        if not len(e):
            out["methods"][name] = {"accepted": 0.0}
            continue
        out["methods"][name] = {
            "p90": {k: float(np.percentile(np.abs(e[:, i]), 90)) for i, k in enumerate(AXES)},
            "std": {k: float(np.std(e[:, i])) for i, k in enumerate(AXES)},
            "accepted": len(e) / n_trials,
        }
        sd = np.concatenate([np.std(e[:, :3], axis=0), np.std(e[:, 6:], axis=0)])
        out["ratio_std_over_crb"][name] = dict(zip(("x", "y", "z", "dtheta_x", "dtheta_y", "dtheta_z"),
                                                   (sd / crb_std).round(3).tolist()))
    return out
