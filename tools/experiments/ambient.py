"""Section 5.2.3 (Figure 8): ranging under (a) no sunlight, (b) sunlight, (c) fluorescent lamps.

LED 0 alone on the white mat, d0 = 0 .. 3.5 m, 100 windows per d0; eq. (5) calibrated in each
setting.  (b) adds a uniform DC floor irradiance ``SUN_W_M2`` (about 2x LED 0's mean irradiance
1 m from its foot); (c) two ceiling fluorescent lamps on 50 Hz mains (east Japan, the paper's
setting): their 100 Hz flicker lands on DC at 50 fps, but the frame-start jitter turns part of it
into broadband noise.  CDFs of |error| are given as quantiles, all d0 pooled and per d0.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from datasets.sim import load_scenario

from .common import cdf_points, clean_json, error_stats, ranging_errors

SUN_W_M2 = 0.3
FLUORESCENT_M = ((2.1, 1.75, 2.6), (2.1, 3.25, 2.6))
PAPER = {"no_sun_p90_max_m": 0.3, "finding": "error grows with d0 in every setting; fluorescent lights degrade most "
         "(Fig. 8C); sunlight at d0 = 2.0 m shows > 0.4 m systematic errors attributed to camera placement",
         "note": "Fig. 8 is a CDF figure; the text gives these bounds"}


def settings(base):
    amb = base.ambient
    return {
        "no_sun": base,
        "sunlight": replace(base, ambient=replace(amb, sun_irradiance_w_m2=SUN_W_M2)),
        "fluorescent": replace(base, ambient=replace(amb, fluorescent_mains_hz=50.0,
                                                      fluorescent_positions_m=FLUORESCENT_M)),
    }


def run(seed: int = 0, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    d0_list = (0.5, 2.0) if quick else tuple(0.5 * i for i in range(8))
    n_est, n_cal = (10, 3) if quick else (100, 20)
    out = {}
    for i, (name, sc) in enumerate(settings(load_scenario("paper-ranging")).items()):
        r = ranging_errors(sc, d0_list=d0_list, n_est=n_est, n_cal=n_cal, seed=seed * 100 + i)
        e = np.concatenate([v["errors"] for v in r["d0"].values()])
        out[name] = {"all": error_stats(e), "cdf_abs_error_m": cdf_points(e),
                     "d0": {f"{d:.1f}": {**error_stats(v["errors"]), "cdf_abs_error_m": cdf_points(v["errors"])}
                            for d, v in r["d0"].items()}}
    return clean_json({"settings": out, "paper": PAPER,
                       "setup": {"sun_irradiance_w_m2": SUN_W_M2, "fluorescent_mains_hz": 50,
                                 "fluorescent_positions_m": FLUORESCENT_M, "d0_m": list(d0_list),
                                 "n_estimates": n_est, "seed": seed, "quick": quick},
                       "seconds": round(time.perf_counter() - t0, 1)})
