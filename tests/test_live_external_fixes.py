"""``refrec live`` with an external VLP receiver: fix lines on the IMU channel, a tracker without
a camera, the cart's causal ZUPT and non-holonomic constraint run live on the samples the
offline replay uses, and the real OB_GINS_VLP run C tracked live = replayed offline.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datasets.records import ImuData, ImuModel, Recording, VlpFixes
from fusion.run import OnlineStanding, SlotClock, _every, causal_standing, fixes_from_vlp, position_fix, run_fused
from tools.live.imu_stream import (FixSample, ImuGate, ImuSample, ImuStreamConfig, Rejected,
                                   format_fix_line, format_line, parse_line)
from tools.live.tracker import PipelineTracker
from tools.real_vlp_eval import cart_config

from test_fusion_fixbias import still_move_still

CFG = ImuStreamConfig()
RUN_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ob-gins-vlp" / "1203"
MODEL = ImuModel(200.0, 2.0e-4, 5.7e-7, 1.0e-3, 7.1e-6)


# -- the wire ------------------------------------------------------------------------------------

def test_fix_lines_round_trip_with_and_without_sigma():
    s = parse_line(format_fix_line(1_670_065_435_000_000_000, [0.874, 1.654, 0.31], [0.05, 0.06, 0.1]), CFG, 7)
    assert isinstance(s, FixSample) and s.t_ns == 1_670_065_435_000_000_000 and s.arrival_ns == 7
    np.testing.assert_array_equal(s.p_m, [0.874, 1.654, 0.31])
    np.testing.assert_array_equal(s.sigma_m, [0.05, 0.06, 0.1])
    s = parse_line(format_fix_line(5, [1.0, 2.0, 3.0], [np.nan] * 3), CFG)
    assert isinstance(s, FixSample) and np.isnan(s.sigma_m).all()
    assert b"sigma_m" not in format_fix_line(5, [1.0, 2.0, 3.0], None)
    assert isinstance(parse_line(format_line(5, [0, 0, 0], [0, 0, 9.8]), CFG), ImuSample)


@pytest.mark.parametrize("line,reason", [
    (b'{"t_ns": 5, "fix_m": [1, 2]}', "schema"),  # 2-vector
    (b'{"t_ns": 5, "fix_m": [1, 2, 3], "sigma_m": [0.1, 0, 0.1]}', "schema"),  # sigma not > 0
    (b'{"t_ns": 5, "fix_m": [1, 2, 3], "sigma": [0.1, 0.1, 0.1]}', "schema"),  # unknown key
    (b'{"t_ns": 5, "fix_m": [1, 2, 3], "gyro": [0, 0, 0]}', "schema"),  # a mix of the two
    (b'{"t_ns": 5, "fix_m": [1, NaN, 3]}', "non_finite"),
    (b'{"t_ns": 5, "fix_m": [1, 2, 3e5]}', "schema"),  # no room is 300 km wide
    (b'{"t_ns": 5.5, "fix_m": [1, 2, 3]}', "schema"),
])
def test_bad_fix_lines_are_rejected_with_their_reason(line, reason):
    with pytest.raises(Rejected) as err:
        parse_line(line, CFG)
    assert err.value.reason == reason


def test_fixes_keep_their_own_time_order_beside_the_samples():
    got = []
    gate = ImuGate(got.append, CFG)
    packet = b"\n".join([format_line(10, [0, 0, 0], [0, 0, 9.8]),
                         format_fix_line(5, [1, 2, 3]),  # earlier than the sample: a fix describes the past
                         format_line(11, [0, 0, 0], [0, 0, 9.8]),
                         format_fix_line(5, [1, 2, 3]),  # not after the last fix
                         format_fix_line(9, [1, 2, 3])])
    assert gate.feed(packet, arrival_ns=1) == 4
    assert [type(s).__name__ for s in got] == ["ImuSample", "FixSample", "ImuSample", "FixSample"]
    st = gate.stats()
    assert st["accepted"] == 2 and st["fixes"] == 2 and st["rejected"]["non_monotonic"] == 1


# -- the cart's pseudo-updates, online -----------------------------------------------------------

def _still_move_still(seed: int) -> ImuData:
    return still_move_still(np.random.default_rng(seed), jitter_ns=200_000)


def vectorised_standing(imu: ImuData, detector) -> np.ndarray:
    """The causal standing detector written over whole arrays (cumulative sums; the replay's
    implementation until session 13): the reference ``OnlineStanding`` must flag alike."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    n = len(t)
    w = max(3, int(round(detector.window_s * 1e9 / float(np.median(np.diff(t))))))

    def trailing_mean(x: np.ndarray) -> np.ndarray:
        c = np.concatenate([[0.0], np.cumsum(x)])
        k = np.arange(1, n + 1)
        lo = np.maximum(k - w, 0)
        return (c[k] - c[lo]) / (k - lo)

    mag = np.linalg.norm(imu.accel_m_s2, axis=1)
    mean = trailing_mean(mag)
    std = np.sqrt(np.maximum(trailing_mean(mag * mag) - mean * mean, 0.0))
    gyro = trailing_mean(np.linalg.norm(imu.gyro_rad_s, axis=1))
    still = (std < detector.accel_std_max_m_s2) & (gyro < detector.gyro_max_rad_s)
    still[:w - 1] = False
    last_moving = np.maximum.accumulate(np.where(still, -1, np.arange(n)))
    since = np.where(last_moving < 0, t - t[0], t - t[np.maximum(last_moving, 0)])
    return still & (since >= int(detector.min_duration_s * 1e9))


def test_online_standing_and_slots_flag_the_offline_samples():
    imu = _still_move_still(3)
    det = cart_config().zero_velocity.detector
    reference = vectorised_standing(imu, det)
    w = round(det.window_s * 1e9 / float(np.median(np.diff(imu.t_ns))))
    on = OnlineStanding(det, w)
    online = np.array([on.push(t, g, a) for t, g, a in zip(imu.t_ns.tolist(), imu.gyro_rad_s, imu.accel_m_s2)])
    assert 200 < reference.sum() < len(reference) - 600  # flags at rest, none while moving
    np.testing.assert_array_equal(online, reference)
    np.testing.assert_array_equal(causal_standing(imu, det), reference)
    clock = SlotClock(20.0)
    np.testing.assert_array_equal([clock.tick(t) for t in imu.t_ns.tolist()], _every(imu.t_ns, 20.0))


def test_the_standing_detector_flags_the_real_cart_alike():
    """Run C's IMU: the online detector and the array reference agree on every sample."""
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    from datasets.importers.ob_gins_vlp import read_imu

    imu = read_imu(RUN_DIR / "20221203_190354_imu.txt", (0.34, -2.259, 180))
    det = cart_config().zero_velocity.detector
    reference = vectorised_standing(imu, det)
    assert 5000 < reference.sum() < len(reference) - 5000
    np.testing.assert_array_equal(causal_standing(imu, det), reference)


def _feed(tracker: PipelineTracker, imu: ImuData, fixes: VlpFixes) -> list:
    """Each fix just before the first IMU sample at or after its instant (the sim player's
    order); returns the fused estimates."""
    out, k = [], 0
    for i, t in enumerate(imu.t_ns.tolist()):
        while k < len(fixes) and int(fixes.t_ns[k]) <= t:
            tracker.on_fix(position_fix(int(fixes.t_ns[k]), fixes.p_m[k], fixes.sigma_m[k],
                                        default_sigma_m=tracker.default_fix_sigma_m))
            k += 1
        est = tracker.on_imu(t, imu.gyro_rad_s[i], imu.accel_m_s2[i])
        if est is not None and est.name == "fused":
            out.append(est)
    return out


def _same_as_offline(imu: ImuData, fixes: VlpFixes, config, model: ImuModel = MODEL) -> tuple[np.ndarray, object]:
    offline = run_fused(imu, model, fixes_from_vlp(fixes, default_sigma_m=config.default_position_sigma_m), config)
    tracker = PipelineTracker(None, None, model, fusion_config=config)
    live = _feed(tracker, imu, fixes)
    t = np.array([e.t_ns for e in live])
    p = np.array([e.p_m for e in live])
    np.testing.assert_array_equal(t, offline.trajectory.t_ns)
    np.testing.assert_array_equal(p, offline.trajectory.p_m)
    assert tracker.stats()["external_fixes"] == len(fixes) and tracker.stats()["camera"] is False
    return p, offline


def test_camera_less_tracker_equals_the_offline_filter_with_zupt_and_nhc():
    imu = _still_move_still(5)
    t_fix = imu.t_ns[0] + np.arange(1, 9, dtype=np.int64) * 1_000_000_000
    rng = np.random.default_rng(11)
    fixes = VlpFixes(t_fix, rng.normal(0.0, 0.05, (8, 3)) + [1.0, 2.0, 0.3], np.full((8, 3), np.nan))
    _, offline = _same_as_offline(imu, fixes, cart_config())
    zupt, nhc = offline.pseudo_counts["zero_velocity"], offline.pseudo_counts["nonholonomic"]
    assert sum(zupt) > 20 and sum(nhc) > 100  # the pseudo-updates did run (and so live too)


def test_the_handheld_tracker_fuses_external_fixes_without_a_camera(tmp_path):
    """A phone's IMU and a photodiode receiver's position fixes (no camera), the default
    handheld motion, through the loopback: the fixes reach the PDR-propagated live filter and its
    track is as good as the offline replay's of the same recording."""
    from datasets.recording import read_recording, write_recording
    from fusion.pdr_filter import run_pdr_fused
    from tools.live.session import OutputOptions, SessionConfig, sim_session
    from tools.live.sim_source import PlayerConfig

    from test_live_pdr import rmse_xy, walk

    imu, gt, poses = walk("smooth")
    rng = np.random.default_rng(4)
    t_fix = np.array([f.t_ns for f in poses[::5]], dtype=np.int64)  # 2 Hz position fixes
    p_fix = np.array([np.interp(t_fix, gt.t_ns, gt.p_m[:, k]) for k in range(3)]).T + rng.normal(0, 0.05, (len(t_fix), 3))
    folder = write_recording(tmp_path / "phone", Recording(
        path=None, imu_model=MODEL, imu=imu, vlp=VlpFixes(t_fix, p_fix, np.full((len(t_fix), 3), 0.05))))
    rec = read_recording(folder)
    report = sim_session(folder, config=SessionConfig(), player=PlayerConfig(speed=4.0),
                         out=OutputOptions(status=False))
    rep = report.to_dict()
    assert rep["imu"]["fixes_processed"] == rep["extra"]["player"]["fixes_sent"] == len(t_fix)
    assert rep["tracker"]["fixes"] == len(t_fix) and rep["tracker"]["filter_inits"] == 1
    offline = run_pdr_fused(rec.imu, fixes_from_vlp(rec.vlp, default_sigma_m=0.1))
    t_live, p_live, _ = report.trajectories["fused"]
    live_rmse = rmse_xy(t_live, p_live, gt)
    offline_rmse = rmse_xy(offline.trajectory.t_ns, offline.trajectory.p_m, gt)
    # (measured 0.353 m against 0.335: the live default's delayed output, docs/live.md)
    assert live_rmse < 1.15 * offline_rmse, (live_rmse, offline_rmse)


def test_a_camera_less_recording_plays_through_the_loopback(tmp_path):
    """IMU + vlp0 fixes over UDP through ``sim_session``: every sample and fix arrives and the
    live track is the offline one."""
    from datasets.recording import read_recording, write_recording
    from tools.live.session import OutputOptions, SessionConfig, sim_session
    from tools.live.sim_source import PlayerConfig

    imu = _still_move_still(8)
    imu = ImuData(1_000_000_000 + np.arange(len(imu), dtype=np.int64) * 5_000_000, imu.gyro_rad_s, imu.accel_m_s2)
    t_fix = imu.t_ns[0] + np.arange(1, 9, dtype=np.int64) * 1_000_000_000 + 2_500_000
    fixes = VlpFixes(t_fix, np.tile([1.0, 2.0, 0.3], (8, 1)), np.full((8, 3), 0.05))
    folder = write_recording(tmp_path / "cart", Recording(path=None, imu_model=MODEL, imu=imu, vlp=fixes))
    rec = read_recording(folder)
    report = sim_session(folder, config=SessionConfig(motion="cart"), player=PlayerConfig(speed=6.0),
                         out=OutputOptions(status=False))
    rep = report.to_dict()
    assert rep["extra"]["player"]["fixes_sent"] == 8 and rep["imu"]["fixes_processed"] == 8
    assert rep["extra"]["player"]["imu_sent"] == rep["imu"]["processed"] == len(imu)
    assert rep["extra"]["camera"] is None and rep["tracker"]["external_fixes"] == 8
    config = cart_config()
    offline = run_fused(rec.imu, rec.imu_model, fixes_from_vlp(rec.vlp, default_sigma_m=config.default_position_sigma_m),
                        config)
    t_live, p_live, _ = report.trajectories["fused"]
    np.testing.assert_array_equal(t_live, offline.trajectory.t_ns)
    np.testing.assert_allclose(p_live, offline.trajectory.p_m, atol=1e-12, rtol=0)


def test_real_cart_run_c_live_is_the_offline_replay():
    """Run C of ../shared/data/ob-gins-vlp through the camera-less live tracker with the cart
    preset (causal ZUPT, NHC, fix-bias states): the offline replay's track exactly, and so
    ``tools.real_vlp_eval``'s figures from the first fix: fused p90 0.113 m against the VLP-only
    fixes' 0.136 m (the README's -17 %)."""
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    from datasets.importers.ob_gins_vlp import load_ob_gins_vlp
    from tools.real_vlp_eval import horizontal_errors

    rec = load_ob_gins_vlp(RUN_DIR / "VLP_2022123_190349.txt", RUN_DIR / "20221203_190354_imu.txt",
                           RUN_DIR / "ground_truth_2022123_190349.txt", (0.34, -2.259, 180))
    p, offline = _same_as_offline(rec.imu, rec.vlp, cart_config(), rec.imu_model)
    gt = rec.waypoints
    fused = np.percentile(horizontal_errors(offline.trajectory.t_ns, p, gt.t_ns, gt.p_m), 90)
    vlp = np.percentile(horizontal_errors(rec.vlp.t_ns, rec.vlp.p_m, gt.t_ns, gt.p_m), 90)
    assert fused == pytest.approx(0.113, abs=0.001) and vlp == pytest.approx(0.136, abs=0.002)


def test_live_streams_without_a_camera_take_the_fixes_off_the_imu_endpoint():
    """``live_session`` with no camera (``refrec live --imu udp://... --motion cart``): samples
    and fix lines sent over UDP by a stand-in receiver are tracked as the offline filter does."""
    import socket
    import threading
    import time

    from tools.live.imu_stream import UdpSender
    from tools.live.session import OutputOptions, SessionConfig, live_session

    imu = _still_move_still(9)
    imu = ImuData(1_000_000_000 + np.arange(len(imu), dtype=np.int64) * 5_000_000, imu.gyro_rad_s, imu.accel_m_s2)
    fixes = VlpFixes(imu.t_ns[0] + np.arange(1, 9, dtype=np.int64) * 1_000_000_000,
                     np.tile([1.0, 2.0, 0.3], (8, 1)), np.full((8, 3), np.nan))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a free port for the receiver
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"udp://127.0.0.1:{port}"
    result = {}
    session = threading.Thread(target=lambda: result.update(report=live_session(
        None, url, None, None, imu_model=MODEL, duration_s=6.0, config=SessionConfig(motion="cart"),
        out=OutputOptions(status=False))))
    session.start()
    time.sleep(1.0)  # the receiver binds
    sender = UdpSender(url)
    k = 0
    for i, t in enumerate(imu.t_ns.tolist()):
        while k < len(fixes) and int(fixes.t_ns[k]) <= t:
            sender.send(format_fix_line(int(fixes.t_ns[k]), fixes.p_m[k]))
            k += 1
        sender.send(format_line(t, imu.gyro_rad_s[i], imu.accel_m_s2[i]))
        if i % 50 == 0:
            time.sleep(0.005)  # paced, so the loopback's socket buffer never overflows
    sender.close()
    session.join(20.0)
    report = result["report"]
    rep = report.to_dict()
    assert rep["extra"]["camera"] is None and rep["extra"]["imu_stream"]["fixes"] == 8
    assert rep["imu"]["processed"] == len(imu) and rep["tracker"]["external_fixes"] == 8
    config = cart_config()
    offline = run_fused(imu, MODEL, fixes_from_vlp(fixes, default_sigma_m=config.default_position_sigma_m), config)
    t_live, p_live, _ = report.trajectories["fused"]
    np.testing.assert_array_equal(t_live, offline.trajectory.t_ns)
    np.testing.assert_allclose(p_live, offline.trajectory.p_m, atol=1e-12, rtol=0)


def test_the_cli_names_what_a_live_stream_needs_in_one_line(capfd):
    from test_bad_input import _cli_error

    line = _cli_error(capfd, ["live", "--camera", "0", "--imu", "udp://127.0.0.1:0", "--duration", "1"])
    assert "--room and --camera-model" in line and "--imu alone" in line


def test_refrec_live_writes_a_foxglove_layout_beside_its_mcap(tmp_path, capfd):
    """``refrec live --out RUN.mcap``: the replay's Foxglove layout beside it; every estimate
    topic it names is in the MCAP (panels of what the live log lacks, the camera here, stay
    empty)."""
    import json
    import re

    from mcap.reader import make_reader

    from datasets.recording import write_recording
    from tools.cli import main

    imu = _still_move_still(6)
    imu = ImuData(1_000_000_000 + np.arange(len(imu), dtype=np.int64) * 5_000_000, imu.gyro_rad_s, imu.accel_m_s2)
    fixes = VlpFixes(imu.t_ns[0] + np.arange(1, 9, dtype=np.int64) * 1_000_000_000,
                     np.tile([1.0, 2.0, 0.3], (8, 1)), np.full((8, 3), 0.05))
    folder = write_recording(tmp_path / "cart", Recording(path=None, imu_model=MODEL, imu=imu, vlp=fixes))
    out = tmp_path / "live.mcap"
    assert main(["live", "--recording", str(folder), "--motion", "cart", "--speed", "6", "--out", str(out)]) == 0
    assert "Foxglove layout" in capfd.readouterr().out
    layout = json.loads((tmp_path / "live.foxglove-layout.json").read_text())
    named = set(re.findall(r'"(/estimate/[a-z_]+(?:/[a-z]+)?)', json.dumps(layout)))
    with out.open("rb") as fh:
        logged = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert {"/estimate/fused/path", "/estimate/vlp/path", "/estimate/fused"} <= named <= logged
