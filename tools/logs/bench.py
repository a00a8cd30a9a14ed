"""Size and writing time of the two logs for one recording (for ``refrec bench``).

``bench_logs(rec, out_dir)`` writes ``out_dir/bench.mcap`` and ``out_dir/bench.rrd`` the way a
replay does: ``on_config``, ``on_recording`` (raw streams), every frame through ``on_frame``
(decoded beforehand, as the VLP stage has it, and not timed), then the given trajectories
(by default the ground truth standing in for an IMU-rate ``fused`` output).  It reports bytes
and seconds per writer, and both per minute of walk.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from datasets.records import Recording, Trajectory


@dataclass(frozen=True)
class LogBench:
    name: str  # "mcap" | "rrd"
    path: Path
    duration_s: float  # of the walk
    size_bytes: int
    write_s: float  # writer calls only (frames decoded outside)

    @property
    def mb_per_minute(self) -> float:
        return self.size_bytes / 1e6 / (self.duration_s / 60.0)

    @property
    def real_time_factor(self) -> float:
        return self.duration_s / self.write_s if self.write_s > 0 else float("inf")


def _default_trajectories(rec: Recording) -> dict[str, Trajectory]:
    gt = rec.groundtruth
    if gt is None:
        return {}
    return {"fused": Trajectory("fused", gt.t_ns, gt.p_m, gt.q_wxyz)}


def bench_logs(rec: Recording, out_dir: str | Path, *, trajectories: dict[str, Trajectory] | None = None,
               writers: dict[str, Callable[[Path], Any]] | None = None) -> list[LogBench]:
    from tools.logs.mcap_io import McapRunWriter
    from tools.logs.rerun_io import RerunRunWriter

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers = writers or {"mcap": McapRunWriter, "rrd": RerunRunWriter}
    trajectories = _default_trajectories(rec) if trajectories is None else trajectories
    frames = rec.frames
    images = [frames.load(i) for i in range(len(frames))] if frames is not None else []
    results = []
    for name, make in writers.items():
        path = out / f"bench.{name}"
        start = time.perf_counter()
        writer = make(path)
        try:
            writer.on_config({"bench": True})
            writer.on_recording(rec)
            for i, image in enumerate(images):
                writer.on_frame(int(frames.t_ns[i]), image)
            for est, traj in trajectories.items():
                writer.on_trajectory(est, traj)
        finally:
            writer.close()
        results.append(LogBench(name, path, rec.duration_s, path.stat().st_size, time.perf_counter() - start))
    return results
