"""Section 5.2.4 (Figures 9, 10): a movable white wall at distance w behind the measurement point.

LED 0 alone on the white mat; the POI's floor point fixed at d0 = 1.0 m from LED 0's foot (the
geometry between LED and point never changes); a 2 m wide, 2 m high wall (albedo 0.85, the
simulator's one-bounce radiosity, docs/simulator.md "Multipath") stands perpendicular to the
LED-point line at w = 0.5, 1.0, 1.5, 2.0 m beyond the point.  Reported: the mean LED 0 amplitude
over 100 windows normalised by its value at w = 0.5 m (Fig. 10), beside the no-wall amplitude,
and the range error the wall causes when eq. (5) was calibrated without it.
"""
from __future__ import annotations

import time

import numpy as np

from datasets.sim import load_scenario
from datasets.sim.scenario import MovableWall
from vlp.ranging import range_from_amplitude

from .common import PAPER_RANGING_DIR, clean_json, error_stats, ranging_errors, with_room

WALLS_M = (0.5, 1.0, 1.5, 2.0)
D0 = 1.0
PAPER = {"normalised_amplitude": "decreases with the wall distance (1 at 0.5 m)",
         "note": "Fig. 10 values are a figure; the text gives the trend"}


def wall_at(led_xy: np.ndarray, w_m: float, half_width_m: float = 1.0) -> MovableWall:
    c = np.asarray(led_xy, float) + (D0 + w_m) * PAPER_RANGING_DIR
    n = np.array([-PAPER_RANGING_DIR[1], PAPER_RANGING_DIR[0]])
    p0, p1 = c - half_width_m * n, c + half_width_m * n
    return MovableWall(tuple(map(float, p0)), tuple(map(float, p1)), 2.0, 0.85)


def run(seed: int = 0, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    n_est, n_cal = (10, 3) if quick else (100, 20)
    walls = (0.5, 2.0) if quick else WALLS_M
    base = load_scenario("paper-ranging")
    led_xy = np.asarray(base.room.leds[0].position_m[:2], float)
    ref = ranging_errors(base, d0_list=(D0,), n_est=n_est, n_cal=n_cal, seed=seed * 100)
    model = ref["cal"].model(led_xy, float(base.room.leds[0].position_m[2]))
    a_ref = float(np.mean(ref["d0"][D0]["amplitudes"]))
    rows = {}
    for i, w in enumerate(walls):
        sc = with_room(base, movable_wall=wall_at(led_xy, w))
        r = ranging_errors(sc, d0_list=(D0,), n_est=n_est, n_cal=1, seed=seed * 100 + 1 + i)
        a = r["d0"][D0]["amplitudes"]
        est_ref = range_from_amplitude(model, ref["d0"][D0]["amplitudes"][:, None])[:, 0]
        true_d = float(np.mean(est_ref - ref["d0"][D0]["errors"]))  # the POI centre's true distance
        est = range_from_amplitude(model, a[:, None])[:, 0]
        rows[f"{w:.1f}"] = {"mean_amplitude": float(np.mean(a)), "amplitude_std": float(np.std(a, ddof=1)),
                            "amplitude_over_no_wall": float(np.mean(a) / a_ref),
                            "range_error_no_wall_calibration": error_stats(est - true_d)}
    a05 = rows[f"{walls[0]:.1f}"]["mean_amplitude"]
    for v in rows.values():
        v["normalised_at_0.5m"] = v["mean_amplitude"] / a05
    return clean_json({"walls": rows, "no_wall": {"mean_amplitude": a_ref,
                                                   "range_error": error_stats(ref["d0"][D0]["errors"])},
                       "paper": PAPER,
                       "setup": {"d0_m": D0, "wall": "2 m wide, 2 m high, albedo 0.85, perpendicular to the LED-POI line",
                                 "n_estimates": n_est, "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
