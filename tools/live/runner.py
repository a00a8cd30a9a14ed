"""The live runner: streams -> bounded queues -> one tracking thread -> observers.

Threads and queues::

    IMU receiver thread --> imu queue (bounded, drop-oldest, counted) --+
                                                                        +--> tracking loop
    camera thread ------> frame queue (bounded, drop-oldest, counted) --+    (this thread:
                                                                              LiveTracker)
    tracking loop --> output queue (bounded, drop-oldest, counted) --> observer thread
                                                                       (MCAP, rerun)

The tracking loop drains every IMU sample first, then takes up to ``frames_per_step`` of the
oldest frames (one per iteration let frames pile up for half a second when the machine is loaded
and an iteration takes longer than a frame period), so IMU samples are never starved by a slow
VLP estimate.  Observers run on their own thread: logging never
adds latency.  Every loop is bounded by a deadline and stops by itself.

Accounting (``LiveReport``):
- frames dropped by the frame queue (drop-oldest), frame holes (frames missing from the
  timestamp sequence the tracker saw) and, of those, the ones lost before the camera thread
  read them (``missing_upstream``: holes in the stamps not matched by holes in the camera's
  read sequence ``Frame.seq``: transport, server skips, the sensor);
- late IMU samples: arrival later than ``late_ms`` beyond the lowest transport delay seen
  (``ClockMap``); the samples are still used.  Packets rejected by the receiver are counted
  there (``tools.live.imu_stream``);
- per-stage latency on the local monotonic clock: frame arrival -> dequeue (``queue``),
  the tracker's frame call (``frame``), frame arrival -> the fused pose that includes the fix
  computed from that frame (``frame_to_fused``, the issue's target), IMU arrival -> pose
  (``imu_to_pose``).
"""
from __future__ import annotations

import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from fusion.run import position_fix
from tools.live.camera_stream import Frame
from tools.live.imu_stream import FixSample, ImuSample
from tools.live.tracker import Estimate, LiveTracker


class DropOldestQueue:
    """A bounded FIFO: ``put`` on a full queue drops the OLDEST item and counts it."""

    def __init__(self, maxlen: int, wake: threading.Event | None = None):
        if maxlen < 1:
            raise ConfigError(f"queue length must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self._items: deque = deque()
        self._lock = threading.Lock()
        self._wake = wake or threading.Event()
        self.put_count = 0
        self.dropped = 0
        self.high_water = 0

    def put(self, item: Any) -> bool:
        """Append; returns False when an old item had to be dropped to make room."""
        with self._lock:
            dropped = len(self._items) >= self.maxlen
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self.put_count += 1
            self.high_water = max(self.high_water, len(self._items))
        self._wake.set()
        return not dropped

    def get(self) -> Any | None:
        with self._lock:
            return self._items.popleft() if self._items else None

    def drain(self, limit: int | None = None) -> list:
        with self._lock:
            n = len(self._items) if limit is None else min(limit, len(self._items))
            return [self._items.popleft() for _ in range(n)]

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def stats(self) -> dict:
        with self._lock:
            return {"put": self.put_count, "dropped": self.dropped, "high_water": self.high_water,
                    "maxlen": self.maxlen, "queued": len(self._items)}


class LatencyStats:
    """Latencies in ms per stage; a fixed-size ring per stage keeps memory flat."""

    def __init__(self, capacity: int = 65536):
        self.capacity = capacity
        self._rings: dict[str, np.ndarray] = {}
        self._counts: dict[str, int] = {}

    def add(self, stage: str, ms: float) -> None:
        ring = self._rings.get(stage)
        if ring is None:
            ring = self._rings[stage] = np.empty(self.capacity)
            self._counts[stage] = 0
        ring[self._counts[stage] % self.capacity] = ms
        self._counts[stage] += 1

    def values(self, stage: str) -> np.ndarray:
        n = self._counts.get(stage, 0)
        return self._rings[stage][:min(n, self.capacity)].copy() if n else np.zeros(0)

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for stage in self._rings:
            v = self.values(stage)
            out[stage] = {"count": self._counts[stage], "p50_ms": float(np.percentile(v, 50)),
                          "p95_ms": float(np.percentile(v, 95)), "max_ms": float(v.max())}
        return out


class ClockMap:
    """Offset between the sender's clock and the local monotonic clock.

    ``offset = min(arrival_ns - t_ns)`` over samples: the fastest transport seen.  A sample
    ``lateness_ms = (arrival - t) - offset`` beyond the least delay; ``to_sender`` maps a local
    arrival time onto the sender's clock (frames stamped at arrival, ``camera_stream``).
    """

    def __init__(self):
        self.offset_ns: int | None = None

    def observe(self, t_ns: int, arrival_ns: int) -> float:
        d = int(arrival_ns) - int(t_ns)
        if self.offset_ns is None or d < self.offset_ns:
            self.offset_ns = d
        return (d - self.offset_ns) * 1e-6

    def to_sender(self, arrival_ns: int) -> int | None:
        return None if self.offset_ns is None else int(arrival_ns) - self.offset_ns


class StatusLine:
    """One terminal line refreshed with ``\\r``; silent when the stream is not a TTY."""

    def __init__(self, stream=None, rate_hz: float = 4.0, enabled: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)()) if enabled is None else enabled
        self.period_s = 1.0 / rate_hz
        self._last = 0.0
        self._width = 0

    def update(self, text: str, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()


class ObserverPump:
    """Calls observers (``tools.logs`` protocol) on a thread of its own, through a bounded
    drop-oldest queue; ``close`` flushes what is queued (bounded in time) and closes them."""

    def __init__(self, observers: Sequence[Any], maxlen: int = 100_000, flush_s: float = 30.0):
        self.observers = tuple(observers)
        self._wake = threading.Event()
        self.queue = DropOldestQueue(maxlen, self._wake)
        self._stop = threading.Event()
        self._flush_s = flush_s
        self.errors: list[str] = []
        self._thread = threading.Thread(target=self._run, name="ObserverPump", daemon=True)
        if self.observers:
            self._thread.start()

    def call(self, method: str, *args: Any) -> None:
        if self.observers:
            self.queue.put((method, args))

    def _dispatch(self, items: list) -> None:
        for method, args in items:
            for obs in self.observers:
                try:
                    getattr(obs, method)(*args)
                except Exception as err:  # noqa: BLE001 -- a failing log must not stop tracking
                    if len(self.errors) < 20:
                        self.errors.append(f"{type(obs).__name__}.{method}: {type(err).__name__}: {err}")

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            self._dispatch(self.queue.drain(2000))
        deadline = time.monotonic() + self._flush_s
        while len(self.queue) and time.monotonic() < deadline:
            self._dispatch(self.queue.drain(2000))

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(self._flush_s + 5.0)
        for obs in self.observers:
            try:
                obs.close()
            except Exception as err:  # noqa: BLE001
                self.errors.append(f"{type(obs).__name__}.close: {type(err).__name__}: {err}")


@dataclass(frozen=True)
class RunnerConfig:
    frame_queue: int = 32  # frames waiting for the tracker (0.64 s at 50 Hz; drop-oldest beyond)
    imu_queue: int = 4096  # IMU samples waiting (20 s at 200 Hz)
    output_queue: int = 200_000  # observer calls waiting
    late_ms: float = 50.0  # IMU samples later than this beyond the fastest are "late"
    frames_per_step: int = 4  # frames the tracking loop takes per iteration (after every IMU sample)
    frame_log_every: int = 10  # frames handed to the observers (MCAP PNG, rerun preview): every n-th
    keep_estimates: bool = True  # keep the trajectories in the report (for the soak comparison)
    status_hz: float = 4.0
    idle_exit_s: float | None = None  # stop when no data arrived for this long (None: run to the deadline)

    def __post_init__(self) -> None:
        if min(self.frame_queue, self.imu_queue, self.output_queue, self.frames_per_step) < 1:
            raise ConfigError("RunnerConfig queue lengths must be >= 1")
        if self.frame_log_every < 0 or not self.late_ms > 0 or not self.status_hz > 0:
            raise ConfigError("RunnerConfig needs frame_log_every >= 0, late_ms > 0 and status_hz > 0")


@dataclass
class LiveReport:
    """What one live run did (JSON-able via ``to_dict``; trajectories separately)."""

    duration_s: float
    imu: dict
    frames: dict
    tracker: dict
    latency: dict
    queues: dict
    extra: dict = field(default_factory=dict)
    trajectories: dict = field(default_factory=dict, repr=False)  # name -> (t_ns, p_m, q_wxyz|None)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("trajectories")
        return d


class _TrajectoryBuffer:
    """Estimates in growing numpy blocks: 8 + 24 + 32 bytes per pose (no Python objects)."""

    def __init__(self, block: int = 4096):
        self._block = block
        self._t = np.empty(0, dtype=np.int64)
        self._p = np.empty((0, 3))
        self._q = np.empty((0, 4))
        self._n = 0
        self._has_attitude = True

    def add(self, t_ns: int, p_m: np.ndarray, q_wxyz: np.ndarray | None) -> None:
        if self._n == len(self._t):
            grow = max(self._block, len(self._t))
            self._t = np.concatenate([self._t, np.empty(grow, dtype=np.int64)])
            self._p = np.concatenate([self._p, np.empty((grow, 3))])
            self._q = np.concatenate([self._q, np.empty((grow, 4))])
        self._t[self._n] = t_ns
        self._p[self._n] = p_m
        if q_wxyz is None:
            self._has_attitude = False
        else:
            self._q[self._n] = q_wxyz
        self._n += 1

    def arrays(self):
        n = self._n
        return self._t[:n].copy(), self._p[:n].copy(), self._q[:n].copy() if self._has_attitude else None


def _q_wxyz(R: np.ndarray | None) -> np.ndarray | None:
    if R is None:
        return None
    return Rotation.from_matrix(R).as_quat()[[3, 0, 1, 2]]


class LiveRunner:
    """Drives a ``LiveTracker`` from the receivers' callbacks (``imu_sink``, ``frame_sink``)."""

    def __init__(self, tracker: LiveTracker, *, observers: Sequence[Any] = (), config: RunnerConfig | None = None,
                 camera_rate_hz: float | None = None, status: StatusLine | None = None):
        self.tracker = tracker
        self.config = config or RunnerConfig()
        self._wake = threading.Event()
        self.imu_queue = DropOldestQueue(self.config.imu_queue, self._wake)
        self.frame_queue = DropOldestQueue(self.config.frame_queue, self._wake)
        self.pump = ObserverPump(observers, self.config.output_queue)
        self.latency = LatencyStats()
        self.clock = ClockMap()
        self.status = status or StatusLine(rate_hz=self.config.status_hz, enabled=False)
        self._period_ns = None if camera_rate_hz is None else 1e9 / camera_rate_hz
        self._frame_arrivals: dict[int, int] = {}
        self._frame_order: deque[int] = deque()
        self._last_frame_t: int | None = None
        self._last_frame_seq = -1
        self._last_data = time.monotonic()
        self._stop = threading.Event()
        self.counts = {"imu_processed": 0, "imu_late": 0, "fixes_processed": 0, "fixes_ignored": 0,
                       "frames_processed": 0, "frame_holes": 0,
                       "frames_missing_upstream": 0, "frames_unmapped": 0, "estimates": 0}
        self._latest: Estimate | None = None
        self._traj: dict[str, _TrajectoryBuffer] = {}
        self._max_lateness_ms = 0.0

    # -- sinks for the receiver threads ---------------------------------------------------------
    def imu_sink(self, sample: ImuSample | FixSample) -> None:
        """IMU samples and external fixes share one queue, so they keep their arrival order."""
        self.imu_queue.put(sample)

    def frame_sink(self, frame: Frame) -> None:
        self.frame_queue.put(frame)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    # -- the loop --------------------------------------------------------------------------------
    def run(self, duration_s: float, *, until: Callable[[], bool] | None = None,
            extra: Callable[[], dict] | None = None) -> LiveReport:
        """Track until ``duration_s`` elapsed, ``stop()``, or ``until()`` is true with empty queues."""
        if not duration_s > 0:
            raise ConfigError(f"duration must be > 0 s, got {duration_s}")
        t0 = time.monotonic()
        deadline = t0 + duration_s
        try:
            while not self._stop.is_set() and time.monotonic() < deadline:
                self._wake.wait(0.02)
                self._wake.clear()
                busy = self._step()
                if busy:
                    self._last_data = time.monotonic()
                    self._wake.set()  # more may be queued: loop again without waiting
                elif until is not None and until() and not len(self.imu_queue) and not len(self.frame_queue):
                    break
                elif (self.config.idle_exit_s is not None
                      and time.monotonic() - self._last_data > self.config.idle_exit_s):
                    break
                if self.status.enabled:
                    self.status.update(self.status_text(time.monotonic() - t0))
        finally:
            self.tracker.close()
            if self.status.enabled:
                self.status.update(self.status_text(time.monotonic() - t0), force=True)
            self.status.close()
            self.pump.close()
        return self._report(time.monotonic() - t0, extra() if extra else {})

    def _step(self) -> bool:
        self.tracker.poll()
        self._events()
        samples = self.imu_queue.drain()
        for s in samples:
            if isinstance(s, FixSample):
                self._fix(s)
            else:
                self._imu(s)
        frames = self.frame_queue.drain(self.config.frames_per_step)
        for frame in frames:
            self._frame(frame)
        return bool(samples) or bool(frames)

    def _imu(self, s: ImuSample) -> None:
        lateness = self.clock.observe(s.t_ns, s.arrival_ns)
        self._max_lateness_ms = max(self._max_lateness_ms, lateness)
        if lateness > self.config.late_ms:
            self.counts["imu_late"] += 1
        est = self.tracker.on_imu(s.t_ns, s.gyro_rad_s, s.accel_m_s2)
        self.counts["imu_processed"] += 1
        self.pump.call("on_imu", s.t_ns, s.gyro_rad_s, s.accel_m_s2)
        if est is not None:
            self.latency.add("imu_to_pose", (time.monotonic_ns() - s.arrival_ns) * 1e-6)
            self._output(est)
        self._events()

    def _fix(self, s: FixSample) -> None:
        """An external receiver's fix: a position-only measurement (``fusion.run.position_fix``,
        the tracker's ``default_fix_sigma_m`` where it gives no sigma) to the tracker's
        ``on_fix`` and out as a "vlp" estimate; a tracker without ``on_fix`` counts it under
        ``fixes_ignored``."""
        on_fix = getattr(self.tracker, "on_fix", None)
        if on_fix is None:
            self.counts["fixes_ignored"] += 1
            return
        fix = position_fix(s.t_ns, s.p_m, s.sigma_m, default_sigma_m=self.tracker.default_fix_sigma_m)
        on_fix(fix)
        self.counts["fixes_processed"] += 1
        self._output(Estimate.from_fix(fix), latest=self._latest is None or self._latest.name == "vlp")
        self._events()

    def _frame(self, frame: Frame) -> None:
        t_ns = frame.t_ns
        if frame.clock == "arrival":
            mapped = self.clock.to_sender(frame.arrival_ns)
            if mapped is None:  # no IMU yet to tell the clock offset
                self.counts["frames_unmapped"] += 1
                return
            t_ns = mapped
        dequeued = time.monotonic_ns()
        self.latency.add("queue", (dequeued - frame.arrival_ns) * 1e-6)
        if self._last_frame_t is not None and self._period_ns:
            # Holes in the stamps are frames lost anywhere; holes in the camera's read sequence
            # are frames this queue dropped; the difference was lost before the camera read.
            missing = max(0, int(round((t_ns - self._last_frame_t) / self._period_ns)) - 1)
            dropped_here = max(0, frame.seq - self._last_frame_seq - 1)
            self.counts["frame_holes"] += missing
            self.counts["frames_missing_upstream"] += max(0, missing - dropped_here)
        self._last_frame_t, self._last_frame_seq = t_ns, frame.seq
        self._frame_arrivals[t_ns] = frame.arrival_ns
        self._frame_order.append(t_ns)
        while len(self._frame_order) > 512:
            self._frame_arrivals.pop(self._frame_order.popleft(), None)
        est = self.tracker.on_frame(t_ns, frame.image)
        poi = getattr(self.tracker, "last_poi_means", None)  # every frame's, for the logs' replay
        if poi is not None:
            self.pump.call("on_poi_intensities", t_ns, poi[0], poi[1])
        self.latency.add("frame", (time.monotonic_ns() - dequeued) * 1e-6)
        self.counts["frames_processed"] += 1
        every = self.config.frame_log_every
        if every and self.counts["frames_processed"] % every == 1 % every:
            self.pump.call("on_frame", t_ns, frame.image)
        if est is not None:
            self._latest = est
        self._events()

    def _events(self) -> None:
        for ev in self.tracker.drain_events():
            if ev.kind == "vlp":
                self.pump.call("on_vlp", ev.payload)
                fix = ev.payload.measurement
                if fix is not None:
                    self._output(Estimate.from_fix(fix), latest=False)
            elif ev.kind in ("fix_fused", "fix_output") and ev.frame_t_ns is not None:
                # fix_fused: the filter state includes the fix; fix_output: a delayed output
                # (PdrLiveConfig.output_delay_s) reached the fix's instant (tools.live.pdr_output)
                arrival = self._frame_arrivals.get(ev.frame_t_ns)
                if arrival is not None:
                    name = "frame_to_fused" if ev.kind == "fix_fused" else "frame_to_output"
                    self.latency.add(name, (time.monotonic_ns() - arrival) * 1e-6)
            elif ev.kind in ("imu_gap", "imu_bridge"):  # one topic; bridged: the filter was kept
                self.pump.call("on_message", "/live/imu_gap", int(ev.t_ns),
                               {"kind": "imu_gap", "value": ev.payload, "bridged": ev.kind == "imu_bridge"})
            else:
                self.pump.call("on_message", f"/live/{ev.kind}", int(ev.t_ns),
                               {"kind": ev.kind, "value": ev.payload if np.isscalar(ev.payload) else None})

    def _output(self, est: Estimate, latest: bool = True) -> None:
        self.counts["estimates"] += 1
        if latest:
            self._latest = est
        q = est.q_wxyz if est.q_wxyz is not None else _q_wxyz(est.R_world_from_body)  # scipy: ~0.1-0.7 ms
        if self.config.keep_estimates:
            self._traj.setdefault(est.name, _TrajectoryBuffer()).add(est.t_ns, est.p_m, q)
        self.pump.call("on_estimate", est.name, est.t_ns, est.p_m, q, est.cov_p)

    # -- reporting -------------------------------------------------------------------------------
    def status_text(self, elapsed_s: float) -> str:
        st = self.tracker.stats()
        lat = self.latency.values("frame_to_fused")
        lat_txt = f"{np.percentile(lat, 50):.0f}/{np.percentile(lat, 95):.0f} ms" if len(lat) else "-"
        pose = "no pose yet"
        if self._latest is not None:
            x, y, z = self._latest.p_m
            pose = f"{self._latest.name} ({x:.2f}, {y:.2f}, {z:.2f}) m"
        return (f"live {elapsed_s:6.1f}s | imu {self.counts['imu_processed']} late {self.counts['imu_late']} "
                f"q-drop {self.imu_queue.dropped} | frames {self.counts['frames_processed']} "
                f"drop {self.frame_queue.dropped} holes {self.counts['frame_holes']} | fixes {st.get('fixes', 0)} "
                f"| lat p50/p95 {lat_txt} | {pose}")

    def _report(self, elapsed_s: float, extra: dict) -> LiveReport:
        trajectories = {name: buf.arrays() for name, buf in self._traj.items()}
        return LiveReport(
            duration_s=elapsed_s,
            imu={"processed": self.counts["imu_processed"], "late": self.counts["imu_late"],
                 "fixes_processed": self.counts["fixes_processed"], "fixes_ignored": self.counts["fixes_ignored"],
                 "late_threshold_ms": self.config.late_ms, "max_lateness_ms": self._max_lateness_ms,
                 "queue_dropped": self.imu_queue.dropped},
            frames={"processed": self.counts["frames_processed"], "queue_dropped": self.frame_queue.dropped,
                    "holes": self.counts["frame_holes"],
                    "missing_upstream": self.counts["frames_missing_upstream"],
                    "unmapped": self.counts["frames_unmapped"]},
            tracker=self.tracker.stats(),
            latency=self.latency.summary(),
            queues={"imu": self.imu_queue.stats(), "frames": self.frame_queue.stats(),
                    "output": self.pump.queue.stats(), "observer_errors": list(self.pump.errors)},
            extra={**extra, "estimates": self.counts["estimates"]},
            trajectories=trajectories,
        )
