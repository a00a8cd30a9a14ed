"""Our APE equals evo's on the same TUM files (evo is GPL: used here as a test oracle only)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.records import GroundTruth, ImuData, ImuModel, Recording, Trajectory, Waypoints
from datasets.recording import write_recording, write_tum
from tools import cmd_evaluate

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # a Unix-like clock: float seconds lose precision, nanoseconds do not


def _evo():
    from evo.core import metrics, sync
    from evo.core.sync_method import SyncMethod
    from evo.core.trajectory import Plane
    from evo.tools import file_interface

    return file_interface, sync, metrics, SyncMethod, Plane


def _walk(rng: np.random.Generator):
    """A 20 s curved walk: 200 Hz full-pose truth and a noisy 10 Hz estimate at other instants."""
    t = T0 + np.arange(4001, dtype=np.int64) * 5_000_000
    s = (t - T0) / NS
    p = np.column_stack([2.0 + 1.5 * np.cos(0.3 * s), 2.0 + 1.5 * np.sin(0.3 * s), 1.2 + 0.05 * np.sin(s)])
    ypr = np.column_stack([0.3 * s + np.pi / 2, 0.1 * np.sin(s), 0.05 * np.cos(2 * s)])
    q = Rotation.from_euler("ZXY", ypr).as_quat()[:, [3, 0, 1, 2]]
    zeros = np.zeros_like(p)
    gt = GroundTruth(t, p, q, zeros, zeros, zeros)
    # Estimates 37 ms off the truth grid; the first two and the last lie > 10 ms outside its span.
    t_est = T0 - 200_000_000 + np.arange(204, dtype=np.int64) * 100_000_000 + 37_000_000
    s_e = (t_est - T0) / NS
    p_est = np.column_stack([2.0 + 1.5 * np.cos(0.3 * s_e), 2.0 + 1.5 * np.sin(0.3 * s_e), 1.2 + 0.05 * np.sin(s_e)])
    p_est = p_est + rng.normal(0.0, [0.05, 0.07, 0.02], p_est.shape)
    ypr_e = np.column_stack([0.3 * s_e + np.pi / 2, 0.1 * np.sin(s_e), 0.05 * np.cos(2 * s_e)])
    rot_e = Rotation.from_euler("ZXY", ypr_e) * Rotation.from_rotvec(rng.normal(0.0, 0.03, (len(t_est), 3)))
    return gt, Trajectory("fused", t_est, p_est, rot_e.as_quat()[:, [3, 0, 1, 2]])


def _args(**kw) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cmd_evaluate.add_arguments(parser)
    argv = [str(kw.pop("run"))]
    for key, value in kw.items():
        argv += [f"--{key}", str(value)]
    return parser.parse_args(argv)


def test_ape_matches_evo_on_report_tum_files(tmp_path: Path, capsys):
    file_interface, sync, metrics, SyncMethod, _ = _evo()
    gt, est = _walk(np.random.default_rng(11))
    imu = ImuData(gt.t_ns, np.zeros((len(gt), 3)), np.zeros((len(gt), 3)))
    rec_dir = write_recording(tmp_path / "rec", Recording(None, ImuModel(200.0, 1e-3, 1e-4, 1e-2, 1e-3), imu, groundtruth=gt))
    write_tum(tmp_path / "run" / "fused.tum", est)
    report = tmp_path / "report"
    assert cmd_evaluate.run(_args(run=tmp_path / "run", recording=rec_dir, report=report)) == 0
    ours = json.loads((report / "metrics.json").read_text())["estimators"]["fused"]

    traj_ref = file_interface.read_tum_trajectory_file(str(report / "tum" / "groundtruth.tum"))
    traj_est = file_interface.read_tum_trajectory_file(str(report / "tum" / "fused.tum"))
    # evo_ape tum GT EST --pose_relation trans_part, no alignment; the interpolating sync
    # resamples the denser truth at the estimate times (linear + slerp), as we do.
    ref_s, est_s = sync.associate_trajectories(traj_ref, traj_est, sync_method=SyncMethod.interpolation, max_diff=0.01)
    assert est_s.num_poses == ours["count"] == 200
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_s, est_s))
    # Float seconds at 1.7e9 s resolve ~0.2 us: 2e-7 s x 0.5 m/s is far below the tolerance.
    assert ours["ape_rmse_m"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-7)
    assert ours["position_m"]["3d"]["p50"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.median), abs=1e-7)
    assert ours["position_m"]["3d"]["max"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.max), abs=1e-7)
    # Rotation: evo's angle of R_ref^T R_est is our convention-free total attitude error.
    ape_rot = metrics.APE(metrics.PoseRelation.rotation_angle_deg)
    ape_rot.process_data((ref_s, est_s))
    assert ours["attitude_deg"]["total"]["rmse"] == pytest.approx(ape_rot.get_statistic(metrics.StatisticsType.rmse), abs=1e-5)
    assert ours["attitude_deg"]["total"]["max"] == pytest.approx(ape_rot.get_statistic(metrics.StatisticsType.max), abs=1e-5)
    assert 0.05 < ours["ape_rmse_m"] < 0.15  # the seeded noise (rms 0.088 m), not a degenerate case
    assert "report:" in capsys.readouterr().out


def test_horizontal_ape_matches_evo_projected_for_waypoints_without_z(tmp_path: Path):
    file_interface, sync, metrics, SyncMethod, Plane = _evo()
    rng = np.random.default_rng(5)
    t_est = T0 + np.arange(601, dtype=np.int64) * 20_000_000  # 50 Hz over 12 s
    s = (t_est - T0) / NS
    p_est = np.column_stack([1.0 + 0.6 * s, 3.0 + np.sin(0.5 * s), np.full_like(s, 1.1)])
    t_wp = T0 + np.array([0.5, 2.13, 4.0, 6.66, 8.2, 11.9]) * NS
    t_wp = t_wp.astype(np.int64)
    sw = (t_wp - T0) / NS
    p_wp = np.column_stack([1.0 + 0.6 * sw, 3.0 + np.sin(0.5 * sw), np.full(len(sw), np.nan)])
    p_wp[:, :2] += rng.normal(0.0, 0.3, (len(sw), 2))
    from tools.evaluation.metrics import truth_from
    from tools.evaluation.report import write_truth_tum

    # The run folder as `refrec evaluate --report` leaves it in DIR/tum: the truth is scored from
    # groundtruth.tum (sparse, z unknown), evo reads the very same files.
    run = tmp_path / "tum"
    write_truth_tum(run / "groundtruth.tum", truth_from(Waypoints(t_wp, p_wp)))
    write_tum(run / "pdr.tum", Trajectory("pdr", t_est, p_est))
    evaluation, _, _ = cmd_evaluate.evaluate_path(run)
    ours = evaluation.metrics["estimators"]["pdr"]
    assert set(ours["position_m"]) == {"x", "y", "horizontal"}

    traj_ref = file_interface.read_tum_trajectory_file(str(run / "groundtruth.tum"))
    traj_est = file_interface.read_tum_trajectory_file(str(run / "pdr.tum"))
    ref_s, est_s = sync.associate_trajectories(traj_ref, traj_est, sync_method=SyncMethod.interpolation, max_diff=0.01)
    ref_s.project(Plane.XY)  # evo_ape ... --project_to_plane xy
    est_s.project(Plane.XY)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_s, est_s))
    assert ours["count"] == est_s.num_poses == 6
    assert ours["ape_rmse_m"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-7)
    assert ours["position_m"]["horizontal"]["max"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.max), abs=1e-7)


def test_real_vlp_fixes_against_ob_gins_vlp_truth(tmp_path: Path):
    """Real photodiode VLP fixes (../shared/data/ob-gins-vlp/1203, README: median error ~0.1 m)."""
    data = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ob-gins-vlp" / "1203"
    if not data.is_dir():
        pytest.skip("../shared/data not present: ob-gins-vlp/1203 is needed for the real-data check")
    from tools.evaluation.metrics import Truth, evaluate_run
    from tools.evaluation.report import write_truth_tum

    file_interface, sync, metrics, SyncMethod, _ = _evo()
    for stem in ("2022123_171728", "2022123_185427", "2022123_190349"):
        vlp = np.loadtxt(data / f"VLP_{stem}.txt")
        gt = np.loadtxt(data / f"ground_truth_{stem}.txt")
        t_v = np.round(vlp[:, 0] * 1e9).astype(np.int64)
        t_g = np.round(gt[:, 0] * 1e9).astype(np.int64)
        truth = Truth("groundtruth", t_g, gt[:, 1:4], None)
        est = Trajectory("vlp", t_v, vlp[:, 1:4])
        e = evaluate_run(truth, {"vlp": est}, recording_name=stem)["estimators"]["vlp"]
        # Same 1 Hz stamps: the errors are plain differences, checked independently.
        horiz = np.hypot(vlp[:, 1] - gt[:, 1], vlp[:, 2] - gt[:, 2])
        assert e["count"] == len(vlp) and e["coverage"] == 1.0
        assert e["position_m"]["horizontal"]["p50"] == pytest.approx(np.median(horiz), abs=1e-12)
        assert e["position_m"]["horizontal"]["p90"] == pytest.approx(np.percentile(horiz, 90), abs=1e-12)
        assert 0.05 < e["position_m"]["horizontal"]["p50"] < 0.15  # "a median error of about 0.1 m"
        write_truth_tum(tmp_path / stem / "groundtruth.tum", truth)
        write_tum(tmp_path / stem / "vlp.tum", est)
        ref_s, est_s = sync.associate_trajectories(
            file_interface.read_tum_trajectory_file(str(tmp_path / stem / "groundtruth.tum")),
            file_interface.read_tum_trajectory_file(str(tmp_path / stem / "vlp.tum")), max_diff=0.01)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref_s, est_s))
        assert e["ape_rmse_m"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-9)
