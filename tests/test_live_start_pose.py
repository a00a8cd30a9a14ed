"""``PdrLiveConfig.start_pose`` / ``refrec live --start-pose X Y Z YAW_DEG``: the live handheld
tracker starts at a given pose without a fix (a phone's IMU alone, e.g. by Sensor Logger push),
is then PDR from there, the committed states those of the offline filter started at the same
stand-in fix; after an IMU hole too long to bridge it restarts at its pose before the hole."""
from __future__ import annotations

import argparse

import numpy as np
import pytest
from test_live_pdr import compare, walk

from datasets.errors import ConfigError
from datasets.frames import euler_ypr_from_matrix
from fusion.pdr_filter import run_pdr_fused
from tools import cmd_live
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker, live_filter_config
from tools.pipeline import ReplayConfig

PRESET = ReplayConfig.preset("handheld")


def _tracker(live: PdrLiveConfig) -> PdrLiveTracker:
    return PdrLiveTracker(None, None, vlp=False, pdr_config=PRESET.pdr, pdr_filter_config=PRESET.pdr_filter,
                          live=live)


def _start(gt) -> tuple[float, float, float, float]:
    yaw = float(np.degrees(euler_ypr_from_matrix(_R(gt.q_wxyz[0]))[0]))
    return (float(gt.p_m[0, 0]), float(gt.p_m[0, 1]), float(gt.p_m[0, 2]), yaw)


def _R(q_wxyz):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q_wxyz)[[1, 2, 3, 0]]).as_matrix()


def _feed(tracker, imu, keep=None):
    out_t, out_p = [], []
    for k in range(len(imu)):
        if keep is not None and not keep[k]:
            continue
        est = tracker.on_imu(int(imu.t_ns[k]), imu.gyro_rad_s[k], imu.accel_m_s2[k])
        tracker.drain_events()
        if est is not None:
            out_t.append(est.t_ns)
            out_p.append(est.p_m)
    return np.array(out_t), np.array(out_p)


def test_an_imu_only_run_starts_at_the_given_pose_and_is_the_offline_filter_from_it():
    imu, gt, _ = walk("smooth")  # the walker stands 2 s, then walks a 9-m square's three sides
    start = _start(gt)
    tracker = _tracker(PdrLiveConfig(start_pose=start))
    t, p = _feed(tracker, imu)
    assert tracker.counts["start_pose_fixes"] == 1 and tracker.counts["filter_inits"] == 1
    # from the first sample with the AHRS's tilt (0.5 s of IMU) on, one pose per sample
    assert 0.4e9 < t[0] - imu.t_ns[0] < 0.7e9 and len(t) == np.sum(imu.t_ns >= t[0])
    np.testing.assert_allclose(p[0], start[:3], atol=1e-9)
    # the committed states: the offline filter started at the same stand-in fix, nothing else
    fix = tracker._start_fix
    live_cfg, _ = live_filter_config(PRESET.pdr_filter, tracker.live.live_switches)
    off = run_pdr_fused(imu, [fix], PRESET.pdr, live_cfg)
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 12
    np.testing.assert_array_equal(t_live, t_off)
    # to 0.1 mm: the walk's first step comes after the start, and a bout's first step starts at
    # its peak less the median period of the buffer's steps, offline of the whole walk's
    # (pdr/online.py; measured 5.5e-5 m); a wrong start pose would be metres or degrees off
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-4)
    # PDR from the true start: the end of the walk within a metre of the truth (9 m walked)
    truth_end = gt.p_m[np.searchsorted(gt.t_ns, t[-1]), :2]
    assert np.linalg.norm(p[-1, :2] - truth_end) < 1.0
    # without a start pose: nothing at all (the tracker waits for a fix)
    assert len(_feed(_tracker(PdrLiveConfig()), imu)[0]) == 0


def test_after_a_long_imu_hole_it_restarts_at_its_pose_before_the_hole():
    imu, gt, _ = walk("smooth")
    keep = np.ones(len(imu), bool)
    t_hole = imu.t_ns[0] + 6_000_000_000  # walking
    keep[(imu.t_ns >= t_hole) & (imu.t_ns < t_hole + 3_000_000_000)] = False
    tracker = _tracker(PdrLiveConfig(start_pose=_start(gt)))
    t, p = _feed(tracker, imu, keep)
    assert tracker.counts["imu_gaps"] == 1 and tracker.counts["filter_inits"] == 2
    before = p[t < t_hole][-1]
    after = p[t > t_hole + 3_000_000_000][0]
    # it starts again where it was (the AHRS's half second later), not at the start pose
    assert np.linalg.norm(after[:2] - before[:2]) < 1e-6
    assert np.linalg.norm(after[:2] - np.array(_start(gt)[:2])) > 1.0
    # the restart's uncertainty covers a walk at 1.5 m/s over the hole
    assert np.sqrt(tracker._start_fix.cov[0, 0]) == pytest.approx(0.05 + 1.5 * 3.005, rel=1e-9)  # the samples 3.005 s apart


@pytest.mark.parametrize("bad", [(1.0, 2.0, 3.0), (1.0, 2.0, float("nan"), 0.0)])
def test_a_bad_start_pose_is_refused(bad):
    with pytest.raises(ConfigError, match="start_pose"):
        PdrLiveConfig(start_pose=bad)


def test_the_cli_flag_is_for_the_handheld_tracker():
    parser = argparse.ArgumentParser()
    cmd_live.add_arguments(parser)
    cfg = cmd_live._session_config(parser.parse_args(["--sim", "x", "--start-pose", "1", "2", "0.3", "90"]))
    assert cfg.pdr_live.start_pose == (1.0, 2.0, 0.3, 90.0)
    assert cmd_live._session_config(parser.parse_args(["--sim", "x"])).pdr_live.start_pose is None
    with pytest.raises(ConfigError, match="--start-pose is for --motion handheld"):
        cmd_live._session_config(parser.parse_args(["--sim", "x", "--motion", "cart", "--start-pose", "1", "2", "0",
                                                    "0"]))



def test_refrec_live_tracks_a_pushing_phone_alone_from_the_start_pose(tmp_path, capfd):
    """`refrec live --imu http://... --phone-platform android --start-pose 1 2 1.1 30`, IMU only:
    poses from the AHRS's first tilt on, the first at the start pose, the TUM file written (without
    --start-pose the same run publishes nothing: tests/test_live_sensor_logger_push.py)."""
    from test_live_sensor_logger_push import live_imu_only

    from datasets.tum import read_tum

    code, rep, tum = live_imu_only(tmp_path, ["--start-pose", "1", "2", "1.1", "30"])
    capfd.readouterr()
    assert code == 0 and rep["tracker"]["filter_inits"] == 1 and rep["extra"]["estimates"] > 150
    track = read_tum(tum)
    np.testing.assert_allclose(track.p_m[0], [1.0, 2.0, 1.1], atol=1e-9)
    # the start pose is taken as a VLP fix's is (tools.live.pdr_state.start_state): its yaw is the
    # AHRS frame's, shifted by the AHRS's own turn since its first sample only when that exceeds
    # 5 deg, so the first pose's yaw is within 5 deg of the one given (measured 1.7)
    yaw = np.degrees(euler_ypr_from_matrix(_R(track.q_wxyz[0]))[0])
    assert abs(yaw - 30.0) < 5.0
