"""Camera frames over the network or from a device/file, through ``cv2.VideoCapture``.

Sources (``open_camera``): a device index (``"0"``), an MJPEG-over-HTTP or RTSP URL
(``http://127.0.0.1:8080/stream.mjpg``, ``rtsp://...``) or a video file (played at its real
pace: a frame is released when its ``CAP_PROP_POS_MSEC`` comes due).  Frames reach the
pipeline as 2-D uint8 (colour sources are converted to grey).

Frame timestamps (``CameraConfig.timestamps``):
- ``"strip"``: the exact exposure-start ``t_ns`` on the recording clock, carried in-band in a
  timestamp strip of ``STRIP_ROWS`` rows above the image (64 bits + CRC-16, one 8 x 8 black or
  white block per bit, aligned on the JPEG block grid so quantisation cannot flip a bit).  The
  receiver decodes and crops it.  This is the ``--sim`` path: the live run then describes the
  same instants as the offline replay, and a frame dropped anywhere cannot shift the
  timestamps of the next ones (a separate timestamp channel would have to be matched by
  sequence number and breaks on the first drop).
- ``"source"``: the source's own clock, ``t0 + CAP_PROP_POS_MSEC`` (video files; V4L2 devices
  report driver timestamps there).
- ``"arrival"``: ``time.monotonic_ns()`` when ``read()`` returned (HTTP/RTSP cameras without
  their own clock).  The runner maps arrival times to the IMU clock (``runner.ClockMap``).
- ``"auto"``: ``strip`` when the first frame carries a valid strip, else ``source`` for files
  and ``arrival`` for live sources.

``MjpegServer`` is the other end used by ``--sim``: multipart/x-mixed-replace JPEGs on
127.0.0.1, a bounded queue per client (a client too slow loses the oldest frames, counted).
"""
from __future__ import annotations

import binascii
import http.server
import socketserver
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from datasets.errors import ConfigError

STRIP_BLOCK_PX = 8
STRIP_BITS = 80  # 64-bit t_ns + 16-bit CRC
TIMESTAMP_MODES = ("auto", "strip", "source", "arrival")
BOUNDARY = b"refrecframe"


# ---- in-band timestamp strip ----------------------------------------------------------------

def strip_rows(width: int) -> int:
    """Rows of the strip for an image ``width`` pixels wide (a multiple of 8)."""
    per_row = width // STRIP_BLOCK_PX
    if per_row < 1:
        raise ConfigError(f"images narrower than {STRIP_BLOCK_PX} px cannot carry a timestamp strip")
    return STRIP_BLOCK_PX * -(-STRIP_BITS // per_row)


def _bits(t_ns: int) -> np.ndarray:
    payload = int(t_ns).to_bytes(8, "big")
    crc = binascii.crc_hqx(payload, 0xFFFF)
    data = payload + crc.to_bytes(2, "big")
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8))


def encode_strip(t_ns: int, width: int) -> np.ndarray:
    """(strip_rows(width), width) uint8 of 0/255 blocks encoding ``t_ns``."""
    per_row = width // STRIP_BLOCK_PX
    rows = strip_rows(width)
    strip = np.zeros((rows, width), dtype=np.uint8)
    for i, bit in enumerate(_bits(t_ns)):
        r, c = divmod(i, per_row)
        if bit:
            strip[r * STRIP_BLOCK_PX:(r + 1) * STRIP_BLOCK_PX, c * STRIP_BLOCK_PX:(c + 1) * STRIP_BLOCK_PX] = 255
    return strip


def decode_strip(image: np.ndarray) -> int | None:
    """The ``t_ns`` carried by the strip at the top of ``image``, or None (absent or corrupt)."""
    width = image.shape[1]
    per_row = width // STRIP_BLOCK_PX
    rows = strip_rows(width)
    if image.shape[0] <= rows:
        return None
    b = STRIP_BLOCK_PX
    # Mean of each block's central 4 x 4 pixels: far from the edges JPEG ringing is smallest.
    blocks = image[:rows, :per_row * b].reshape(rows // b, b, per_row, b)[:, 2:6, :, 2:6]
    bits = (blocks.mean(axis=(1, 3)).ravel()[:STRIP_BITS] > 127.5).astype(np.uint8)
    data = np.packbits(bits).tobytes()
    if binascii.crc_hqx(data[:8], 0xFFFF) != int.from_bytes(data[8:], "big"):
        return None
    return int.from_bytes(data[:8], "big")


def to_uint8(image: np.ndarray) -> np.ndarray:
    """uint16 frames keep their top 8 bits (JPEG is 8-bit); uint8 unchanged."""
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    raise ConfigError(f"frames must be uint8 or uint16, got {image.dtype}")


def encode_jpeg(image: np.ndarray, quality: int, t_ns: int | None = None) -> bytes:
    """Grey JPEG of a 2-D frame, with the timestamp strip on top when ``t_ns`` is given."""
    gray = to_uint8(image)
    if t_ns is not None:
        gray = np.vstack([encode_strip(t_ns, gray.shape[1]), gray])
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ConfigError("JPEG encoding failed")
    return buf.tobytes()


# ---- MJPEG over HTTP server (the --sim camera) ----------------------------------------------

class MjpegServer:
    """Serves published JPEGs as ``multipart/x-mixed-replace`` at ``/stream.mjpg``.

    Every client has its own bounded queue of ``client_queue`` frames: a client that keeps up
    gets every frame; one that falls further behind loses the oldest ones, counted in
    ``skipped``.  Client threads stop at ``stop()`` or at the deadline.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, deadline_s: float = 3600.0,
                 client_queue: int = 32):
        self._cond = threading.Condition()
        self._queues: list[deque] = []
        self._closed = False
        self._deadline = time.monotonic() + deadline_s
        self._client_queue = client_queue
        self.skipped = 0
        self.sent = 0
        self.published = 0
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server API)
                if self.path.split("?")[0] != "/stream.mjpg":
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY.decode()}")
                self.send_header("Cache-Control", "no-cache")
                self.end_headers()
                server._stream_to(self.wfile)

            def log_message(self, *args):  # quiet
                return None

        class Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
            daemon_threads = True
            allow_reuse_address = True

        self._httpd = Server((host, port), Handler)
        self.address = self._httpd.server_address
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="MjpegServer", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.address[0]}:{self.address[1]}/stream.mjpg"

    @property
    def clients(self) -> int:
        with self._cond:
            return len(self._queues)

    def start(self) -> "MjpegServer":
        self._thread.start()
        return self

    def publish(self, jpeg: bytes) -> None:
        with self._cond:
            self.published += 1
            for q in self._queues:
                if len(q) == q.maxlen:
                    self.skipped += 1
                q.append(jpeg)
            self._cond.notify_all()

    def _stream_to(self, wfile) -> None:
        q: deque = deque(maxlen=self._client_queue)
        with self._cond:
            self._queues.append(q)
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: q or self._closed, timeout=0.1)
                    if self._closed or time.monotonic() > self._deadline:
                        return
                    if not q:
                        continue
                    frame = q.popleft()
                try:
                    wfile.write(b"--" + BOUNDARY + b"\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                + str(len(frame)).encode() + b"\r\n\r\n" + frame + b"\r\n")
                    wfile.flush()
                    self.sent += 1
                except OSError:
                    return
        finally:
            with self._cond:
                self._queues.remove(q)

    def stop(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._httpd.shutdown()
        self._httpd.server_close()


# ---- the receiving side ------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraConfig:
    timestamps: str = "auto"  # TIMESTAMP_MODES
    reconnect_s: float = 0.5  # least time between the starts of two open attempts of a dropped live source
    read_timeout_s: float = 1.0  # FFMPEG open/read timeout for network sources (also bounds stop())

    def __post_init__(self) -> None:
        if self.timestamps not in TIMESTAMP_MODES:
            raise ConfigError(f"camera timestamps must be one of {TIMESTAMP_MODES}, got {self.timestamps!r}")
        if not (self.reconnect_s > 0 and self.read_timeout_s > 0):
            raise ConfigError("CameraConfig reconnect_s and read_timeout_s must be > 0")


@dataclass(frozen=True)
class Frame:
    """One frame handed to the runner; ``t_ns`` is on the clock named by ``clock``."""

    seq: int
    t_ns: int
    image: np.ndarray  # 2-D uint8, strip removed
    arrival_ns: int  # time.monotonic_ns() when read() returned
    clock: str  # "recording" (strip), "source" or "arrival"


def source_kind(source: str) -> str:
    """``device``, ``network`` or ``file``."""
    if source.isdigit():
        return "device"
    if "://" in source:
        return "network"
    return "file"


def _open(source: str, config: CameraConfig) -> cv2.VideoCapture:
    kind = source_kind(source)
    if kind == "device":
        return cv2.VideoCapture(int(source))
    if kind == "file" and not Path(source).is_file():
        raise ConfigError(f"camera source {source!r} is neither a device index, a URL nor a file")
    ms = int(config.read_timeout_s * 1000)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
    return cv2.VideoCapture(source, cv2.CAP_FFMPEG, params)


class CameraStream:
    """Reads a source in a thread and hands ``Frame``s to ``sink`` (the runner's queue).

    A live source that stops delivering is re-opened (attempts at least ``reconnect_s`` apart) until the
    deadline; a file ends the stream at its end (``finished`` is set).
    """

    def __init__(self, source: str, sink: Callable[[Frame], None], *, config: CameraConfig | None = None,
                 deadline_s: float = 3600.0):
        self.source = str(source)
        self.kind = source_kind(self.source)
        self.config = config or CameraConfig()
        self._sink = sink
        self._deadline = time.monotonic() + deadline_s
        self._stop = threading.Event()
        self.finished = threading.Event()
        self.frames = 0
        self.reconnects = 0
        self.strip_failures = 0  # strip mode: frames whose strip did not decode (dropped)
        self.mode: str | None = None if self.config.timestamps == "auto" else self.config.timestamps
        self._t0_ns: int | None = None
        self._thread = threading.Thread(target=self._run, name="CameraStream", daemon=True)

    def start(self) -> "CameraStream":
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 3.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _alive(self) -> bool:
        return not self._stop.is_set() and time.monotonic() < self._deadline

    def _run(self) -> None:
        try:
            while self._alive():
                attempt = time.monotonic()
                cap = _open(self.source, self.config)
                if cap.isOpened():
                    self._read_all(cap)
                elif self.frames == 0 and self.reconnects == 0 and self.kind != "file":
                    import sys  # one line, not one per attempt (OpenCV's own warnings name no source)

                    print(f"camera {self.source}: cannot open it (no stream there?); retrying every "
                          f"{self.config.reconnect_s:g} s until the run ends", file=sys.stderr, flush=True)
                cap.release()
                if self.kind == "file":
                    return
                if self._alive():
                    self.reconnects += 1
                    # Re-open at once after a session or an open that waited out its timeout (a
                    # silent source: the next attempt then listens while the stream may resume);
                    # an attempt refused at once waits the rest of ``reconnect_s``.  Frames sent
                    # between two attempts are lost (a 2.5 s silence lost 0.4 s of frames with
                    # a fixed 0.5 s wait, none like this: out/live/diag_reconnect.py).
                    self._stop.wait(max(0.0, self.config.reconnect_s - (time.monotonic() - attempt)))
        finally:
            self.finished.set()

    def _read_all(self, cap: cv2.VideoCapture) -> None:
        wall0 = media0 = None
        while self._alive():
            ok, image = cap.read()
            if not ok or image is None:
                return
            if self.kind == "file":
                # Real pace: release the frame when its media time comes due on the wall clock.
                pos_s = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                if wall0 is None:
                    wall0, media0 = time.monotonic(), pos_s
                delay = wall0 + (pos_s - media0) - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
            arrival_ns = time.monotonic_ns()
            gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            frame = self._stamp(cap, gray, arrival_ns)
            if frame is not None:
                self.frames += 1
                self._sink(frame)

    def _stamp(self, cap: cv2.VideoCapture, gray: np.ndarray, arrival_ns: int) -> Frame | None:
        if self.mode is None:
            stamped = decode_strip(gray)
            self.mode = "strip" if stamped is not None else ("source" if self.kind == "file" else "arrival")
        if self.mode == "strip":
            t_ns = decode_strip(gray)
            if t_ns is None:
                self.strip_failures += 1
                return None
            image = gray[strip_rows(gray.shape[1]):]
            return Frame(self.frames, t_ns, np.ascontiguousarray(image), arrival_ns, "recording")
        if self.mode == "source":
            if self._t0_ns is None:
                self._t0_ns = time.monotonic_ns()
            t_ns = self._t0_ns + int(round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
            return Frame(self.frames, t_ns, gray, arrival_ns, "source")
        return Frame(self.frames, arrival_ns, gray, arrival_ns, "arrival")
