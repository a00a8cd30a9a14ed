"""`refrec bench` part "replay": end-to-end replay speed and log sizes (issue 6).

Simulates 10 s of `paper-walk` (640x360, 50 fps, 200 Hz IMU), then times
`replay(fused, vlp, pdr)` with the MCAP and RRD writers attached, from reading the folder
(frames decoded) to closing both logs.  The VLP ranges with fixed per-LED parameters
(``ranging="nominal"``, the cost of a calibrated room); an uncalibrated room would run the
calibration-free fit of eq. (8) in every window, which is far slower.  Figures: seconds of walk per wall second (target
>= 10), and each log's size per minute of walk.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

WALK_S = 10.0


def bench() -> dict:
    from datasets.recording import read_recording
    from datasets.sim import simulate
    from tools.logs.mcap_io import McapRunWriter
    from tools.logs.observer import MultiObserver
    from tools.logs.rerun_io import RerunRunWriter
    from dataclasses import replace

    from tools.pipeline import ReplayConfig, replay, tracker_vlp_config

    with tempfile.TemporaryDirectory() as tmp:
        root = simulate("paper-walk", Path(tmp) / "walk", seed=0, duration_s=WALK_S)
        mcap, rrd = Path(tmp) / "run.mcap", Path(tmp) / "run.rrd"
        start = time.perf_counter()
        cpu = time.process_time()
        rec = read_recording(root)
        observer = MultiObserver([McapRunWriter(mcap), RerunRunWriter(rrd)])
        try:
            config = ReplayConfig(estimators=("fused", "vlp", "pdr"), vlp=replace(tracker_vlp_config(), ranging="nominal"))
            replay(rec, config, observer=observer)
        finally:
            observer.close()
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu
        start = time.perf_counter()
        for i in range(len(rec.frames)):
            rec.frames.load(i)
        decode = time.perf_counter() - start
        minutes = rec.duration_s / 60.0
        return {
            "recording": f"paper-walk {WALK_S:g} s, 640x360 50 fps, IMU 200 Hz",
            "replay_wall_s": wall,
            "replay_cpu_s": cpu,
            "walk_s_per_wall_s": rec.duration_s / wall,
            "png_decode_walk_s_per_wall_s": rec.duration_s / decode,
            "mcap_mb_per_min": mcap.stat().st_size / 1e6 / minutes,
            "rrd_mb_per_min": rrd.stat().st_size / 1e6 / minutes,
            "target_walk_s_per_wall_s": 10.0,
        }
