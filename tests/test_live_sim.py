"""`refrec live --sim` / `--recording`: loopback sessions through the real network path
(UDP or WebSocket IMU on 127.0.0.1, MJPEG over HTTP read by cv2.VideoCapture), the real VLP
+ ESKF tracker, and a readable MCAP whose contents match the run's report."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from tools import cmd_live
from tools.logs.mcap_io import read_run


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="refrec live")
    cmd_live.add_arguments(parser)
    return cmd_live.run(parser.parse_args(argv))


def test_sim_paper_walk_loopback_is_lossless_and_logged(tmp_path, capsys):
    mcap, report_path = tmp_path / "live.mcap", tmp_path / "report.json"
    tum = tmp_path / "fused.tum"
    assert _run(["--sim", "paper-walk", "--duration", "2.0", "--out", str(mcap), "--report", str(report_path),
                 "--tum", str(tum)]) == 0
    rep = json.loads(report_path.read_text())
    player, stream = rep["extra"]["player"], rep["extra"]["imu_stream"]
    assert player["frames_sent"] == 100 and player["imu_sent"] == 400  # 2 s at 50 Hz / 200 Hz
    assert rep["extra"]["camera"]["timestamps"] == "strip" and rep["extra"]["camera"]["strip_failures"] == 0
    assert stream["accepted"] == 400 and stream["rejected_total"] == 0
    assert rep["imu"]["processed"] == 400 and rep["imu"]["queue_dropped"] == 0
    assert rep["frames"]["processed"] + rep["frames"]["queue_dropped"] == 100
    assert rep["frames"]["missing_upstream"] == 0
    assert rep["tracker"]["vlp_results"] >= 1  # windows were solved (acceptance is the VLP's business)
    run = read_run(mcap)
    assert run.counts["/imu"] == 400 and run.room is not None and run.camera is not None
    assert run.imu.t_ns[0] > 0 and np.all(np.diff(run.imu.t_ns) > 0)
    assert run.counts.get("/vlp/result", 0) == rep["tracker"]["vlp_results"]
    from datasets.recording import read_tum

    fused = run.trajectories.get("fused")  # none when no fix came in the 2 s (calibration-free ranging)
    assert tum.exists() == (fused is not None)
    if fused is not None:
        assert np.array_equal(read_tum(tum).t_ns, fused.t_ns)
    out = capsys.readouterr().out
    assert "live run:" in out and "frames: " in out


def test_recording_over_websocket_survives_5_s_imu_and_camera_cuts(tmp_path):
    """Both streams silent for 5 s (recording clock), played at twice real time: the filter
    restarts after the IMU hole, the camera's HTTP read times out and re-connects, the VLP
    window restarts after the frame hole, and not one frame outside the cut is lost."""
    from dataclasses import replace

    from tools.live.session import OutputOptions, SessionConfig, sim_session
    from tools.live.sim_source import PlayerConfig, static_recording
    from tools.live.tracker import TrackerConfig
    from vlp.config import VlpConfig

    rec = static_recording(tmp_path / "still", duration_s=8.5, seed=4)  # t = 1.0 .. 9.5 s
    mcap, rrd = tmp_path / "live.mcap", tmp_path / "live.rrd"
    # Nominal Lambertian ranging: a few ms per solve (calibration-free takes ~0.3 s).
    config = SessionConfig(tracker=TrackerConfig(vlp_mode="thread", vlp_hop=5),  # the hole phase below is hop 5's
                           vlp=replace(VlpConfig(), ranging="nominal", model="lambertian"))
    player = PlayerConfig(speed=2.0, imu_cut_s=(1.5, 5.0), camera_cut_s=(1.5, 5.0))
    rep = sim_session(rec, imu_scheme="ws", config=config, player=player,
                      out=OutputOptions(mcap=mcap, rrd=rrd, status=False)).to_dict()
    # Both silent over [2.5, 7.5) s: 1000 of 1700 IMU samples and 250 of 425 frames never sent.
    assert rep["extra"]["player"]["imu_sent"] == 700 and rep["imu"]["processed"] == 700
    assert rep["extra"]["player"]["frames_sent"] == 175 and rep["frames"]["processed"] == 175
    assert rep["frames"]["holes"] == rep["frames"]["missing_upstream"] == 250  # exactly the cut
    assert rep["extra"]["camera"]["reconnects"] >= 1 and rep["extra"]["camera"]["strip_failures"] == 0
    assert rep["extra"]["imu_stream"]["rejected_total"] == 0
    tr = rep["tracker"]
    assert tr["imu_gaps"] == 1 and tr["filter_inits"] == 2 and tr["frame_gaps"] == 1
    assert tr["tracking"] and tr["fixes"] >= 6
    run = read_run(mcap)
    fused, vlp = run.trajectories["fused"], run.trajectories["vlp"]
    t = fused.t_ns
    assert not np.any((t > 2_500_000_000) & (t < 7_500_000_000))  # nothing across the IMU hole
    # No fix describes an instant inside the camera hole (a window never spans it).
    assert not np.any((vlp.t_ns > 2_500_000_000) & (vlp.t_ns < 7_500_000_000))
    after = t[t >= 7_500_000_000]
    assert len(after) >= 100 and after[-1] >= 9_400_000_000  # kept tracking to the end
    assert np.all(np.isfinite(fused.p_m))
    # The restart after the hole starts at a VLP fix position, exactly, and the first fix after
    # the camera hole comes from the first window of frames after it (7.50 .. 8.48 s, centre
    # 7.99 s plus half the exposure).
    first_after = fused.p_m[np.argmax(t >= 7_500_000_000)]
    assert np.min(np.max(np.abs(vlp.p_m - first_after), axis=1)) == 0.0
    assert 7_990_000_000 <= vlp.t_ns[vlp.t_ns >= 7_500_000_000].min() < 8_000_000_000
    assert run.counts["/imu"] == 700
    assert run.counts["/estimate/fused"] == len(fused)
    assert rrd.read_bytes()[:4] == b"RRF2" and rrd.stat().st_size > 10_000  # the rerun stream's file sink
    assert rep["queues"]["observer_errors"] == []


def test_cli_rejects_conflicting_sources():
    from datasets.errors import ConfigError

    with pytest.raises(ConfigError, match="not both"):
        _run(["--sim", "paper-walk", "--recording", "x"])
    with pytest.raises(ConfigError, match="--camera, --imu"):
        _run(["--camera", "0"])
    with pytest.raises(ConfigError, match="IP address"):
        _run(["--recording", "x", "--listen", "localhost.example"])
    with pytest.raises(ConfigError, match="camera_cut_s"):
        _run(["--recording", "x", "--camera-cut", "1.0", "-5.0"])
    with pytest.raises(ConfigError, match="speed > 0"):
        _run(["--recording", "x", "--speed", "0"])


def test_the_loopback_players_end_of_stream_is_not_reported_as_an_error(tmp_path):
    """The player closes its MJPEG stream at the end; FFmpeg ("Stream ends prematurely",
    "Connection reset by peer") and OpenCV (a VIDEOIO warning) used to print about it on every
    `refrec live --sim` run.  A fresh process, as a user runs it: stderr holds none of it."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENCV_")}
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-m", "tools.cli", "live", "--sim", "paper-walk", "--duration", "2.0",
                           "--report", str(tmp_path / "r.json")], cwd=root, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    for noise in ("Stream ends prematurely", "Connection reset by peer", "VIDEOIO(FFMPEG)", "[ WARN"):
        assert noise not in done.stderr, done.stderr[-2000:]
    assert "live run:" in done.stdout
