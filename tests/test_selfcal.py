"""Calibration from a trajectory instead of the ground truth, and self-calibration
(`refrec calibrate --poses` / `--self-rounds`, ``tools.selfcal``)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.records import Trajectory
from vlp.calibration import calibrate_recording
from vlp.config import VlpConfig
from vlp.synthetic import paper_camera, paper_room

from test_vlp_calibration import random_poses, stop_and_go_recording

POWER = (1.0, 0.8, 1.25, 0.9)
ORDER = (1.0, 1.6, 1.2, 2.2)
CONFIG = VlpConfig(poi_size_px=8)


@pytest.fixture(scope="module")
def stops():
    """Six stops of 50 frames (the stop-and-go recording of test_vlp_calibration)."""
    room = paper_room(power=POWER, lambertian_m=ORDER)
    rng = np.random.default_rng(21)
    cam = paper_camera((160, 90), exposure_s=0.002)
    return stop_and_go_recording(room, cam, random_poses(rng, 6), 50, rng, bit_depth=16, albedo_texture=0.2)


def truth_track(rec, rows=slice(None)) -> Trajectory:
    gt = rec.groundtruth
    return Trajectory("truth", gt.t_ns[rows], gt.p_m[rows], gt.q_wxyz[rows])


def test_the_truth_as_poses_gives_the_truths_calibration(stops):
    by_truth = calibrate_recording(stops, CONFIG, hop=50)
    no_truth = replace(stops, groundtruth=None)
    by_poses = calibrate_recording(no_truth, CONFIG, hop=50, poses=truth_track(stops))
    assert by_poses.samples == by_truth.samples == 6 * 9 - 3
    np.testing.assert_array_equal(by_poses.lambertian_power_rel, by_truth.lambertian_power_rel)
    np.testing.assert_array_equal(by_poses.sech_sigma_per_m, by_truth.sech_sigma_per_m)
    np.testing.assert_allclose(by_poses.lambertian_power_rel, POWER, rtol=0.03)


def test_poses_are_what_the_rays_use(stops):
    """A track 0.4 m off in x puts every ray on other floor: the fit no longer finds the fixtures."""
    track = truth_track(stops)
    moved = Trajectory("moved", track.t_ns, track.p_m + [0.4, 0.0, 0.0], track.q_wxyz)
    cal = calibrate_recording(replace(stops, groundtruth=None), CONFIG, hop=50, poses=moved)
    assert np.max(np.abs(np.asarray(cal.lambertian_power_rel) / POWER - 1.0)) > 0.1


def test_windows_outside_the_tracks_span_are_left_out_on_request(stops):
    """A track of the first three stops only, with a span slack: the samples of those stops,
    none extrapolated; without the slack the last pose holds over the later stops (as the
    ground truth's does), which sees other floor than it claims."""
    first3 = truth_track(stops, slice(0, 150))
    held = calibrate_recording(replace(stops, groundtruth=None), CONFIG, hop=50, poses=first3)
    assert held.samples > 3 * 9 - 3
    cal = calibrate_recording(replace(stops, groundtruth=None), CONFIG, hop=50, poses=first3,
                              span_slack_ns=50_000_000)
    short = replace(stops, groundtruth=stops.groundtruth)
    from vlp.calibration import calibration_samples

    every = calibration_samples(short, CONFIG, hop=50)
    assert cal.samples == int(np.sum(every.window < 3)) > 0
    assert cal.samples < 6 * 9 - 3


def test_a_track_without_attitude_or_poses_is_refused(stops):
    no_truth = replace(stops, groundtruth=None)
    track = truth_track(stops)
    with pytest.raises(ConfigError, match="position-only"):
        calibrate_recording(no_truth, CONFIG, hop=50, poses=Trajectory("fixes", track.t_ns, track.p_m, None))
    with pytest.raises(ConfigError, match="fewer than two"):
        calibrate_recording(no_truth, CONFIG, hop=50, poses=truth_track(stops, slice(0, 1)))
    with pytest.raises(ConfigError, match="known poses"):
        calibrate_recording(no_truth, CONFIG, hop=50)


# --- the CLI ---------------------------------------------------------------------------------
def _calibrate(argv):
    import argparse

    from tools import cmd_calibrate

    p = argparse.ArgumentParser()
    cmd_calibrate.add_arguments(p)
    return cmd_calibrate.run(p.parse_args(argv))


@pytest.fixture(scope="module")
def calib_folder(tmp_path_factory):
    """Three 1.1 s static stops of the paper-calib room (as test_experiments_cli), on disk."""
    from datasets.sim import load_scenario, simulate
    from datasets.sim.walker import StaticPose

    sc = load_scenario("paper-calib")
    poses = (StaticPose((1.2, 1.0, 1.1), 30.0, 20.0, 5.0, 1.1), StaticPose((2.6, 2.4, 1.3), 200.0, 10.0, -10.0, 1.1),
             StaticPose((2.0, 1.2, 1.0), 100.0, 30.0, 0.0, 1.1))
    return simulate(replace(sc, trajectory=poses, duration_s=None), tmp_path_factory.mktemp("rec") / "calib", seed=3)


def test_cli_poses_from_a_tum_file_equal_the_truths(calib_folder, tmp_path):
    from datasets.recording import read_recording, read_room_yaml, write_tum

    rec = read_recording(calib_folder)
    tum = write_tum(tmp_path / "truth.tum", truth_track(rec))
    assert _calibrate([str(calib_folder), "--out", str(tmp_path / "a.yaml"), "--max-motion-m", "0.15"]) == 0
    assert _calibrate([str(calib_folder), "--out", str(tmp_path / "b.yaml"), "--poses", str(tum),
                       "--max-motion-m", "0.15"]) == 0
    a, b = read_room_yaml(tmp_path / "a.yaml"), read_room_yaml(tmp_path / "b.yaml")
    assert a.leds[0].calibration["samples"] > 0
    for la, lb in zip(a.leds, b.leds):
        assert la.calibration == lb.calibration


def test_cli_refuses_what_it_cannot_do(calib_folder, tmp_path):
    from datasets.recording import read_recording, write_tum

    out = str(tmp_path / "r.yaml")
    with pytest.raises(ConfigError, match="need --self-rounds"):
        _calibrate([str(calib_folder), "--out", out, "--motion", "cart"])
    with pytest.raises(ConfigError, match="must be >= 1"):
        _calibrate([str(calib_folder), "--out", out, "--self-rounds", "0"])
    with pytest.raises(ConfigError, match="--max-motion-m must be > 0"):
        _calibrate([str(calib_folder), "--out", out, "--max-motion-m", "0"])
    rec = read_recording(calib_folder)
    track = truth_track(rec)
    tum = write_tum(tmp_path / "pos.tum", Trajectory("vlp", track.t_ns, track.p_m, None))
    with pytest.raises(ConfigError, match="position-only"):
        _calibrate([str(calib_folder), "--out", out, "--poses", str(tum)])
    with pytest.raises(SystemExit):  # argparse: --poses and --self-rounds exclude each other
        _calibrate([str(calib_folder), "--out", out, "--poses", str(tum), "--self-rounds", "2"])
    assert not (tmp_path / "r.yaml").exists()


# --- the track held over rests ---------------------------------------------------------------
def _imu_with_rest(rest_s: float, total_s: float, rate_hz: float = 200.0):
    """Standing for ``rest_s``, then a 1.8 Hz step bounce of 2 m/s^2 (walking) to ``total_s``."""
    from datasets.records import ImuData

    t = np.arange(0.0, total_s, 1.0 / rate_hz)
    acc = np.tile([0.0, 0.0, 9.81], (len(t), 1))
    walking = t >= rest_s
    acc[walking, 2] += 2.0 * np.sin(2 * np.pi * 1.8 * t[walking])
    gyro = np.zeros((len(t), 3))
    gyro[walking, 2] = 0.5
    return ImuData((t * 1e9).astype(np.int64), gyro, acc)


def _track(t0_s: float, t1_s: float) -> Trajectory:
    t = np.arange(t0_s, t1_s, 0.1)
    p = np.column_stack([t, 2 * t, np.ones_like(t)])
    return Trajectory("smoothed", (t * 1e9).astype(np.int64), p, np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1)))


def test_the_first_pose_holds_back_over_the_rest_it_begins_in():
    from tools.selfcal import held_over_rests

    imu = _imu_with_rest(2.0, 6.0)
    held = held_over_rests(_track(1.5, 5.0), imu)
    assert len(held) == len(_track(1.5, 5.0)) + 1
    assert held.t_ns[0] < 0.1e9  # back to the rest's start (before the IMU's first sample: its end)
    np.testing.assert_array_equal(held.p_m[0], held.p_m[1])
    np.testing.assert_array_equal(held.q_wxyz[0], held.q_wxyz[1])


def test_a_track_that_begins_while_walking_is_not_held():
    from tools.selfcal import held_over_rests

    imu = _imu_with_rest(1.0, 6.0)
    track = _track(2.5, 5.0)
    held = held_over_rests(track, imu)
    np.testing.assert_array_equal(held.t_ns, track.t_ns)


# --- end to end: the demo walk calibrates its own room -------------------------------------
@pytest.mark.slow
def test_one_round_of_self_calibration_on_the_demo_walk(tmp_path):
    """paper-walk seed 1 (make demo's walk), no ground truth used: one round takes the
    calibration-free replay's 16 fixes (its smoothed track 0.297 m p90) to 100, and the fused
    track with the room to 0.298 m p90 (session 16's final code; on the four other walks that
    room scores 0.236-0.287 m against 0.386-0.518 calibration-free, docs/experiments.md).  This
    pins the pipeline, not the method's reach (it is experimental and chaotic: with one
    calibration-free fix more, this walk's room scored 0.225 m).  A calibration that ignored the
    poses, or read them in another frame, would not give six times the fixes the chi-square
    test accepts."""
    from datasets.recording import read_recording
    from datasets.sim import simulate
    from tools.evaluation.metrics import error_stats, estimator_errors, truth_from
    from tools.pipeline import ReplayConfig, replay, tracker_vlp_config
    from tools.selfcal import self_calibrate

    rec = read_recording(simulate("paper-walk", tmp_path / "walk", seed=1))
    truth = truth_from(rec.groundtruth)
    (step,) = self_calibrate(rec, tracker_vlp_config(), rounds=1)
    before = error_stats(estimator_errors(truth, step.poses).horizontal_m).p90
    assert step.fixes < 30 and 0.25 < before < 0.35
    after = replay(rec, ReplayConfig.preset("handheld", ("fused",)), room=step.room_out)
    p90 = error_stats(estimator_errors(truth, after.trajectories["fused"]).horizontal_m).p90
    assert len(after.measurements) > 5 * step.fixes
    assert p90 < 0.33
    for led in step.room_out.leds:  # the room written carries a calibration of every LED
        assert led.calibration["samples"] == step.calibration.samples > 1000
