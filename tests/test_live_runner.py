"""The live runner's plumbing and the tracker's stream-hole policy.

- bounded queues drop the OLDEST item and count it; the runner tells queue drops from frames
  lost upstream;
- latency rings, the clock map and the status line;
- an IMU stream cut for 3 s and resumed: the real VLP + ESKF tracker propagates nothing across
  the hole, re-initialises after a fresh gravity window and keeps producing fused poses.
"""
from __future__ import annotations

import io

import numpy as np
import pytest

from tools.live.camera_stream import Frame
from tools.live.imu_stream import ImuSample
from tools.live.runner import ClockMap, DropOldestQueue, LatencyStats, LiveRunner, RunnerConfig, StatusLine
from tools.live.tracker import Estimate, PipelineTracker, TrackerConfig

PERIOD_NS = 20_000_000  # 50 Hz


def test_drop_oldest_queue_keeps_newest_and_counts():
    q = DropOldestQueue(3)
    kept = [q.put(i) for i in range(10)]
    assert kept == [True, True, True] + [False] * 7
    assert q.dropped == 7 and q.put_count == 10 and q.high_water == 3
    assert q.drain() == [7, 8, 9] and q.get() is None
    assert q.stats() == {"put": 10, "dropped": 7, "high_water": 3, "maxlen": 3, "queued": 0}


def test_latency_ring_matches_numpy_and_stays_bounded():
    rng = np.random.default_rng(11)
    v = rng.exponential(20.0, 500)
    lat = LatencyStats(capacity=128)
    for x in v:
        lat.add("frame", float(x))
    kept = lat.values("frame")
    assert len(kept) == 128 and set(kept) == set(v[-128:])  # the ring holds the newest 128
    s = lat.summary()["frame"]
    assert s["count"] == 500
    assert s["p95_ms"] == pytest.approx(np.percentile(v[-128:], 95), rel=1e-12)
    assert s["max_ms"] == pytest.approx(v[-128:].max(), rel=1e-12)


def test_clock_map_uses_fastest_transport():
    c = ClockMap()
    assert c.to_sender(5) is None
    assert c.observe(1_000, 11_000) == 0.0  # first sample defines the offset (10 us)
    assert c.observe(2_000, 11_500) == 0.0  # faster transport: offset 9.5 us
    assert c.offset_ns == 9_500
    assert c.observe(3_000, 3_000 + 9_500 + 60_000_000) == pytest.approx(60.0)  # 60 ms late
    assert c.to_sender(20_000) == 10_500


def test_status_line_quiet_without_tty_and_padded_with_tty():
    quiet = io.StringIO()
    s = StatusLine(quiet)
    s.update("hello", force=True)
    s.close()
    assert quiet.getvalue() == ""  # StringIO is not a TTY
    tty = io.StringIO()
    s = StatusLine(tty, enabled=True)
    s.update("long status", force=True)
    s.update("short", force=True)
    s.close()
    assert tty.getvalue() == "\rlong status\rshort      \n"


class RecordingTracker:
    """A tracker that records what it is fed and returns a pose per frame."""

    def __init__(self):
        self.frames: list[int] = []
        self.imu: list[int] = []

    def on_imu(self, t_ns, gyro_rad_s, accel_m_s2):
        self.imu.append(int(t_ns))
        return Estimate("fused", int(t_ns), np.zeros(3), np.eye(3))

    def on_frame(self, t_ns, image):
        self.frames.append(int(t_ns))
        return Estimate("vlp", int(t_ns), np.ones(3), None)

    def drain_events(self):
        return []

    def poll(self):
        return None

    def close(self):
        return None

    def stats(self):
        return {"frames": len(self.frames)}


def _frame(seq: int, k: int) -> Frame:
    return Frame(seq, 1_000_000_000 + k * PERIOD_NS, np.zeros((4, 4), np.uint8), 0, "recording")


def test_runner_frame_queue_drops_oldest_and_separates_upstream_losses():
    tracker = RecordingTracker()
    runner = LiveRunner(tracker, config=RunnerConfig(frame_queue=4), camera_rate_hz=50.0)
    for k in range(10):  # camera read frames 0..9; the tracker is not running yet
        runner.frame_sink(_frame(k, k))
    runner.frame_sink(_frame(10, 13))  # stamps 10..12 never reached the camera (upstream loss)
    for k in range(3):
        runner.imu_sink(ImuSample(1_000_000_000 + k * 5_000_000, np.zeros(3), np.zeros(3), 0))
    report = runner.run(5.0, until=lambda: True)
    t = [1_000_000_000 + k * PERIOD_NS for k in (7, 8, 9, 13)]
    assert tracker.frames == t  # the four newest survive, in order
    assert report.frames["queue_dropped"] == 7 and report.queues["frames"]["high_water"] == 4
    assert report.frames["holes"] == 3 and report.frames["missing_upstream"] == 3
    assert report.imu["processed"] == 3 and len(tracker.imu) == 3
    # Outputs are the IMU-rate poses (a frame call only reports the current pose; VLP fixes
    # come as tracker events).
    assert set(report.trajectories) == {"fused"} and len(report.trajectories["fused"][0]) == 3


def _merged_events(st, cut_ns):
    keep = ~((st.imu.t_ns >= cut_ns[0]) & (st.imu.t_ns < cut_ns[1]))
    events = [(int(t), 0, i) for i, t in enumerate(st.imu.t_ns) if keep[i]]
    events += [(int(t), 1, i) for i, t in enumerate(st.frame_t_ns)]
    return sorted(events)


def drive(tracker, st, cut_ns=(0, 0)) -> list:
    """IMU samples (none in ``cut_ns``) and frames of ``st`` to ``tracker`` in time order;
    returns the estimates the IMU samples gave."""
    out = []
    for t, kind, i in _merged_events(st, cut_ns):
        if kind == 0:
            est = tracker.on_imu(t, st.imu.gyro_rad_s[i], st.imu.accel_m_s2[i])
            if est is not None:
                out.append(est)
        else:
            tracker.on_frame(t, st.frames[i])
    return out


def test_tracker_survives_imu_cut_and_resumes():
    from tools.live.sim_source import static_streams

    st = static_streams(duration_s=6.0, seed=3)  # t = 1.0 .. 7.0 s
    cut = (2_500_000_000, 5_500_000_000)  # IMU silent for 3 s
    tracker = PipelineTracker(st.room, st.camera, st.imu_model,
                              config=TrackerConfig(vlp_hop=25, vlp_mode="sync"))
    fused_imu = drive(tracker, st, cut)
    events = tracker.drain_events()
    kinds = [e.kind for e in events]
    s = tracker.stats()
    assert s["imu_gaps"] == 1 and kinds.count("imu_gap") == 1
    assert s["filter_inits"] == 2 and s["tracking"]
    t = np.array([e.t_ns for e in fused_imu])
    assert not np.any((t > cut[0]) & (t < cut[1]))  # nothing propagated across the hole
    # Re-initialised at the first sample whose gravity window (0.5 s minus two 5 ms periods) is
    # full again: 5.5 s + 0.49 s; then one fused pose per IMU sample to the end.
    after = t[t >= cut[1]]
    assert after[0] == cut[1] + 490_000_000
    assert len(after) == np.sum(st.imu.t_ns >= after[0])
    # The restart takes the newest fix (from a window inside the hole), not a stale one.
    init = [e for e in events if e.kind == "filter_init"][1]
    assert cut[0] < init.payload.t_ns < cut[1] + 490_000_000
    first = next(e for e in fused_imu if e.t_ns == after[0])
    assert np.array_equal(first.p_m, init.payload.p_m)
    p = np.array([e.p_m for e in fused_imu if e.t_ns >= after[0]])
    assert np.all(np.isfinite(p))  # (accuracy is the VLP's and the filter's business, tested there)


def test_tracker_sync_reproduces_offline_replay_exactly():
    """Same frames, IMU samples and hop: the live tracker IS the offline run_vlp + run_fused."""
    from dataclasses import replace

    from datasets.records import CameraFrames, Recording
    from fusion.config import FusionConfig
    from fusion.run import run_fused
    from tools.live.sim_source import static_streams
    from vlp.config import VlpConfig
    from vlp.estimator import run_vlp

    st = static_streams(duration_s=3.0, seed=8)
    frames = CameraFrames(st.frame_t_ns, tuple(f"{t}.png" for t in st.frame_t_ns), None, lambda i: st.frames[i], 8)
    rec = Recording(None, st.imu_model, st.imu, st.room, st.camera, frames)
    _, results = run_vlp(rec, config=replace(VlpConfig(), hop=10))
    fixes = [r.measurement for r in results if r.measurement is not None]
    offline = run_fused(st.imu, st.imu_model, fixes, FusionConfig()).trajectory
    tracker = PipelineTracker(st.room, st.camera, st.imu_model, config=TrackerConfig(vlp_hop=10, vlp_mode="sync"))
    live = drive(tracker, st)
    assert tracker.stats()["fixes"] == len(fixes) >= 5
    assert np.array_equal([e.t_ns for e in live], offline.t_ns)
    assert np.max(np.abs(np.array([e.p_m for e in live]) - offline.p_m)) == 0.0
    R = np.array([e.R_world_from_body for e in live])
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    assert np.max(np.abs(np.abs(np.sum(q * offline.q_wxyz, axis=1)) - 1.0)) < 1e-12


def _stage_results(stage, st, ref=None):
    """Every frame of ``st`` through ``stage`` (and ``ref``), never letting a window be skipped."""
    import time

    got, got_ref = [], []
    try:
        for t, f in zip(st.frame_t_ns, st.frames):
            stage.push(int(t), f)
            if ref is not None:
                ref.push(int(t), f)
                got_ref += ref.take()
            deadline = time.monotonic() + 30.0
            while stage.busy and time.monotonic() < deadline:
                time.sleep(0.002)
            got += stage.take()
    finally:
        stage.close()
    assert stage.counts["skipped_busy"] == 0 and stage.counts["worker_errors"] == 0
    return got, got_ref


@pytest.mark.parametrize("mode, ranging", [("thread", "nominal"), ("process", "nominal")])
def test_vlp_stage_offloaded_solves_equal_sync_when_never_busy(mode, ranging, monkeypatch):
    """Off the tracking thread, the solves are the offline estimator's on the same windows, bit
    for bit -- also with a floor model (nominal ranging), whose fit starts from the previous
    window's floor points: the worker's warm start is carried back (``carry_warm_start``).
    Without it the solves differ (the soak walk then accepted 61 fixes where offline took 33)."""
    from dataclasses import replace

    import tools.live.vlp_stage as vlp_stage
    from tools.live.sim_source import static_streams
    from vlp.config import VlpConfig

    cfg = replace(VlpConfig(), ranging=ranging, model="lambertian")  # a floor model: the warm start is used
    st = static_streams(duration_s=2.0, seed=2)
    ref = vlp_stage.VlpStage(st.room, st.camera, cfg, mode="sync", hop=10)
    got_off, got_ref = _stage_results(vlp_stage.VlpStage(st.room, st.camera, cfg, mode=mode, hop=10), st, ref)
    assert len(got_off) == len(got_ref) == 6  # windows ending at frames 50, 60, ..., 100
    # Bit for bit on a thread; in another process to 1e-12 (its numerics may round differently in
    # the last digit: seen once in the full suite).  Without the warm start: 4e-9 (below).
    tol = 0.0 if mode == "thread" else 1e-12
    for (a, ta), (b, tb) in zip(got_ref, got_off):
        assert ta == tb and a.t_ns == b.t_ns and a.arrival_t_ns == b.arrival_t_ns
        np.testing.assert_allclose(b.amplitudes, a.amplitudes, rtol=tol, atol=0)
        assert a.accepted == b.accepted and (a.p_m is None) == (b.p_m is None)
        if a.p_m is not None:
            np.testing.assert_allclose(b.p_m, a.p_m, rtol=0, atol=tol)
            np.testing.assert_allclose(b.cov, a.cov, rtol=0.0 if mode == "thread" else 1e-9, atol=0)
    if mode == "thread":
        assert all(a.p_m is not None for a, _ in got_ref)
        monkeypatch.setattr(vlp_stage, "carry_warm_start", lambda estimator, warm: None)
        cold, _ = _stage_results(vlp_stage.VlpStage(st.room, st.camera, cfg, mode=mode, hop=10), st)
        dp = [np.abs(a.p_m - b.p_m).max() for (a, _), (b, _) in zip(got_ref[1:], cold[1:])]
        assert np.array_equal(got_ref[0][0].p_m, cold[0][0].p_m)  # the first window: no warm start either way
        assert max(dp) > 0.0  # the later ones start elsewhere and stop elsewhere (within the tolerance)


def test_vlp_stage_keeps_the_offline_hop_phase_across_busy_skips_and_holes(monkeypatch):
    """A worker held busy over two windows, then a 3-frame hole: the windows solved are still
    offline windows (ending at frames 49 + 10 k), with the offline results."""
    import threading
    import time

    import tools.live.vlp_stage as vlp_stage
    from tools.live.sim_source import static_streams
    from tools.live.tracker import VlpFeed
    from vlp.config import VlpConfig

    st = static_streams(duration_s=2.8, seed=5)  # 140 frames
    release = threading.Event()
    real_solve = vlp_stage.solve_snapshot

    def held_solve(estimator):
        release.wait(30.0)
        return real_solve(estimator)

    monkeypatch.setattr(vlp_stage, "solve_snapshot", held_solve)
    ref = vlp_stage.VlpStage(st.room, st.camera, VlpConfig(), mode="sync", hop=10)
    stage = vlp_stage.VlpStage(st.room, st.camera, VlpConfig(), mode="thread", hop=10)
    feed = VlpFeed(stage, st.camera.rate_hz, 2.5)
    got_ref, got = [], []
    try:
        for i, (t, f) in enumerate(zip(st.frame_t_ns, st.frames)):
            ref.push(int(t), f)
            got_ref += ref.take()
            if 73 <= i < 76:
                continue  # lost frames: the window restarts at frame 80 (frames 76-79 wait)
            feed.push(int(t), f)
            if i == 70:
                release.set()  # the solve of window 59 has held the worker through window 69
            deadline = time.monotonic() + 30.0
            while i > 70 and stage.busy and time.monotonic() < deadline:
                time.sleep(0.002)
            got += stage.take()
    finally:
        release.set()
        stage.close()
    closing = lambda res: [int(np.searchsorted(st.frame_t_ns, ft)) for _, ft in res]
    assert closing(got_ref) == list(range(49, 140, 10))
    assert closing(got) == [49, 59, 129, 139]  # 69 skipped busy; 79-119 span the hole
    assert stage.counts["skipped_busy"] == 1 and stage.counts["phase_wait"] == 4 and stage.counts["unaligned"] == 0
    ref_at = {ft: r for r, ft in got_ref}
    for k, (r, ft) in enumerate(got):
        a = ref_at[ft]
        assert r.t_ns == a.t_ns and (r.p_m is None) == (a.p_m is None)
        if k < 2:  # before the hole: the offline solves, bit for bit
            assert np.array_equal(r.amplitudes, a.amplitudes) and np.array_equal(r.p_m, a.p_m)
        else:  # a restarted window re-estimates its frame timing (timing_correction): 0.2 % here
            np.testing.assert_allclose(r.amplitudes, a.amplitudes, rtol=0.01, atol=0)


def test_frame_hole_restarts_the_vlp_window():
    from tools.live.sim_source import static_streams

    st = static_streams(duration_s=3.0, seed=6)
    tracker = PipelineTracker(st.room, st.camera, st.imu_model, config=TrackerConfig(vlp_hop=10, vlp_mode="sync"))
    kept = [i for i in range(len(st.frame_t_ns)) if not 70 <= i < 80]  # a 200 ms hole (10 periods)
    for i in kept:
        tracker.on_frame(int(st.frame_t_ns[i]), st.frames[i])
    events = tracker.drain_events()
    closing = [int(np.searchsorted(st.frame_t_ns, e.frame_t_ns)) for e in events if e.kind == "vlp"]
    # Windows of 50 frames every 10th frame; after the hole a new window fills from frame 80.
    assert closing == [49, 59, 69, 129, 139, 149]
    assert tracker.stats()["frame_gaps"] == 1
    gap = next(e for e in events if e.kind == "frame_gap")
    assert gap.payload == st.frame_t_ns[80] - st.frame_t_ns[69]
