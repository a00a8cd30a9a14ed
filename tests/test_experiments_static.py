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
    assert set(r["methods"]) == {"paper", "joint", "paper_calibrated", "joint_calibrated", "joint_calibrated_gravity",
                                 *static6dof.BEYOND}
    for m in r["methods"].values():
        assert set(m["p90"]) == set(AXES)
        assert {"method", "ranging", "model", "poi_layout", "poi_size_px", "window_frames", "gravity_prior_rad"} <= set(m["uses"])
    # the paper's rows keep the paper's receiver; the extra rows say what they change
    for name in ("paper", "joint", "paper_calibrated", "joint_calibrated", "joint_calibrated_gravity"):
        u = r["methods"][name]["uses"]
        assert (u["poi_layout"], u["poi_size_px"], u["window_frames"]) == ("paper3x3", 32, 50)
    u = r["methods"]["joint_calibrated_gravity_spread5x3_n200"]["uses"]
    assert (u["poi_layout"], u["window_frames"], u["gravity_prior_rad"]) == ("spread:5x3", 200, 0.01)
    assert r["methods"]["joint_calibrated_spread5x3"]["uses"]["gravity_prior_rad"] is None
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


def test_static6dof_spread_layout_and_long_window_lower_the_bound_and_the_error(static_quick):
    """Beyond the paper's receiver at the paper pose (quick: 4 windows per method, seed 0)."""
    crb = static_quick["crb"]
    b50, b200 = crb["beyond"]["spread:5x3_n50"], crb["beyond"]["spread:5x3_n200"]
    # the 5 x 3 grid over the whole image: the bound drops >= 4x against the paper's 3 x 3 grid
    # (measured 0.88 -> 0.14 m, 44 -> 6.7 deg); four times the window: ~2x more (0.14 -> 0.065 m)
    for k in ("x_m", "y_m", "dtheta_x_deg", "dtheta_y_deg"):
        assert b50["std"][k] < crb["std"][k] / 4.0
        assert b200["std"][k] < b50["std"][k] / 1.5
    # the gravity prior (0.01 rad) bounds the tilt at its own std whatever the layout
    for c in (crb["std_with_gravity_prior"], b50["std_with_gravity_prior"], b200["std_with_gravity_prior"]):
        assert c["dtheta_x_deg"] <= 0.5730 and c["dtheta_y_deg"] <= 0.5730
    g = static_quick["methods"]["joint_calibrated_gravity_spread5x3_n200"]
    assert g["accepted"] == 1.0
    p = g["p90"]  # measured 0.098 / 0.149 / 0.227 m, 1.06 / 0.71 / 4.43 deg
    assert p["x_m"] < 0.12 and p["y_m"] < 0.17 and p["z_m"] < 0.26
    assert p["pitch_deg"] < 1.3 and p["roll_deg"] < 0.9 and p["yaw_deg"] < 5.0
    # and the paper-layout rows on the same seed are far worse without the prior
    assert static_quick["methods"]["joint_calibrated"]["p90"]["x_m"] > 2 * p["x_m"]
    # the same windows weighted by the measured amplitude noise alone (model_error=False):
    # measured 0.066 / 0.066 / 0.098 m, 0.79 / 0.38 / 2.89 deg -- within the target here
    nw = static_quick["methods"]["joint_calibrated_gravity_spread5x3_n200_noise_weights"]
    assert nw["uses"]["model_error_in_weights"] is False and nw["accepted"] == 1.0
    q = nw["p90"]
    assert q["x_m"] < 0.08 and q["y_m"] < 0.08 and q["z_m"] < 0.12
    assert q["pitch_deg"] < 1.0 and q["roll_deg"] < 0.5 and q["yaw_deg"] < 3.2
    met = static_quick["target_joint_calibrated"]["met_by_method"]
    assert all(met["joint_calibrated_gravity_spread5x3_n200_noise_weights"].values())


def test_static6dof_common_mode_rows(static_quick):
    """The per-LED common-mode noise rows (issue 3; quick: 4 windows, seed 0): s_k estimated
    from each window's own sub-windows, the GLS fit, and the model error in the covariance only."""
    m = static_quick["methods"]
    cm = m["joint_calibrated_gravity_spread5x3_n200_common_mode"]
    nw = m["joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode"]
    me = m["joint_calibrated_gravity_spread5x3_n200_noise_weights_common_mode_me_cov"]
    for row in (cm, nw, me):
        assert row["accepted"] == 1.0 and row["uses"]["common_mode_noise"].startswith("per-LED common mode")
    assert me["uses"]["model_error_in_covariance_only"] and not nw["uses"]["model_error_in_covariance_only"]
    # the same estimate: only the covariance differs (the sandwich only adds)
    assert me["p90"] == nw["p90"]
    assert me["consistency"]["nees_mean"] < nw["consistency"]["nees_mean"] / 3.0
    for k in ("x_m", "y_m", "z_m"):
        assert me["consistency"]["claimed_std_median"][k] > nw["consistency"]["claimed_std_median"][k]
    # measured 0.066 / 0.050 / 0.094 m, 0.84 / 0.41 / 3.16 deg (noise weights) and
    # 0.078 / 0.113 / 0.216 m, 1.06 / 0.71 / 4.48 deg (model-error weights)
    q = nw["p90"]
    assert q["x_m"] < 0.08 and q["y_m"] < 0.07 and q["z_m"] < 0.12 and q["yaw_deg"] < 3.5
    assert cm["p90"]["x_m"] < 0.1 and cm["p90"]["yaw_deg"] < 5.0
    c = static_quick["crb"]["beyond"]["spread:5x3_n200"]["common_mode"]
    s_est, s_win = c["common_mode_rel_estimated_median"], c["common_mode_rel_across_windows"]
    assert len(s_est) == 4 and all(0.0 < v < 0.1 for v in s_est)
    # the estimate follows the noise-bin sigma per LED (the pooling), LED 0 (overhead) the lowest
    r = c["noise_bin_rel_sigma_median_per_led"]
    assert s_est[0] == min(s_est) and r[0] == min(r)
    assert all(v > 0 for v in s_win)
