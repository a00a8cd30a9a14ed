"""Real VLP + IMU (../shared/data/ob-gins-vlp) started from the first VLP fix: the figures
reported by ``python -m tools.real_vlp_eval --from-first-fix [--loo --loo-grid distance]``.

From the first fix the issue's target (fused p90 >= 25 % below VLP-only on every run) is not
met on run C (-17 %).  The diagnosis pinned here: during the 20 s rest at the start the fused
error is the start bias of the fixes (0.055-0.10 m), which no causal filter can see (only
p + b is observed while the cart stands); the excess is in the first seconds of motion and in
a later segment where the fixes jump.  The bias that also decorrelates with the distance moved
(``FixBiasConfig.correlation_distance_m``) with its parameters chosen by leave-one-run-out
gives -3 / -21 / -18 % on the held-out runs, so it is not the default (the default gives
-29 / -40 / -17 %).
"""
from __future__ import annotations

from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RUN_DIR = DATA / "ob-gins-vlp" / "1203"


def _need_data():
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")


@pytest.fixture(scope="module")
def recordings():
    _need_data()
    from tools.real_vlp_eval import RUNS, load_run

    return {run: load_run(RUN_DIR, run) for run in RUNS}


@pytest.fixture(scope="module")
def first_fix(recordings):
    from tools.real_vlp_eval import evaluate_run

    return {run: evaluate_run(RUN_DIR, run, delay_s=0.0, smoothed=False, known_start=False,
                              rec=rec) for run, rec in recordings.items()}


@pytest.mark.parametrize("run,fused_p90,reduction,rest_p50", [
    ("A", 0.180, 0.29, 0.102), ("B", 0.161, 0.40, 0.054), ("C", 0.113, 0.17, 0.088)])
def test_first_fix_figures_reproduce(first_fix, run, fused_p90, reduction, rest_p50):
    r = first_fix[run]
    assert r["fused_p90_m"] == pytest.approx(fused_p90, abs=0.003)
    assert r["p90_reduction"] == pytest.approx(reduction, abs=0.01)
    # at rest the fused error is the start bias of the fixes (the filter cannot see it)
    assert r["fused_rest_p50_m"] == pytest.approx(rest_p50, abs=0.003)
    assert r["n_rejected"] == 0
    assert r["max_output_gap_s"] < 0.0051


def test_run_c_misses_the_target_from_the_first_fix(first_fix):
    """(The 10 injected 2 m outliers are tested on the known start, tests/test_fusion_real.py;
    ``python -m tools.real_vlp_eval --from-first-fix`` prints them for this start: 10 / 10
    rejected on every run.)"""
    c = first_fix["C"]
    assert c["fused_p90_m"] > 0.75 * c["vlp_p90_m"]  # the known shortfall (-17 %, needs -25 %)
    # the rest error alone stays under the target threshold: the excess comes from the motion
    assert c["fused_rest_p50_m"] < 0.75 * c["vlp_p90_m"] < c["fused_moving_p90_m"]
    assert all(r["p90_reduction"] >= 0.25 for k, r in first_fix.items() if k != "C")


@pytest.mark.parametrize("run,point,fused_p90,reduction", [
    # (held-out A: (0.07, 0.1, 60, 4) gives 0.246 m, -3 %; left out for the time budget)
    ("B", (0.1, 0.15, 60.0, 4.0), 0.210, 0.21),
    ("C", (0.15, 0.15, 60.0, 4.0), 0.111, 0.18)])
def test_distance_bias_leave_one_run_out_held_out_figures(recordings, run, point, fused_p90,
                                                          reduction):
    """The points leave-one-run-out chose on the two other runs over ``DISTANCE_LOO_GRID``
    (out/s6-realvlp/loo2.py over the full grid, the computation of ``grid_reductions``) and
    their held-out figures."""
    from tools.real_vlp_eval import DISTANCE_LOO_GRID, evaluate_run, run_config

    assert point in DISTANCE_LOO_GRID
    w, sb, tau, dist = point
    config = run_config(run, False, fix_sigma_m=w, bias_sigma_m=sb, bias_time_s=tau,
                        bias_distance_m=dist)
    r = evaluate_run(RUN_DIR, run, config, delay_s=0.0, smoothed=False, rec=recordings[run])
    assert r["fused_p90_m"] == pytest.approx(fused_p90, abs=0.003)
    assert r["p90_reduction"] == pytest.approx(reduction, abs=0.01)
