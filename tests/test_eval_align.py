"""`refrec evaluate --align se2` and the distance-normalised error (tools/evaluation/metrics.py)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import GroundTruth, Trajectory, Waypoints
from tools.evaluation.metrics import EvalConfig, evaluate_run_detailed

NS = 1_000_000_000


def _truth(n: int = 401) -> GroundTruth:
    """A 40 s walk round a bend at 100 Hz... sampled at 10 Hz, turning with its path."""
    t = 2 * NS + np.arange(n, dtype=np.int64) * (NS // 10)
    s = (t - t[0]) / NS
    heading = 0.6 * np.sin(0.1 * s)
    p = np.column_stack([np.cumsum(np.cos(heading)) * 0.1, np.cumsum(np.sin(heading)) * 0.1, np.full(n, 1.2)])
    rot = Rotation.from_euler("ZXY", np.column_stack([np.degrees(heading) - 90, np.full(n, 25.0), np.zeros(n)]),
                              degrees=True)
    z = np.zeros((n, 3))
    return GroundTruth(t, p, rot.as_quat()[:, [3, 0, 1, 2]], z, z, z)


def _moved(gt: GroundTruth, yaw_deg: float, t_xy, name: str = "pdr") -> Trajectory:
    """The truth in another horizontal frame: p -> Rz p + t, R -> Rz R."""
    Rz = Rotation.from_euler("z", yaw_deg, degrees=True)
    p = Rz.apply(gt.p_m) + np.array([t_xy[0], t_xy[1], 0.0])
    q = (Rz * Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
    return Trajectory(name, gt.t_ns.copy(), p, q)


def test_se2_alignment_undoes_a_rigid_move():
    gt = _truth()
    est = _moved(gt, 37.0, (5.0, -3.0))
    raw = evaluate_run_detailed(gt, {"pdr": est}).metrics["estimators"]["pdr"]
    assert raw["position_m"]["horizontal"]["p90"] > 3.0 and "alignment" not in raw
    ev = evaluate_run_detailed(gt, {"pdr": est}, config=EvalConfig(align="se2"))
    entry = ev.metrics["estimators"]["pdr"]
    assert entry["position_m"]["horizontal"]["max"] < 1e-9
    assert entry["attitude_deg"]["yaw"]["max"] < 1e-7  # the attitudes are turned with the positions
    assert entry["alignment"]["yaw_deg"] == pytest.approx(-37.0, abs=1e-9)
    # the inverse move: R^-1 (p - t)
    back = Rotation.from_euler("z", -37.0, degrees=True).apply([-5.0, 3.0, 0.0])
    assert entry["alignment"]["translation_m"] == pytest.approx(list(back[:2]), abs=1e-9)
    assert np.allclose(ev.aligned["pdr"].p_m, gt.p_m, atol=1e-9)  # what the plots draw


def test_se2_alignment_leaves_the_shape_error():
    """A track 5 % too long stays 5 % too long: the alignment has no scale."""
    gt = _truth()
    est = _moved(gt, 10.0, (1.0, 2.0))
    start = est.p_m[0]
    long = Trajectory("pdr", est.t_ns, start + 1.05 * (est.p_m - start), est.q_wxyz)
    entry = evaluate_run_detailed(gt, {"pdr": long}, config=EvalConfig(align="se2")).metrics["estimators"]["pdr"]
    # best rigid fit of a scaled copy: the error grows with distance from the centroid
    assert 0.3 < entry["position_m"]["horizontal"]["max"] < 1.1
    assert entry["alignment"]["yaw_deg"] == pytest.approx(-10.0, abs=0.5)


def test_error_pct_of_distance_against_waypoints():
    """Waypoints 10 m apart on a line (30 m surveyed); only with an alignment."""
    t = np.array([1, 11, 21, 31], dtype=np.int64) * NS
    wp = Waypoints(t, np.array([[0.0, 0, np.nan], [10, 0, np.nan], [20, 0, np.nan], [30, 0, np.nan]]))
    tt = np.arange(0, 33, 1, dtype=np.int64) * NS
    est = Trajectory("pdr", tt, np.column_stack([(tt / NS - 1.0), np.full(len(tt), 0.2), np.zeros(len(tt))]))
    assert "horizontal_error_pct_of_distance" not in evaluate_run_detailed(wp, {"pdr": est}).metrics["estimators"]["pdr"]
    # the alignment takes the offset out; move the estimate off the line by a bend instead
    bent = Trajectory("pdr", tt, est.p_m + np.column_stack([np.zeros(len(tt)), 0.02 * (tt / NS - 16) ** 2 / 16,
                                                            np.zeros(len(tt))]))
    ev = evaluate_run_detailed(wp, {"pdr": bent}, config=EvalConfig(align="se2"))
    entry = ev.metrics["estimators"]["pdr"]
    mean_err = float(np.mean(ev.errors["pdr"].horizontal_m))
    assert mean_err > 0.05
    assert entry["horizontal_error_pct_of_distance"] == pytest.approx(100 * mean_err / 30.0)
    still = Waypoints(t, np.zeros((4, 3)))
    entry = evaluate_run_detailed(still, {"pdr": est}, config=EvalConfig(align="se2")).metrics["estimators"]["pdr"]
    assert "horizontal_error_pct_of_distance" not in entry


def test_bad_alignment_name_is_a_config_error():
    with pytest.raises(ConfigError, match="align must be one of none, se2"):
        EvalConfig(align="sim3")


def test_cli_align_writes_the_transform(tmp_path, capsys):
    from datasets.recording import write_tum
    from tools.cli import main
    from tools.evaluation.report import TRUTH_TUM, write_truth_tum
    from tools.evaluation.metrics import truth_from

    gt = _truth()
    run = tmp_path / "run"
    write_tum(run / "pdr.tum", _moved(gt, -20.0, (0.5, 0.5)))
    write_truth_tum(run / TRUTH_TUM, truth_from(gt))
    report = tmp_path / "report"
    assert main(["evaluate", str(run), "--align", "se2", "--report", str(report)]) == 0
    out = capsys.readouterr().out
    assert "aligned: rotated +20.00 deg" in out
    doc = json.loads((report / "metrics.json").read_text())
    assert doc["estimators"]["pdr"]["alignment"]["yaw_deg"] == pytest.approx(20.0, abs=1e-6)
    assert doc["estimators"]["pdr"]["position_m"]["horizontal"]["max"] < 1e-4  # TUM's printed digits
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(run), "--align", "sim3"])
    assert exc.value.code == 2


def test_replay_pdr_track_holds_its_last_step_to_the_imu_end():
    """`refrec replay`'s pdr track: run_pdr's rows, then the last position held at the IMU's last
    sample (tools.pipeline.held_to_imu_end), so waypoints tapped after the last step are scored."""
    from types import SimpleNamespace

    from tools.pipeline import held_to_imu_end

    t = np.array([0, 1, 2], dtype=np.int64) * NS
    p = np.array([[0.0, 0, 1], [0.7, 0, 1], [1.4, 0, 1]])
    q = np.tile([1.0, 0, 0, 0], (3, 1))
    att = SimpleNamespace(q_wxyz=np.array([[0.0, 0, 0, 1.0]]))
    run = SimpleNamespace(trajectory=Trajectory("pdr", t, p, q), attitude=att)
    held = held_to_imu_end(run, np.arange(0, 5 * NS + 1, NS // 100, dtype=np.int64))
    assert list(held.t_ns) == [0, NS, 2 * NS, 5 * NS]
    assert np.array_equal(held.p_m[-1], p[-1]) and np.array_equal(held.q_wxyz[-1], [0.0, 0, 0, 1.0])
    assert held_to_imu_end(run, t) is run.trajectory  # the IMU ends at the last step: unchanged
    wp = Waypoints(np.array([0, 4 * NS], dtype=np.int64), np.array([[0.0, 0, np.nan], [1.5, 0, np.nan]]))
    assert evaluate_run_detailed(wp, {"pdr": held}).metrics["estimators"]["pdr"]["count"] == 2


TRACE = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "indoor-location-competition-20"
         / "site1" / "F4" / "path_data_files" / "5ddb653f9191710006b575a7.txt")


def test_real_phone_walk_through_the_cli(tmp_path, capsys):
    """docs/real-data.md "The same walks through the CLI", one trace: import, replay pdr, evaluate --align se2."""
    if not TRACE.is_file():
        pytest.skip(f"../shared/data not present: {TRACE} is missing")
    from tools.cli import main

    walk, pendulum = tmp_path / "walk", tmp_path / "pendulum.json"
    pendulum.write_text('{"pdr": {"length": {"model": "inverted-pendulum", "pendulum_k": 0.994, '
                        '"leg_length_m": 0.9}, "heading_delay_s": 0.4}}')
    assert main(["import", "indoor-competition", str(TRACE), "--out", str(walk)]) == 0
    got = {}
    for name, extra in (("default", []), ("pendulum", ["--config", str(pendulum)])):
        run, report = tmp_path / f"run_{name}", tmp_path / f"report_{name}"
        assert main(["replay", str(walk), "--estimators", "pdr", "--tum-dir", str(run)] + extra) == 0
        assert main(["evaluate", str(run), "--recording", str(walk), "--align", "se2", "--report", str(report)]) == 0
        entry = json.loads((report / "metrics.json").read_text())["estimators"]["pdr"]
        assert entry["count"] == 7  # 8 waypoints, the first tapped before the IMU's first sample
        got[name] = round(entry["horizontal_error_pct_of_distance"], 2)
    capsys.readouterr()
    assert got == {"default": 3.73, "pendulum": 2.40}


def test_sweep_metric_is_evaluates_aligned_percentage():
    """`refrec sweep --metric se2_error_pct_of_distance` scores what `refrec evaluate --align se2`
    reports as horizontal_error_pct_of_distance."""
    from tools.evaluation.metrics import truth_from
    from tools.sweep import score_trajectory

    gt = _truth()
    est = _moved(gt, 25.0, (3.0, 1.0))
    start = est.p_m[0]
    long = Trajectory("pdr", est.t_ns, start + 1.03 * (est.p_m - start), est.q_wxyz)
    entry = evaluate_run_detailed(gt, {"pdr": long}, config=EvalConfig(align="se2")).metrics["estimators"]["pdr"]
    got = score_trajectory(truth_from(gt), long, "se2_error_pct_of_distance")
    assert got == pytest.approx(entry["horizontal_error_pct_of_distance"], rel=1e-12)
    assert got > 0.5  # the 3 % scale error is not aligned away
