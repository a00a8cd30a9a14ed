"""Sections 5.1 and 5.2.2: ranging with LED 0 alone, d0 = 0 .. 3.5 m, on each floor material.

``paper-ranging`` geometry (phone flat at 1.15 m, optical axis on the floor point d0 from LED 0's
foot toward the far corner), 32 x 32 POI at the principal point, 50-frame windows.  Per material
the floor is that material everywhere; eq. (5)'s (C', sigma) of LED 0 are calibrated on the same
floor and camera setting at stops between the test points (``common.CAL_D_M``: other texture,
same LED) and every window is ranged by eq. (7) (``vlp.ranging.range_from_amplitude``).
Error = estimated minus true horizontal distance of the POI centre's floor point.
"""
from __future__ import annotations

import time

import numpy as np

from datasets.records import MATERIALS
from datasets.sim import load_scenario

from .common import D0_M, clean_json, error_stats, ranging_errors, with_room

# Figure 7 (CDFs per material, read as text in Section 5.2.2): on the good floors the p90 stays
# within 0.15 m except at d0 = 3.5 m; black mat, glossy wood and artificial grass are worse.
PAPER = {"good_floors": ["white_mat", "gray_mat", "matte_wood", "marble"],
         "good_floor_p90_max_m_except_3.5": 0.15,
         "worse_floors": ["black_mat", "glossy_wood", "artificial_grass"],
         "note": "Fig. 7 is a CDF figure; the paper states only these bounds in its text"}


def run(seed: int = 0, quick: bool = False, *, materials=None) -> dict:
    t0 = time.perf_counter()
    n_est, n_cal = (8, 3) if quick else (100, 20)
    d0_list = (0.0, 1.0, 2.0) if quick else D0_M
    mats = tuple(materials or (("white_mat", "black_mat", "artificial_grass") if quick else MATERIALS))
    base = load_scenario("paper-ranging")
    out = {}
    for i, mat in enumerate(mats):
        sc = with_room(base, floor_default=mat, zones=())
        r = ranging_errors(sc, d0_list=d0_list, n_est=n_est, n_cal=n_cal, seed=seed * 100 + i)
        per = {f"{d0:.1f}": error_stats(v["errors"]) for d0, v in r["d0"].items()}
        all_e = np.concatenate([v["errors"] for v in r["d0"].values()])
        le2 = np.concatenate([v["errors"] for d0, v in r["d0"].items() if d0 <= 2.0])
        out[mat] = {"d0": per, "all": error_stats(all_e), "d0_le_2m": error_stats(le2),
                    "calibration": {"c": r["cal"].c, "sigma_per_m": r["cal"].sigma_per_m,
                                    "rms_log": r["cal"].rms_log}}
    return clean_json({"materials": out, "paper": PAPER,
                       "setup": {"scenario": "paper-ranging", "n_estimates": n_est, "n_calibration_windows": n_cal,
                                 "d0_m": list(d0_list), "poi_px": 32, "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
