"""Section 5.3: the static 6DoF experiment, the pose grid of Figure 18, and the Cramer-Rao bound.

Scene: ``paper-static`` (1920 x 1080, fx 1560, nine 32 x 32 POIs on the paper's grid, body at
(1.0, 0.5, 1.15) m, yaw 45 deg, flat).  ``n_est`` disjoint 50-frame windows are rendered through
the simulator's physics (``common.StaticScene``) and every method runs on the *same* window
amplitudes (``vlp.estimator.estimate_from_amplitudes``):

- ``paper``: eq. (7-12) two-stage, calibration-free (eq. 8: equal C', one fitted spread);
- ``joint``: the pose fitted to all POI x LED amplitudes (``vlp.joint``), calibration-free;
- ``paper_calibrated`` / ``joint_calibrated``: the same with per-LED parameters from a
  calibration walk in the same room (``calib.calibrate_paper_room``), attenuation model = the
  one the calibration data supports better (``LedCalibration.preferred_model``), with the
  calibration's model-error std in the weights and covariances (the learnt multipath correction
  of ``vlp.multipath`` is fitted but not applied: ``VlpConfig.multipath_correction`` is off by
  default, see its docstring);
- ``joint_calibrated_gravity`` (beyond the paper): ``joint_calibrated`` with the gravity prior
  of ``vlp.joint.fit_joint`` -- the up direction in the body frame as a phone's accelerometer at
  rest gives it, simulated as the true one tilted by ``GRAVITY_NOISE_RAD`` rms per axis (seeded),
  prior std the same.

Beyond the paper's receiver (issue 3 allows a larger POI layout and longer windows for the
joint estimator if reported per method; the rows above keep the paper's nine 32 x 32 POIs and
N = 50): ``joint_calibrated[_gravity]_spread5x3`` use a 5 x 3 grid of 32 x 32 POIs over the
whole image (``VlpConfig.poi_layout = "spread:5x3"``), and the ``_n200`` rows in addition
200-frame windows (4 s of a static phone); each on its own ``n_estimates`` disjoint windows of
the same pose and room (the simulator renders only the POI windows, so another layout is
another rendering: LED phases and noise are drawn anew); ``..._n200_noise_weights`` is the
last one with ``VlpConfig.model_error=False`` (amplitudes weighted by their measured noise
alone, not inflated by the calibration's 7 % model-error std).  ``..._common_mode`` rows: the
same windows with the per-LED common-mode noise modelled (``vlp.joint.fit_joint``'s
``common_mode_rel``: Sigma = D + s_k^2 1_k 1_k^T over the POIs of LED k, generalised least
squares); s_k is estimated from each window's own amplitudes, by
``vlp.joint.common_mode_from_subwindows`` on its ``COMMON_MODE_SUBWINDOWS`` consecutive
sub-windows (N / 4 = 50 frames each; pooled over the LEDs) -- the simulator's
``led_intensity_noise_rel`` is never read.  These rows take the two-stage start of the
estimator (``estimate_from_amplitudes`` with method "paper", identical inputs) and call
``fit_joint`` with the estimator's joint settings (``_estimate_common_mode``);
``..._noise_weights_common_mode_me_cov`` is the same estimate as ``..._noise_weights_common_mode``
with the calibration's model-error std (``log_sigma_model``) put into its covariance only
(``fit_joint``'s ``cov_log_sigma_extra``: the sandwich over independent model errors).  Every method's ``uses`` says its
layout, POI size, window length, ranging, model and whether the gravity prior is on.  Why:
the CRB of the paper layout at this pose is metres / tens of degrees (the nine floor points
span ~0.6 m right below LED 0, see docs/experiments.md); spreading the POIs over the image
lowers it ~9x, the gravity prior removes the tilt-shift ambiguity, and N = 200 halves the
amplitude noise, which is dominated by the per-frame LED intensity fluctuation.

``..._bounce`` rows (session 5): the same windows with the room calibrated by
``bounce_calibration`` -- the one-bounce wall term of ``vlp.multipath`` (one wall albedo for the
room) fitted with the law on the same paper-calib walk, samples whose floor point moved less than
``BOUNCE_MAX_MOTION_M`` -- and the correction applied (``VlpConfig.multipath_correction``): the
walls' bounce is what biased yaw (docs/experiments.md, static6dof).  ``..._chi2cov``: the same
estimate with ``fit_joint``'s ``scale_cov_by_chi2``.  ``run_rows(..., calib_recording=DIR)`` /
``--calib-recording DIR`` reuse a paper-calib recording of the seed instead of simulating it.

Covariance check per method (``consistency``): the median claimed std sqrt(diag cov) per axis
(x, y, z, local dtheta), the RMS actual error, their ratio, and the mean NEES e^T cov^-1 e
(6 for a consistent 6-DoF estimate).

p90 of |error| per axis (x, y, z in m; pitch, roll, yaw in deg per CONVENTIONS.md).  The CRB:
``vlp.joint.pose_crb`` with the calibrated model at the true pose, the mean amplitudes of the
windows as the noise-free values and their spread (std over windows, per POI and LED) as the
noise; the ratio std(estimate) / sqrt(CRB) per axis (position, and local dtheta for attitude).
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from datasets.errors import ConfigError
from datasets.sim import load_scenario
from datasets.sim.engine import camera_model
from datasets.sim.render import World
from vlp.config import VlpConfig
from vlp.estimator import batch_amplitudes, estimate_from_amplitudes, resolve_led_model
from vlp.floorpoint import make_floor_grid
from vlp.joint import common_mode_from_subwindows, fit_joint, pose_crb
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import inflate_sigma

from .calib import calibrate_paper_room, room_with_calibration
from .common import AXES, StaticScene, clean_json, p90_axes, pose_error, pose_from_ypr_deg, window_amplitudes

PAPER_P90 = {"x_m": 0.2073, "y_m": 0.1713, "z_m": 0.002464, "pitch_deg": 5.78, "roll_deg": 5.69, "yaw_deg": 3.96}
PAPER_FIG18_MEAN_P90 = {"pitch_deg": 5.78, "roll_deg": 5.69, "yaw_deg": 3.96}
TARGET_JOINT_CALIBRATED = {"x_m": 0.10, "y_m": 0.10, "pitch_deg": 3.0, "roll_deg": 3.0, "yaw_deg": 3.0}
GRID_CENTRE_M = (2.1, 1.75, 1.15)  # centre of the LED square: every tilted view stays on the floor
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
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce":
              ("spread:5x3", 200, True, False, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce_me_cov":
              ("spread:5x3", 200, True, False, True),
          "joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_bounce_chi2cov":
              ("spread:5x3", 200, True, False, True)}
BOUNCE_MAX_MOTION_M = 0.3  # the bounce calibration's samples: floor motion over the window below this


def method_configs(preferred_model: str) -> dict[str, VlpConfig]:
    return {
        "paper": VlpConfig(method="paper", ranging="calibration_free"),
        "joint": VlpConfig(method="joint", ranging="calibration_free"),
        "paper_calibrated": VlpConfig(method="paper", ranging="calibrated", model=preferred_model),
        "joint_calibrated": VlpConfig(method="joint", ranging="calibrated", model=preferred_model),
        "joint_calibrated_gravity": VlpConfig(method="joint", ranging="calibrated", model=preferred_model),
    }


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
            "wall_bounce": ("one-bounce wall term fitted by the calibration, applied" if _is_bounce(name) else None),
            "room": "calibrated (paper-calib walk)" if "_calibrated" in name else "room.yaml (no calibration)"}


def beyond_configs(preferred_model: str, bounce_model: str | None = None) -> dict[str, VlpConfig]:
    """``bounce_model``: the bounce calibration's preferred law for the ``_bounce`` rows, which
    apply its correction (``VlpConfig.multipath_correction``)."""
    return {name: VlpConfig(method="joint", ranging="calibrated",
                            model=(bounce_model or preferred_model) if _is_bounce(name) else preferred_model,
                            poi_layout=lay, window_frames=n, model_error=me, multipath_correction=_is_bounce(name))
            for name, (lay, n, _, me, _) in BEYOND.items()}


def _is_bounce(name: str) -> bool:
    return "_bounce" in name


def bounce_calibration(seed: int, quick: bool, room, calib_recording: str | None = None):
    """(calibration, info) with the one-bounce wall term (``vlp.multipath.BounceFitConfig``), from
    the same calibration walk as ``calib.calibrate_paper_room``: the paper-calib recording of
    ``seed`` (simulated anew into a temporary folder, or ``calib_recording``, which must be that
    recording), samples of ``calib.CALIB_POI_LAYOUT`` whose floor point moved less than
    ``BOUNCE_MAX_MOTION_M``; quick: ``calib.calibrate_static_stops``' 16 static stops with a
    coarse wall quadrature (tests)."""
    import tempfile
    from pathlib import Path

    from datasets.recording import read_recording
    from datasets.sim import simulate
    from vlp.calibration import calibrate_from_amplitudes, calibrate_recording
    from vlp.multipath import BounceFitConfig

    from .calib import CALIB_POI_LAYOUT, static_stops
    from .common import with_camera

    t0 = time.perf_counter()
    cfg = VlpConfig()
    if quick:
        sc = load_scenario("paper-calib")
        layout = layout_from_config(cfg.poi_layout, cfg.poi_size_px, sc.camera.resolution)
        wins = tuple((int(round(u)), int(round(v))) for u, v in layout.patch_centers_px)
        sc = with_camera(sc, windows_px=wins, window_half_px=24)
        rng_world, rng_pose, rng_noise = (np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 0xCA1B]).spawn(3))
        world = World(sc, rng=rng_world)
        cm = camera_model(sc)
        poses, amps, sigs = [], [], []
        for p, R in static_stops(16, rng_pose):
            a, s_ = window_amplitudes(StaticScene(world, R, p, layout), world.room, cm, cfg, 1, rng_noise)
            poses.append((p, R))
            amps.append(a[0])
            sigs.append(s_[0])
        cal = calibrate_from_amplitudes(np.array(amps), np.array(sigs), poses, cm, undistort_pixels(cm, layout.patch_centers_px),
                                        world.room, min_snr=cfg.min_snr,
                                        multipath=BounceFitConfig(patch_m=0.25, map_step_m=0.25, spline_step_m=0.5))
        source = "quick: 16 static stops of the paper-calib room, coarse wall quadrature"
    else:
        mp = BounceFitConfig(max_motion_m=BOUNCE_MAX_MOTION_M)
        with tempfile.TemporaryDirectory(prefix="refrec-calib-") as tmp:
            path = calib_recording or simulate("paper-calib", Path(tmp) / "paper-calib", seed=seed)
            cal = calibrate_recording(read_recording(path), cfg, poi_layout=CALIB_POI_LAYOUT, multipath=mp)
        source = (f"paper-calib recording (seed {seed}{', ' + str(calib_recording) if calib_recording else ''}), "
                  f"calibrate_recording(poi_layout={CALIB_POI_LAYOUT}, multipath=BounceFitConfig("
                  f"max_motion_m={BOUNCE_MAX_MOTION_M}))")
    info = {"source": source, "seconds": round(time.perf_counter() - t0, 1),
            "bounce": (cal.info or {}).get("bounce"), "lambertian_power_rel": cal.lambertian_power_rel.tolist(),
            "lambertian_m": cal.lambertian_m.tolist(), "lambertian_log_sigma_model": cal.lambertian_log_sigma_model,
            "preferred_model": cal.preferred_model}
    return cal, info


def spread_world(sc, layout, rng: np.random.Generator) -> tuple[World, object]:
    """The paper-static world rendering the windows of ``layout`` (64 x 64 around each POI)."""
    from .common import with_camera

    wins = tuple((int(round(u)), int(round(v))) for u, v in layout.patch_centers_px)
    sc2 = with_camera(sc, windows_px=wins, window_half_px=32)
    return World(sc2, rng=rng), camera_model(sc2)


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


def amplitudes_with_common_mode(scene: StaticScene, room, cam, config: VlpConfig, n_windows: int,
                                rng: np.random.Generator, n_sub: int = COMMON_MODE_SUBWINDOWS):
    """``common.window_amplitudes`` (same frames for the same rng) plus each window's common-mode
    std from its ``n_sub`` sub-windows (``vlp.joint.common_mode_from_subwindows``).  Returns
    (amplitudes (W, P, K), sigma (W, P, K), common_mode_rel (W, K))."""
    N = config.window_frames
    t_ns, x = scene.poi_series(n_windows * N, rng)
    a, s, _ = batch_amplitudes(x, t_ns, room, cam, config, hop=N)
    sub = replace(config, window_frames=N // n_sub)
    a_s, s_s, _ = batch_amplitudes(x, t_ns, room, cam, sub, hop=N // n_sub)
    shp = (n_windows, n_sub) + a_s.shape[1:]
    a_s, s_s = a_s[: n_windows * n_sub].reshape(shp), s_s[: n_windows * n_sub].reshape(shp)
    cms = np.array([common_mode_from_subwindows(a_s[i], s_s[i], min_snr=config.min_snr) for i in range(n_windows)])
    return a, s, cms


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


def run(seed: int = 0, quick: bool = False, *, grid: str | None = None, n_estimates: int | None = None) -> dict:
    """The JSON figures (module docstring).  ``grid``: "none" | "quick" | "coarse" | "full" pose
    grid (default: "coarse" for full runs, one pose when quick); ``n_estimates`` overrides the
    number of windows (100, 4 when quick)."""
    t_start = time.perf_counter()
    n_est = n_estimates or (4 if quick else 100)
    sc = load_scenario("paper-static")
    ss = np.random.SeedSequence([int(seed), 0x6D0F])
    rng_world, rng_noise, rng_grid, rng_up = (np.random.default_rng(s) for s in ss.spawn(4))
    world = World(sc, rng=rng_world)
    cam = camera_model(sc)
    pose0 = sc.trajectory[0]
    p_true, R_true = pose_from_ypr_deg(pose0.position_m, pose0.yaw_deg, pose0.pitch_deg, pose0.roll_deg)
    base = VlpConfig()
    layout = layout_from_config(base.poi_layout, base.poi_size_px, cam.resolution)
    uv = undistort_pixels(cam, layout.patch_centers_px)
    scene = StaticScene(world, R_true, p_true, layout)
    amps, sigs = window_amplitudes(scene, world.room, cam, base, n_est, rng_noise)

    cal, cal_info = calibrate_paper_room(seed, quick, base)
    cal_room = room_with_calibration(world.room, cal)
    cfgs = method_configs(cal.preferred_model)
    cases = {name: (cfg, cal_room if "_calibrated" in name else world.room) for name, cfg in cfgs.items()}
    runner = _Runner(cases, cam, uv)
    methods, std_local = {}, {}
    ups = noisy_up(R_true, n_est, rng_up)
    for name in cases:
        t0 = time.perf_counter()
        errs, covs = _run_method(runner, name, amps, sigs, p_true, R_true, ups)
        methods[name] = _method_figures(errs, n_est, time.perf_counter() - t0, covs)
        methods[name]["uses"] = method_uses(name, cases[name][0])
        e = np.array(errs).reshape(-1, 9)
        std_local[name] = np.concatenate([np.std(e[:, :3], axis=0), np.std(e[:, 6:], axis=0)]) if len(e) > 1 else None
    cal_b, bounce_info = bounce_calibration(seed, quick, world.room)
    beyond, crb_beyond = run_beyond(sc, cal_room, cal.preferred_model, p_true, R_true, n_est, ss,
                                    bounce=(room_with_calibration(world.room, cal_b), cal_b.preferred_model))
    methods.update(beyond)

    # Cramer-Rao bound of the same measurements (calibrated model, measured amplitude spread)
    model_cal = runner.cases["joint_calibrated"][2]
    a_mean, a_std = amps.mean(axis=0), amps.std(axis=0, ddof=1)
    crb = pose_crb(model_cal, a_mean, a_std, cam, uv, p_true, R_true)
    crb_sd = np.sqrt(np.clip(np.diag(crb), 0.0, None))
    crb_sd_up = crb_std(model_cal, amps, cam, uv, p_true, R_true, GRAVITY_NOISE_RAD)
    crb_out = _crb_dict(crb_sd)
    ratio = {}
    for name, sd in std_local.items():
        ref = crb_sd_up if "_gravity" in name else crb_sd
        ratio[name] = None if sd is None else _ratio_dict(sd, ref)
    for name, m in beyond.items():
        ratio[name] = m.pop("_ratio_std_over_sqrt_crb", None)

    # the same methods, flat at yaw 45 deg, at the centre of the LED square (full runs only):
    # how much of the result is the paper pose's geometry (right below LED 0)
    centre = None
    if not quick:
        p_c, R_c = pose_from_ypr_deg(GRID_CENTRE_M, pose0.yaw_deg)
        a_c, s_c = window_amplitudes(StaticScene(world, R_c, p_c, layout), world.room, cam, base, n_est, rng_grid)
        centre = {"position_m": list(GRID_CENTRE_M), "yaw_deg": pose0.yaw_deg, "n_estimates": n_est, "methods": {}}
        ups_c = noisy_up(R_c, n_est, rng_up)
        for name in cases:
            t0 = time.perf_counter()
            errs, covs = _run_method(runner, name, a_c, s_c, p_c, R_c, ups_c)
            centre["methods"][name] = _method_figures(errs, n_est, time.perf_counter() - t0, covs)
        crb_c = pose_crb(model_cal, a_c.mean(axis=0), a_c.std(axis=0, ddof=1), cam, uv, p_c, R_c)
        sd_c = np.sqrt(np.clip(np.diag(crb_c), 0.0, None))
        centre["crb_std"] = _crb_dict(sd_c)

    grid_mode = grid or ("quick" if quick else "coarse")
    grid_out = pose_grid(world, cam, layout, uv, cal_room, cal.preferred_model, grid_mode,
                         n_est=2 if quick else 10, rng=rng_grid) if grid_mode != "none" else None

    target_met = {k: (methods["joint_calibrated"]["p90"][k] is not None
                      and methods["joint_calibrated"]["p90"][k] <= v) for k, v in TARGET_JOINT_CALIBRATED.items()}
    out = {
        "methods": methods,
        "paper": {"p90": PAPER_P90, "note": "the paper's method is calibration-free (its Table 1)"},
        "target_joint_calibrated": {"p90_max": TARGET_JOINT_CALIBRATED, "met": target_met,
                                    "met_by_method": {name: {k: (m["p90"][k] is not None and m["p90"][k] <= v)
                                                             for k, v in TARGET_JOINT_CALIBRATED.items()}
                                                      for name, m in methods.items()
                                                      if name.startswith("joint_calibrated")}},
        "crb": {"std": crb_out, "std_with_gravity_prior": _crb_dict(crb_sd_up), "beyond": crb_beyond,
                "ratio_std_over_sqrt_crb": ratio,
                "note": "pose_crb with the calibrated preferred model at the true pose; amplitude noise = "
                        "std over the windows per POI and LED; mean amplitudes as the noise-free values; "
                        "_gravity methods against the bound with the gravity prior (std_with_gravity_prior); "
                        "beyond: the same per layout / window length of the extra methods"},
        "calibration": cal_info,
        "bounce_calibration": bounce_info,
        "attenuation_model": cal.preferred_model,
        "pose_grid": grid_out,
        "room_centre": centre,
        "setup": {"scenario": "paper-static", "n_estimates": n_est, "window_frames": base.window_frames,
                  "poi_size_px": base.poi_size_px, "seed": seed, "quick": quick,
                  "true_pose": {"p_m": p_true.tolist(), "yaw_deg": pose0.yaw_deg, "pitch_deg": pose0.pitch_deg,
                                "roll_deg": pose0.roll_deg}},
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    return clean_json(out)


def grid_poses(mode: str) -> list[tuple[float, float, float]]:
    """(pitch, roll, yaw) in deg.  full: the paper's 10-deg grid (4 x 7 x 10 = 280 poses)."""
    if mode == "full":
        return [(p, r, y) for p in range(0, 31, 10) for r in range(-30, 31, 10) for y in range(0, 91, 10)]
    if mode == "coarse":
        return [(p, r, y) for p in (0, 10, 20, 30) for r in (-30, -10, 10, 30) for y in (0, 45, 90)]
    return [(20, -10, 0)]


def pose_grid(world, cam, layout, uv, cal_room, model: str, mode: str, *, n_est: int,
              rng: np.random.Generator) -> dict:
    """Figure 18: p90 |error| per pose (all six axes; the paper reports the angles) for the
    calibrated methods at ``GRID_CENTRE_M``; ``mean_p90`` averages the per-pose p90s."""
    cfgs = {k: v for k, v in method_configs(model).items() if k.endswith("calibrated")}
    runner = _Runner({k: (c, cal_room) for k, c in cfgs.items()}, cam, uv)
    base = VlpConfig()
    rows = []
    per_method: dict[str, list] = {k: [] for k in cfgs}
    for pitch, roll, yaw in grid_poses(mode):
        p, R = pose_from_ypr_deg(GRID_CENTRE_M, yaw, pitch, roll)
        try:
            scene = StaticScene(world, R, p, layout)
        except ValueError:
            continue
        amps, sigs = window_amplitudes(scene, world.room, cam, base, n_est, rng)
        row = {"pitch_deg": pitch, "roll_deg": roll, "yaw_deg": yaw}
        for name in cfgs:
            errs = []
            for i in range(n_est):
                r = runner.estimate(name, amps[i], sigs[i])
                if r.accepted and r.p_m is not None:
                    errs.append(pose_error(p, R, r.p_m, r.R_world_from_body))
            e = np.array(errs).reshape(-1, 9)
            p90 = p90_axes(e)
            row[name] = {"p90": p90, "accepted": len(e) / n_est}
            if len(e):
                per_method[name].append([p90[k] for k in AXES])
        rows.append(row)
    means = {name: ({k: float(np.mean(np.array(v)[:, j])) for j, k in enumerate(AXES)} if v else None)
             for name, v in per_method.items()}
    return {"mode": mode, "note": ("the paper's full 10-deg grid" if mode == "full" else
                                   "coarser than the paper's 10-deg grid (time): pitch 0/10/20/30, roll -30/-10/10/30, "
                                   "yaw 0/45/90" if mode == "coarse" else "one pose only (quick)"),
            "position_m": list(GRID_CENTRE_M), "n_estimates_per_pose": n_est,
            "mean_p90": means, "paper_mean_p90": PAPER_FIG18_MEAN_P90, "poses": rows}


_CRB_KEYS = ("x_m", "y_m", "z_m", "dtheta_x_deg", "dtheta_y_deg", "dtheta_z_deg")


def _crb_dict(sd: np.ndarray) -> dict:
    return dict(zip(_CRB_KEYS, [*sd[:3], *np.degrees(sd[3:])]))


def _ratio_dict(sd: np.ndarray, ref: np.ndarray) -> dict:
    return dict(zip(("x", "y", "z", "dtheta_x", "dtheta_y", "dtheta_z"),
                    (sd / np.where(ref > 0, ref, np.nan)).tolist()))


def run_beyond(sc, cal_room, model_name: str, p_true, R_true, n_est: int, ss: np.random.SeedSequence,
               only: set[str] | None = None, bounce: tuple | None = None) -> tuple[dict, dict]:
    """The ``BEYOND`` methods (module docstring): per (layout, N) one rendering of ``n_est``
    disjoint windows at the paper pose, both gravity variants on the same windows.  Returns
    (method figures with ``uses`` and a private ratio entry, CRB per window set).  ``only``: run
    just these rows (the windows are the same as in a full run: every set's seeds are spawned).
    ``bounce``: (room, preferred model) of ``bounce_calibration`` for the ``_bounce`` rows (None:
    those rows are left out)."""
    cfgs = beyond_configs(model_name, None if bounce is None else bounce[1])
    if bounce is None:
        only = {nm for nm in (BEYOND if only is None else only) if not _is_bounce(nm)}
    sets: dict[tuple[str, int], list[str]] = {}
    for name, (lay, n, _, _, _) in BEYOND.items():
        sets.setdefault((lay, n), []).append(name)
    methods, crbs = {}, {}
    for (lay, n), names in sets.items():
        rng_world, rng_noise, rng_up = (np.random.default_rng(s) for s in ss.spawn(3))
        if only is not None:
            names = [nm for nm in names if nm in only]
            if not names:
                continue
        cfg0 = cfgs[names[0]]
        layout = layout_from_config(lay, cfg0.poi_size_px, sc.camera.resolution)
        world, cam = spread_world(sc, layout, rng_world)
        uv = undistort_pixels(cam, layout.patch_centers_px)
        scene = StaticScene(world, R_true, p_true, layout)
        cms = None
        if any(BEYOND[nm][4] for nm in names):
            amps, sigs, cms = amplitudes_with_common_mode(scene, world.room, cam, cfg0, n_est, rng_noise)
        else:
            amps, sigs = window_amplitudes(scene, world.room, cam, cfg0, n_est, rng_noise)
        runner = _Runner({name: (cfgs[name], bounce[0] if _is_bounce(name) else cal_room) for name in names}, cam, uv)
        ups = noisy_up(R_true, n_est, rng_up)
        model_cal = runner.cases[names[0]][2]  # the CRB's noise is the measured spread: model_error plays no part
        ref = {False: crb_std(model_cal, amps, cam, uv, p_true, R_true),
               True: crb_std(model_cal, amps, cam, uv, p_true, R_true, GRAVITY_NOISE_RAD)}
        crbs[f"{lay}_n{n}"] = {"std": _crb_dict(ref[False]), "std_with_gravity_prior": _crb_dict(ref[True]),
                               "amplitude_rel_spread_median_per_led":
                                   np.median(amps.std(axis=0, ddof=1) / amps.mean(axis=0), axis=0).tolist()}
        if cms is not None:
            cmc = _common_mode_crb(model_cal, amps, sigs, cms, cam, uv, p_true, R_true)
            crbs[f"{lay}_n{n}"]["common_mode"] = cmc
            ref_cm = {g: np.array([*(cmc[key][k] for k in _CRB_KEYS[:3]),
                                   *np.radians([cmc[key][k] for k in _CRB_KEYS[3:]])])
                      for g, key in ((False, "std"), (True, "std_with_gravity_prior"))}
        for name in names:
            t0 = time.perf_counter()
            errs, covs = _run_method(runner, name, amps, sigs, p_true, R_true, ups, cms)
            fig = _method_figures(errs, n_est, time.perf_counter() - t0, covs)
            fig["uses"] = method_uses(name, cfgs[name])
            e = np.array(errs).reshape(-1, 9)
            if len(e) > 1:
                sd = np.concatenate([np.std(e[:, :3], axis=0), np.std(e[:, 6:], axis=0)])
                # the common-mode rows against the bound with their own noise model
                bound = ref_cm if _is_common_mode(name) else ref
                fig["_ratio_std_over_sqrt_crb"] = _ratio_dict(sd, bound[BEYOND[name][2]])
            methods[name] = fig
    return methods, crbs


def _common_mode_crb(model, amps, sigs, cms, cam, uv, p_true, R_true) -> dict:
    """The bound with the correlated noise: D = the windows' median noise-bin sigma (independent
    per POI x LED), s_k = the median per-window estimate; beside it the estimate's figures."""
    a_mean, s_med, s_k = amps.mean(axis=0), np.median(sigs, axis=0), np.median(cms, axis=0)
    sd = {}
    for key, up_sig in (("std", None), ("std_with_gravity_prior", GRAVITY_NOISE_RAD)):
        crb = pose_crb(model, a_mean, s_med, cam, uv, p_true, R_true, up_sigma_rad=up_sig, common_mode_rel=s_k)
        sd[key] = _crb_dict(np.sqrt(np.clip(np.diag(crb), 0.0, None)))
    return {**sd, "common_mode_rel_estimated_median": s_k.tolist(),
            "common_mode_rel_estimated_p10_p90": np.percentile(cms, [10, 90], axis=0).tolist(),
            "common_mode_rel_across_windows": common_mode_across_windows(amps).tolist(),
            "noise_bin_rel_sigma_median_per_led": np.median(s_med / a_mean, axis=0).tolist(),
            "note": "pose_crb with common_mode_rel: D = median noise-bin sigma, s_k = median of the "
                    "per-window sub-window estimates; across_windows = std over the static windows of "
                    "each LED's POI-mean log amplitude (a check of the estimate)"}


def run_rows(names: list[str], seed: int = 0, n_estimates: int = 100, quick: bool = False,
             calib_recording: str | None = None) -> dict:
    """Only the named ``BEYOND`` rows at the paper pose, on the windows a full ``run`` gives them
    (same seeds), with their CRBs: ``python -m tools.experiments.static6dof --methods A,B``.
    ``calib_recording``: an existing paper-calib recording of ``seed`` instead of simulating it
    (the same recording, so the same calibrations: it only saves time)."""
    unknown = [nm for nm in names if nm not in BEYOND]
    if unknown:
        raise ConfigError(f"not a beyond-paper static6dof row: {unknown}; known: {sorted(BEYOND)}")
    t_start = time.perf_counter()
    sc = load_scenario("paper-static")
    ss = np.random.SeedSequence([int(seed), 0x6D0F])
    rng_world = np.random.default_rng(ss.spawn(4)[0])  # the paper-layout streams of ``run``
    pose0 = sc.trajectory[0]
    p_true, R_true = pose_from_ypr_deg(pose0.position_m, pose0.yaw_deg, pose0.pitch_deg, pose0.roll_deg)
    if calib_recording is not None and not quick:
        from datasets.recording import read_recording
        from vlp.calibration import calibrate_recording

        from .calib import CALIB_POI_LAYOUT, MAX_MOTION_M

        cal = calibrate_recording(read_recording(calib_recording), VlpConfig(), max_motion_m=MAX_MOTION_M,
                                  poi_layout=CALIB_POI_LAYOUT)
    else:
        cal, _ = calibrate_paper_room(seed, quick, VlpConfig())
    room0 = World(sc, rng=rng_world).room
    cal_room = room_with_calibration(room0, cal)
    bounce, b_info = None, None
    if any(_is_bounce(nm) for nm in names):
        cal_b, b_info = bounce_calibration(seed, quick, room0, calib_recording)
        bounce = (room_with_calibration(room0, cal_b), cal_b.preferred_model)
    methods, crbs = run_beyond(sc, cal_room, cal.preferred_model, p_true, R_true, n_estimates, ss, only=set(names),
                               bounce=bounce)
    for m in methods.values():
        m["ratio_std_over_sqrt_crb"] = m.pop("_ratio_std_over_sqrt_crb", None)
    return clean_json({"methods": methods, "crb_beyond": crbs, "attenuation_model": cal.preferred_model,
                       "bounce_calibration": b_info,
                       "setup": {"n_estimates": n_estimates, "seed": seed, "quick": quick,
                                 "calib_recording": calib_recording},
                       "seconds": round(time.perf_counter() - t_start, 1)})


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m tools.experiments.static6dof",
                                 description="static6dof: only the named beyond-paper rows (run_rows)")
    ap.add_argument("--methods", required=True, help="comma-separated BEYOND row names")
    ap.add_argument("--json", required=True, metavar="OUT")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-estimates", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="quick calibration walk")
    ap.add_argument("--calib-recording", metavar="DIR",
                    help="an existing paper-calib recording of --seed (`refrec simulate paper-calib --seed N`) "
                         "instead of simulating it anew")
    args = ap.parse_args(argv)
    out = run_rows([m.strip() for m in args.methods.split(",") if m.strip()], args.seed, args.n_estimates, args.quick,
                   args.calib_recording)
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=1)
    axes = ("x_m", "y_m", "z_m", "pitch_deg", "roll_deg", "yaw_deg")
    for name, m in out["methods"].items():
        nees = (m.get("consistency") or {}).get("nees_mean")
        print(f"{name:<64}" + " ".join(f"{m['p90'][a]:.3f}" for a in axes) + f"  NEES {nees}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
