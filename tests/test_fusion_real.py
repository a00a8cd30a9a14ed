"""Real VLP + IMU (../shared/data/ob-gins-vlp): the figures reported by tools.real_vlp_eval.

Issue 4's target (fused p90 >= 25% below VLP-only p90 on every run) is NOT met by the
real-time ``fused`` estimator on runs A and C (measured reductions 12% and 7%; run B 31%);
the offline RTS ``smoothed`` estimator meets it on all three (37%, 28%, 48%).  These tests
pin what the pipeline reproduces, so a regression shows.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RUN_DIR = DATA / "ob-gins-vlp" / "1203"


@pytest.fixture(scope="module")
def results():
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    from tools.real_vlp_eval import evaluate_ob_gins_vlp

    return evaluate_ob_gins_vlp(RUN_DIR, delay_s=0.0, smoothed=True)


@pytest.mark.parametrize("run,vlp_p90", [("A", 0.25), ("B", 0.27), ("C", 0.14)])
def test_vlp_only_p90_matches_the_issue(results, run, vlp_p90):
    assert results[run]["vlp_p90_m"] == pytest.approx(vlp_p90, abs=0.006)
    assert results[run]["n_fixes"] in (59, 60, 62)


@pytest.mark.parametrize("run,fused_p90,fused_p50", [
    ("A", 0.222, 0.103), ("B", 0.185, 0.061), ("C", 0.126, 0.089)])
def test_fused_figures_reproduce(results, run, fused_p90, fused_p50):
    r = results[run]
    assert r["fused_p90_m"] == pytest.approx(fused_p90, abs=0.005)
    assert r["fused_p50_m"] == pytest.approx(fused_p50, abs=0.005)
    # better than VLP-only on every run, by 25% on B only (see module docstring)
    assert r["fused_p90_m"] < r["vlp_p90_m"]
    assert r["n_rejected"] == 0


def test_fused_output_is_at_the_imu_rate_without_gaps(results):
    for r in results.values():
        assert r["imu_rate_hz"] == pytest.approx(200.0, rel=1e-3)
        assert r["max_output_gap_s"] < 0.0051
        assert r["n_estimates"] > 11000
    reductions = [results[k]["p90_reduction"] for k in "ABC"]
    assert reductions[1] >= 0.25
    assert np.min(reductions) > 0.05


@pytest.mark.parametrize("run,smoothed_p90", [("A", 0.159), ("B", 0.193), ("C", 0.071)])
def test_smoothed_meets_the_25_percent_target(results, run, smoothed_p90):
    r = results[run]
    assert r["smoothed_p90_m"] == pytest.approx(smoothed_p90, abs=0.005)
    assert r["smoothed_p90_m"] <= 0.75 * r["vlp_p90_m"]
