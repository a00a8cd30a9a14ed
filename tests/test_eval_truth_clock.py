"""`refrec evaluate --recording` checks the truth's clock against the IMU's
(tools/evaluation/clock.py, fusion.time_offset.rate_time_offset / heading_time_offset)."""
from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from datasets.records import ImuModel, Recording, Trajectory, Waypoints
from fusion.synthetic import simulate_walk
from tools.evaluation.clock import clock_warning, truth_clock

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)
NS = 1_000_000_000


@pytest.fixture(scope="module")
def walk():
    return simulate_walk(30.0, imu_model=MODEL, rng=np.random.default_rng(11),
                         gyro_bias_rad_s=(0.002, -0.001, 0.003))


def _stamped_early(gt, offset_s: float):
    """The truth with every row stamped ``offset_s`` before the instant it describes."""
    return replace(gt, t_ns=gt.t_ns - int(round(offset_s * NS)))


@pytest.mark.parametrize("offset_s", [0.0, 0.3, -0.46])
def test_rate_clock_reads_the_truths_offset(walk, offset_s):
    imu, gt = walk
    clock = truth_clock(SimpleNamespace(imu=imu, groundtruth=_stamped_early(gt, offset_s), waypoints=None))
    assert clock["method"] == "rate" and clock["source"] == "groundtruth"
    assert abs(clock["offset_s"] - offset_s) <= 0.011
    assert clock["cost"] < 1.0  # deg/s: the gyro noise and the 20 ms grid
    warning = clock_warning(clock)
    if offset_s == 0.0:
        assert warning is None
    else:
        assert warning is not None and f"{offset_s:+.2f} s off" in warning
        assert clock["cost_at_zero"] > 3 * clock["cost"]


def test_sparse_position_truth_gives_no_clock(walk):
    imu, gt = walk
    every = slice(None, None, 1000)  # a waypoint every 5 s: 5 chords, under MIN_CHORDS
    wp = Waypoints(t_ns=gt.t_ns[every], p_m=gt.p_m[every])
    assert truth_clock(SimpleNamespace(imu=imu, groundtruth=None, waypoints=wp)) is None
    assert truth_clock(SimpleNamespace(imu=None, groundtruth=gt, waypoints=None)) is None


def test_still_truth_gives_no_clock(walk):
    imu, gt = walk
    still = replace(gt, q_wxyz=np.tile(gt.q_wxyz[:1], (len(gt), 1)), p_m=np.tile(gt.p_m[:1], (len(gt), 1)))
    assert truth_clock(SimpleNamespace(imu=imu, groundtruth=still, waypoints=None)) is None


def test_evaluate_writes_and_warns(walk, tmp_path, capsys):
    """End to end: a recording whose truth is stamped 0.3 s early; the estimate is the truth
    itself on the IMU's clock.  metrics.json carries the clock and the command warns."""
    from datasets.recording import write_recording, write_tum
    from tools.cli import main

    imu, gt = walk
    for offset_s, warned in ((0.3, True), (0.0, False)):
        rec_dir = tmp_path / f"rec{offset_s}"
        write_recording(rec_dir, Recording(path=None, imu_model=MODEL, imu=imu,
                                           groundtruth=_stamped_early(gt, offset_s)))
        tum = tmp_path / f"tum{offset_s}"
        tum.mkdir()
        write_tum(tum / "fused.tum", Trajectory(name="fused", t_ns=gt.t_ns[::20], p_m=gt.p_m[::20],
                                                q_wxyz=gt.q_wxyz[::20]))
        report = tmp_path / f"report{offset_s}"
        assert main(["evaluate", str(tum), "--recording", str(rec_dir), "--report", str(report)]) == 0
        out = capsys.readouterr()
        doc = json.loads((report / "metrics.json").read_text())
        assert abs(doc["truth_clock"]["offset_s"] - offset_s) <= 0.011
        assert f"{offset_s:+.2f} s on the IMU's clock" in out.out
        assert ("looks +0.30 s off the IMU's clock" in out.err) is warned
        page = (report / "report.html").read_text()
        assert f"their stamps {offset_s:+.2f} s on the IMU" in page
        assert ("Warning: the truth" in page) is warned
