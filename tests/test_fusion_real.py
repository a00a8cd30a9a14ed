"""Real VLP + IMU (../shared/data/ob-gins-vlp): the figures reported by tools.real_vlp_eval.

Issue 4's target (fused p90 >= 25% below VLP-only p90 on every run) is met by the causal
``fused`` estimator with the cart setting of ``tools.real_vlp_eval.cart_config`` (Gauss-Markov
fix-bias state, causal ZUPT, start at the upstream start position): -31 / -31 / -33 % on runs
A / B / C, with the fix-noise parameters chosen by leave-one-run-out (each held-out run chose
the same point, see the docstring of ``cart_config``).  Ten 2 m outlier fixes injected per run
(seeded) are all rejected by the gate and leave the trajectory unchanged.  These tests pin what
the pipeline reproduces, so a regression shows.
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

    return evaluate_ob_gins_vlp(RUN_DIR, delay_s=0.0, smoothed=True, n_outliers=10, seed=0)


@pytest.mark.parametrize("run,vlp_p90", [("A", 0.25), ("B", 0.27), ("C", 0.14)])
def test_vlp_only_p90_matches_the_issue(results, run, vlp_p90):
    assert results[run]["vlp_p90_m"] == pytest.approx(vlp_p90, abs=0.006)
    assert results[run]["n_fixes"] in (59, 60, 62)


@pytest.mark.parametrize("run,fused_p90,fused_p50", [
    ("A", 0.173, 0.018), ("B", 0.184, 0.080), ("C", 0.090, 0.030)])
def test_fused_figures_reproduce_and_meet_the_target(results, run, fused_p90, fused_p50):
    r = results[run]
    assert r["fused_p90_m"] == pytest.approx(fused_p90, abs=0.005)
    assert r["fused_p50_m"] == pytest.approx(fused_p50, abs=0.005)
    assert r["fused_p90_m"] <= 0.75 * r["vlp_p90_m"]  # issue 4's target, on every run
    assert r["fused_moving_p90_m"] < r["vlp_moving_p90_m"]
    assert r["n_rejected"] == 0


def test_injected_outliers_are_rejected_and_change_nothing(results):
    for r in results.values():
        assert r["outliers_injected"] == 10
        assert r["outliers_rejected"] == 10
        assert r["outliers_real_fixes_rejected"] == 0
        assert r["outliers_max_dp_m"] < 1e-4
        assert r["outliers_fused_p90_m"] == pytest.approx(r["fused_p90_m"], abs=1e-4)


def test_fused_output_is_at_the_imu_rate_without_gaps(results):
    for r in results.values():
        assert r["imu_rate_hz"] == pytest.approx(200.0, rel=1e-3)
        assert r["max_output_gap_s"] < 0.0051
        assert r["n_estimates"] > 11000
    reductions = [results[k]["p90_reduction"] for k in "ABC"]
    assert np.min(reductions) >= 0.25


@pytest.mark.parametrize("run,smoothed_p90", [("A", 0.159), ("B", 0.193), ("C", 0.071)])
def test_smoothed_figures(results, run, smoothed_p90):
    """The offline RTS smoother keeps session 1's setting (``smoother_config``)."""
    r = results[run]
    assert r["smoothed_p90_m"] == pytest.approx(smoothed_p90, abs=0.005)
    assert r["smoothed_p90_m"] <= 0.75 * r["vlp_p90_m"]
