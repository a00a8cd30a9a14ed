"""Section 5.2.1 (Figure 5): ISO {22, 100, 300, 704} x shutter {1/1000, 1/500, 1/300, 1/150,
1/60} s; mean absolute error and std of d0 over all d0 = 0 .. 3.5 m (LED 0 alone, white mat).

Each setting is calibrated on its own (eq. 5 fitted at the calibration stops with that ISO and
shutter), as a user of eq. (7) would.  The camera model scales the signal by ISO / 440 DN per
electron and the exposure by T (with the sinc of eq. 4), clips at 255 DN and the 4500 e- well.
"""
from __future__ import annotations

import time

import numpy as np

from datasets.sim import load_scenario

from .common import clean_json, error_stats, ranging_errors, with_camera

ISOS = (22, 100, 300, 704)
SHUTTERS = ("1/1000", "1/500", "1/300", "1/150", "1/60")
PAPER = {"ISO22_1/1000": "not available (missing values in the measurement)",
         "finding": "ISO >= 300 gives centimetre-level estimates; too short shutters make images too dark; "
                    "the paper then uses ISO 500, 1/500 s",
         "note": "Fig. 5 values are a figure; the text gives these findings"}


def run(seed: int = 0, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    isos = (22, 300) if quick else ISOS
    shutters = ("1/1000", "1/150") if quick else SHUTTERS
    d0_list = (0.5, 2.0) if quick else tuple(0.5 * i for i in range(8))
    n_est, n_cal = (8, 3) if quick else (100, 20)
    base = load_scenario("paper-ranging")
    grid = {}
    for i, iso in enumerate(isos):
        for j, ss in enumerate(shutters):
            T = 1.0 / float(ss.split("/")[1])
            sc = with_camera(base, iso=float(iso), exposure_s=T)
            key = f"ISO{iso}_{ss}"
            try:
                r = ranging_errors(sc, d0_list=d0_list, n_est=n_est, n_cal=n_cal, seed=seed * 1000 + 10 * i + j)
            except Exception as err:  # a setting whose signal vanishes: reported, not fatal
                grid[key] = {"iso": iso, "shutter_s": T, "mean_abs_m": None, "std_m": None,
                             "reason": f"{type(err).__name__}: {err}"}
                continue
            e = np.concatenate([v["errors"] for v in r["d0"].values()])
            st = error_stats(e)
            grid[key] = {"iso": iso, "shutter_s": T, "mean_abs_m": st["mean_abs_m"], "std_m": st["std_m"],
                         "p90_abs_m": st["p90_abs_m"], "n": st["n"],
                         "mean_amplitude_dn_at_d0": {f"{d:.1f}": float(np.mean(v["amplitudes"]) * 255.0)
                                                     for d, v in r["d0"].items()}}
            grid[key]["valid_fraction"] = st["valid_fraction"]
            if st["n"] == 0:
                grid[key]["reason"] = st["reason"]
            elif st["valid_fraction"] < 0.95:
                grid[key]["reason"] = (f"missing values: {100 * (1 - st['valid_fraction']):.0f} % of the estimates beyond "
                                       "the floor (figures over the rest)")
    return clean_json({"grid": grid, "paper": PAPER,
                       "setup": {"d0_m": list(d0_list), "n_estimates": n_est, "n_calibration_windows": n_cal,
                                 "material": "white_mat", "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
