"""Quick runs of Section 5.3 (static6dof) and Figure 16 (combinations): the documented JSON and
figures a broken pipeline would miss."""
from __future__ import annotations

import json
import math

import pytest

from tools.experiments import combinations, static6dof

AXES = ("x_m", "y_m", "z_m", "pitch_deg", "roll_deg", "yaw_deg")


@pytest.fixture(scope="module")
def static_quick():
    return static6dof.run(seed=0, quick=True)


def test_static6dof_json_shape(static_quick):
    r = static_quick
    json.dumps(r, allow_nan=False)
    assert set(r["methods"]) == {"paper", "joint", "paper_calibrated", "joint_calibrated", "joint_calibrated_gravity"}
    for m in r["methods"].values():
        assert set(m["p90"]) == set(AXES)
    assert set(r["paper"]["p90"]) == set(AXES)
    assert r["pose_grid"]["poses"] and "joint_calibrated" in r["pose_grid"]["poses"][0]


def test_static6dof_joint_calibrated_within_generous_bounds(static_quick):
    jc = static_quick["methods"]["joint_calibrated"]
    assert jc["accepted"] >= 0.75
    p = jc["p90"]
    # generous: the simulated geometry is ill-conditioned (see docs/experiments.md), but a broken
    # pipeline (wrong frame, wrong LED order, swapped axes) lands metres / tens of degrees off
    assert p["x_m"] < 1.5 and p["y_m"] < 1.5 and p["z_m"] < 1.2
    assert p["yaw_deg"] < 30.0
    assert all(math.isfinite(p[a]) for a in AXES)


def test_static6dof_gravity_prior_fixes_the_tilt_and_reports_consistency(static_quick):
    g = static_quick["methods"]["joint_calibrated_gravity"]
    assert g["accepted"] >= 0.75
    # the prior's std is 0.01 rad (0.57 deg) about each axis: tilt errors stay within ~3 sigma
    assert g["p90"]["pitch_deg"] < 2.0 and g["p90"]["roll_deg"] < 2.0
    c = g["consistency"]
    assert c["claimed_std_median"]["dtheta_x_deg"] < 0.6 and c["nees_mean"] > 0
    for k in ("x_m", "y_m", "z_m"):
        # ratio of RMS error to claimed std: finite, and the claimed std is not absurdly large
        assert 0.05 < c["ratio_rms_error_over_claimed"][k] < 1e3


def test_static6dof_calibration_and_crb(static_quick):
    fit = static_quick["calibration"]["fit"]
    assert static_quick["attenuation_model"] == fit["preferred_model"] == "lambertian"  # the sim is Lambertian
    assert fit["lambertian_power_rel"][0] == 1.0
    assert all(0.6 < v < 1.4 for v in fit["lambertian_power_rel"])  # fixtures: 1 +- 0.15 relative to LED 0
    assert all(0.2 < v < 2.0 for v in fit["lambertian_m"])
    crb = static_quick["crb"]["std"]
    assert all(v is not None and v > 0 for v in crb.values())
    ratio = static_quick["crb"]["ratio_std_over_sqrt_crb"]["joint_calibrated"]
    assert ratio is not None and all(v > 0 for v in ratio.values())


def test_combinations_counts_and_trend():
    r = combinations.run(seed=0, quick=True)
    json.dumps(r, allow_nan=False)
    assert r["n_subsets"] == 502
    n = {int(k): v["n_subsets"] for k, v in r["sizes"].items()}
    assert n == {k: math.comb(9, k) for k in range(2, 10)}
    s2, s8 = r["sizes"]["2"], r["sizes"]["8"]
    assert s2["min_p90_deg"] <= s2["median_p90_deg"] <= s2["max_p90_deg"]
    # more POIs: less spread between subsets (paper Fig. 16)
    assert s2["max_p90_deg"] - s2["min_p90_deg"] > s8["max_p90_deg"] - s8["min_p90_deg"]
    assert r["sizes"]["9"]["min_p90_deg"] < 90.0
