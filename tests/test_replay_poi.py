"""Replay from a compact MCAP (issue 6): frames decimated, every frame's POI means exact.

A walk logged with the default writer keeps one lossless frame in 50 and every frame's POI
means; replaying that log gives bit-identical VLP, fused and PDR estimates without decoding a
frame.  A replay that needs other POIs than the logged ones is refused on such a log and works
on a log that keeps every frame.  The bench's timed replay reports its parts.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.recording import read_recording
from datasets.sim import simulate
from tools.logs.mcap_io import McapRunWriter, McapWriterConfig, read_run, recording_from_run
from tools.pipeline import ReplayConfig, replay, tracker_vlp_config

# hop 5 (the counts below) and nominal fixtures, so the joint fit's chi-square test is off
CONFIG = ReplayConfig(estimators=("fused", "vlp", "pdr"),
                      vlp=replace(tracker_vlp_config(), ranging="nominal", hop=5, joint_max_chi2_reduced=None))


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    return simulate("paper-walk", tmp_path_factory.mktemp("poi") / "walk", seed=3, duration_s=2.0)


@pytest.fixture(scope="module")
def logged(walk, tmp_path_factory):
    """One replay logged three ways: the default (compact) MCAP, an MCAP with every frame, an RRD."""
    from tools.logs.observer import MultiObserver
    from tools.logs.rerun_io import RerunRunWriter

    rec = read_recording(walk)
    out = tmp_path_factory.mktemp("poilog")
    observer = MultiObserver([McapRunWriter(out / "run.mcap"), McapRunWriter(out / "full.mcap", McapWriterConfig(raw_every=1)),
                              RerunRunWriter(out / "run.rrd")])
    try:
        result = replay(rec, CONFIG, observer=observer)
    finally:
        observer.close()
    return rec, result, out / "run.mcap"


def _same(a, b) -> None:
    assert set(a.trajectories) == set(b.trajectories) == {"fused", "vlp", "pdr"}
    for name in a.trajectories:
        x, y = a.trajectories[name], b.trajectories[name]
        np.testing.assert_array_equal(x.t_ns, y.t_ns)
        np.testing.assert_array_equal(x.p_m, y.p_m)  # bit for bit, not within 1e-9
        if x.q_wxyz is not None:
            np.testing.assert_array_equal(x.q_wxyz, y.q_wxyz)


def test_compact_log_replays_identically_without_decoding_a_frame(logged):
    rec, first, path = logged
    n = len(rec.frames)
    run = read_run(path)
    assert run.raw_every == 50 and run.counts["/cam0/raw"] == math.ceil(n / 50) == 2
    assert run.counts["/vlp/poi_intensity"] == n and run.poi_intensity.shape == (n, 15)  # spread:5x3
    assert run.poi_layout == {"poi_layout": "spread:5x3", "poi_size_px": 32, "linearize": True, "bits": 8}
    assert run.counts["/cam0/preview"] == math.ceil(n / 10)
    assert len(first.trajectories["vlp"]) >= 3 and len(first.vlp_results) == (n - 50) // 5 + 1  # hop 5
    again = recording_from_run(run)
    assert np.array_equal(again.frames.t_ns, rec.frames.t_ns)
    assert again.frames.loader.available(0) and not again.frames.loader.available(1)
    with pytest.raises(Exception, match="frame 1 is not in the log"):
        again.frames.load(1)
    second = replay(again, CONFIG)  # would fail on frame 1 if it decoded frames
    _same(first, second)
    assert "decode" in second.timings_s and second.timings_s["decode"] < first.timings_s["decode"]


def test_logged_means_are_the_frames_poi_means(logged):
    from vlp.intensity import linearisation_lut, poi_means
    from vlp.poi import layout_from_config

    rec, _, path = logged
    run = read_run(path)
    layout = layout_from_config("spread:5x3", 32, rec.camera.resolution)
    lut = linearisation_lut(8, rec.camera.tone_curve)
    for i in (0, 17, len(rec.frames) - 1):
        np.testing.assert_array_equal(run.poi_intensity[i], poi_means(rec.frames.load(i), layout, lut))
    np.testing.assert_array_equal(run.poi_t_ns, rec.frames.t_ns)


def test_other_poi_settings_need_every_frame(logged):
    rec, _, path = logged
    other = replace(CONFIG, vlp=replace(CONFIG.vlp, poi_layout="paper3x3"))
    with pytest.raises(ConfigError, match="poi_layout=spread:5x3.*poi_layout=paper3x3"):
        replay(recording_from_run(read_run(path)), other)
    run = read_run(path.parent / "full.mcap")
    assert run.counts["/cam0/raw"] == len(rec.frames)
    _same(replay(rec, other), replay(recording_from_run(run), other))  # decoded from the logged frames


def test_rerun_gets_every_frames_means_and_the_pdr_filter_gating(logged):
    from rerun.chunk import RrdReader

    rec, first, path = logged
    rows: dict[str, int] = {}
    for chunk in RrdReader(path.parent / "run.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/plots/vlp/intensity"] == len(rec.frames)
    assert rows["/world/body/camera/pois"] == 1 + len(first.vlp_results)  # the configured layout, then per result
    assert rows["/world/body/camera/image"] == math.ceil(len(rec.frames) / 10)
    run = read_run(path)  # the PDR-propagated filter's decisions are on /filter/update
    updates = [m for _, m in run.messages["/filter/update"]]
    assert [u["t_ns"] for u in updates] == [log.t_ns for log in first.fused.logs]
    assert [u["reason"] for u in updates] == [log.reason for log in first.fused.logs]
    assert updates[0]["extra"]["threshold"] == first.fused.logs[0].threshold


def test_bench_replay_once_splits_the_time(walk, tmp_path):
    from tools.bench_replay import replay_once

    r = replay_once(walk, tmp_path)
    parts = r["parts"]
    assert set(parts) == {"read_s", "decode_s", "vlp_s", "fused_s", "pdr_s", "mcap_s", "rrd_s", "other_s"}
    assert all(v > 0 for k, v in parts.items() if k != "other_s")
    assert sum(parts.values()) == pytest.approx(r["wall_s"], rel=1e-9)
    assert sum(r["parts_cpu"].values()) == pytest.approx(r["cpu_s"], rel=1e-9)
    assert r["frames"] == 100 and r["duration_s"] == pytest.approx(2.0, abs=0.03)
    assert r["mcap_bytes"] == (tmp_path / "run.mcap").stat().st_size


class _SpyLoader:
    """The folder loader, counting whole and partial (``rows=``) decodes."""

    accepts_rows = True

    def __init__(self, inner):
        self.inner, self.whole, self.partial = inner, [], []

    def __call__(self, i, rows=None):
        (self.whole if rows is None else self.partial).append(int(i))
        return self.inner(i) if rows is None else self.inner(i, rows=rows)


def test_frames_no_writer_wants_whole_are_decoded_on_the_poi_rows_only_with_identical_estimates(walk, logged):
    """The writers want one frame in 10 (previews); the others are decoded on the POI rows only
    (``datasets.png`` partial decode) and not passed to ``on_frame``.  The estimates equal those
    of a replay that decodes every frame whole, bit for bit."""
    from tools.logs.observer import MultiObserver, Observer
    from tools.logs.rerun_io import RerunRunWriter

    rec0, first, _ = logged
    n = len(rec0.frames)

    class Frames(Observer):
        def __init__(self, want: bool):
            self.want, self.seen = want, []

        def wants_frame(self, t_ns):
            return self.want

        def on_frame(self, t_ns, image, encoded_png=None):
            self.seen.append(int(t_ns))

    def run(observer):
        rec = read_recording(walk)
        spy = _SpyLoader(rec.frames.loader)
        rec = replace(rec, frames=replace(rec.frames, loader=spy))
        try:
            return replay(rec, CONFIG, observer=observer), spy
        finally:
            if observer is not None:
                observer.close()

    every, spy_every = run(Frames(True))
    assert len(spy_every.whole) == n and spy_every.partial == []
    alone, spy_alone = run(None)
    assert spy_alone.whole == [] and len(spy_alone.partial) == n
    tmp = Path(walk).parent / "partial-logs"
    tmp.mkdir(exist_ok=True)
    seen = Frames(False)
    writers = MultiObserver([McapRunWriter(tmp / "run.mcap"), RerunRunWriter(tmp / "run.rrd"), seen])
    logged_again, spy_logs = run(writers)
    assert spy_logs.whole == list(range(0, n, 10)) and len(spy_logs.partial) == n - len(spy_logs.whole)
    assert seen.seen == [int(rec0.frames.t_ns[i]) for i in range(0, n, 10)]  # only frames someone wanted
    for other in (every, alone, logged_again):
        _same(first, other)
        assert [r.t_ns for r in other.vlp_results] == [r.t_ns for r in first.vlp_results]
        for r, s in zip(other.vlp_results, first.vlp_results):
            np.testing.assert_array_equal(r.amplitudes, s.amplitudes)
    run_log = read_run(tmp / "run.mcap")
    assert run_log.counts["/cam0/preview"] == math.ceil(n / 10) and run_log.counts["/vlp/poi_intensity"] == n
    np.testing.assert_array_equal(run_log.poi_intensity, read_run(logged[2]).poi_intensity)


def test_partial_decode_only_for_estimators_that_read_the_poi_rows_alone(walk):
    """``tools.pipeline._poi_rows``: the 3 bands of 32 rows of spread:5x3 for the plain
    estimator; None (whole frames) for one that takes more from a frame (vlp.gated's materials)."""
    from tools.pipeline import _poi_rows, _vlp_estimator
    from vlp.estimator import VlpEstimator

    rec = read_recording(walk)
    est = _vlp_estimator(rec.room, rec.camera, CONFIG.vlp)
    assert np.array_equal(_poi_rows(est), np.r_[24:56, 164:196, 304:336])

    class LooksAtFloor(VlpEstimator):
        def _intensities(self, frame):
            return super()._intensities(frame) + 0.0 * frame.mean()

    assert _poi_rows(LooksAtFloor(rec.room, rec.camera, CONFIG.vlp)) is None
