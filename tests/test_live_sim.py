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
    assert _run(["--sim", "paper-walk", "--duration", "2.0", "--out", str(mcap), "--report", str(report_path)]) == 0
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
    out = capsys.readouterr().out
    assert "live run:" in out and "frames: " in out


def test_recording_over_websocket_survives_imu_cut(tmp_path):
    from tools.live.sim_source import static_recording

    rec = static_recording(tmp_path / "still", duration_s=5.0, seed=4)  # t = 1.0 .. 6.0 s
    mcap, report_path, tum = tmp_path / "live.mcap", tmp_path / "r.json", tmp_path / "fused.tum"
    rrd = tmp_path / "live.rrd"
    assert _run(["--recording", str(rec), "--imu-transport", "ws", "--imu-cut", "1.8", "1.5", "--vlp-mode", "thread",
                 "--out", str(mcap), "--report", str(report_path), "--tum", str(tum), "--rrd", str(rrd)]) == 0
    rep = json.loads(report_path.read_text())
    # IMU silent over [2.8, 4.3) s of the recording clock: 300 of 1000 samples never sent.
    assert rep["extra"]["player"]["imu_sent"] == 700 and rep["imu"]["processed"] == 700
    assert rep["extra"]["imu_stream"]["rejected_total"] == 0
    assert rep["tracker"]["imu_gaps"] == 1 and rep["tracker"]["filter_inits"] == 2
    assert rep["tracker"]["tracking"] and rep["tracker"]["fixes"] >= 2
    run = read_run(mcap)
    fused = run.trajectories["fused"]
    t = fused.t_ns
    assert not np.any((t > 2_800_000_000) & (t < 4_300_000_000))  # nothing across the hole
    after = t[t >= 4_300_000_000]
    assert len(after) >= 100 and after[-1] >= 5_900_000_000  # kept tracking to the end
    assert np.all(np.isfinite(fused.p_m))
    # The restart after the hole starts at a VLP fix position, exactly.
    vlp = run.trajectories["vlp"]
    first_after = fused.p_m[np.argmax(t >= 4_300_000_000)]
    assert np.min(np.max(np.abs(vlp.p_m - first_after), axis=1)) == 0.0
    assert run.counts["/imu"] == 700
    assert run.counts["/estimate/fused"] == len(fused)
    from datasets.recording import read_tum

    assert len(read_tum(tum)) == len(fused)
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
