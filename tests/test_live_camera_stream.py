"""Camera path of `refrec live`: the in-band timestamp strip survives JPEG exactly, MJPEG over
HTTP on 127.0.0.1 is read back by OpenCV's FFMPEG backend frame for frame, a dropped server is
reconnected, and JPEG quality 95 keeps the VLP amplitudes (the DFT of the POI means)."""
from __future__ import annotations

import socket
import time

import cv2
import numpy as np
import pytest

from tools.live.camera_stream import (
    STRIP_BLOCK_PX,
    CameraConfig,
    CameraStream,
    MjpegServer,
    decode_strip,
    encode_jpeg,
    encode_strip,
    strip_rows,
    to_uint8,
)


def _wait(predicate, timeout_s: float = 8.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


@pytest.mark.parametrize("width,quality", [(640, 95), (640, 30), (320, 60), (1920, 80)])
def test_strip_survives_jpeg_exactly(width, quality):
    rng = np.random.default_rng(width + quality)
    for _ in range(20):
        t_ns = int(rng.integers(0, 2**63 - 1))
        image = rng.integers(0, 256, (96, width), dtype=np.uint8)  # worst case: noise under the strip
        jpg = cv2.imdecode(np.frombuffer(encode_jpeg(image, quality, t_ns), np.uint8), cv2.IMREAD_GRAYSCALE)
        assert jpg.shape == (96 + strip_rows(width), width)
        assert decode_strip(jpg) == t_ns


def test_strip_layout_and_crc():
    assert strip_rows(640) == 8 and strip_rows(320) == 16 and strip_rows(64) == 80
    strip = encode_strip(123456789, 640)
    assert set(np.unique(strip)) <= {0, 255}
    frame = np.vstack([strip, np.zeros((8, 640), np.uint8)])
    assert decode_strip(frame) == 123456789
    frame[:STRIP_BLOCK_PX, 5 * STRIP_BLOCK_PX:6 * STRIP_BLOCK_PX] ^= 255  # flip one bit
    assert decode_strip(frame) is None  # CRC-16 catches it
    assert decode_strip(np.zeros((40, 640), np.uint8)) is None  # no strip at all


def test_to_uint8_keeps_top_bits():
    assert np.array_equal(to_uint8(np.array([[0, 255, 256, 65535]], np.uint16)), [[0, 0, 1, 255]])


def test_mjpeg_loopback_frames_exact_stamps_and_reconnect(tmp_path):
    rng = np.random.default_rng(5)
    base = rng.integers(40, 200, (180, 320)).astype(np.uint8)
    base = cv2.GaussianBlur(base, (0, 0), 3)  # smooth, like a floor image
    shifts = rng.integers(-20, 20, 40)  # a different image per frame
    got = []
    server = MjpegServer(port=0, deadline_s=30.0).start()
    host, port = server.address
    assert host == "127.0.0.1"
    cam = CameraStream(server.url, got.append, config=CameraConfig(timestamps="auto", read_timeout_s=0.5,
                                                                    reconnect_s=0.2), deadline_s=30.0).start()
    _wait(lambda: server.clients >= 1)  # connected (a loaded machine takes longer than 0.3 s)
    stamps = [1_000_000_000 + k * 20_000_000 + int(rng.integers(0, 200_000)) for k in range(40)]
    jpegs = [encode_jpeg(np.clip(base.astype(int) + d, 0, 255).astype(np.uint8), 95, t) for d, t in zip(shifts, stamps)]
    for j in jpegs[:20]:
        server.publish(j)
        time.sleep(0.02)
    _wait(lambda: len(got) >= 20)
    server.stop()  # the camera drops ...
    server2 = MjpegServer(port=port, deadline_s=30.0).start()  # ... and comes back on the same port
    _wait(lambda: cam.reconnects >= 1)
    time.sleep(0.5)
    for j in jpegs[20:]:
        server2.publish(j)
        time.sleep(0.02)
    _wait(lambda: len(got) >= 40)
    cam.stop()
    server2.stop()
    assert cam.mode == "strip" and cam.strip_failures == 0 and cam.reconnects >= 1
    assert [f.t_ns for f in got] == stamps  # every frame, exact recording-clock stamps, in order
    assert [f.seq for f in got] == list(range(40))
    assert all(f.image.shape == (180, 320) and f.image.dtype == np.uint8 for f in got)
    err = np.abs(got[0].image.astype(float) - np.clip(base.astype(int) + shifts[0], 0, 255))
    assert err.mean() < 1.0 and err.max() <= 8  # q95 on a smooth image
    # The live frames are the same JPEGs decoded from a file by the same backend, bit for bit:
    # an offline replay of exactly the live frames is possible (out/live/diag_jpeg_replay.py).
    (tmp_path / "live.mjpeg").write_bytes(b"".join(jpegs))
    cap = cv2.VideoCapture(str(tmp_path / "live.mjpeg"), cv2.CAP_FFMPEG)
    from_file = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        from_file.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)[strip_rows(320):] if image.ndim == 3 else image)
    cap.release()
    assert len(from_file) == 40 and all(np.array_equal(f.image, g) for f, g in zip(got, from_file))


def test_mjpeg_server_is_localhost_only_and_404s_other_paths():
    server = MjpegServer(port=0, deadline_s=10.0).start()
    try:
        with socket.create_connection(server.address, timeout=2.0) as s:
            s.sendall(b"GET /other HTTP/1.0\r\n\r\n")
            assert s.recv(64).startswith(b"HTTP/1.0 404")
    finally:
        server.stop()
    assert server.address[0] == "127.0.0.1"


def _amplitudes_through_jpeg(st, quality):
    from vlp.config import VlpConfig
    from vlp.estimator import VlpEstimator

    exact, lossy = VlpEstimator(st.room, st.camera, VlpConfig()), VlpEstimator(st.room, st.camera, VlpConfig())
    for t, f in zip(st.frame_t_ns, st.frames):
        exact.push(int(t), f)
        j = cv2.imdecode(np.frombuffer(encode_jpeg(f, quality, int(t)), np.uint8), cv2.IMREAD_GRAYSCALE)
        lossy.push(int(t), j[strip_rows(f.shape[1]):])
    a, sigma, _ = exact.spectrum()
    b, _, _ = lossy.spectrum()
    return np.abs(b / a - 1.0), np.abs(b - a) / sigma


def test_jpeg_quality_keeps_vlp_amplitudes():
    from tools.live.sim_source import static_streams

    st = static_streams(duration_s=1.0, seed=9)  # one 50-frame window, dim and smooth: JPEG's worst case
    rel95, z95 = _amplitudes_through_jpeg(st, 95)
    rel100, z100 = _amplitudes_through_jpeg(st, 100)
    assert np.median(rel95) < 0.002 and rel95.max() < 0.01  # measured 0.05 % / 0.25 %
    # The --sim default, 100: the JPEG error stays below the amplitude noise at every POI and LED.
    assert np.median(rel100) < 0.001 and z100.max() < 1.0  # measured 0.03 % / 0.57 sigma
    assert np.median(z100) < np.median(z95)


def test_video_file_plays_at_its_pace_with_source_stamps(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48), isColor=False)
    for i in range(15):
        writer.write(np.full((48, 64), 10 * i, np.uint8))
    writer.release()
    got = []
    t0 = time.monotonic()
    cam = CameraStream(path, got.append, deadline_s=20.0).start()
    assert cam.finished.wait(10.0)
    elapsed = time.monotonic() - t0
    assert cam.mode == "source" and len(got) == 15
    assert np.all(np.diff([f.t_ns for f in got]) == 40_000_000)  # CAP_PROP_POS_MSEC, 25 frames/s
    assert 14 * 0.040 - 0.01 <= elapsed < 14 * 0.040 + 1.0  # released at its real pace, not at once
    assert [int(round(f.image.mean() / 10)) for f in got] == list(range(15))


def test_rtsp_source_frames_and_exact_stamps():
    """``refrec live --camera rtsp://...``: the camera stream reads an RTSP server (here a
    loopback RTP/JPEG one, tests/rtsp_server.py; FFmpeg first asks for UDP, is refused with 461
    and falls back to TCP interleaving) with every frame, in order, its strip timestamps exact
    and the picture within JPEG error of the source."""
    from rtsp_server import RtspJpegServer, colour_jpeg

    rng = np.random.default_rng(11)
    base = cv2.GaussianBlur(rng.integers(40, 200, (176, 320)).astype(np.uint8), (0, 0), 3)
    stamps = [2_000_000_000 + k * 20_000_000 + int(rng.integers(0, 200_000)) for k in range(25)]
    images = [np.vstack([encode_strip(t, 320), np.clip(base.astype(int) + k, 0, 255).astype(np.uint8)])
              for k, t in enumerate(stamps)]
    server = RtspJpegServer().start()
    got = []
    cam = CameraStream(server.url, got.append, config=CameraConfig(timestamps="auto", read_timeout_s=2.0),
                       deadline_s=30.0).start()
    assert server.playing.wait(10.0)
    for image in images:
        server.publish(colour_jpeg(image, 95))
        time.sleep(0.02)
    _wait(lambda: len(got) >= len(stamps))
    cam.stop()
    server.stop()
    assert cam.mode == "strip" and cam.strip_failures == 0
    assert [f.t_ns for f in got] == stamps
    rows = strip_rows(320)
    err = [np.abs(f.image.astype(float) - im[rows:]).mean() for f, im in zip(got, images)]
    assert max(err) < 0.5  # q95 colour JPEG of a smooth grey picture: measured 0.190-0.191 grey levels
