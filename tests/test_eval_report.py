"""The evaluation report folder: metrics.json, PNG plots, report.html and tum/ (issue 6)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.records import FloorZone, GroundTruth, Led, Room, Trajectory, Waypoints
from datasets.recording import read_tum
from tools.evaluation.metrics import evaluate_run, evaluate_run_detailed, truth_from
from tools.evaluation.plots import cell_statistics, plot_error_time
from tools.evaluation.report import read_truth_tum, write_evaluation, write_truth_tum

NS = 1_000_000_000
T0 = 3 * NS


def _room() -> Room:
    leds = tuple(Led(i + 1, np.array([x, y, 3.0]), f) for i, (x, y, f) in
                 enumerate([(1.0, 1.0, 101.0), (3.0, 1.0, 106.0), (2.0, 3.0, 111.0)]))
    zone = FloorZone("black_mat", np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]))
    return Room(3.0, np.array([[0.0, 0.0], [4.0, 4.0]]), leds, floor_default="white_mat", zones=(zone,))


def _scene(rng: np.random.Generator):
    t = T0 + np.arange(0, 3001, dtype=np.int64) * 5_000_000  # 15 s at 200 Hz
    s = (t - T0) / NS
    p = np.column_stack([2.0 + 1.4 * np.cos(0.4 * s), 2.0 + 1.4 * np.sin(0.4 * s), np.full_like(s, 1.3)])
    rot = Rotation.from_euler("ZXY", np.column_stack([0.4 * s + np.pi / 2, 0.05 * np.sin(s), np.zeros_like(s)]))
    q = rot.as_quat()[:, [3, 0, 1, 2]]
    zeros = np.zeros_like(p)
    gt = GroundTruth(t, p, q, zeros, zeros, zeros)
    k = np.arange(0, len(t), 10)
    n = len(k)
    cov = np.tile(np.diag([0.04**2, 0.05**2, 0.02**2]), (n, 1, 1))
    fused = Trajectory("fused", t[k], p[k] + rng.normal(0, 0.04, (n, 3)), q[k], cov)
    kv = k[::5]
    vlp = Trajectory("vlp", t[kv], p[kv] + rng.normal(0, 0.12, (len(kv), 3)))
    pdr = Trajectory("pdr", t[k], p[k] + np.linspace(0, 1, n)[:, None] * [0.5, -0.3, 0.0])
    return gt, {"fused": fused, "vlp": vlp, "pdr": pdr}


def _non_blank(path: Path) -> None:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert image is not None, f"{path.name} does not decode"
    assert image.shape[0] > 200 and image.shape[1] > 200
    assert float(image.std()) > 10.0, f"{path.name} looks blank"
    assert np.mean(image < 200) > 0.01, f"{path.name} has almost no ink"


def test_report_folder_renders_and_links_existing_pngs(tmp_path: Path):
    gt, trajs = _scene(np.random.default_rng(3))
    trajs = {k: trajs[k] for k in ("fused", "vlp")}  # full pose + covariance, and position only
    room = _room()
    evaluation = evaluate_run_detailed(gt, trajs, room, recording_name="circle")
    written = write_evaluation(tmp_path / "rep", evaluation, trajs, room)
    out = tmp_path / "rep"

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(evaluate_run(gt, trajs, room, recording_name="circle")))
    assert set(metrics["estimators"]["fused"]) >= {"attitude_deg"}
    assert "attitude_deg" not in metrics["estimators"]["vlp"]

    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    sources = re.findall(r'<img src="([^"]+)"', page)
    expected = {"trajectories.png", "error_cdf.png", "attitude_time.png"} | {
        f"{kind}_{name}.png" for kind in ("error_time", "heatmap") for name in trajs}
    assert set(sources) == expected
    for src in sources:
        assert not Path(src).is_absolute()
        assert (out / src).is_file()
        _non_blank(out / src)
    # The summary table carries the metrics' numbers.
    for name, e in metrics["estimators"].items():
        assert f"<td>{e['position_m']['horizontal']['p90']:.3f}</td>" in page
        assert f"<td>{e['ape_rmse_m']:.3f}</td>" in page
    assert f"<td>{metrics['estimators']['fused']['attitude_deg']['yaw']['p90']:.2f}</td>" in page
    assert "http" not in page.replace("http-equiv", "")  # self-contained: no remote resources

    # TUM files for evo: estimates round-trip exactly, the truth is there too.
    for name, traj in trajs.items():
        back = read_tum(out / "tum" / f"{name}.tum")
        np.testing.assert_array_equal(back.t_ns, traj.t_ns)
        np.testing.assert_array_equal(back.p_m, traj.p_m)
        assert (back.q_wxyz is None) == (traj.q_wxyz is None)
    truth_back = read_truth_tum(out / "tum" / "groundtruth.tum")
    np.testing.assert_array_equal(truth_back.p_m, gt.p_m)
    assert not truth_back.sparse
    assert written["report"] == out / "report.html"


def test_three_sigma_band_is_drawn_from_cov_p(tmp_path: Path):
    gt, trajs = _scene(np.random.default_rng(4))
    with_cov = trajs["fused"]
    without = Trajectory("fused", with_cov.t_ns, with_cov.p_m, with_cov.q_wxyz, None)
    e_cov = evaluate_run_detailed(gt, {"fused": with_cov}).errors["fused"]
    e_none = evaluate_run_detailed(gt, {"fused": without}).errors["fused"]
    a = cv2.imread(str(plot_error_time(tmp_path / "a.png", e_cov, T0)))
    b = cv2.imread(str(plot_error_time(tmp_path / "b.png", e_none, T0)))
    # The grey band (the fill between -3 sigma and +3 sigma) adds many grey pixels.
    grey = lambda img: np.sum((np.abs(img.astype(int) - 190) < 30).all(axis=2) & (np.ptp(img, axis=2) < 10))
    assert grey(a) > grey(b) + 5000
    np.testing.assert_allclose(e_cov.assoc.cov_p, with_cov.cov_p)


def test_heatmap_cell_statistics_by_hand():
    bounds = np.array([[0.0, 0.0], [1.0, 0.5]])  # 4 x 2 cells of 0.25 m
    xy = np.array([[0.1, 0.1], [0.2, 0.2], [0.24, 0.01], [0.3, 0.1], [0.9, 0.4], [1.2, 0.45]])
    err = np.array([0.1, -0.3, 0.2, 0.5, 0.05, 0.15])
    mean, std, n = cell_statistics(xy, err, bounds, 0.25)
    assert mean.shape == (2, 4)
    a = np.array([0.1, 0.3, 0.2])
    assert mean[0, 0] == pytest.approx(a.mean(), abs=1e-12) and std[0, 0] == pytest.approx(a.std(), abs=1e-12)
    assert mean[0, 1] == pytest.approx(0.5) and np.isnan(std[0, 1])  # a single pair: no std
    # (0.9, 0.4) and the out-of-bounds (1.2, 0.45), clipped into the last cell.
    assert mean[1, 3] == pytest.approx(0.1) and std[1, 3] == pytest.approx(0.05)
    assert n.sum() == 6 and np.isnan(mean[1, 0])


def test_waypoint_truth_report_and_truth_tum_round_trip(tmp_path: Path):
    rng = np.random.default_rng(9)
    t = T0 + np.arange(0, 501, dtype=np.int64) * 20_000_000
    s = (t - T0) / NS
    p = np.column_stack([0.5 + 0.3 * s, 1.0 + 0.2 * s, np.full_like(s, 1.2)])
    t_wp = T0 + np.array([1, 3, 5, 7, 9], dtype=np.int64) * NS
    p_wp = np.column_stack([0.5 + 0.3 * np.array([1, 3, 5, 7, 9.0]), 1.0 + 0.2 * np.array([1, 3, 5, 7, 9.0]), np.full(5, np.nan)])
    p_wp[:, :2] += rng.normal(0, 0.2, (5, 2))
    wp = Waypoints(t_wp, p_wp)
    trajs = {"pdr": Trajectory("pdr", t, p)}
    evaluation = evaluate_run_detailed(wp, trajs, recording_name="walk")
    write_evaluation(tmp_path, evaluation, trajs, None)
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "truth has no z" in page
    for src in re.findall(r'<img src="([^"]+)"', page):
        _non_blank(tmp_path / src)
    back = read_truth_tum(tmp_path / "tum" / "groundtruth.tum")
    assert back.sparse and np.all(np.isnan(back.p_m[:, 2]))
    np.testing.assert_array_equal(back.p_m[:, :2], p_wp[:, :2])
    # Evaluating against the read-back truth gives the same document.
    again = evaluate_run(back, trajs, recording_name="walk")
    assert again == evaluation.metrics
    # write_truth_tum is usable alone.
    path = write_truth_tum(tmp_path / "gt2.tum", truth_from(wp))
    assert path.read_text().startswith("# refrec: sparse waypoint truth")


def test_evaluate_command_reads_a_run_mcap(tmp_path: Path, capsys):
    import argparse

    from datasets.records import ImuData, ImuModel, Recording
    from tools import cmd_evaluate
    from tools.logs.mcap_io import McapRunWriter

    gt, trajs = _scene(np.random.default_rng(12))
    gt = GroundTruth(gt.t_ns[::4], gt.p_m[::4], gt.q_wxyz[::4], gt.v_m_s[::4], gt.bias_gyro_rad_s[::4], gt.bias_accel_m_s2[::4])
    imu = ImuData(gt.t_ns[:10], np.zeros((10, 3)), np.zeros((10, 3)))
    rec = Recording(tmp_path / "circle", ImuModel(200.0, 0.0, 0.0, 0.0, 0.0), imu, room=_room(), groundtruth=gt)
    writer = McapRunWriter(tmp_path / "run.mcap")
    writer.on_recording(rec)
    for name, traj in trajs.items():
        for i in range(len(traj)):
            writer.on_estimate(name, int(traj.t_ns[i]), traj.p_m[i], None if traj.q_wxyz is None else traj.q_wxyz[i],
                               None if traj.cov_p is None else traj.cov_p[i])
    writer.close()
    parser = argparse.ArgumentParser()
    cmd_evaluate.add_arguments(parser)
    args = parser.parse_args([str(tmp_path / "run.mcap"), "--estimators", "fused,vlp"])
    assert cmd_evaluate.run(args) == 0
    printed = capsys.readouterr().out.splitlines()
    evaluation, loaded, room = cmd_evaluate.evaluate_path(tmp_path / "run.mcap", estimators=["fused", "vlp"])
    got = evaluation.metrics
    assert room is not None and len(room.leds) == 3  # the room travels in the MCAP for the plots
    np.testing.assert_allclose(loaded["fused"].cov_p, trajs["fused"].cov_p)  # 3-sigma bands come from the log
    expected = evaluate_run(gt, {k: trajs[k] for k in ("fused", "vlp")}, recording_name="circle")
    assert got["recording"] == "circle"
    for name in ("fused", "vlp"):
        for key in ("count", "coverage", "ape_rmse_m", "rpe_m_per_m"):
            assert got["estimators"][name][key] == pytest.approx(expected["estimators"][name][key], rel=1e-12, abs=1e-12)
    assert set(got["estimators"]) == {"fused", "vlp"}
    fused_p90 = got["estimators"]["fused"]["position_m"]["horizontal"]["p90"]
    assert printed[2].split()[:4] == ["circle", "fused", f"{got['estimators']['fused']['position_m']['horizontal']['p50']:.3f}", f"{fused_p90:.3f}"]


def test_report_refuses_clashing_names_and_bad_cell(tmp_path: Path):
    from datasets.errors import ConfigError
    from tools.evaluation.metrics import EvaluationError

    gt, trajs = _scene(np.random.default_rng(1))
    clash = {"groundtruth": trajs["vlp"]}
    evaluation = evaluate_run_detailed(gt, clash)
    with pytest.raises(EvaluationError, match="clash"):
        write_evaluation(tmp_path / "a", evaluation, clash)
    assert not (tmp_path / "a").exists()
    one = {"vlp": trajs["vlp"]}
    with pytest.raises(ConfigError, match="cell size"):
        write_evaluation(tmp_path / "b", evaluate_run_detailed(gt, one), one, cell_m=0.0)
    assert not (tmp_path / "b").exists()  # checked before anything is written
