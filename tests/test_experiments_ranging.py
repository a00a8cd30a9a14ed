"""Quick runs of the single-LED experiments (Sections 5.1, 5.2): JSON shape and physically
sensible figures that a broken pipeline would miss."""
from __future__ import annotations

import json
import math

import pytest

from tools.experiments import ambient, exposure, poi_size, ranging


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


@pytest.fixture(scope="module")
def ranging_quick():
    return ranging.run(seed=0, quick=True)


def test_ranging_shape_and_white_mat_accuracy(ranging_quick):
    r = ranging_quick
    json.dumps(r, allow_nan=False)
    assert set(r["materials"]) == {"white_mat", "black_mat", "artificial_grass"}
    white = r["materials"]["white_mat"]
    assert set(white["d0"]) == {"0.0", "1.0", "2.0"}
    for s in white["d0"].values():
        assert s["n"] == 8 and all(_finite(s[k]) for k in ("mean_error_m", "std_m", "p90_abs_m"))
    # d0 <= 2 m on the white mat: p90 below 0.3 m (paper Fig. 7: within 0.15 m on good floors)
    assert white["d0_le_2m"]["p90_abs_m"] < 0.3
    assert abs(white["d0"]["1.0"]["mean_error_m"]) < 0.1
    # eq. (5) fitted on the white mat: spread sigma of a ceiling LED at 2.6 m, order 0.3-1 /m
    assert 0.2 < white["calibration"]["sigma_per_m"] < 1.2


def test_dark_and_grass_floors_are_worse_than_white(ranging_quick):
    m = ranging_quick["materials"]
    white = m["white_mat"]["calibration"]
    # the black mat reflects ~13x less light than the white one: C' (signal at the POI) scales
    assert m["black_mat"]["calibration"]["c"] < 0.2 * white["c"]
    # the grass canopy breaks the smooth model: a much worse calibration residual
    assert m["artificial_grass"]["calibration"]["rms_log"] > 1.5 * white["rms_log"]
    w = m["white_mat"]["all"]
    assert m["black_mat"]["all"]["mean_abs_m"] > w["mean_abs_m"] or m["black_mat"]["all"]["std_m"] > w["std_m"]


def test_poi_size_std_decreases_with_n():
    r = poi_size.run(seed=0, quick=True)
    json.dumps(r, allow_nan=False)
    s = {int(k): v for k, v in r["n"].items()}
    assert sorted(s) == [0, 2, 5] and s[5]["poi_px"] == 32
    assert s[0]["std_m"] > s[2]["std_m"]
    assert s[0]["std_m"] > s[5]["std_m"]
    assert s[0]["amplitude_rel_std"] > 1.5 * s[5]["amplitude_rel_std"]  # 1 px: sensor noise dominates
    assert s[5]["std_m"] < 0.12


def test_exposure_grid_dark_settings_are_worse():
    r = exposure.run(seed=0, quick=True)
    json.dumps(r, allow_nan=False)
    g = r["grid"]
    assert set(g) == {"ISO22_1/1000", "ISO22_1/150", "ISO300_1/1000", "ISO300_1/150"}
    # signal scales with ISO x exposure x sinc: ISO 22 at 1/1000 s is ~10x darker than ISO 300
    dark = g["ISO22_1/1000"]["mean_amplitude_dn_at_d0"]["0.5"]
    bright = g["ISO300_1/1000"]["mean_amplitude_dn_at_d0"]["0.5"]
    assert 8.0 < bright / dark < 20.0
    for v in g.values():
        assert v["mean_abs_m"] is None or 0.0 <= v["mean_abs_m"] < 1.5


def test_ambient_settings_present_and_sane():
    r = ambient.run(seed=0, quick=True)
    json.dumps(r, allow_nan=False)
    s = r["settings"]
    assert set(s) == {"no_sun", "sunlight", "fluorescent"}
    for v in s.values():
        c = v["cdf_abs_error_m"]
        assert c["q10"] <= c["q50"] <= c["q90"] <= c["q100"]
    assert s["no_sun"]["all"]["p90_abs_m"] < 0.5  # paper: below 0.3 m without direct sunlight
