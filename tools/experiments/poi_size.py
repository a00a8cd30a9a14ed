"""Section 5.2.5 (Figure 11): std of the d0 estimate at d0 = 1.0 m for 2^n x 2^n POIs, n = 0..8.

LED 0 alone on the white mat (``paper-ranging`` geometry), POI at the principal point; eq. (5)
calibrated per POI size (``common.ranging_errors``), 100 windows per size.
"""
from __future__ import annotations

import time

import numpy as np

from datasets.sim import load_scenario

from .common import clean_json, error_stats, ranging_errors

# Figure 11 (text): std within 0.05 m at 32 x 32 (n = 5), decreasing with n; mean error within 0.05 m
PAPER = {"std_m_at_n5_max": 0.05, "mean_error_m_abs_max": 0.05, "trend": "std decreases as n grows",
         "note": "Fig. 11 values are a figure; the text gives these bounds"}


def run(seed: int = 0, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    ns = (0, 2, 5) if quick else tuple(range(9))
    n_est, n_cal = (16, 4) if quick else (100, 20)
    sc = load_scenario("paper-ranging")
    rows = {}
    for n in ns:
        r = ranging_errors(sc, d0_list=(1.0,), n_est=n_est, n_cal=n_cal, poi_px=2**n, seed=seed * 100 + n)
        st = error_stats(r["d0"][1.0]["errors"])
        a = r["d0"][1.0]["amplitudes"]
        st["amplitude_rel_std"] = float(np.std(a, ddof=1) / np.mean(a))
        rows[str(n)] = {"poi_px": 2**n, **st}
    return clean_json({"n": rows, "paper": PAPER,
                       "setup": {"d0_m": 1.0, "material": "white_mat", "n_estimates": n_est,
                                 "n_calibration_windows": n_cal, "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
