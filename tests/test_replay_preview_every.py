"""`refrec replay --preview-every N`: both logs take a JPEG preview of every N-th frame (the
MCAP's /cam0/preview and the RRD's camera image), the estimates do not change, and N < 1 is
refused with the writers' own message."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rrd_chunk

from datasets.recording import read_recording, read_tum
from test_logs_helpers import make_walk
from tools.cli import main
from tools.logs.mcap_io import read_run


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    return make_walk(tmp_path_factory.mktemp("prev") / "walk")


def _replay(walk: Path, out: Path, *extra: str) -> int:
    return main(["replay", str(walk), "--out", str(out / "run.mcap"), "--rrd", str(out / "run.rrd"),
                 "--tum-dir", str(out / "tum"), "--no-progress", *extra])


def _rrd_images(path: Path) -> list[int]:
    times = []
    for chunk in rrd_chunk.RrdReader(path).stream():
        if chunk.entity_path == "/world/body/camera/image":
            times += [int(np.datetime64(t, "ns").astype(np.int64)) if not hasattr(t, "value") else int(t.value)
                      for t in chunk.to_record_batch().to_pydict()["sensor_time"]]
    return sorted(times)


def test_preview_every_sets_both_logs_and_keeps_the_estimates(walk, tmp_path):
    from datasets.recording import write_tum
    from tools.pipeline import ReplayConfig, replay

    rec = read_recording(walk)
    assert _replay(walk, tmp_path, "--preview-every", "3") == 0
    run = read_run(tmp_path / "run.mcap")
    assert run.counts["/cam0/preview"] == math.ceil(len(rec.frames) / 3) == 5  # 13 frames
    assert run.log_times["/cam0/preview"].tolist() == rec.frames.t_ns[::3].tolist()
    assert _rrd_images(tmp_path / "run.rrd") == rec.frames.t_ns[::3].tolist()
    plain = replay(rec, ReplayConfig.preset("handheld"))  # no writers at all: the same estimates
    assert sorted(p.name for p in (tmp_path / "tum").iterdir()) == sorted(f"{k}.tum" for k in plain.trajectories)
    rows = 0
    for name, traj in plain.trajectories.items():
        a = read_tum(tmp_path / "tum" / f"{name}.tum")
        b = read_tum(write_tum(tmp_path / "plain" / f"{name}.tum", traj))
        assert np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.p_m, b.p_m), name
        rows += len(a)
    assert rows > 0  # (this short walk has PDR estimates; its 13 frames fill no VLP window)


def test_preview_every_below_one_is_refused(walk, tmp_path, capsys):
    assert _replay(walk, tmp_path, "--preview-every", "0") != 0
    assert "frame_every must be >= 1, got 0" in capsys.readouterr().err
