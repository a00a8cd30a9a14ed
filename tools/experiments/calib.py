"""The calibration walk behind the ``*_calibrated`` methods (issue 3, Build item 4).

Full runs simulate the ``paper-calib`` recording (a lawnmower walk over the whole floor at
0.9-1.4 m, pitch 0-36 deg, roll +-15 deg, 640 x 360 camera) into a temporary folder, read it
back and call ``vlp.calibration.calibrate_recording`` -- exactly what ``refrec calibrate`` does.
Quick runs (tests) instead render static stops at known poses over the same room with the
same physics (``StaticScene``, the paper-calib camera limited to the nine POI windows) and fit
them with ``vlp.calibration.calibrate_from_amplitudes``, the same fit on fewer samples.
Either way the fixtures come from the room's own seed, so the calibration describes the same
LEDs the paper-static scene is lit by.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from datasets.records import Room
from datasets.sim import load_scenario, simulate
from datasets.sim.engine import camera_model
from datasets.sim.render import World
from vlp.calibration import LedCalibration, calibrate_from_amplitudes, calibrate_recording, calibrated_room
from vlp.config import VlpConfig
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels

from .common import StaticScene, pose_from_ypr_deg, window_amplitudes, with_camera


# Motion-aware calibration (vlp.calibration, this session): every window of the walk is used, its
# model being the mean light along each POI's floor path; amplitudes fitted with a quadratic trend
# (a walking POI's DC drift otherwise leaks into LED 0's 1-cycle-per-window bin).  Before, only
# windows whose floor points moved < 0.15 m were used (61 samples with seed 0).
MAX_MOTION_M = None
# More POIs than the paper's 3 x 3 for the calibration only: the correction describes the room,
# so the more floor each window covers, the better (8 x 5 over the 640 x 360 image).
CALIB_POI_LAYOUT = "spread:8x5"


def calibration_summary(cal: LedCalibration) -> dict:
    return {
        "sech_c_rel": cal.sech_c_rel.tolist(), "sech_sigma_per_m": cal.sech_sigma_per_m.tolist(),
        "lambertian_power_rel": cal.lambertian_power_rel.tolist(), "lambertian_m": cal.lambertian_m.tolist(),
        "sech_rms": cal.sech_rms, "lambertian_rms": cal.lambertian_rms,
        "preferred_model": cal.preferred_model, "samples": cal.samples,
        "sech_log_sigma_model": cal.sech_log_sigma_model, "lambertian_log_sigma_model": cal.lambertian_log_sigma_model,
        "multipath": cal.info,
    }


def static_stops(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` known poses over the LED square: height 0.9-1.4 m, pitch 0-36, roll +-15 deg."""
    out = []
    for _ in range(n):
        xy = rng.uniform([0.4, 0.4], [3.7, 3.6])
        out.append(pose_from_ypr_deg([xy[0], xy[1], rng.uniform(0.9, 1.4)], rng.uniform(0, 360),
                                     rng.uniform(0, 36), rng.uniform(-15, 15)))
    return out


def calibrate_static_stops(seed: int, n_stops: int = 16, windows_per_stop: int = 1,
                           config: VlpConfig = VlpConfig()) -> LedCalibration:
    """Quick calibration: ``n_stops`` static stops of the paper-calib room and camera."""
    sc = load_scenario("paper-calib")
    cam = sc.camera
    layout = layout_from_config(config.poi_layout, config.poi_size_px, cam.resolution)
    wins = tuple((int(round(u)), int(round(v))) for u, v in layout.patch_centers_px)
    sc = with_camera(sc, windows_px=wins, window_half_px=24)
    ss = np.random.SeedSequence([int(seed), 0xCA1B])
    rng_world, rng_pose, rng_noise = (np.random.default_rng(s) for s in ss.spawn(3))
    world = World(sc, rng=rng_world)
    cm = camera_model(sc)
    poses, amps, sigs = [], [], []
    for p, R in static_stops(n_stops, rng_pose):
        a, s = window_amplitudes(StaticScene(world, R, p, layout), world.room, cm, config, windows_per_stop, rng_noise)
        for i in range(windows_per_stop):
            poses.append((p, R))
            amps.append(a[i])
            sigs.append(s[i])
    uv = undistort_pixels(cm, layout.patch_centers_px)
    return calibrate_from_amplitudes(np.array(amps), np.array(sigs), poses, cm, uv, world.room,
                                     min_snr=config.min_snr)


def calibrate_paper_room(seed: int, quick: bool, config: VlpConfig = VlpConfig()) -> tuple[LedCalibration, dict]:
    """(calibration, info) from the paper-calib walk (full) or static stops (quick)."""
    t0 = time.perf_counter()
    if quick:
        cal = calibrate_static_stops(seed, config=config)
        info = {"source": "quick: 16 static stops of the paper-calib room and camera (9 POI windows, 1 window each)"}
    else:
        from datasets.recording import read_recording

        with tempfile.TemporaryDirectory(prefix="refrec-calib-") as tmp:
            out = simulate("paper-calib", Path(tmp) / "paper-calib", seed=seed)
            rec = read_recording(out)
            cal = calibrate_recording(rec, config, max_motion_m=MAX_MOTION_M, poi_layout=CALIB_POI_LAYOUT)
        info = {"source": f"paper-calib recording simulated with seed {seed}, vlp.calibration.calibrate_recording "
                          f"(max_motion_m={MAX_MOTION_M}, poi_layout={CALIB_POI_LAYOUT}, motion-aware, detrended, "
                          "multipath correction)"}
    info["seconds"] = round(time.perf_counter() - t0, 1)
    info["fit"] = calibration_summary(cal)
    return cal, info


def room_with_calibration(room: Room, cal: LedCalibration) -> Room:
    return calibrated_room(room, cal)
