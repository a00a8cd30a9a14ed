"""``refrec live --imu http://...``: Sensor Logger's HTTP Push (tools/live/sensor_logger_push.py).

One simulated phone stream (seeded) is written twice: as the app's CSV export folder (read by
``refrec import sensor-logger``) and as the push messages the app would POST during the same
recording (batches of 100-300 ms, each sensor's samples reported with its own latency, entries
shuffled, other sensors mixed in).  The push server, on a real socket, must hand the tracker the
importer's imu0 samples.
"""
from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from datasets.importers.sensor_logger import import_sensor_logger
from datasets.recording import read_recording
from tools.live.imu_stream import ImuSample, open_imu_receiver

from test_import_phone_sensor_logger import write_metadata, write_sensor

G = 9.80665
T0 = 1_700_000_000_123_456_789  # ns epoch (beyond float64's exact integers)
DEVICE = "0b1c2d3e-test-phone"


# -- a phone, simulated ------------------------------------------------------------------------

def _rot(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Body-to-world rotations Rx(roll) Ry(pitch), (N, 3, 3)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    one, zero = np.ones_like(roll), np.zeros_like(roll)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cr, -sr], -1), np.stack([zero, sr, cr], -1)], -2)
    ry = np.stack([np.stack([cp, zero, sp], -1), np.stack([zero, one, zero], -1), np.stack([-sp, zero, cp], -1)], -2)
    return rx @ ry


def gravity_body(t_ns: np.ndarray) -> np.ndarray:
    """Android gravity in the body frame (+g up when flat) of a phone rocking in roll and pitch."""
    s = (t_ns - T0) / 1e9
    R = _rot(0.3 * np.sin(1.1 * s), 0.2 * np.sin(0.7 * s + 1.0))
    return np.einsum("nji,j->ni", R, [0.0, 0.0, G])


def simulated_phone(platform: str, seed: int, duration_s: float = 6.0,
                    hole_s: tuple[float, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each sensor's (t_ns, xyz) as the app logs it (iOS: acceleration and gravity in iOS's sign).

    Gyro 200 Hz with jitter; acceleration 100 Hz at other instants; gravity at instants of its
    own (Android 200 Hz, iOS 50 Hz starting after the accelerometer, so the importer drops the
    first accelerometer samples); a magnetometer that is not used.  ``hole_s``: the
    accelerometer silent over that span (s from the start)."""
    rng = np.random.default_rng(seed)

    def clock(start_ns: int, period_ns: int, jitter_ns: int) -> np.ndarray:
        n = int(duration_s * 1e9 / period_ns)
        return start_ns + np.arange(n, dtype=np.int64) * period_ns + rng.integers(-jitter_ns, jitter_ns + 1, n)

    sign = -1.0 if platform == "ios" else 1.0
    t_gyr = clock(T0 + 3_100_000, 5_000_000, 300_000)
    t_acc = clock(T0, 10_000_000, 400_000)
    if hole_s is not None:
        s = (t_acc - T0) / 1e9
        t_acc = t_acc[(s < hole_s[0]) | (s > hole_s[1])]
    user = rng.normal(0.0, 0.4, (len(t_acc), 3))
    streams = {"gyroscope": (t_gyr, rng.normal(0.0, 0.8, (len(t_gyr), 3))),
               "accelerometer": (t_acc, sign * user),
               "magnetometer": (clock(T0 + 1_000_000, 20_000_000, 0), rng.normal(0.0, 30.0, (int(duration_s * 50), 3)))}
    if platform == "android":
        t_grav = clock(T0 - 2_000_000, 5_000_000, 100_000)
        streams["totalacceleration"] = (t_acc, user + gravity_body(t_acc))
    else:
        t_grav = clock(T0 + 14_000_000, 20_000_000, 0)[:-3]  # starts after, ends before the accelerometer
    streams["gravity"] = (t_grav, sign * gravity_body(t_grav))
    return streams


CSV_NAMES = {"gyroscope": "Gyroscope", "accelerometer": "Accelerometer", "gravity": "Gravity",
             "totalacceleration": "TotalAcceleration", "magnetometer": "Magnetometer"}
LATENCY_NS = {"gyroscope": 0, "accelerometer": 3_000_000, "totalacceleration": 3_000_000, "gravity": 60_000_000,
              "magnetometer": 10_000_000}


def write_export(folder: Path, streams: dict, platform: str) -> Path:
    folder.mkdir(parents=True)
    for name, (t, xyz) in streams.items():
        write_sensor(folder / f"{CSV_NAMES[name]}.csv", t, xyz)
    write_metadata(folder, "iOS" if platform == "ios" else "android")
    return folder


def push_messages(streams: dict, seed: int) -> list[dict]:
    """The messages of one recording: batch k holds the samples REPORTED in its 100-300 ms period
    (sample time + the sensor's latency), entries shuffled; location and battery readings (a
    location with a NaN the receiver must not look at) ride along."""
    rng = np.random.default_rng(seed)
    rows = [(int(t) + LATENCY_NS[name], name, int(t), xyz) for name, (ts, xyzs) in streams.items()
            for t, xyz in zip(ts, xyzs)]
    rows.sort(key=lambda r: r[0])
    end = rows[-1][0] + 1
    bounds = [rows[0][0]]
    while bounds[-1] < end:
        bounds.append(bounds[-1] + int(rng.integers(100, 301)) * 1_000_000)
    messages, k = [], 0
    for i in range(len(bounds) - 1):
        payload = []
        while k < len(rows) and rows[k][0] < bounds[i + 1]:
            _, name, t, xyz = rows[k]
            payload.append({"name": name, "time": t, "values": {"x": float(xyz[0]), "y": float(xyz[1]),
                                                                  "z": float(xyz[2])}, "accuracy": 3})
            k += 1
        if i % 4 == 0:
            payload.append({"name": "location", "time": bounds[i], "values": {
                "latitude": 51.5, "longitude": -0.12, "altitude": 20.0, "speed": float("nan"), "bearing": 0}})
        if i == 1:
            payload.append({"name": "battery", "time": bounds[i], "values": {
                "batteryLevel": 0.8, "batteryState": "unplugged", "lowPowerMode": False}})
        order = rng.permutation(len(payload))
        messages.append({"messageId": i, "sessionId": "session-1", "deviceId": DEVICE,
                         "payload": [payload[j] for j in order]})
    return messages


# -- the wire ----------------------------------------------------------------------------------

class Poster:
    """One keep-alive HTTP/1.1 connection, as the app's."""

    def __init__(self, port: int, path: str = "/data"):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5.0)
        self.path = path

    def post(self, body: bytes | dict, path: str | None = None, headers: dict | None = None) -> tuple[int, bytes]:
        data = json.dumps(body).encode() if isinstance(body, dict) else body
        self.conn.request("POST", path or self.path, body=data,
                          headers={"Content-Type": "application/json", **(headers or {})})
        response = self.conn.getresponse()
        return response.status, response.read()

    def close(self) -> None:
        self.conn.close()


def serve(platform: str, standardised=None, **kw):
    got: list = []
    lock = threading.Lock()

    def sink(sample):
        with lock:
            got.append(sample)

    server = open_imu_receiver("http://127.0.0.1:0/data", sink, phone_platform=platform,
                               standardised_frames=standardised, deadline_s=60.0, **kw)
    return server, got


def imported_imu(tmp_path: Path, streams: dict, platform: str):
    folder = write_export(tmp_path / "export", streams, platform)
    import_sensor_logger(folder, tmp_path / "rec", platform=platform, standardised=False if platform == "ios" else None)
    return read_recording(tmp_path / "rec").imu


# -- the importer's samples, online --------------------------------------------------------------

@pytest.mark.parametrize("platform,seed,hole", [("android", 1, None), ("ios", 2, None), ("android", 3, (2.0, 2.15))])
def test_pushed_samples_are_the_importers(tmp_path, platform, seed, hole):
    """Android (TotalAcceleration) and iOS with standardisation off (Accelerometer + Gravity, both
    negated): the ImuSamples the server emits are imu0 of `refrec import sensor-logger` --
    the same instants (ns, exact), gyro exact, specific force to 1e-9 m/s^2; with a 0.15-s
    accelerometer hole the gyro samples inside it are dropped alike (not interpolated across)."""
    streams = simulated_phone(platform, seed, hole_s=hole)
    imu = imported_imu(tmp_path, streams, platform)
    messages = push_messages(streams, seed)
    server, got = serve(platform, False if platform == "ios" else None)
    poster = Poster(server.address[1])
    try:
        statuses = [poster.post(m)[0] for m in messages]
    finally:
        poster.close()
        server.stop()
    assert statuses == [200] * len(messages)
    assert all(isinstance(s, ImuSample) for s in got)
    t = np.array([s.t_ns for s in got], dtype=np.int64)
    # the last gyro samples wait for acceleration that never comes: the importer drops them too
    np.testing.assert_array_equal(t, imu.t_ns)
    np.testing.assert_array_equal(np.array([s.gyro_rad_s for s in got]), imu.gyro_rad_s)
    np.testing.assert_allclose(np.array([s.accel_m_s2 for s in got]), imu.accel_m_s2, rtol=0, atol=1e-9)
    # the specific force is in the Android convention on both platforms (+g on the up axis)
    np.testing.assert_allclose(np.median(np.linalg.norm(imu.accel_m_s2, axis=1)), G, atol=0.3)
    assert np.median(imu.accel_m_s2[:, 2]) > 8.0
    st = server.stats()
    n_gyr = len(streams["gyroscope"][0])
    assert st["accepted"] == len(imu) and st["rejected_total"] == 0 and st["packets"] == len(messages)
    t_gyr, t_acc = streams["gyroscope"][0], streams["accelerometer"][0]
    in_hole = 0 if hole is None else int(np.sum((t_gyr > t_acc[np.diff(t_acc).argmax()])
                                                 & (t_gyr < t_acc[np.diff(t_acc).argmax() + 1])))
    assert st["per_sensor"]["gyroscope"] == n_gyr and st["dropped"].get("accel_hole", 0) == in_hole
    assert in_hole >= (28 if hole else 0)
    assert st["ignored"]["magnetometer"] == len(streams["magnetometer"][0])
    assert st["ignored"]["location"] == len(range(0, len(messages), 4)) and st["ignored"]["battery"] == 1
    if platform == "android":
        n_acc = len(streams["totalacceleration"][0])
        assert st["mode"] == "total" and st["sign"] == 1.0
        assert st["dropped"]["unused_stream"] == n_acc + len(streams["gravity"][0])  # accelerometer + gravity
        assert st["dropped"]["before_accel"] == np.sum(streams["gyroscope"][0] < streams["totalacceleration"][0][0])
    else:
        t_acc, t_grav = streams["accelerometer"][0], streams["gravity"][0]
        assert st["mode"] == "user+gravity" and st["sign"] == -1.0
        assert st["dropped"]["before_gravity"] == np.sum(t_acc < t_grav[0]) > 0
    # arrival stamps: one per request, not decreasing
    arrivals = np.array([s.arrival_ns for s in got])
    assert np.all(np.diff(arrivals) >= 0) and len(np.unique(arrivals)) > len(messages) // 2


# -- what must not reach the tracker ------------------------------------------------------------

def _msg(i: int, t0: int, n: int = 4, name_extra=None, gyro_value=0.1) -> dict:
    """Message i: n gyro and n totalacceleration samples at 10 ms from t0 (accel 1 ms later)."""
    payload = []
    for k in range(n):
        t = t0 + k * 10_000_000
        payload.append({"name": "gyroscope", "time": t, "values": {"x": gyro_value, "y": 0.0, "z": float(k)}})
        payload.append({"name": "totalacceleration", "time": t + 1_000_000, "values": {"x": 0.0, "y": 0.0, "z": G}})
    if name_extra:
        payload.append({"name": name_extra, "time": t0, "values": {"x": 1.0, "y": 2.0, "z": 3.0}})
    return {"messageId": i, "sessionId": "s", "deviceId": DEVICE, "payload": payload}


def _raw(port: int, request: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
        s.sendall(request)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    return data


def test_resends_reordering_unknown_sensors_and_bad_bodies_are_counted_not_emitted():
    server, got = serve("android")
    port = server.address[1]
    poster = Poster(port)
    try:
        first = _msg(0, T0)  # gyro T0 .. T0+30 ms; accel T0+1 .. T0+31 ms -> gyro T0+10, 20, 30 ms emitted
        assert poster.post(first)[0] == 200
        assert [s.t_ns - T0 for s in got] == [10_000_000, 20_000_000, 30_000_000]
        status, body = poster.post(first)  # the app resends: every sample a duplicate, nothing emitted
        assert status == 200 and json.loads(body) == {"accepted": 0, "new": 0, "duplicate": 8, "non_monotonic": 0}
        # an older message never seen (its samples before the accepted ones): out of order -> 409
        status, body = poster.post(_msg(5, T0 - 100_000_000))
        assert status == 409 and json.loads(body)["non_monotonic"] == 8
        # a resent gyro sample with OTHER values is no duplicate: non_monotonic (its accel one is)
        status, body = poster.post(_msg(6, T0, n=1, gyro_value=0.5))
        assert status == 200 and json.loads(body) == {"accepted": 0, "new": 0, "duplicate": 1, "non_monotonic": 1}
        # an unknown sensor and a test push with an empty payload: 200, counted as ignored
        assert poster.post(_msg(1, T0 + 40_000_000, name_extra="magnetometeruncalibrated"))[0] == 200
        assert poster.post({"messageId": 2, "sessionId": "s", "deviceId": DEVICE, "payload": []})[0] == 200
        bad = [
            (b"not json", 400),
            ('{"payload": [{"name": "gyroscope", "time": 1, "values": {"x": 0, "y": 0}}]}'.encode(), 400),  # no z
            (json.dumps({"messageId": 3, "payload": {"name": "gyroscope"}}).encode(), 400),  # payload not a list
            (b'{"payload": [{"name": "gyroscope", "time": 1.5, "values": {"x": 0, "y": 0, "z": 0}}]}', 400),
            (b'{"payload": [{"name": "gravity", "time": 99000000000000000000, "values": {"x": 0, "y": 0, "z": 0}}]}',
             400),  # time beyond int64
            (json.dumps(_msg(7, T0 + 200_000_000)).replace('"z": 9.80665', '"z": NaN', 1).encode(), 400),
            (json.dumps(_msg(8, T0 + 200_000_000)).replace('"x": 0.1', '"x": 1e999', 1).encode(), 400),  # inf
            (json.dumps(_msg(9, T0 + 200_000_000, gyro_value=250.0)).encode(), 400),  # 250 rad/s: implausible
            (b'\xff\xfe{"payload": []}', 400),  # not UTF-8
            (json.dumps({**_msg(10, T0 + 200_000_000), "deviceId": "another phone"}).encode(), 409),
        ]
        for body, want in bad:
            assert poster.post(body)[0] == want, body[:80]
        assert poster.post(b"{}", path="/elsewhere")[0] == 404
        # a body over the limit is refused from its Content-Length, unread; so is one without a length
        assert _raw(port, b"POST /data HTTP/1.1\r\nHost: x\r\nContent-Length: 999999999\r\n\r\n").startswith(
            b"HTTP/1.1 413")
        assert _raw(port, b"POST /data HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n").startswith(
            b"HTTP/1.1 411")
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5.0)
        conn.request("PUT", "/data", body=b"{}")
        assert conn.getresponse().status == 405
        conn.close()
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5.0)
        conn.request("GET", "/data")
        response = conn.getresponse()
        assert response.status == 200 and b"Sensor Logger" in response.read()  # the phone's browser check
        conn.close()
        # still serving: the next message's samples come through, in order, after the refused ones
        poster2 = Poster(port)
        assert poster2.post(_msg(11, T0 + 80_000_000))[0] == 200
        poster2.close()
    finally:
        poster.close()
        server.stop()
    t = [s.t_ns - T0 for s in got]
    assert t == [10_000_000 * k for k in range(1, 12)]  # 10..30 ms, 40..70 ms (msg 1), 80..110 ms (msg 11)
    assert all(isinstance(s, ImuSample) and np.all(np.isfinite(s.accel_m_s2)) for s in got)
    st = server.stats()
    assert st["rejected"] == {"oversized": 1, "encoding": 1, "json": 1, "schema": 5, "non_finite": 2,
                              "non_monotonic": 9, "protocol": 4, "duplicate": 9, "internal": 0}
    assert st["rejected_total"] == 32 and st["accepted"] == 11 and st["internal_error"] is None
    assert st["ignored"] == {"magnetometeruncalibrated": 1} and st["device_id"] == DEVICE
    assert st["http"] == {"200": 6, "400": 9, "404": 1, "405": 1, "409": 2, "411": 1, "413": 1}


# -- end to end: `refrec live --imu http://...` --------------------------------------------------

def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _walk_export(tmp_path: Path):
    """The simulated handheld walk of tests/test_live_pdr.py as an Android Sensor Logger session:
    gyroscope 200 Hz, totalacceleration 100 Hz (every other instant), and 2-Hz position fixes of
    a photodiode receiver (5 cm noise); the imported recording with those fixes as vlp0."""
    from datasets.records import Recording, VlpFixes
    from datasets.recording import write_recording

    from test_live_pdr import walk

    imu, gt, poses = walk("smooth")
    streams = {"gyroscope": (imu.t_ns, imu.gyro_rad_s), "totalacceleration": (imu.t_ns[::2], imu.accel_m_s2[::2])}
    rec_imu = imported_imu(tmp_path, streams, "android")
    rng = np.random.default_rng(4)
    t_fix = np.array([f.t_ns for f in poses[::5]], dtype=np.int64)
    p_fix = np.array([np.interp(t_fix, gt.t_ns, gt.p_m[:, k]) for k in range(3)]).T
    p_fix += rng.normal(0, 0.05, (len(t_fix), 3))
    fixes = VlpFixes(t_fix, p_fix, np.full((len(t_fix), 3), 0.05))
    folder = write_recording(tmp_path / "with_fixes", Recording(path=None, imu_model=read_recording(
        tmp_path / "rec").imu_model, imu=rec_imu, vlp=fixes))
    return streams, fixes, folder, gt


def _t_end(message: dict) -> int:
    return max(e["time"] for e in message["payload"] if e["name"] == "gyroscope")


def _play(port: int, fix_port: int, messages: list[dict], fixes, speed: float) -> None:
    """POST the messages at ``speed`` x real time, each fix on UDP before the message holding the
    gyro samples of its instant (batched, the IMU arrives a batch period late; a photodiode
    receiver's fix sooner), 30 ms ahead so that it is queued before that message's samples."""
    from tools.live.imu_stream import UdpSender, format_fix_line

    poster = Poster(port)
    sender = UdpSender(f"udp://127.0.0.1:{fix_port}")
    k = 0
    start = time.monotonic()
    t_first = _t_end(messages[0])
    try:
        for m in messages:
            sent = False
            while k < len(fixes) and int(fixes.t_ns[k]) <= _t_end(m):
                sender.send(format_fix_line(int(fixes.t_ns[k]), fixes.p_m[k], fixes.sigma_m[k]))
                k, sent = k + 1, True
            due = start + (_t_end(m) - t_first) / 1e9 / speed
            time.sleep(max(due - time.monotonic(), 0.03 if sent else 0.0))
            assert poster.post(m)[0] == 200
    finally:
        poster.close()
        sender.close()


def _tracked_in_process(argv: list[str], messages: list[dict], fixes) -> tuple[np.ndarray, np.ndarray]:
    """The reference: the tracker `refrec live ARGV` makes (its configuration), fed here in
    ``_play``'s order with the samples a ``PushGate`` makes of each message and the fixes as the
    runner hands them over."""
    import argparse

    from fusion.run import position_fix
    from tools import cmd_live
    from tools.live.sensor_logger_push import PushGate
    from tools.live.session import DEFAULT_IMU_MODEL, make_tracker

    parser = argparse.ArgumentParser()
    cmd_live.add_arguments(parser)
    tracker = make_tracker(None, None, DEFAULT_IMU_MODEL, cmd_live._session_config(parser.parse_args(argv[1:])))
    per_message: list = []
    gate = PushGate(per_message.append, "android")
    t, p, k = [], [], 0
    for m in messages:
        while k < len(fixes) and int(fixes.t_ns[k]) <= _t_end(m):
            tracker.on_fix(position_fix(int(fixes.t_ns[k]), fixes.p_m[k], fixes.sigma_m[k],
                                        default_sigma_m=tracker.default_fix_sigma_m))
            k += 1
        per_message.clear()
        assert gate.feed_body(json.dumps(m).encode())[0] == 200
        for s in per_message:
            est = tracker.on_imu(s.t_ns, s.gyro_rad_s, s.accel_m_s2)
            if est is not None and est.name == "fused":
                t.append(est.t_ns)
                p.append(est.p_m)
    tracker.close()
    return np.array(t, dtype=np.int64), np.array(p)


def test_refrec_live_tracks_a_pushing_phone_as_the_replay_tracks_its_export(tmp_path, capfd):
    """`refrec live --imu http://127.0.0.1:P/data --phone-platform android --fixes udp://...
    --tum OUT` with a thread playing the walk's pushes at 4x real time and a receiver's fixes on
    UDP: every imported sample and fix reaches the handheld tracker; its TUM is exactly the
    same tracker fed here in the same order, and as accurate as `refrec replay`'s fused track
    of the importer's recording with the same fixes as vlp0, within the margin of
    tests/test_live_external_fixes.py's loopback test (15 %: live publishes the newest state,
    walked forward, where the replay interpolates between final step states; measured 1.5 %
    with the work tree's session-14 defaults)."""
    from datasets.recording import read_tum
    from tools.cli import main

    from test_live_pdr import rmse_xy

    streams, fixes, folder, gt = _walk_export(tmp_path)
    rec = read_recording(folder)
    messages = push_messages(streams, 5)
    port, fix_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    tum, report = tmp_path / "live.tum", tmp_path / "live.json"
    argv = ["live", "--imu", f"http://127.0.0.1:{port}/data", "--phone-platform", "android",
            "--fixes", f"udp://127.0.0.1:{fix_port}", "--duration", "6", "--tum", str(tum), "--report", str(report)]
    result = {}
    cli = threading.Thread(target=lambda: result.update(code=main(argv)))
    cli.start()
    time.sleep(0.8)  # the server binds
    _play(port, fix_port, messages, fixes, speed=4.0)
    cli.join(30.0)
    out = capfd.readouterr().out
    assert result["code"] == 0
    assert f"listening on http://127.0.0.1:{port}/data (fixes: udp://127.0.0.1:{fix_port})" in out
    rep = json.loads(report.read_text())
    stream = rep["extra"]["imu_stream"]
    assert rep["imu"]["processed"] == stream["accepted"] == len(rec.imu) and stream["rejected_total"] == 0
    assert rep["imu"]["fixes_processed"] == stream["fixes"] == len(fixes) == rep["tracker"]["fixes"]
    assert rep["tracker"]["filter_inits"] == 1 and rep["imu"]["queue_dropped"] == 0
    live = read_tum(tum)
    t_ref, p_ref = _tracked_in_process(argv, messages, fixes)
    np.testing.assert_array_equal(live.t_ns, t_ref)
    np.testing.assert_array_equal(live.p_m, p_ref)  # (TUM floats are written with repr: exact)
    assert main(["replay", str(folder), "--tum-dir", str(tmp_path / "replay")]) == 0
    replay = read_tum(tmp_path / "replay" / "fused.tum")
    live_rmse, replay_rmse = rmse_xy(live.t_ns, live.p_m, gt), rmse_xy(replay.t_ns, replay.p_m, gt)
    assert 0.1 < replay_rmse < 0.4 and live_rmse < 1.15 * replay_rmse, (live_rmse, replay_rmse)


def live_imu_only(tmp_path, extra: list[str] = ()) -> tuple[int, dict, Path]:
    """`refrec live --imu http://127.0.0.1:P/data --phone-platform android [EXTRA]` for 2.5 s with
    1.5 s of a simulated phone's pushes and no fix: (exit code, its --report JSON, its --tum path)."""
    from tools.cli import main

    messages = push_messages(simulated_phone("android", 3, duration_s=1.5), 3)
    port = _free_port(socket.SOCK_STREAM)
    tum, report = tmp_path / "live.tum", tmp_path / "live.json"
    argv = ["live", "--imu", f"http://127.0.0.1:{port}/data", "--phone-platform", "android", "--duration", "2.5",
            *extra, "--tum", str(tum), "--report", str(report)]
    result = {}
    cli = threading.Thread(target=lambda: result.update(code=main(argv)))
    cli.start()
    time.sleep(0.8)
    poster = Poster(port)
    try:
        assert [poster.post(m)[0] for m in messages] == [200] * len(messages)
    finally:
        poster.close()
    cli.join(20.0)
    return result["code"], json.loads(report.read_text()), tum


def test_with_no_fix_the_handheld_tracker_publishes_nothing(tmp_path, capfd):
    """IMU only (push, no fixes): the samples reach the tracker, but the handheld filter starts at
    its first fix, so no pose is published and --tum writes nothing (and says so)."""
    code, rep, tum = live_imu_only(tmp_path)
    out = capfd.readouterr().out
    assert code == 0 and rep["extra"]["imu_stream"]["accepted"] == rep["imu"]["processed"] > 250
    assert rep["extra"]["estimates"] == 0 and rep["tracker"]["filter_inits"] == 0
    assert "poses out: 0" in out and "no fused pose to write" in out and not tum.exists()


@pytest.mark.parametrize("extra,message", [
    ([], "pass --phone-platform android|ios"),
    (["--phone-platform", "ios"], "pass --standardised-frames yes|no"),
    (["--phone-platform", "android", "--fixes", "ws://127.0.0.1:9"], "expected udp://HOST:PORT"),
])
def test_refrec_live_push_needs_its_flags_in_one_line(capfd, extra, message):
    from test_bad_input import _cli_error

    line = _cli_error(capfd, ["live", "--imu", "http://127.0.0.1:0/data", "--duration", "1", *extra])
    assert message in line


@pytest.mark.parametrize("argv,message", [
    (["--imu", "udp://127.0.0.1:0", "--phone-platform", "android"], "--phone-platform: only with --imu http://"),
    (["--imu", "ws://127.0.0.1:0", "--standardised-frames", "no", "--fixes", "udp://127.0.0.1:0"],
     "--standardised-frames, --fixes: only with --imu http://"),
    (["--sim", "paper-walk", "--phone-platform", "ios"], "--phone-platform: only with --imu http://"),
    (["--imu", "http://127.0.0.1:0/data?x=1", "--phone-platform", "android"], "expected http://HOST:PORT[/PATH]"),
])
def test_the_push_flags_without_a_push_url_are_refused_in_one_line(capfd, argv, message):
    from test_bad_input import _cli_error

    line = _cli_error(capfd, ["live", *argv, "--duration", "1"])
    assert message in line
