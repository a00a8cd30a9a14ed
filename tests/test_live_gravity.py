"""The live trackers feed the IMU's gravity to the joint VLP as the offline replay does
(``tools.live.gravity``; the replay's feed: ``tools.pipeline.run_camera_vlp``).

Exactness: the live AHRS (``pdr.online.OnlinePdr``) runs ``run_ahrs`` in chunks restarted from
the matrix of the last quaternion, the replay once over the recording, so the up vectors agree
to ~4e-15 and the window rotations to ~1e-13 (measured on the walk below), not bit for bit; the
joint fits then agree to ~2e-9 m (the solver's convergence on inputs that differ in the last
bits), where a missing or wrong feed moves them by millimetres.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.records import CameraFrames, ImuData, Recording
from datasets.sim.scenario import load_scenario
from pdr.config import PdrConfig
from pdr.tracker import ahrs_attitude
from tools.live.pdr_tracker import PdrLiveTracker
from tools.live.sim_source import static_streams
from tools.live.tracker import PipelineTracker, TrackerConfig
from tools.pipeline import run_camera_vlp, tracker_vlp_config
from vlp.estimator import tilt_instants_ns, window_tilt_inputs
from vlp.synthetic import paper_camera, paper_room

from test_live_pdr import T0, walk

CFG = replace(tracker_vlp_config(), ranging="nominal", hop=5)  # the tracker's joint VLP on an uncalibrated room, hop 5


class RecordingStage:
    """A ``VlpStage`` stand-in that keeps what it is handed and solves nothing."""

    def __init__(self, room, camera, vlp_config, mode="thread", hop=5):
        self.pushed: list[tuple[int, tuple | None]] = []
        self.counts = {"skipped_busy": 0, "worker_errors": 0, "solved": 0}
        self.solve_ms: list[float] = []

    def push(self, t_ns, frame, gravity=None):
        self.pushed.append((int(t_ns), gravity))

    def take(self):
        return []

    def restart(self):
        self.pushed.append((-1, None))

    def close(self):
        return None


def make(kind: str, room, camera, imu_model, vlp_config, mode: str = "sync"):
    if kind == "handheld":
        return PdrLiveTracker(room, camera, imu_model, vlp_config=vlp_config, config=TrackerConfig(vlp_mode=mode, vlp_hop=5))
    return PipelineTracker(room, camera, imu_model, vlp_config=vlp_config, config=TrackerConfig(vlp_mode=mode, vlp_hop=5))


def drive(tracker, imu: ImuData, frame_t_ns, frames=None, imu_until_ns=None) -> list:
    """IMU samples up to each frame's stamp, then the frame; returns the VLP results."""
    k, results = 0, []
    for i, t in enumerate(frame_t_ns):
        while k < len(imu) and imu.t_ns[k] <= t and (imu_until_ns is None or imu.t_ns[k] < imu_until_ns):
            tracker.on_imu(int(imu.t_ns[k]), imu.gyro_rad_s[k], imu.accel_m_s2[k])
            k += 1
        tracker.on_frame(int(t), None if frames is None else frames[i])
        results += [e.payload for e in tracker.drain_events() if e.kind == "vlp"]
    return results


def offline_results(st, imu: ImuData, vlp_config, with_attitude: bool = True):
    frames = CameraFrames(st.frame_t_ns, tuple(f"{t}.png" for t in st.frame_t_ns), None, lambda i: st.frames[i], 8)
    rec = Recording(None, st.imu_model, imu, st.room, st.camera, frames)
    att = ahrs_attitude(imu, PdrConfig()) if with_attitude else None
    return run_camera_vlp(rec, st.room, vlp_config, attitude=att)[1]


@pytest.mark.parametrize("kind", ["handheld", "strapdown"])
def test_live_feed_equals_the_replay_feed_frame_by_frame(kind, monkeypatch):
    import tools.live.vlp_stage as vlp_stage

    monkeypatch.setattr(vlp_stage, "VlpStage", RecordingStage)
    imu, _, _ = walk("smooth", seed=3)  # 200 Hz, a square walk with turns
    room, camera = paper_room(), paper_camera(resolution=(64, 36))
    n = int((imu.t_ns[-1] - T0) * 1e-9 * camera.rate_hz)
    frame_t = T0 + np.round(np.arange(n) * 1e9 / camera.rate_hz).astype(np.int64)
    tracker = make(kind, room, camera, load_scenario("paper-walk").imu, tracker_vlp_config())
    drive(tracker, imu, frame_t)
    pushed = tracker._feed.stage.pushed
    assert [t for t, _ in pushed] == frame_t.tolist()

    att = ahrs_attitude(imu, PdrConfig())
    up, turned = window_tilt_inputs(*(att.at_sample(t) for t in tilt_instants_ns(frame_t, 50, camera.rate_hz)))
    ready = frame_t >= T0 + int(PdrConfig().ahrs.init_window_s * 1e9)  # the AHRS's tilt: 0.5 s of IMU
    assert all((g is None) == (not r) for (_, g), r in zip(pushed, ready))
    fed = [(i, g) for i, (_, g) in enumerate(pushed) if g is not None]
    assert len(fed) == ready.sum() > 600
    assert max(np.abs(g[0] - up[i]).max() for i, g in fed) < 1e-12
    assert max(abs(g[2] - turned[i]) for i, g in fed) < 1e-10
    assert {g[1] for _, g in fed} == {0.02}
    assert np.mean(turned[ready] > 0.35) > 0.2  # turns: windows the rotation test rejects
    s = tracker.stats()
    assert (s["gravity_fed"], s["gravity_frames_fed"], s["gravity_no_tilt"], s["gravity_clamped_late"]) == (
        True, len(fed), n - len(fed), 0)


@pytest.mark.parametrize("kind", ["handheld", "strapdown"])
def test_live_sync_vlp_equals_the_replay_with_gravity(kind):
    st = static_streams(duration_s=3.0, seed=8)
    offline = offline_results(st, st.imu, CFG)
    live = drive(make(kind, st.room, st.camera, st.imu_model, CFG), st.imu, st.frame_t_ns, st.frames)
    assert [r.t_ns for r in live] == [r.t_ns for r in offline] and len(live) == 21
    assert [r.accepted for r in live] == [r.accepted for r in offline] and sum(r.accepted for r in live) >= 18
    dp = max(np.abs(a.p_m - b.p_m).max() for a, b in zip(live, offline))
    assert dp < 1e-6
    # the bound catches a missing feed: without the prior the fits move by millimetres
    unfed = offline_results(st, st.imu, CFG, with_attitude=False)
    assert max(np.abs(a.p_m - b.p_m).max() for a, b in zip(unfed, offline)) > 1e-3


def test_a_turn_in_the_window_rejects_the_estimate():
    st = static_streams(duration_s=4.0, seed=5, ypr_deg=(30.0, 0.0, 0.0))  # flat: a yaw turn keeps the up
    gyro = st.imu.gyro_rad_s.copy()
    spin = (st.imu.t_ns >= T0 + 2_000_000_000) & (st.imu.t_ns < T0 + 2_400_000_000)
    gyro[spin, 2] += 1.5  # 0.6 rad about the vertical, which the frames do not see
    imu = ImuData(st.imu.t_ns, gyro, st.imu.accel_m_s2)
    live = drive(make("handheld", st.room, st.camera, st.imu_model, CFG), imu, st.frame_t_ns, st.frames)
    no_test = drive(make("handheld", st.room, st.camera, st.imu_model, replace(CFG, max_window_rotation_rad=None)),
                    imu, st.frame_t_ns, st.frames)
    # the turn over each solved window (closed by frames 49 + 5 k), from the replay's AHRS
    closing = st.frame_t_ns[49::5]
    assert len(live) == len(no_test) == len(closing) == 31  # 50 Hz: (200 - 50) / 5 + 1
    att = ahrs_attitude(imu, PdrConfig())
    _, turn_k = window_tilt_inputs(*(att.at_sample(t) for t in tilt_instants_ns(closing, 50, st.camera.rate_hz)))
    assert turn_k.max() == pytest.approx(0.6, abs=0.01) and (turn_k > 0.35).sum() >= 5 and (turn_k < 0.05).sum() >= 5
    for r, r0, tk in zip(live, no_test, turn_k):
        assert r.t_ns == r0.t_ns
        if tk > 0.35:
            assert r0.accepted and not r.accepted  # the rotation test alone rejects it
        else:
            assert r.accepted == r0.accepted and np.array_equal(r.p_m, r0.p_m)


def test_no_imu_yet_means_no_prior():
    st = static_streams(duration_s=2.4, seed=2)
    tracker = make("handheld", st.room, st.camera, st.imu_model, CFG)
    est = tracker._feed.stage._est
    # IMU only for the first 0.4 s (the AHRS needs 0.5 s for its tilt), then none
    live = drive(tracker, st.imu, st.frame_t_ns, st.frames, imu_until_ns=T0 + 400_000_000)
    assert est._up_in_body is None and est._window_rotation_rad is None
    s = tracker.stats()
    assert (s["gravity_frames_fed"], s["gravity_no_tilt"]) == (0, len(st.frame_t_ns))
    unfed = offline_results(st, st.imu, CFG, with_attitude=False)  # the replay without a prior
    assert len(live) == len(unfed) == 15  # 50 Hz: (120 - 50) / 5 + 1
    assert all(a.accepted == b.accepted and np.array_equal(a.p_m, b.p_m) for a, b in zip(live, unfed))
    # and a VLP without a gravity prior runs no AHRS at all
    plain = make("strapdown", st.room, st.camera, st.imu_model, replace(CFG, gravity_sigma_rad=None))
    drive(plain, st.imu, st.frame_t_ns[:5], st.frames[:5])
    assert plain._ahrs is None and plain.stats()["gravity_fed"] is False


@pytest.mark.parametrize("motion", ["handheld", "handheld-imu", "cart"])
def test_live_ahrs_config_is_the_replays(motion):
    from tools.live.session import SessionConfig, make_tracker
    from tools.pipeline import ReplayConfig

    preset = ReplayConfig.preset(motion)
    pdr = SessionConfig(motion=motion).resolved()["pdr"]
    assert pdr == preset.pdr and pdr.gyro_bias_from_standing is False  # the batch AHRS's gyro = the online one's
    assert preset.vlp.gravity_sigma_rad == 0.02
    st = static_streams(duration_s=0.2, seed=1)
    tracker = make_tracker(st.room, st.camera, st.imu_model, SessionConfig(motion=motion))
    try:
        ahrs = tracker._pdr if motion == "handheld" else tracker._ahrs
        assert ahrs.config == preset.pdr
    finally:
        tracker.close()
