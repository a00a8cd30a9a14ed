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
    """Run C from the first fix with every fix 0.35 s later: docs/real-data.md's figure (0.092 m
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


# -- heading_time_offset: a position track's clock against the IMU, from its turns -------------

def _rounded_rectangle_track(offset_s: float, bias_rad_s: float, rng: np.random.Generator):
    """A cart going round a 4 x 2 m rounded rectangle at 0.4 m/s (radius 0.5 m corners):
    200 Hz yaw rate (+ bias + noise) and 1 Hz positions stamped ``offset_s`` before the instant
    they describe (row stamped t = position at t + offset_s)."""
    speed, r = 0.4, 0.5
    legs = [(4.0, 0.0), (np.pi / 2 * r, np.pi / 2), (2.0, 0.0), (np.pi / 2 * r, np.pi / 2)] * 2
    t_knots, yaw_knots = [0.0], [0.0]
    for length, turn in legs:
        t_knots.append(t_knots[-1] + length / speed)
        yaw_knots.append(yaw_knots[-1] + turn)
    t_imu = np.arange(0.0, t_knots[-1], 1 / 200)
    yaw = np.interp(t_imu, t_knots, yaw_knots)
    yaw = np.convolve(yaw, np.ones(40) / 40, mode="same")  # 0.2 s smoothing of the turn onsets
    xy = np.cumsum(np.column_stack([np.cos(yaw), np.sin(yaw)]) * speed / 200, axis=0)
    rate = np.gradient(yaw, t_imu) + bias_rad_s + rng.normal(0, 2e-3, len(t_imu))
    t_rows = np.arange(1.0, t_imu[-1] - 2.0, 1.0)
    track = np.column_stack([np.interp(t_rows + offset_s, t_imu, xy[:, k]) for k in (0, 1)])
    track += rng.normal(0, 0.002, track.shape)  # a millimetre-grade truth
    return (t_imu * 1e9).astype(np.int64), rate, (t_rows * 1e9).astype(np.int64), track


@pytest.mark.parametrize("offset_s", [-0.5, 0.0, 0.3])
def test_heading_clock_recovers_a_track_offset(offset_s):
    from fusion.time_offset import heading_time_offset

    t, rate, tt, track = _rounded_rectangle_track(offset_s, bias_rad_s=0.004,
                                                  rng=np.random.default_rng(7))
    clock = heading_time_offset(t, rate, tt, track)
    assert abs(clock.offset_s - offset_s) <= 0.041
    assert clock.rms < 1.5
    # half a second off the truth the residual is several times larger
    far = clock.grid_s.index(round(clock.offset_s + 0.5, 3))
    assert clock.cost[far] > 3 * clock.rms


def test_heading_clock_refuses_a_track_that_does_not_move():
    from fusion.time_offset import heading_time_offset

    t = np.arange(0, 10_000_000_000, 5_000_000, dtype=np.int64)
    tt = np.arange(0, 10_000_000_000, 1_000_000_000, dtype=np.int64)
    with pytest.raises(ConfigError, match="must move"):
        heading_time_offset(t, np.zeros(len(t)), tt, np.zeros((len(tt), 2)))
    with pytest.raises(ConfigError, match="grid"):
        heading_time_offset(t, np.zeros(len(t)), tt, np.zeros((len(tt), 2)), grid_s=())


def test_real_truth_rows_are_on_the_imu_clock():
    """The ob-gins-vlp truth rows, stamped in whole seconds like the fixes, describe their
    stamps on the IMU clock within 0.04 s (so the real-data errors are measured against the
    right instants; docs/real-data.md)."""
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    from fusion.time_offset import heading_time_offset
    from tools.real_vlp_eval import load_run

    got = {}
    for run in "ABC":
        rec = load_run(RUN_DIR, run)
        clock = heading_time_offset(rec.imu.t_ns, rec.imu.gyro_rad_s[:, 2], rec.waypoints.t_ns,
                                    rec.waypoints.p_m)
        got[run] = (clock.offset_s, round(clock.rms, 2))
    assert got == {"A": (0.04, 0.53), "B": (0.0, 0.56), "C": (0.02, 0.34)}
