"""A `refrec live` run's MCAP replays and calibrates like the recording it tracked: the live
runner logs every frame's POI means (``/vlp/poi_intensity``), `refrec replay` takes a live
log's configuration, and `refrec calibrate` reads the log's means in place of the frames."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from datasets.recording import read_recording, read_room_yaml, read_tum, write_tum
from datasets.records import Trajectory
from datasets.sim import simulate
from tools import cmd_calibrate, cmd_live, cmd_replay
from tools.logs.mcap_io import read_run
from tools.pipeline import tracker_vlp_config
from vlp.estimator import VlpEstimator


def _run(module, argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return module.run(parser.parse_args(argv))


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """4 s of paper-walk seed 2, tracked live from its folder through 127.0.0.1."""
    root = tmp_path_factory.mktemp("livelog")
    walk = simulate("paper-walk", root / "walk", seed=2, duration_s=4.0)
    mcap, report = root / "live.mcap", root / "report.json"
    assert _run(cmd_live, ["--recording", str(walk), "--out", str(mcap), "--report", str(report)]) == 0
    return walk, mcap, json.loads(report.read_text())


def test_every_processed_frame_has_its_poi_means_in_the_log(session):
    """One row per frame the tracker took, at the frames' own stamps, equal to the means of the
    frame as the session received it (the log's raw copies: the loopback camera is MJPEG, so
    they are the JPEG's pixels, not the PNG's)."""
    walk, mcap, report = session
    run = read_run(mcap)
    rec = read_recording(walk)
    assert len(run.poi_t_ns) == report["frames"]["processed"] > 150
    assert run.poi_layout == {"poi_layout": "spread:5x3", "poi_size_px": 32, "linearize": True, "bits": 8}
    assert np.all(np.isin(run.poi_t_ns, rec.frames.t_ns))
    est = VlpEstimator(rec.room, rec.camera, tracker_vlp_config())
    from tools.logs.mcap_io import recording_from_run

    frames = recording_from_run(run).frames
    row = {int(t): i for i, t in enumerate(run.poi_t_ns)}
    kept = [i for i in range(len(frames)) if frames.loader.available(i)]
    assert len(kept) >= 1  # the raw copies the live writer keeps (the first frame, then sparsely)
    for i in kept:
        np.testing.assert_array_equal(run.poi_intensity[row[int(frames.t_ns[i])]], est.poi_means_of(frames.load(i)))
    first = index_of(rec.frames.t_ns, int(run.poi_t_ns[0]))
    png = est.poi_means_of(rec.frames.load(first))  # the recording's own frame: JPEG-close, not equal
    np.testing.assert_allclose(run.poi_intensity[0], png, rtol=2e-3)
    assert not np.array_equal(run.poi_intensity[0], png)


def index_of(t_ns, t):
    return int(np.flatnonzero(t_ns == t)[0])


def test_refrec_replay_of_a_live_log_gives_the_fixes_of_its_recording(session, tmp_path, capsys):
    """The log replays with the live run's configuration; its fixes are the folder's replay's
    (the same windows accepted, positions within the JPEG's few mm)."""
    walk, mcap, report = session
    if report["frames"]["processed"] != len(read_recording(walk).frames):
        pytest.skip("a frame was lost on the loopback: the log is not the whole recording")
    assert _run(cmd_replay, [str(mcap), "--estimators", "vlp", "--tum-dir", str(tmp_path / "log"), "--no-progress"]) == 0
    assert "refrec live run's logged pdr, pdr_filter, vlp on the handheld preset" in capsys.readouterr().out
    assert _run(cmd_replay, [str(walk), "--estimators", "vlp", "--tum-dir", str(tmp_path / "rec"), "--no-progress"]) == 0
    a, b = read_tum(tmp_path / "log" / "vlp.tum"), read_tum(tmp_path / "rec" / "vlp.tum")
    assert len(b) >= 3
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    assert np.max(np.linalg.norm(a.p_m - b.p_m, axis=1)) < 0.01


def test_refrec_calibrate_reads_a_live_logs_poi_means(session, tmp_path):
    """Calibrated from the log with the truth as --poses: the folder's calibration with the
    same poses, to the JPEG's difference (the same samples, LED parameters within 2 %)."""
    walk, mcap, report = session
    rec = read_recording(walk)
    if report["frames"]["processed"] != len(rec.frames):
        pytest.skip("a frame was lost on the loopback: the log is not the whole recording")
    gt = rec.groundtruth
    tum = write_tum(tmp_path / "truth.tum", Trajectory("truth", gt.t_ns, gt.p_m, gt.q_wxyz))
    assert _run(cmd_calibrate, [str(mcap), "--poses", str(tum), "--out", str(tmp_path / "log.yaml")]) == 0
    assert _run(cmd_calibrate, [str(walk), "--poses", str(tum), "--out", str(tmp_path / "rec.yaml")]) == 0
    a, b = read_room_yaml(tmp_path / "log.yaml"), read_room_yaml(tmp_path / "rec.yaml")
    assert a.leds[0].calibration["samples"] == b.leds[0].calibration["samples"] > 50
    for key in ("sech_sigma_per_m", "lambertian_power_rel", "sech_c_rel"):
        np.testing.assert_allclose([led.calibration[key] for led in a.leds], [led.calibration[key] for led in b.leds],
                                   rtol=0.02)
