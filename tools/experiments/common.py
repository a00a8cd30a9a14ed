"""Shared machinery of the experiments: fast static rendering through the simulator's physics,
single-LED ranging (paper eq. 5, 7), statistics and JSON hygiene.

Speed without a second physics: for a static pose every smooth term of a frame (floor points,
irradiance, shadows, bounce light, texture) is the same in every frame, so ``StaticScene``
computes ``World.tile_gains`` once and then, per frame, exactly the remaining steps of
``datasets.sim.render.World.render`` -- the per-LED intensity fluctuation, the exposure integral
per (source, row) (eq. 2, ``World.row_weights``), ``World.tile_electrons`` and the sensor chain
``datasets.sim.camera.sensor_readout`` -- in the same order and with the same random draws, so a
frame is bit-identical to ``World.render`` for the same generator state (tested).  The true
exposure start of each frame jitters by ``camera.frame_jitter_s`` around its stamp, as in
``datasets.sim.engine.simulate``.  No PNG is written; only the rendered windows exist.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from datasets.frames import euler_ypr_from_matrix, matrix_from_euler_ypr, so3_log, wrap_angle_deg
from datasets.records import CameraModel, Room
from datasets.sim.camera import normal_table, sensor_readout, tone_curve_lut
from datasets.sim.engine import camera_model
from datasets.sim.leds import exposure_integral
from datasets.sim.render import World
from datasets.sim.scenario import Scenario
from vlp.config import VlpConfig
from vlp.estimator import batch_amplitudes
from vlp.intensity import linearisation_lut
from vlp.poi import PoiLayout, make_layout
from vlp.ranging import LedModel, range_from_amplitude

AXES = ("x_m", "y_m", "z_m", "pitch_deg", "roll_deg", "yaw_deg")
T0_NS = 1_000_000_000
_CV_MAX_CHANNELS = 128  # OpenCV 5: a (n, h, w) array is h x n images of w channels, w <= 128


# --------------------------------------------------------------------------------------------
# rendering
class StaticScene:
    """A ``World`` held at one body pose; ``frame`` / ``poi_series`` render without files.

    ``layout``: the POIs (full-image pixel coordinates); each must lie inside one rendered tile.
    """

    def __init__(self, world: World, R_world_from_body: np.ndarray, p_body_in_world: np.ndarray,
                 layout: PoiLayout, *, heading_rad: float | None = None, body: bool | None = False):
        self.world = world
        self.R = np.asarray(R_world_from_body, float)
        self.p = np.asarray(p_body_in_world, float)
        self.layout = layout
        occ = world.occluders(self.p, heading_rad, body)
        self.gains = [world.tile_gains(tile, self.R, self.p, occ) for tile in world.tiles]
        self._normals = normal_table()
        self._lut = tone_curve_lut(world.cam.tone_curve)
        self._lin = linearisation_lut(8, world.cam.tone_curve)
        self._poi_tiles = []
        for (v0, v1), (u0, u1) in zip(layout.rows, layout.cols):
            for ti, tile in enumerate(world.tiles):
                if tile.r0 <= v0 and v1 <= tile.r0 + tile.h and tile.c0 <= u0 and u1 <= tile.c0 + tile.w:
                    self._poi_tiles.append((ti, v0 - tile.r0, v1 - tile.r0, u0 - tile.c0, u1 - tile.c0))
                    break
            else:
                raise ValueError(f"POI rows {v0}:{v1} cols {u0}:{u1} lie in no rendered tile")

    def tile_images(self, t_exposure_start_s: float, rng: np.random.Generator | None) -> list[np.ndarray]:
        """The 8-bit tiles of one frame: ``World.render``'s per-frame steps on cached gains."""
        w = self.world
        cam = w.cam
        noise_rng = rng if (rng is not None and cam.noise) else None
        led_gain = np.ones(len(w.sources), np.float32)
        rin = w.scenario.room.led_intensity_noise_rel
        if noise_rng is not None and rin > 0:
            led_gain[: w.n_leds_on] += rin * noise_rng.standard_normal(w.n_leds_on).astype(np.float32)
        out = []
        for tile, gains in zip(w.tiles, self.gains):
            weights = w.row_weights(tile, t_exposure_start_s) * led_gain[:, None]
            e = w.tile_electrons(tile, gains, weights)
            out.append(sensor_readout(e, tile, cam, noise_rng, self._normals, self._lut))
        return out

    def frame(self, t_exposure_start_s: float, rng: np.random.Generator | None) -> np.ndarray:
        """The full (H, W) frame (zeros outside the tiles), as ``World.render`` returns it."""
        wd, ht = self.world.cam.resolution
        img = np.zeros((ht, wd), np.uint8)
        for tile, t in zip(self.world.tiles, self.tile_images(t_exposure_start_s, rng)):
            img[tile.r0:tile.r0 + tile.h, tile.c0:tile.c0 + tile.w] = t
        return img

    def tile_batches(self, t_exposure_start_s: np.ndarray, rng: np.random.Generator | None) -> list[np.ndarray]:
        """(n, h, w) 8-bit stacks per tile for n exposure starts, vectorised over frames.

        The same operations as ``tile_images`` frame by frame (``World.row_weights`` is
        ``leds.exposure_integral`` per row; ``World.tile_electrons`` summed in the same order,
        float32), so noise-free stacks equal ``World.render`` bit for bit; with noise the
        random draws come in another order (same distributions).
        """
        w = self.world
        cam = w.cam
        t0 = np.asarray(t_exposure_start_s, float)
        n = len(t0)
        noise_rng = rng if (rng is not None and cam.noise) else None
        led_gain = np.ones((n, len(w.sources)), np.float32)
        rin = w.scenario.room.led_intensity_noise_rel
        if noise_rng is not None and rin > 0:
            led_gain[:, : w.n_leds_on] += rin * noise_rng.standard_normal((n, w.n_leds_on)).astype(np.float32)
        out = []
        for tile, g in zip(w.tiles, self.gains):
            t_rows = t0[:, None] + (tile.r0 + np.arange(tile.h))[None, :] * cam.line_time_s
            W = np.stack([exposure_integral(src, t_rows, cam.exposure_s) for src in w.sources]).astype(np.float32)
            W = W * led_gain.T[:, :, None]  # (K, n, h)
            A = np.zeros((n, tile.h, tile.w), np.float32)
            for k, gd in enumerate(g.gd):
                A += gd[None] * W[k][:, :, None]
            if g.sun is not None:
                A += g.sun * np.float32(cam.exposure_s)
            e = g.albedo * A
            if g.gs is not None and g.ks is not None:
                S = np.zeros_like(A)
                for k, gsk in enumerate(g.gs):
                    S += gsk[None] * W[k][:, :, None]
                e += g.ks * S
            e = e * tile.static_e_gain
            if tile.w <= _CV_MAX_CHANNELS:
                out.append(sensor_readout(e, tile, cam, noise_rng, self._normals, self._lut))
            else:  # cv2 would read a 3-D stack's last axis as > 128 channels: one frame at a time
                out.append(np.stack([sensor_readout(e[i], tile, cam, noise_rng, self._normals, self._lut)
                                     for i in range(n)]))
        return out

    def poi_series(self, n_frames: int, rng: np.random.Generator, *, t0_s: float = 0.0,
                   batch: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (T,) frame stamps, (T, P) linearised POI means) of ``n_frames`` consecutive frames.

        The true exposure start of frame n is t0 + n / rate + jitter (``frame_jitter_s`` rms).
        """
        cam = self.world.cam
        jitter = rng.normal(0.0, cam.frame_jitter_s, n_frames) if cam.frame_jitter_s > 0 else np.zeros(n_frames)
        t_start = t0_s + np.arange(n_frames) / cam.rate_hz + jitter
        x = np.empty((n_frames, len(self._poi_tiles)))
        for b0 in range(0, n_frames, batch):
            stacks = self.tile_batches(t_start[b0:b0 + batch], rng)
            for i, (ti, r0, r1, c0, c1) in enumerate(self._poi_tiles):
                x[b0:b0 + batch, i] = self._lin[stacks[ti][:, r0:r1, c0:c1]].mean(axis=(1, 2))
        t_ns = T0_NS + np.rint((t0_s + np.arange(n_frames) / cam.rate_hz) * 1e9).astype(np.int64)
        return t_ns, x


def window_amplitudes(scene: StaticScene, room: Room, camera: CameraModel, config: VlpConfig,
                      n_windows: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(amplitudes (W, P, K), sigma (W, P, K)) of ``n_windows`` disjoint N-frame windows, computed
    as the streaming estimator does (``vlp.estimator.batch_amplitudes``)."""
    N = config.window_frames
    t_ns, x = scene.poi_series(n_windows * N, rng)
    a, s, _ = batch_amplitudes(x, t_ns, room, camera, config, hop=N)
    return a, s


def with_camera(sc: Scenario, **changes) -> Scenario:
    return replace(sc, camera=replace(sc.camera, **changes))


def with_room(sc: Scenario, **changes) -> Scenario:
    return replace(sc, room=replace(sc.room, **changes))


def centre_window_scenario(sc: Scenario, poi_px: int) -> tuple[Scenario, PoiLayout]:
    """Render only a window at the principal point large enough for a ``poi_px`` POI."""
    cam = sc.camera
    step = cam.coarse_step_px
    half = max(poi_px // 2, step)
    half += (-half) % max(step // 2, 1)
    fx, fy, cx, cy = cam.intrinsics_vec
    sc2 = with_camera(sc, windows_px=((int(round(cx)), int(round(cy))),), window_half_px=half)
    layout = make_layout(np.array([[cx, cy]]), poi_px, cam.resolution)
    return sc2, layout


def single_led_room(room: Room, led: int = 0) -> Room:
    return replace(room, leds=(room.leds[led],))


# --------------------------------------------------------------------------------------------
# single-LED ranging (Sections 5.1, 5.2)
PAPER_RANGING_DIR = np.array([3.0, 3.5]) / math.hypot(3.0, 3.5)  # paper-ranging: toward the far corner
D0_M = tuple(0.5 * i for i in range(8))  # 0.0 .. 3.5 m
CAL_D_M = tuple(0.25 + 0.5 * i for i in range(8))  # calibration stops between the test points


def ranging_pose(led_xy: np.ndarray, d0_m: float, height_m: float = 1.15) -> tuple[np.ndarray, np.ndarray]:
    """Phone flat (zero pose) with the optical axis on the floor point d0 from LED 0's foot."""
    xy = np.asarray(led_xy, float) + d0_m * PAPER_RANGING_DIR
    return np.eye(3), np.array([xy[0], xy[1], height_m])


@dataclass(frozen=True)
class SechFit:
    """LED 0's eq. (5) parameters at the POI's gain: A = C / (2 cosh(pi sigma d / 2))."""

    c: float
    sigma_per_m: float
    rms_log: float

    def model(self, led_xy: np.ndarray, height_m: float) -> LedModel:
        return LedModel("sech", np.array([self.c]), np.array([self.sigma_per_m]), np.array([height_m]),
                        np.asarray(led_xy, float).reshape(1, 2))


def fit_sech(d_m: np.ndarray, amp: np.ndarray) -> SechFit:
    """Least squares of log A = log C - log(2 cosh(pi sigma d / 2)) (eq. 5 in logs)."""
    d = np.asarray(d_m, float)
    y = np.log(np.maximum(np.asarray(amp, float), 1e-300))

    def fun(x):
        z = 0.5 * np.pi * np.exp(x[1]) * d
        return y - (x[0] - np.logaddexp(z, -z))

    best = None
    for s0 in (0.2, 0.5, 1.0, 2.0):
        sol = least_squares(fun, [float(np.max(y)) + np.log(2.0), np.log(s0)], xtol=1e-12, ftol=1e-12)
        if best is None or sol.cost < best.cost:
            best = sol
    return SechFit(float(np.exp(best.x[0])), float(np.exp(best.x[1])), float(np.sqrt(np.mean(best.fun**2))))


def ranging_errors(sc: Scenario, *, d0_list=D0_M, n_est: int, n_cal: int, poi_px: int = 32,
                   seed: int = 0, config: VlpConfig | None = None) -> dict:
    """Sections 5.1 / 5.2: LED 0 alone; calibrate eq. (5) on this floor and camera setting at
    stops between the test points (``CAL_D_M``, other floor texture, ``n_cal`` windows each),
    then range ``n_est`` independent windows at each d0 by eq. (7).

    ``config`` default: eq. (3) without the timing correction (see the comment below).
    Returns {"cal": SechFit, "d0": {d0: {"errors": (n,), "amplitudes": (n,)}}}.
    """
    # eq. (3) as the paper: with one LED the timing correction of vlp.spectrum fits each frame's
    # offset to the only tone and nearly doubles the amplitude spread (measured: 4.0 % vs 2.2 %)
    cfg = config or VlpConfig(poi_size_px=poi_px, timing_correction=False)
    ss = np.random.SeedSequence([int(seed), 0x5A4E])
    rng_world, rng_cal, rng_est = (np.random.default_rng(s) for s in ss.spawn(3))
    sc2, layout = centre_window_scenario(sc, poi_px)
    world = World(sc2, rng=rng_world)
    cam = camera_model(sc2)
    room1 = single_led_room(world.room)
    led_xy = room1.led_positions_m[0, :2]
    h = float(room1.led_positions_m[0, 2])

    def true_d(R, p):
        from vlp.joint import floor_points_from_pose
        from vlp.pose import undistort_pixels

        pts, _ = floor_points_from_pose(cam, p, R, undistort_pixels(cam, layout.patch_centers_px))
        return float(np.linalg.norm(pts[0, :2] - led_xy))

    cal_d, cal_a = [], []
    for d in CAL_D_M:
        R, p = ranging_pose(led_xy, d)
        a, _ = window_amplitudes(StaticScene(world, R, p, layout), room1, cam, cfg, n_cal, rng_cal)
        cal_d += [true_d(R, p)] * n_cal
        cal_a += list(a[:, 0, 0])
    cal = fit_sech(np.array(cal_d), np.array(cal_a))
    model = cal.model(led_xy, h)
    bounds = np.asarray(world.room.floor_bounds_m, float)
    d_max = float(np.linalg.norm(bounds[1] - bounds[0]))  # no floor point is farther from the LED
    out = {}
    for d0 in d0_list:
        R, p = ranging_pose(led_xy, d0)
        a, _ = window_amplitudes(StaticScene(world, R, p, layout), room1, cam, cfg, n_est, rng_est)
        est = range_from_amplitude(model, a[:, 0, :])[:, 0]
        est = np.where(est <= d_max, est, np.nan)  # beyond the floor: a missing value, not a range
        out[float(d0)] = {"errors": est - true_d(R, p), "amplitudes": a[:, 0, 0]}
    return {"cal": cal, "d0": out}


def error_stats(err: np.ndarray) -> dict:
    """mean error, std, p90 of |error| (numpy linear percentile), mean |error|, count of the finite
    errors (NaN = a missing estimate) and their fraction."""
    e_all = np.asarray(err, float)
    e = e_all[np.isfinite(e_all)]
    if not len(e):
        return {"mean_error_m": None, "std_m": None, "p90_abs_m": None, "mean_abs_m": None, "n": 0,
                "valid_fraction": 0.0, "reason": "no estimate within the floor (amplitude too small or clipped)"}
    return {"mean_error_m": float(e.mean()), "std_m": float(e.std(ddof=1)) if len(e) > 1 else 0.0,
            "p90_abs_m": float(np.percentile(np.abs(e), 90)), "mean_abs_m": float(np.mean(np.abs(e))),
            "n": int(len(e)), "valid_fraction": float(len(e) / max(len(e_all), 1))}


def cdf_points(err: np.ndarray, levels=(0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 1.0)) -> dict:
    """The empirical CDF of |error| as quantiles: {"q50": ..., "q90": ...}."""
    e = np.abs(np.asarray(err, float))
    e = e[np.isfinite(e)]
    if not len(e):
        return {}
    return {f"q{int(round(100 * q))}": float(np.quantile(e, q)) for q in levels}


# --------------------------------------------------------------------------------------------
# poses
def pose_error(p_true, R_true, p_est, R_est) -> np.ndarray:
    """(9,) signed errors: x, y, z (m), pitch, roll, yaw (deg, wrapped), local dtheta (rad, 3)."""
    e_ypr = wrap_angle_deg(np.degrees(euler_ypr_from_matrix(R_est) - euler_ypr_from_matrix(R_true)))
    return np.concatenate([np.asarray(p_est) - np.asarray(p_true), [e_ypr[1], e_ypr[2], e_ypr[0]],
                           so3_log(np.asarray(R_true).T @ np.asarray(R_est))])


def pose_from_ypr_deg(p_m, yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0):
    return np.asarray(p_m, float), matrix_from_euler_ypr(*np.radians([yaw_deg, pitch_deg, roll_deg]))


def p90_axes(errors: np.ndarray) -> dict:
    e = np.asarray(errors, float).reshape(-1, 9)
    if not len(e):
        return {k: None for k in AXES}
    return {k: float(np.percentile(np.abs(e[:, i]), 90)) for i, k in enumerate(AXES)}


def clean_json(obj):
    """Replace NaN / inf by None and numpy scalars / arrays by Python values (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
