"""``fusion.time_offset``: a fix-to-IMU clock offset estimated from the fused filter's
innovations, and its use on the real cart runs (``python -m tools.real_vlp_eval
--fix-time-shift S|estimate``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.records import ImuModel
from fusion.config import FusionConfig, InitConfig
from fusion.eskf import FixLog
from fusion.synthetic import pose_fixes, simulate_walk
from fusion.time_offset import estimate_fix_time_offset, innovation_cost, shift_fixes

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)
GRID = tuple(np.round(np.arange(-0.4, 0.401, 0.1), 3))
RUN_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ob-gins-vlp" / "1203"


@pytest.fixture(scope="module")
def walk():
    rng = np.random.default_rng(3)
    imu, gt = simulate_walk(20.0, imu_model=MODEL, rng=rng)
    fixes = pose_fixes(gt, 1.0, sigma_p_m=0.03, sigma_theta_rad=0.02, rng=rng, offset_s=0.5)
    return imu, fixes


def test_shift_moves_instant_and_arrival_only(walk):
    _, fixes = walk
    moved = shift_fixes(fixes, -0.3)
    assert len(moved) == len(fixes)
    for a, b in zip(fixes, moved):
        assert b.t_ns == a.t_ns - 300_000_000
        assert b.arrival_t_ns == a.arrival_t_ns - 300_000_000
        assert b.p_m is a.p_m and b.cov is a.cov and b.R_world_from_body is a.R_world_from_body
    assert shift_fixes(fixes, 0.0) == list(fixes)


@pytest.mark.parametrize("true_offset_s", [0.3, 0.0])
def test_offset_recovered_from_innovations(walk, true_offset_s):
    """Fixes stamped ``true_offset_s`` early (a fix stamped t describes t + offset): the grid
    point of that offset has the lowest cost, far below the cost at a wrong offset."""
    imu, fixes = walk
    stamped = shift_fixes(fixes, -true_offset_s)
    est = estimate_fix_time_offset(imu, MODEL, stamped, FusionConfig(init=InitConfig(sigma_p_m=0.03)),
                                   grid_s=GRID)
    assert est.offset_s == pytest.approx(true_offset_s, abs=1e-9)
    assert est.grid_s == tuple(float(g) for g in GRID)
    assert est.n_scored == len(fixes) - 1  # the first fix starts the filter
    cost = dict(zip(np.round(est.grid_s, 3), est.cost))
    wrong = round(true_offset_s - 0.3, 3)
    assert cost[round(true_offset_s, 3)] < 0.6 * cost[wrong]


def test_cost_clips_at_the_gate_and_skips_the_start():
    logs = [FixLog(0, 0, 0, 0, "position", 0.0, float("inf"), True, "init"),
            FixLog(1, 1, 1, 1, "position", 2.5, 11.3, True, "ok"),
            FixLog(2, 2, 2, 2, "position", 400.0, 11.3, False, "gate"),
            FixLog(3, 3, 3, 3, "position", float("nan"), float("nan"), False, "too_old")]
    total, n = innovation_cost(logs)
    assert total == pytest.approx(2.5 + 11.3)
    assert n == 2


def test_bad_grid_is_one_config_error(walk):
    imu, fixes = walk
    with pytest.raises(ConfigError, match="time-offset grid"):
        estimate_fix_time_offset(imu, MODEL, fixes, FusionConfig(), grid_s=[0.0, float("nan")])
    with pytest.raises(ConfigError, match="time-offset grid"):
        estimate_fix_time_offset(imu, MODEL, fixes, FusionConfig(), grid_s=[])


def test_real_run_c_shifted_fixes_figures():
    """Run C from the first fix with every fix 0.35 s later: the README's figure (0.092 m
    against 0.113 m unshifted); the VLP-only baseline keeps the file's stamps."""
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    from tools.real_vlp_eval import evaluate_run

    r = evaluate_run(RUN_DIR, "C", delay_s=0.0, smoothed=False, known_start=False,
                     fix_time_shift=0.35)
    assert r["fix_time_shift_s"] == 0.35
    assert r["fused_p90_m"] == pytest.approx(0.092, abs=0.002)
    assert r["vlp_p90_m"] == pytest.approx(0.1356, abs=0.0005)


def test_time_shift_argument():
    import argparse

    from tools.real_vlp_eval import _time_shift

    assert _time_shift("estimate") == "estimate"
    assert _time_shift("-0.45") == -0.45
    for bad in ("soon", "nan", "9"):
        with pytest.raises(argparse.ArgumentTypeError):
            _time_shift(bad)
