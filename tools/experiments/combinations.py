"""Figure 16: yaw error against the number of POIs, over all 502 subsets of the 9 POIs (>= 2).

The ``paper-static`` windows (``static6dof``'s scene and rendering) give per window the nine
calibration-free floor points of eq. (8-9) (``vlp.floorpoint.fit_calibration_free``, the paper's
method).  For a subset S, yaw is the rotation of the 2-D similarity (Umeyama 1991, closed form
in 2-D: angle = atan2(sum q x F, sum q . F) over centred points) that maps each POI's ray offset
in the level body frame, q_i = (x_n, -y_n) (rear camera, CONVENTIONS.md), onto its floor point
F_i: the phone is level in Section 5.3, so the floor points are a rotated, scaled and shifted
copy of the rays, which needs only two points.  ``variants.calibrated`` repeats it with eq. (9)
floor points from the per-LED calibration of the paper-calib walk (``calib``).  Per subset: p90 of |yaw error| over the windows;
per subset size: min / median / max (and mean) of those p90s.
"""
from __future__ import annotations

import itertools
import time

import numpy as np

from datasets.frames import euler_ypr_from_matrix
from datasets.sim import load_scenario
from datasets.sim.engine import camera_model
from datasets.sim.render import World
from vlp.config import VlpConfig
from vlp.estimator import resolve_led_model
from vlp.floorpoint import fit_calibration_free, make_floor_grid, solve_floor_points
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels

from .calib import calibrate_paper_room, room_with_calibration
from .common import StaticScene, clean_json, pose_from_ypr_deg, window_amplitudes

PAPER = {"2": {"min_p90_deg": 6.15, "max_p90_deg": 27.09}, "8": {"min_p90_deg": 3.25, "max_p90_deg": 5.77},
         "n_subsets": 502}


def yaw_from_points(q: np.ndarray, F: np.ndarray) -> float:
    """Rotation angle (rad) of the least-squares 2-D similarity q -> F (Umeyama 1991)."""
    qc = q - q.mean(axis=0)
    Fc = F - F.mean(axis=0)
    return float(np.arctan2(np.sum(qc[:, 0] * Fc[:, 1] - qc[:, 1] * Fc[:, 0]), np.sum(qc * Fc)))


def subsets(n: int = 9, min_size: int = 2):
    for k in range(min_size, n + 1):
        yield from itertools.combinations(range(n), k)


def _by_size(q, xy, valid, yaw_true, n_poi) -> dict:
    """Per subset size: min / median / max / mean over subsets of the p90 |yaw error| (deg)."""
    by_size: dict[int, list[float]] = {}
    for sub in subsets(n_poi):
        idx = np.array(sub)
        errs = [np.degrees(np.angle(np.exp(1j * (yaw_from_points(q[idx], xy[w, idx]) - yaw_true))))
                for w in range(len(xy)) if np.all(valid[w, idx])]
        if errs:
            by_size.setdefault(len(sub), []).append(float(np.percentile(np.abs(errs), 90)))
    sizes = {}
    for k in range(2, n_poi + 1):
        v = np.array(by_size.get(k, []))
        sizes[str(k)] = ({"n_subsets": int(len(v)), "min_p90_deg": float(v.min()), "median_p90_deg": float(np.median(v)),
                          "max_p90_deg": float(v.max()), "mean_p90_deg": float(v.mean())} if len(v)
                         else {"n_subsets": 0, "min_p90_deg": None, "median_p90_deg": None, "max_p90_deg": None,
                               "reason": "no window with all POIs of a subset valid"})
    return sizes


def run(seed: int = 0, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    n_est = 6 if quick else 100
    sc = load_scenario("paper-static")
    ss = np.random.SeedSequence([int(seed), 0xC0B1])
    rng_world, rng_noise = (np.random.default_rng(s) for s in ss.spawn(2))
    world = World(sc, rng=rng_world)
    cam = camera_model(sc)
    pose0 = sc.trajectory[0]
    p_true, R_true = pose_from_ypr_deg(pose0.position_m, pose0.yaw_deg, pose0.pitch_deg, pose0.roll_deg)
    yaw_true = float(euler_ypr_from_matrix(R_true)[0])
    cfg = VlpConfig(method="paper", ranging="calibration_free")
    layout = layout_from_config(cfg.poi_layout, cfg.poi_size_px, cam.resolution)
    uv = undistort_pixels(cam, layout.patch_centers_px)
    fx, fy, cx, cy = cam.intrinsics
    rays_c = np.column_stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))])
    q = (rays_c @ cam.T_body_from_camera[:3, :3].T)[:, :2]  # level body: offsets up to the height
    amps, sigs = window_amplitudes(StaticScene(world, R_true, p_true, layout), world.room, cam, cfg, n_est, rng_noise)
    model, _ = resolve_led_model(world.room, cfg)
    floors_cf = [fit_calibration_free(model, amps[i], sigs[i], world.room.floor_bounds_m,
                                      shape_init=float(np.mean(model.shape)), min_snr=cfg.min_snr,
                                      iterations=cfg.floor_iterations) for i in range(n_est)]
    cal, cal_info = calibrate_paper_room(seed, quick, cfg)
    cal_cfg = VlpConfig(method="paper", ranging="calibrated", model=cal.preferred_model)
    cal_model, _ = resolve_led_model(room_with_calibration(world.room, cal), cal_cfg)
    grid = make_floor_grid(cal_model, world.room.floor_bounds_m)
    floors_cal = [solve_floor_points(cal_model, amps[i], sigs[i], world.room.floor_bounds_m, min_snr=cfg.min_snr,
                                     iterations=cfg.floor_iterations, grid=grid) for i in range(n_est)]
    variants = {}
    for name, floors in (("calibration_free", floors_cf), ("calibrated", floors_cal)):
        xy = np.array([f.xy_m for f in floors])  # (W, P, 2)
        valid = np.array([f.valid for f in floors])  # (W, P)
        variants[name] = {"sizes": _by_size(q, xy, valid, yaw_true, len(layout)),
                          "valid_fraction_per_poi": valid.mean(axis=0).tolist()}
    n_sub = sum(1 for _ in subsets(len(layout)))
    return clean_json({"sizes": variants["calibration_free"]["sizes"], "variants": variants, "n_subsets": n_sub,
                       "paper": PAPER, "calibration": cal_info,
                       "setup": {"scenario": "paper-static",
                                 "method": "sizes: calibration-free floor points (eq. 8-9, the paper's); variants.calibrated: "
                                           "eq. (9) with the per-LED calibration of the paper-calib walk",
                                 "yaw": "2-D similarity of level-body ray offsets to floor points",
                                 "n_estimates": n_est, "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
