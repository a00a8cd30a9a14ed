"""IMU samples over the network: UDP datagrams or WebSocket text messages of JSON lines.

The message (one sample per line; a datagram or WebSocket message may carry several lines)::

    {"t_ns": 1700000000000000000, "gyro": [gx, gy, gz], "accel": [ax, ay, az]}

- ``t_ns``: integer nanoseconds on the phone's clock (the recording clock of CONVENTIONS.md),
  strictly increasing from one accepted sample to the next;
- ``gyro``: body-frame angular rate in rad/s, ``accel``: body-frame specific force in m/s^2
  (Android axes, CONVENTIONS.md "Phone body frame": at rest the upward axis reads +9.81);
- no other keys.  UTF-8, at most ``ImuStreamConfig.max_line_bytes`` per line and
  ``max_packet_bytes`` per datagram or message.

The same endpoint takes position fixes of an external VLP receiver (a photodiode system, as
``vlp0`` of RECORDING.md), one per line::

    {"t_ns": 1700000000000000000, "fix_m": [x, y, z], "sigma_m": [sx, sy, sz]}

- ``t_ns``: the instant the fix describes, on the IMU's clock; strictly increasing from one
  accepted fix to the next (fixes have their own order: a fix describes an instant before the
  IMU samples sent around it);
- ``fix_m``: the receiver's position in the room frame, metres; ``sigma_m`` (optional, metres,
  > 0): its standard deviation per axis (RECORDING.md vlp0 ``sigma_*``); without it the
  tracker takes its default (``TrackerConfig.fix_sigma_m``);
- a fix is sent when it is known: the tracker hands it to the filter at the first IMU sample
  that arrives after it, and applies it at its own instant (``fusion.run.run_fused``'s rule).

Every packet or line that breaks a rule is dropped and COUNTED under one reason
(``REJECT_REASONS``); nothing malformed reaches the tracker.  Receivers bind 127.0.0.1 unless
told otherwise, poll with a short timeout and stop by themselves at their deadline.

WebSocket: a minimal RFC 6455 server on the standard library (no ``websockets`` package is
installed): HTTP/1.1 upgrade with ``Sec-WebSocket-Accept``, masked client frames, text and
continuation frames, ping -> pong, close.  Binary frames are rejected (``protocol``).
"""
from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import math
import os
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable
from urllib.parse import urlparse

import numpy as np

from datasets.errors import ConfigError

REJECT_REASONS = (
    "oversized",  # packet or line longer than the limits
    "encoding",  # not UTF-8
    "json",  # not a JSON document
    "schema",  # not {"t_ns": int, "gyro": [3 numbers], "accel": [3 numbers]} exactly
    "non_finite",  # NaN, Infinity or a number that overflows float64
    "non_monotonic",  # t_ns not after the previous accepted sample
    "protocol",  # WebSocket framing violation (unmasked, binary, bad opcode, bad handshake)
)
KEYS = frozenset(("t_ns", "gyro", "accel"))
FIX_KEYS = (frozenset(("t_ns", "fix_m")), frozenset(("t_ns", "fix_m", "sigma_m")))
MAX_ABS_FIX_M = 1.0e4  # a room-frame position further out is no indoor fix -> "schema"
WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455 section 1.3
LOCALHOST = "127.0.0.1"


@dataclass(frozen=True)
class ImuStreamConfig:
    """Limits of the IMU receivers."""

    max_packet_bytes: int = 4096  # one UDP datagram or one (reassembled) WebSocket message
    max_line_bytes: int = 512  # one JSON line
    max_abs_gyro_rad_s: float = 100.0  # larger rates are physically implausible -> "schema"
    max_abs_accel_m_s2: float = 1000.0
    poll_s: float = 0.05  # socket timeout of the receive loops
    max_clients: int = 4  # WebSocket connections at a time

    def __post_init__(self) -> None:
        if not 16 <= self.max_line_bytes <= self.max_packet_bytes <= 65507:
            raise ConfigError("ImuStreamConfig needs 16 <= max_line_bytes <= max_packet_bytes <= 65507, "
                              f"got {self.max_line_bytes}, {self.max_packet_bytes}")
        if not (self.poll_s > 0 and self.max_abs_gyro_rad_s > 0 and self.max_abs_accel_m_s2 > 0):
            raise ConfigError("ImuStreamConfig poll_s and the plausibility limits must be > 0")
        if self.max_clients < 1:
            raise ConfigError(f"ImuStreamConfig.max_clients must be >= 1, got {self.max_clients}")


@dataclass(frozen=True)
class ImuSample:
    """One accepted sample; ``arrival_ns`` is ``time.monotonic_ns()`` at reception."""

    t_ns: int
    gyro_rad_s: np.ndarray  # (3,)
    accel_m_s2: np.ndarray  # (3,)
    arrival_ns: int


@dataclass(frozen=True)
class FixSample:
    """One accepted external fix; ``sigma_m`` is NaN per axis where the sender gave none."""

    t_ns: int
    p_m: np.ndarray  # (3,)
    sigma_m: np.ndarray  # (3,)
    arrival_ns: int


class Rejected(ValueError):
    """A line or packet broke a rule; ``reason`` is one of ``REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _reject_constant(name: str):
    raise Rejected("non_finite", name)


def _vector3(obj: dict, key: str, limit: float) -> np.ndarray:
    value = obj[key]
    if not isinstance(value, list) or len(value) != 3:
        raise Rejected("schema", f"{key} must be a list of 3 numbers")
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise Rejected("schema", f"{key} must hold numbers")
    try:
        out = np.array([float(x) for x in value])
    except OverflowError:  # (a JSON integer beyond float64, e.g. 1 followed by 400 zeros)
        raise Rejected("non_finite", f"{key} holds an integer beyond float64") from None
    if not np.all(np.isfinite(out)):
        raise Rejected("non_finite", key)
    if np.any(np.abs(out) > limit):
        raise Rejected("schema", f"|{key}| above the plausibility limit {limit:g}")
    return out


def parse_line(line: bytes, config: ImuStreamConfig, arrival_ns: int = 0) -> ImuSample | FixSample:
    """One JSON line -> ``ImuSample``, ``FixSample`` or ``Rejected`` (time order is checked by
    ``ImuGate``)."""
    if len(line) > config.max_line_bytes:
        raise Rejected("oversized", f"line of {len(line)} bytes > {config.max_line_bytes}")
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise Rejected("encoding") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except Rejected:
        raise
    except (ValueError, RecursionError):
        raise Rejected("json") from None
    is_fix = isinstance(obj, dict) and set(obj) in FIX_KEYS
    if not isinstance(obj, dict) or (set(obj) != KEYS and not is_fix):
        raise Rejected("schema", "expected exactly the keys t_ns, gyro, accel (a sample) or "
                                 "t_ns, fix_m [, sigma_m] (a fix)")
    t = obj["t_ns"]
    if isinstance(t, float) and not math.isfinite(t):
        raise Rejected("non_finite", "t_ns")
    if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < 2**63:
        raise Rejected("schema", "t_ns must be an integer in [0, 2^63)")
    if is_fix:
        sigma = np.full(3, np.nan)
        if "sigma_m" in obj:
            sigma = _vector3(obj, "sigma_m", MAX_ABS_FIX_M)
            if not np.all(sigma > 0):
                raise Rejected("schema", "sigma_m must be > 0")
        return FixSample(t, _vector3(obj, "fix_m", MAX_ABS_FIX_M), sigma, int(arrival_ns))
    return ImuSample(t, _vector3(obj, "gyro", config.max_abs_gyro_rad_s),
                     _vector3(obj, "accel", config.max_abs_accel_m_s2), int(arrival_ns))


def format_line(t_ns: int, gyro_rad_s, accel_m_s2) -> bytes:
    """The wire form of one sample (``repr`` floats round-trip exactly)."""
    g = ",".join(repr(float(x)) for x in gyro_rad_s)
    a = ",".join(repr(float(x)) for x in accel_m_s2)
    return f'{{"t_ns":{int(t_ns)},"gyro":[{g}],"accel":[{a}]}}'.encode()


def format_fix_line(t_ns: int, p_m, sigma_m=None) -> bytes:
    """The wire form of one external fix (``sigma_m`` None or NaN: left out)."""
    p = ",".join(repr(float(x)) for x in p_m)
    line = f'{{"t_ns":{int(t_ns)},"fix_m":[{p}]'
    if sigma_m is not None and np.all(np.isfinite(sigma_m)):
        line += ',"sigma_m":[' + ",".join(repr(float(x)) for x in sigma_m) + "]"
    return (line + "}").encode()


class ImuGate:
    """Parses packets, enforces strictly increasing time (samples and fixes each on their own)
    and counts every outcome (thread-safe)."""

    def __init__(self, sink: Callable[[ImuSample | FixSample], None], config: ImuStreamConfig | None = None):
        self.config = config or ImuStreamConfig()
        self._sink = sink
        self._lock = threading.Lock()
        self._last_t_ns: int | None = None
        self._last_fix_t_ns: int | None = None
        self.fixes = 0  # accepted fixes (``accepted`` counts IMU samples)
        self.accepted = 0
        self.packets = 0
        self.rejected: Counter[str] = Counter()

    def reject(self, reason: str, count: int = 1) -> None:
        with self._lock:
            self.rejected[reason] += count

    def feed(self, packet: bytes, arrival_ns: int | None = None) -> int:
        """Handle one datagram/message; returns the number of lines (samples and fixes) accepted from it."""
        arrival_ns = time.monotonic_ns() if arrival_ns is None else arrival_ns
        with self._lock:
            self.packets += 1
        if len(packet) > self.config.max_packet_bytes:
            self.reject("oversized")
            return 0
        n = 0
        for line in packet.split(b"\n"):
            if not line.strip():
                continue
            try:
                sample = parse_line(line.strip(), self.config, arrival_ns)
            except Rejected as err:
                self.reject(err.reason)
                continue
            fix = isinstance(sample, FixSample)
            with self._lock:
                last = self._last_fix_t_ns if fix else self._last_t_ns
                if last is not None and sample.t_ns <= last:
                    self.rejected["non_monotonic"] += 1
                    continue
                if fix:
                    self._last_fix_t_ns = sample.t_ns
                    self.fixes += 1
                else:
                    self._last_t_ns = sample.t_ns
                    self.accepted += 1
            self._sink(sample)
            n += 1
        return n

    def stats(self) -> dict:
        with self._lock:
            return {"packets": self.packets, "accepted": self.accepted, "fixes": self.fixes,
                    "rejected": {r: self.rejected.get(r, 0) for r in REJECT_REASONS},
                    "rejected_total": sum(self.rejected.values()), "last_t_ns": self._last_t_ns}


class _Receiver:
    """A receive thread (the subclass's ``_run``) with a deadline; ``stop()`` is idempotent."""

    def __init__(self, gate: ImuGate, deadline_s: float):
        if not deadline_s > 0:
            raise ConfigError(f"receiver deadline must be > 0 s, got {deadline_s}")
        self.gate = gate
        self._deadline = time.monotonic() + deadline_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)

    def _alive(self) -> bool:
        return not self._stop.is_set() and time.monotonic() < self._deadline

    def start(self):
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _bind(sock: socket.socket, scheme: str, host: str, port: int) -> None:
    """``sock.bind((host, port))``; a port in use or an address this machine does not have is
    one ``ConfigError`` naming the endpoint (the socket closed), not a traceback."""
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise ConfigError(f"cannot listen on {scheme}://{host}:{port}: {err.strerror or err}") from None


class UdpImuReceiver(_Receiver):
    """``udp://HOST:PORT``: one datagram = one or more JSON lines.  ``port=0`` picks a free port."""

    def __init__(self, sink: Callable[[ImuSample], None], host: str = LOCALHOST, port: int = 0, *,
                 config: ImuStreamConfig | None = None, deadline_s: float = 3600.0):
        super().__init__(ImuGate(sink, config), deadline_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        _bind(self._sock, "udp", host, port)
        self._sock.settimeout(self.gate.config.poll_s)
        self.address = self._sock.getsockname()

    @property
    def url(self) -> str:
        return f"udp://{self.address[0]}:{self.address[1]}"

    def _run(self) -> None:
        # One byte over the limit is enough to detect an oversized datagram.
        bufsize = self.gate.config.max_packet_bytes + 1
        try:
            while self._alive():
                try:
                    packet = self._sock.recv(bufsize)
                except socket.timeout:
                    continue
                except OSError:
                    break
                self.gate.feed(packet)
        finally:
            self._sock.close()


# ---- WebSocket (RFC 6455) ---------------------------------------------------------------------

def websocket_accept(key: str) -> str:
    """Sec-WebSocket-Accept for a Sec-WebSocket-Key (RFC 6455 section 4.2.2)."""
    return base64.b64encode(hashlib.sha1((key + WS_GUID).encode()).digest()).decode()


def _recv_exact(sock: socket.socket, n: int, alive: Callable[[], bool]) -> bytes | None:
    chunks, got = [], 0
    while got < n and alive():
        try:
            chunk = sock.recv(n - got)
        except socket.timeout:
            continue
        if not chunk:
            return None
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks) if got == n else None


def encode_frame(opcode: int, payload: bytes, *, mask: bool) -> bytes:
    """One final frame (FIN set); clients mask (RFC 6455 section 5.3), servers do not."""
    head = bytearray([0x80 | opcode])
    n = len(payload)
    bit = 0x80 if mask else 0
    if n < 126:
        head.append(bit | n)
    elif n < 1 << 16:
        head += bytes([bit | 126]) + struct.pack(">H", n)
    else:
        head += bytes([bit | 127]) + struct.pack(">Q", n)
    if mask:
        key = os.urandom(4)
        head += key
        payload = _unmask(payload, key)
    return bytes(head) + payload


def _unmask(payload: bytes, key: bytes) -> bytes:
    if not payload:
        return payload
    data = np.frombuffer(payload, dtype=np.uint8)
    k = np.frombuffer((key * (len(payload) // 4 + 1))[:len(payload)], dtype=np.uint8)
    return (data ^ k).tobytes()


class WebSocketImuServer(_Receiver):
    """``ws://HOST:PORT``: each text message = one or more JSON lines (module docstring)."""

    def __init__(self, sink: Callable[[ImuSample], None], host: str = LOCALHOST, port: int = 0, *,
                 config: ImuStreamConfig | None = None, deadline_s: float = 3600.0):
        super().__init__(ImuGate(sink, config), deadline_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        _bind(self._sock, "ws", host, port)
        self._sock.listen(self.gate.config.max_clients)
        self._sock.settimeout(self.gate.config.poll_s)
        self.address = self._sock.getsockname()
        self._clients: list[threading.Thread] = []
        self.connections = 0

    @property
    def url(self) -> str:
        return f"ws://{self.address[0]}:{self.address[1]}"

    def _run(self) -> None:
        try:
            while self._alive():
                try:
                    conn, _ = self._sock.accept()
                except socket.timeout:
                    continue
                except OSError:
                    break
                self._clients = [c for c in self._clients if c.is_alive()]
                if len(self._clients) >= self.gate.config.max_clients:
                    conn.close()
                    self.gate.reject("protocol")
                    continue
                self.connections += 1
                thread = threading.Thread(target=self._serve, args=(conn,), daemon=True)
                self._clients.append(thread)
                thread.start()
        finally:
            self._sock.close()
            for thread in self._clients:
                thread.join(1.0)

    def _handshake(self, conn: socket.socket) -> bool:
        data = b""
        while b"\r\n\r\n" not in data and self._alive():
            if len(data) > 8192:
                return False
            try:
                chunk = conn.recv(1024)
            except socket.timeout:
                continue
            if not chunk:
                return False
            data += chunk
        head = data.split(b"\r\n\r\n", 1)[0].decode("latin-1").split("\r\n")
        if not head or not head[0].startswith("GET "):
            return False
        headers = {}
        for line in head[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        key = headers.get("sec-websocket-key")
        if (headers.get("upgrade", "").lower() != "websocket" or not key
                or headers.get("sec-websocket-version") != "13"):
            conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
            return False
        conn.sendall(("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      f"Sec-WebSocket-Accept: {websocket_accept(key)}\r\n\r\n").encode())
        return True

    def _serve(self, conn: socket.socket) -> None:
        conn.settimeout(self.gate.config.poll_s)
        limit = self.gate.config.max_packet_bytes
        try:
            if not self._handshake(conn):
                self.gate.reject("protocol")
                return
            message, fragmented = bytearray(), False
            while self._alive():
                head = _recv_exact(conn, 2, self._alive)
                if head is None:
                    return
                fin, opcode = head[0] & 0x80, head[0] & 0x0F
                masked, n = head[1] & 0x80, head[1] & 0x7F
                if n == 126:
                    ext = _recv_exact(conn, 2, self._alive)
                    n = struct.unpack(">H", ext)[0] if ext else -1
                elif n == 127:
                    ext = _recv_exact(conn, 8, self._alive)
                    n = struct.unpack(">Q", ext)[0] if ext else -1
                if n < 0:
                    return
                if not masked or head[0] & 0x70:
                    self.gate.reject("protocol")
                    conn.sendall(encode_frame(0x8, struct.pack(">H", 1002), mask=False))
                    return
                if n + len(message) > limit:
                    # Unread payload of unknown honesty: count, close with 1009 (message too big).
                    self.gate.reject("oversized")
                    conn.sendall(encode_frame(0x8, struct.pack(">H", 1009), mask=False))
                    return
                key = _recv_exact(conn, 4, self._alive)
                payload = _recv_exact(conn, n, self._alive) if n else b""
                if key is None or payload is None:
                    return
                payload = _unmask(payload, key)
                if opcode == 0x8:
                    conn.sendall(encode_frame(0x8, payload[:2], mask=False))
                    return
                if opcode == 0x9:
                    conn.sendall(encode_frame(0xA, payload, mask=False))
                    continue
                if opcode == 0xA:
                    continue
                if opcode not in (0x0, 0x1) or (opcode == 0x0) != fragmented:
                    self.gate.reject("protocol")  # binary, reserved, or continuation out of place
                    if not fin:
                        fragmented = opcode in (0x0, 0x1)
                    message.clear()
                    continue
                message += payload
                fragmented = not fin
                if fin:
                    self.gate.feed(bytes(message))
                    message.clear()
        except OSError:
            return
        finally:
            conn.close()


class WebSocketClient:
    """A minimal RFC 6455 client (masked text frames) for the simulator and tests."""

    def __init__(self, url: str, timeout_s: float = 2.0):
        parsed = urlparse(url)
        if parsed.scheme != "ws" or not parsed.port:
            raise ConfigError(f"expected ws://HOST:PORT, got {url!r}")
        self._sock = socket.create_connection((parsed.hostname, parsed.port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self._sock.sendall((f"GET {parsed.path or '/'} HTTP/1.1\r\nHost: {parsed.hostname}:{parsed.port}\r\n"
                            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        response = b""
        while b"\r\n\r\n" not in response:
            chunk = self._sock.recv(1024)
            if not chunk:
                break
            response += chunk
        if not response.startswith(b"HTTP/1.1 101") or websocket_accept(key).encode() not in response:
            self._sock.close()
            raise ConfigError(f"{url}: WebSocket handshake refused")

    def send_text(self, text: str | bytes) -> None:
        data = text.encode() if isinstance(text, str) else text
        self._sock.sendall(encode_frame(0x1, data, mask=True))

    def send_raw(self, data: bytes) -> None:
        self._sock.sendall(data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.sendall(encode_frame(0x8, struct.pack(">H", 1000), mask=True))
        self._sock.close()


class UdpSender:
    """Sends JSON lines as datagrams to ``udp://HOST:PORT``."""

    def __init__(self, url: str):
        host, port = parse_endpoint(url, "udp")
        self.address = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, packet: bytes) -> None:
        self._sock.sendto(packet, self.address)

    def close(self) -> None:
        self._sock.close()


def parse_endpoint(url: str, scheme: str) -> tuple[str, int]:
    parsed = urlparse(url)
    if parsed.scheme != scheme or parsed.hostname is None or parsed.port is None:
        raise ConfigError(f"expected {scheme}://HOST:PORT, got {url!r}")
    return parsed.hostname, int(parsed.port)


def open_imu_receiver(url: str, sink: Callable[[ImuSample], None], *, config: ImuStreamConfig | None = None,
                      deadline_s: float = 3600.0, phone_platform: str | None = None,
                      standardised_frames: bool | None = None, fixes_url: str | None = None):
    """``udp://HOST:PORT`` or ``ws://HOST:PORT`` -> a started receiver (port 0 = any free port);
    ``http://HOST:PORT[/PATH]``: Sensor Logger's HTTP Push (``tools.live.sensor_logger_push``),
    which alone takes ``phone_platform``, ``standardised_frames`` and ``fixes_url``."""
    scheme = urlparse(url).scheme
    if scheme == "http":
        from tools.live.sensor_logger_push import open_push_receiver

        return open_push_receiver(url, sink, platform=phone_platform, standardised=standardised_frames,
                                  config=config, deadline_s=deadline_s, fixes_url=fixes_url)
    if phone_platform is not None or standardised_frames is not None or fixes_url is not None:
        raise ConfigError("--phone-platform, --standardised-frames and --fixes are for an http:// IMU URL "
                          f"(Sensor Logger HTTP Push), not {url!r}")
    if scheme not in ("udp", "ws"):
        raise ConfigError(f"--imu must be udp://HOST:PORT, ws://HOST:PORT or http://HOST:PORT[/PATH], got {url!r}")
    host, port = parse_endpoint(url, scheme)
    cls = UdpImuReceiver if scheme == "udp" else WebSocketImuServer
    return cls(sink, host, port, config=config, deadline_s=deadline_s).start()
