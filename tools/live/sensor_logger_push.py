"""A phone's IMU live from Sensor Logger's "HTTP Push" (Kelvin Choi's app, iOS and Android).

During a recording the app POSTs one JSON document to a URL every batch period.  Format
followed (github.com/tszheichoi/awesome-sensor-logger, PUSHING.md at commit 58c44c9: the
message fields, "The time is in UTC epoch nanoseconds", the "Typescript Payload Schema";
README.md 014c8fe "Understanding Timestamps"; third-party receivers read ``d["values"]["x"]``,
as that schema has it)::

    {"messageId": 0, "sessionId": "...", "deviceId": "...",
     "payload": [{"name": "accelerometer", "time": 1698501144401773000,
                  "values": {"x": .., "y": .., "z": ..}, "accuracy": 3}, ...]}

- ``time``: UTC epoch nanoseconds (the export's ``time`` column, the clock we keep).  The
  schema types it ``number`` (a JavaScript double: 256-ns resolution at 1.7e18 ns), so an
  integer or an integral float is taken, nothing else;
- sensor names are lower case.  Used: ``gyroscope``, ``accelerometer`` (user acceleration,
  WITHOUT gravity), ``gravity``, all three in the schema's ``XYZReading``; and
  ``totalacceleration`` (acceleration WITH gravity, Android), which that schema does not list:
  it is the export's TotalAcceleration.csv under the push's lower-case naming, as third-party
  receivers spell it -- ASSUMED, not confirmed by the app's documentation.  Every other entry
  (location, battery, magnetometer, orientation, ...) is ignored and counted by name; its
  values are not checked;
- messages are independent HTTP requests: the app may resend one, and requests may overlap.

Units, frames and signs are the CSV export's (``datasets.importers.sensor_logger``, whose
rules and helpers are reused, not re-implemented): gyroscope as is; specific force =
``totalacceleration`` when the session pushes it (the first message carrying acceleration
decides, as TotalAcceleration.csv's presence does for the importer), else ``accelerometer`` +
``gravity`` linearly interpolated onto the accelerometer's instants (accelerometer samples
outside the gravity stream's span dropped); iOS with "Standardise Units & Frames" off:
acceleration, gravity and total acceleration negated.  The platform and the standardisation
are never guessed: the caller says them (``refrec live --phone-platform android|ios
[--standardised-frames yes|no]``).  The importer's ``resample_to_gyro`` done online: a gyro
sample is emitted, with the specific force interpolated at its instant (``interpolate_stream``),
once the specific-force stream covers that instant; gyro samples before the first
specific-force sample or inside a specific-force hole longer than ``MAX_BRIDGED_GAP_PERIODS``
median periods (the median of the periods seen so far, where the importer takes the whole
file's) are dropped and counted.  The samples reach the sink as ``imu_stream.ImuSample`` in
strictly increasing time, ``arrival_ns`` = the request's reception (``time.monotonic_ns()``).

Checks and accounting (``PushGate.stats()``, the ``imu_stream`` receivers' shape plus
``ignored``, ``dropped``, ``http``):

- a whole request is refused with a 4xx and counted once under one of ``PUSH_REJECT_REASONS``
  when it is not a POST to the URL's path (``protocol``: 404/405; no Content-Length or a
  chunked body: 411), its body is longer than ``PushConfig.max_body_bytes`` (``oversized``,
  413, not read), not UTF-8 (``encoding``), not JSON (``json``), not an object with a
  ``payload`` list, or a used entry without an integer ``time`` and numeric ``values`` x, y, z
  within the plausibility limits of ``ImuStreamConfig`` (``schema``), or with a non-finite
  value (``non_finite``); a message from another ``deviceId`` than the first one's
  (``protocol``, 409): nothing of a refused request is used;
- per sample: a used sample not after the newest accepted sample of its sensor is dropped, as
  ``duplicate`` when it repeats an accepted sample exactly (a resent message: answered 200, the
  data is already here) or ``non_monotonic`` otherwise (answered 409 when no sample of the
  message was new or duplicate);
- an unexpected failure is answered 500 and counted (``internal``); the server keeps running.

A good request is answered 200 with ``{"accepted": n, ...}`` (the app's "Tap to Test Pushing"
posts a message; an empty ``payload`` is a good one).  A GET on the path answers a one-line
text (a reachability check from the phone's browser).

No camera frames come over push.  An external receiver's position fixes (``imu_stream`` fix
lines) can come on a UDP endpoint of their own (``fixes_url``, ``refrec live --fixes``); IMU
sample lines sent there are dropped and counted.
"""
from __future__ import annotations

import http.server
import json
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable
from urllib.parse import urlparse

import numpy as np

from datasets.errors import ConfigError
from datasets.importers.phone_common import MAX_BRIDGED_GAP_PERIODS, Stream, interpolate_stream
from datasets.importers.sensor_logger import PLATFORMS
from tools.live.imu_stream import (LOCALHOST, REJECT_REASONS, FixSample, ImuSample, ImuStreamConfig,
                                   UdpImuReceiver, _Receiver, parse_endpoint)

PUSH_REJECT_REASONS = REJECT_REASONS + ("duplicate", "internal")
GYRO, USER, GRAVITY, TOTAL = "gyroscope", "accelerometer", "gravity", "totalacceleration"
USED_SENSORS = (GYRO, USER, GRAVITY, TOTAL)
DROP_REASONS = ("before_gravity", "before_accel", "accel_hole", "overflow", "unused_stream")
_NO_PATH = object()


@dataclass(frozen=True)
class PushConfig:
    """Limits of the push receiver (the sample limits and poll period are ``ImuStreamConfig``'s)."""

    max_body_bytes: int = 4_000_000  # one request (a 1-s batch of ~10 sensors at 100 Hz is ~0.15 MB)
    max_pending: int = 20_000  # samples of one sensor waiting for the others (100 s at 200 Hz)
    max_gap_periods: float = MAX_BRIDGED_GAP_PERIODS  # the importer's hole rule
    median_window: int = 1000  # specific-force periods the running median is taken over
    request_timeout_s: float = 10.0  # an idle keep-alive connection is closed after this

    def __post_init__(self) -> None:
        if self.max_body_bytes < 1024 or self.max_pending < 16 or self.median_window < 1:
            raise ConfigError("PushConfig needs max_body_bytes >= 1024, max_pending >= 16 and median_window >= 1")
        if not (self.max_gap_periods > 1 and self.request_timeout_s > 0):
            raise ConfigError("PushConfig needs max_gap_periods > 1 and request_timeout_s > 0")


class _Refused(ValueError):
    def __init__(self, reason: str, detail: str, status: int = 400):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.status = reason, status


def _nan_constant(_name: str) -> float:
    return math.nan  # NaN/Infinity are refused only where they are used (``_xyz``)


def _time_ns(entry: dict) -> int:
    t = entry.get("time")
    if isinstance(t, float) and math.isfinite(t) and t.is_integer():
        t = int(t)
    if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < 2**63:
        raise _Refused("schema", f"{entry.get('name')}: 'time' must be integer nanoseconds in [0, 2^63)")
    return t


def _xyz(entry: dict, limit: float) -> tuple[float, float, float]:
    values = entry.get("values")
    if not isinstance(values, dict):
        raise _Refused("schema", f"{entry['name']}: 'values' must be an object with x, y, z")
    out = []
    for axis in ("x", "y", "z"):
        v = values.get(axis)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Refused("schema", f"{entry['name']}: values.{axis} must be a number")
        try:
            v = float(v)
        except OverflowError:  # (an integer beyond float64)
            v = math.inf
        if not math.isfinite(v):
            raise _Refused("non_finite", f"{entry['name']}: values.{axis}")
        if abs(v) > limit:
            raise _Refused("schema", f"{entry['name']}: |values.{axis}| above the plausibility limit {limit:g}")
        out.append(v)
    return out[0], out[1], out[2]


class _SensorStream:
    """One used sensor: admission in time order (duplicates told from reordering) and a buffer."""

    def __init__(self, recent: int = 4096):
        self.last_t: int | None = None
        self._recent: dict[int, tuple] = {}
        self._order: deque[int] = deque()
        self._cap = recent
        self.t: list[int] = []
        self.xyz: list[tuple[float, float, float]] = []

    def admit(self, t: int, xyz: tuple) -> str | None:
        """None when accepted (and buffered), else the reject reason."""
        if self.last_t is not None and t <= self.last_t:
            return "duplicate" if self._recent.get(t) == xyz else "non_monotonic"
        self.last_t = t
        self._recent[t] = xyz
        self._order.append(t)
        if len(self._order) > self._cap:
            self._recent.pop(self._order.popleft(), None)
        self.t.append(t)
        self.xyz.append(xyz)
        return None

    def stream(self, lo: int = 0, hi: int | None = None) -> Stream:
        t = np.array(self.t[lo:hi], dtype=np.int64)
        return Stream(Path("push"), t, np.array(self.xyz[lo:hi], dtype=float).reshape(len(t), 3), np.zeros(len(t)))

    def drop_before(self, k: int) -> None:
        if k > 0:
            del self.t[:k]
            del self.xyz[:k]


class PushGate:
    """Turns push bodies into ``ImuSample`` s (module docstring) and counts every outcome (thread-safe)."""

    def __init__(self, sink: Callable[[ImuSample | FixSample], None], platform: str, standardised: bool | None = None,
                 *, config: ImuStreamConfig | None = None, push: PushConfig | None = None):
        platform = str(platform).lower()
        if platform not in PLATFORMS:
            raise ConfigError(f"phone platform must be android or ios, got {platform!r}")
        if platform == "ios" and standardised is None:
            raise ConfigError("iOS push: say whether 'Standardise Units & Frames' is on (it flips the sign of "
                              "acceleration): --standardised-frames yes|no")
        self.platform, self.standardised = platform, bool(standardised)
        self.sign = -1.0 if platform == "ios" and not standardised else 1.0
        self.config = config or ImuStreamConfig()
        self.push = push or PushConfig()
        self._sink = sink
        self._lock = threading.Lock()
        self.mode: str | None = None  # "total" | "user+gravity", set by the first message with acceleration
        self.device_id: str | None = None
        self._s = {name: _SensorStream() for name in USED_SENSORS}
        self._force_t: list[int] = []  # the specific force (sign applied), the gyro is resampled onto
        self._force_xyz: list[np.ndarray] = []
        self._periods: deque[int] = deque(maxlen=self.push.median_window)
        self._last_t_ns: int | None = None
        self.packets = self.accepted = self.fixes = 0
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()  # unsupported sensors, by name (not errors)
        self.dropped: Counter[str] = Counter()  # DROP_REASONS (the importer's drops, online)
        self.per_sensor: Counter[str] = Counter()  # used samples accepted, by sensor
        self.http: Counter[int] = Counter()  # responses by status
        self.last_message_id = None
        self.internal_error: str | None = None
        self.extra_stats: Callable[[], dict] | None = None  # (the server's fix endpoint)

    # -- the requests ---------------------------------------------------------------------------
    def reject(self, reason: str, status: int) -> None:
        with self._lock:
            self.packets += 1
            self.rejected[reason] += 1
            self.http[status] += 1

    def feed_body(self, body: bytes, arrival_ns: int | None = None) -> tuple[int, dict]:
        """One request body -> (HTTP status, response object)."""
        arrival_ns = time.monotonic_ns() if arrival_ns is None else int(arrival_ns)
        try:
            with self._lock:
                self.packets += 1
                try:
                    entries, device = self._parse(body)
                except _Refused as err:
                    self.rejected[err.reason] += 1
                    self.http[err.status] += 1
                    return err.status, {"error": err.reason, "detail": str(err)}
                status, answer, out = self._take(entries, device)
                self.http[status] += 1
                for s in out:  # under the lock: overlapping requests must not interleave at the sink
                    self._sink(ImuSample(s[0], s[1], s[2], arrival_ns))
            return status, answer
        except Exception as err:  # noqa: BLE001 -- never a traceback from a request; counted, reported
            with self._lock:
                self.rejected["internal"] += 1
                self.http[500] += 1
                self.internal_error = f"{type(err).__name__}: {err}"
            return 500, {"error": "internal"}

    def _parse(self, body: bytes):
        if len(body) > self.push.max_body_bytes:
            raise _Refused("oversized", f"{len(body)} bytes > {self.push.max_body_bytes}", 413)
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise _Refused("encoding", "the body is not UTF-8") from None
        try:
            doc = json.loads(text, parse_constant=_nan_constant)
        except (ValueError, RecursionError):
            raise _Refused("json", "the body is not a JSON document") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("payload"), list):
            raise _Refused("schema", "expected an object with a 'payload' list (Sensor Logger push)")
        device = doc.get("deviceId")
        if self.device_id is not None and device is not None and device != self.device_id:
            raise _Refused("protocol", f"deviceId {device!r}: this receiver takes {self.device_id!r}'s pushes", 409)
        entries: dict[str, list[tuple[int, tuple]]] = {name: [] for name in USED_SENSORS}
        other: Counter[str] = Counter()
        for entry in doc["payload"]:
            if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
                raise _Refused("schema", "every payload entry must be an object with a 'name'")
            name = entry["name"].strip().lower()
            if name not in entries:
                other[name[:40]] += 1
                continue
            limit = self.config.max_abs_gyro_rad_s if name == GYRO else self.config.max_abs_accel_m_s2
            entries[name].append((_time_ns(entry), _xyz(entry, limit)))
        self.ignored.update(other)
        self.last_message_id = doc.get("messageId")
        return entries, device

    def _take(self, entries: dict, device) -> tuple[int, dict, list]:
        if self.mode is None:
            if entries[TOTAL]:
                self.mode = "total"
                for name in (USER, GRAVITY):  # gravity buffered while the mode was unknown
                    self.dropped["unused_stream"] += len(self._s[name].t)
                    self._s[name].drop_before(len(self._s[name].t))
            elif entries[USER]:
                self.mode = "user+gravity"
        if device is not None and self.device_id is None and any(entries.values()):
            self.device_id = device
        counts: Counter[str] = Counter()
        for name in USED_SENSORS:
            unused = ((self.mode == "total" and name in (USER, GRAVITY))
                      or (self.mode == "user+gravity" and name == TOTAL))
            rows = sorted(entries[name], key=lambda r: r[0])  # stable: repeated times keep their order
            if unused:
                self.dropped["unused_stream"] += len(rows)
                continue
            stream = self._s[name]
            for t, xyz in rows:
                reason = stream.admit(t, xyz)
                if reason is None:
                    counts["new"] += 1
                    self.per_sensor[name] += 1
                else:
                    counts[reason] += 1
                    self.rejected[reason] += 1
        self._make_force()
        out = self._emit()
        self._bound()
        answer = {"accepted": len(out), "new": counts["new"], "duplicate": counts["duplicate"],
                  "non_monotonic": counts["non_monotonic"]}
        stale = counts["non_monotonic"] and not counts["new"] and not counts["duplicate"]
        return (409 if stale else 200), answer, out

    # -- the importer's resampling, online ----------------------------------------------------
    def _append_force(self, t: np.ndarray, xyz: np.ndarray) -> None:
        for k in range(len(t)):
            tk = int(t[k])
            if self._force_t:
                self._periods.append(tk - self._force_t[-1])
            self._force_t.append(tk)
            self._force_xyz.append(self.sign * xyz[k])

    def _make_force(self) -> None:
        """New specific-force samples from the buffered acceleration streams."""
        if self.mode == "total":
            total = self._s[TOTAL]
            if total.t:
                st = total.stream()
                self._append_force(st.t_ns, st.xyz)
                total.drop_before(len(total.t))
            return
        if self.mode != "user+gravity":
            return
        user, grav = self._s[USER], self._s[GRAVITY]
        if not user.t or not grav.t:
            return
        t_user = np.array(user.t, dtype=np.int64)
        before = t_user < grav.t[0]  # outside Gravity's span for good (its samples come in time order)
        covered = (~before) & (t_user <= grav.t[-1])
        self.dropped["before_gravity"] += int(before.sum())
        n_done = int(np.sum(before | covered))
        if covered.any():
            g = grav.stream()
            u = user.stream()
            idx = np.nonzero(covered)[0]
            # specific_force(): Accelerometer + Gravity interpolated onto the accelerometer's instants
            self._append_force(u.t_ns[idx], u.xyz[idx] + interpolate_stream(g, u.t_ns[idx]))
            # keep gravity from its last sample at or before the newest accelerometer instant used
            keep = int(np.searchsorted(g.t_ns, u.t_ns[idx[-1]], side="right")) - 1
            grav.drop_before(keep)
        user.drop_before(n_done)

    def _emit(self) -> list:
        """Gyro samples the specific force now covers, resampled (``resample_to_gyro``'s rules)."""
        gyro = self._s[GYRO]
        if not gyro.t or not self._force_t:
            return []
        t_gyro = np.array(gyro.t, dtype=np.int64)
        t_force = np.array(self._force_t, dtype=np.int64)
        before = t_gyro < t_force[0]  # (only before the first force sample ever: the buffer keeps one before)
        ready = (~before) & (t_gyro <= t_force[-1])
        n_done = int(np.sum(before | ready))
        self.dropped["before_accel"] += int(before.sum())
        out = []
        if ready.any():
            idx = np.nonzero(ready)[0]
            t_ready = t_gyro[idx]
            keep = np.ones(len(idx), dtype=bool)
            if len(t_force) >= 2 and self._periods:
                limit = self.push.max_gap_periods * float(np.median(np.fromiter(self._periods, dtype=np.int64)))
                j = np.searchsorted(t_force, t_ready, side="left")  # t_force[j-1] < t <= t_force[j]
                exact = t_force[np.minimum(j, len(t_force) - 1)] == t_ready
                jj = np.clip(j, 1, len(t_force) - 1)
                gap = t_force[jj] - t_force[jj - 1]
                keep = exact | (gap <= limit)
                self.dropped["accel_hole"] += int((~keep).sum())
            idx, t_ready = idx[keep], t_ready[keep]
            if len(idx):
                force = Stream(Path("push"), t_force, np.array(self._force_xyz), np.zeros(len(t_force)))
                accel = interpolate_stream(force, t_ready)
                g = np.array(gyro.xyz, dtype=float)[idx]
                for k in range(len(idx)):
                    t = int(t_ready[k])
                    if self._last_t_ns is not None and t <= self._last_t_ns:  # (cannot happen: gyro admission)
                        self.rejected["non_monotonic"] += 1
                        continue
                    self._last_t_ns = t
                    out.append((t, g[k].copy(), accel[k].copy()))
                self.accepted += len(out)
            # keep the force from its last sample at or before the newest gyro instant handled
            last = int(t_gyro[np.nonzero(ready)[0][-1]])
            k0 = int(np.searchsorted(t_force, last, side="right")) - 1
            if k0 > 0:
                del self._force_t[:k0]
                del self._force_xyz[:k0]
        gyro.drop_before(n_done)
        return out

    def _bound(self) -> None:
        """A stream whose partner never comes (no accelerometer enabled) must not grow without end."""
        cap = self.push.max_pending
        for name in USED_SENSORS:
            s = self._s[name]
            if len(s.t) > cap:
                self.dropped["overflow"] += len(s.t) - cap
                s.drop_before(len(s.t) - cap)

    def count_fix(self) -> None:
        with self._lock:
            self.fixes += 1

    def stats(self) -> dict:
        extra = self.extra_stats() if self.extra_stats is not None else {}
        with self._lock:
            return {**extra, "packets": self.packets, "accepted": self.accepted, "fixes": self.fixes,
                    "rejected": {r: self.rejected.get(r, 0) for r in PUSH_REJECT_REASONS},
                    "rejected_total": sum(self.rejected.values()), "last_t_ns": self._last_t_ns,
                    "platform": self.platform, "standardised": self.standardised, "sign": self.sign,
                    "mode": self.mode, "device_id": self.device_id, "last_message_id": self.last_message_id,
                    "per_sensor": dict(self.per_sensor), "ignored": dict(self.ignored),
                    "ignored_total": sum(self.ignored.values()), "dropped": dict(self.dropped),
                    "http": {str(k): v for k, v in sorted(self.http.items())}, "internal_error": self.internal_error}


class _Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive: the app posts every batch period
    server_version = "refrec-live-push"

    def log_message(self, format, *args) -> None:  # noqa: A002 -- no access log on the terminal
        return

    def _reply(self, status: int, obj: dict | str) -> None:
        body = (obj if isinstance(obj, str) else json.dumps(obj)).encode()
        self.send_response(status)
        self.send_header("Content-Type", "text/plain; charset=utf-8" if isinstance(obj, str) else "application/json")
        self.send_header("Content-Length", str(len(body)))
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)

    def _path_ok(self) -> bool:
        want = self.server.push_path
        return want is _NO_PATH or urlparse(self.path).path == want

    def do_POST(self) -> None:  # noqa: N802
        gate: PushGate = self.server.gate
        if not self._path_ok():
            gate.reject("protocol", 404)
            self.close_connection = True
            return self._reply(404, {"error": "protocol", "detail": "POST to the --imu URL's path"})
        length = self.headers.get("Content-Length")
        if length is None or "chunked" in self.headers.get("Transfer-Encoding", "").lower():
            gate.reject("protocol", 411)
            self.close_connection = True
            return self._reply(411, {"error": "protocol", "detail": "a Content-Length is required"})
        try:
            n = int(length)
            if n < 0:
                raise ValueError
        except ValueError:
            gate.reject("protocol", 400)
            self.close_connection = True
            return self._reply(400, {"error": "protocol", "detail": "bad Content-Length"})
        if n > gate.push.max_body_bytes:
            gate.reject("oversized", 413)
            self.close_connection = True  # the body is not read
            return self._reply(413, {"error": "oversized", "detail": f"body over {gate.push.max_body_bytes} bytes"})
        body = self.rfile.read(n)
        if len(body) < n:
            gate.reject("protocol", 400)
            self.close_connection = True
            return
        status, answer = gate.feed_body(body)
        self._reply(status, answer)

    def do_GET(self) -> None:  # noqa: N802
        if not self._path_ok():
            self.server.gate.reject("protocol", 404)
            self.close_connection = True
            return self._reply(404, "not found\n")
        self._reply(200, "refrec live: POST Sensor Logger HTTP Push messages here\n")

    def _refuse(self) -> None:
        self.server.gate.reject("protocol", 405)
        self.close_connection = True
        self._reply(405, {"error": "protocol", "detail": "POST only"})

    do_PUT = do_DELETE = do_PATCH = _refuse  # noqa: N815


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def handle_error(self, request, client_address) -> None:
        """An exception out of a handler: counted, no traceback (a client gone mid-request is
        ``protocol``, anything else ``internal``)."""
        import sys

        err = sys.exc_info()[1]
        gone = isinstance(err, (ConnectionError, TimeoutError))
        self.gate.reject("protocol" if gone else "internal", 400 if gone else 500)
        if not gone:
            self.gate.internal_error = f"{type(err).__name__}: {err}"


class SensorLoggerPushServer(_Receiver):
    """``http://HOST:PORT[/PATH]``: Sensor Logger HTTP Push -> ``ImuSample`` s (module docstring).

    ``port=0`` picks a free port; ``path`` None accepts any path.  ``fixes_url``
    (``udp://HOST:PORT``): an external receiver's fix lines on a UDP endpoint of their own."""

    def __init__(self, sink: Callable[[ImuSample | FixSample], None], host: str = LOCALHOST, port: int = 0,
                 path: str | None = None, *, platform: str, standardised: bool | None = None,
                 config: ImuStreamConfig | None = None, push: PushConfig | None = None, deadline_s: float = 3600.0,
                 fixes_url: str | None = None):
        super().__init__(PushGate(sink, platform, standardised, config=config, push=push), deadline_s)
        self._sink = sink
        fix_endpoint = None if fixes_url is None else parse_endpoint(fixes_url, "udp")  # (before binding anything)
        handler = type("_PushHandler", (_Handler,), {"timeout": self.gate.push.request_timeout_s})
        try:
            self._httpd = _Server((host, port), handler)
        except OSError as err:
            raise ConfigError(f"cannot listen on http://{host}:{port}: {err.strerror or err}") from None
        self._httpd.gate = self.gate
        self._httpd.push_path = _NO_PATH if path in (None, "") else path
        self._httpd.timeout = self.gate.config.poll_s
        self.address = self._httpd.server_address[:2]
        self._path = path or ""
        self.fix_receiver = None
        if fix_endpoint is not None:
            try:
                self.fix_receiver = UdpImuReceiver(self._fix_only, *fix_endpoint, config=self.gate.config,
                                                   deadline_s=deadline_s)
            except OSError as err:
                self._httpd.server_close()
                raise ConfigError(f"cannot listen on {fixes_url}: {err.strerror or err}") from None
            self.gate.extra_stats = self._fix_stats
        self.fix_endpoint_imu_dropped = 0

    @property
    def url(self) -> str:
        """The push URL, with the fixes endpoint in parentheses when there is one (what `refrec live` prints)."""
        text = f"http://{self.address[0]}:{self.address[1]}{self._path}"
        if self.fix_receiver is not None:
            text += f" (fixes: {self.fix_receiver.url})"
        return text

    def _fix_only(self, sample) -> None:
        if isinstance(sample, FixSample):
            self.gate.count_fix()
            self._sink(sample)
        else:
            self.fix_endpoint_imu_dropped += 1  # the IMU comes by push only

    def start(self):
        if self.fix_receiver is not None:
            self.fix_receiver.start()
        return super().start()

    def stop(self, timeout_s: float = 2.0) -> None:
        super().stop(timeout_s)
        if self.fix_receiver is not None:
            self.fix_receiver.stop(timeout_s)

    def _run(self) -> None:
        try:
            while self._alive():
                self._httpd.handle_request()
        finally:
            self._httpd.server_close()

    def _fix_stats(self) -> dict:
        return {"fix_endpoint": {**self.fix_receiver.gate.stats(), "imu_dropped": self.fix_endpoint_imu_dropped}}

    def stats(self) -> dict:
        return self.gate.stats()


def open_push_receiver(url: str, sink: Callable, *, platform: str | None, standardised: bool | None,
                       config: ImuStreamConfig | None = None, deadline_s: float = 3600.0,
                       fixes_url: str | None = None) -> SensorLoggerPushServer:
    """``http://HOST:PORT[/PATH]`` -> a started push server (``imu_stream.open_imu_receiver``'s http branch)."""
    parsed = urlparse(url)
    if parsed.scheme != "http" or parsed.hostname is None or parsed.port is None or parsed.query:
        raise ConfigError(f"expected http://HOST:PORT[/PATH] (Sensor Logger HTTP Push), got {url!r}")
    if platform is None:
        raise ConfigError("an http:// IMU URL is Sensor Logger's HTTP Push, whose messages do not say the phone's "
                          "platform: pass --phone-platform android|ios")
    return SensorLoggerPushServer(sink, parsed.hostname, int(parsed.port), parsed.path or None, platform=platform,
                                  standardised=standardised, config=config, deadline_s=deadline_s,
                                  fixes_url=fixes_url).start()
