"""The tracking core of ``refrec live``: a small synchronous object fed one sample at a time.

``LiveTracker`` is the protocol the runner drives (one thread calls it; it never blocks):

- ``on_imu(t_ns, gyro_rad_s, accel_m_s2) -> Estimate | None``
- ``on_frame(t_ns, image) -> Estimate | None``
- ``drain_events() -> list[TrackerEvent]``: what happened since the last call (VLP results,
  fixes handed to the filter, gaps), for logging and latency accounting;
- ``poll()`` (collect work finished elsewhere, e.g. the VLP worker) and ``close()``;
- ``on_fix(fix, frame_t_ns=None)``: a fix from outside the tracker's own VLP (a
  ``PoseMeasurement``; an external receiver's position fix: ``tools.live.imu_stream`` "fix"
  lines, vlp0 of a recording played with ``--recording``); ``default_fix_sigma_m`` is the sigma
  of such a fix that gives none.

``PipelineTracker`` is the real pipeline of the offline replay on streams:
``vlp.estimator.VlpEstimator`` on every frame (``tools.live.vlp_stage``), its fixes queued and handed to
``fusion.eskf.Eskf`` at the first IMU sample at or after their ``arrival_t_ns`` -- the rule of
``fusion.run.run_fused`` -- so, given the same frames, IMU samples and configuration, the live
filter reproduces the offline one (rollback mode applies a fix at the instant it describes,
whatever the moment it is handed in).  External fixes (``on_fix``) join the same queue; with
``camera`` None the tracker has no VLP of its own and fuses those alone (a photodiode receiver
and its IMU, e.g. the OB_GINS_VLP cart: ``refrec live --recording RUN --motion cart``).
Start-up is ``run_fused``'s too: the first fix and the accelerometer mean over
``init.gravity_window_s`` give ``fusion.eskf.initial_state``.

Stream holes (CONVENTIONS/RECORDING: gaps are data):
- IMU hole (two samples more than ``max_imu_gap_s`` apart) of at most ``max_imu_bridge_s``:
  bridged (counted ``imu_bridged``, event "imu_bridge"): the filter is kept and its next step
  spans the hole with the sample after it (``imu_input`` "mean": the mean of the two around it),
  its process noise over the real dt -- what ``fusion.run.run_fused`` does with any hole, so
  live and replay agree; the AHRS of the gravity prior integrates the hole in one step, as
  ``pdr.tracker.ahrs_attitude`` does.
- longer IMU hole: nothing is propagated across it; the filter is
  dropped and re-initialised like at start-up (newest fix + fresh gravity window) once the
  IMU is back.  Meanwhile estimates are the VLP fixes themselves (``Estimate.name == "vlp"``).
- frame hole longer than ``max_frame_gap_periods`` frame periods: the VLP window restarts (a
  DFT over a window with a hole would alias), the first fix comes ``window_frames`` later.

Gravity prior (``VlpConfig.gravity_sigma_rad``, the tracker's joint VLP): the ESKF's attitude
is not what the replay feeds (it starts at the first fix and is corrected by the fixes), so
the tracker runs the replay's AHRS (``pdr.tracker.ahrs_attitude``: ``pdr.online.OnlinePdr``
with ``pdr_config``, attitude only) on the IMU stream and feeds its gravity and window rotation
to the VLP before each frame (``tools.live.gravity``; restarted after an IMU hole).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from datasets.errors import ConfigError
from datasets.records import CameraModel, ImuModel, PoseMeasurement, Room


VLP_MODES = ("sync", "thread", "process")
IMU_BRIDGE_GYRO = ("zero", "interpolate")
MAX_IMU_BRIDGE_S = 5.0  # TrackerConfig.max_imu_bridge_s at most (a bridged hole is filled in the PDR buffer)


@dataclass(frozen=True)
class Estimate:
    """A pose output: ``name`` "fused" (ESKF) or "vlp" (a fix, while the filter is down)."""

    name: str
    t_ns: int
    p_m: np.ndarray  # (3,) body origin in the room frame
    R_world_from_body: np.ndarray | None  # (3, 3)
    cov_p: np.ndarray | None = None  # (3, 3)
    q_wxyz: np.ndarray | None = None  # the same attitude as a quaternion, when the tracker has it

    @classmethod
    def from_fix(cls, fix) -> "Estimate":
        """A VLP fix (``PoseMeasurement``) as an output, while no filter runs."""
        return cls("vlp", int(fix.t_ns), fix.p_m, fix.R_world_from_body, np.asarray(fix.cov)[:3, :3])


@dataclass(frozen=True)
class TrackerEvent:
    """``kind``: "vlp" (payload VlpResult), "fix_fused" (payload PoseMeasurement, fused into
    the filter), "fix_output" (payload PoseMeasurement: a delayed output, ``PdrLiveConfig.
    output_delay_s``, reached the fix's instant), "filter_init", "imu_gap" (a hole that reset the
    filter), "imu_bridge" (a hole bridged, ``TrackerConfig.max_imu_bridge_s``), "frame_gap" (payload:
    gap in ns), "fix_dropped".
    ``frame_t_ns`` is the frame whose arrival started the chain (for latency), when known."""

    kind: str
    t_ns: int
    payload: Any = None
    frame_t_ns: int | None = None


class LiveTracker(Protocol):
    def on_imu(self, t_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> Estimate | None: ...
    def on_frame(self, t_ns: int, image: np.ndarray) -> Estimate | None: ...
    def drain_events(self) -> list[TrackerEvent]: ...
    def poll(self) -> None: ...
    def close(self) -> None: ...
    def stats(self) -> dict: ...


@dataclass(frozen=True)
class TrackerConfig:
    """Live-only knobs; the VLP and fusion configurations are the offline ones.

    ``vlp_hop``: frames between VLP estimates (``VlpConfig.hop``; the offline replay's is 10 too
    since session 8, ``tools.pipeline.TRACKER_VLP_HOP``; the figures below were measured at 5 with
    the two-stage fit, which the replay now runs only as ``tracker_vlp_config("paper")``).  What one estimate costs depends on the ranging, not on
    the process hop: with the replay's VLP configuration (15 spread POIs, Lambertian) on a
    calibrated room 11 ms p50 / 21 ms p95; on an uncalibrated room (calibration-free ranging:
    the eq. (8) fit with a free spread in every window) 290 ms p50 / 400 ms p95, and 53 / 96 ms
    with the paper's 9-POI sech configuration (the old live default): ``VlpEstimator.estimate``
    on 70 windows (hop 5) of a simulated paper-walk, 2026-12-14, load average 2.5-3 on 2 cores.  So the live tracker needs the calibrated room (``--room``) to solve every hop in
    real time.  ``vlp_mode``: "sync" reproduces the offline ``run_vlp`` at the same
    hop exactly but blocks the tracking loop for each estimate (frames queue up, and drop when
    the estimate is slower than the hop); "thread" (default) and "process" push every frame
    into the sliding DFT on the tracking loop (well under a ms) and solve the newest window in
    a worker process / thread whenever it is free and ``vlp_hop`` frames have passed (a busy
    worker skips windows, it never queues them) --
    real-time under load, at the price of a fix rate that depends on the machine.  Thread is
    the default since the 2-minute soak (``tools.live.soak``, calibrated room): frame arrival ->
    fused pose p95 49 ms (thread, load average 6.4-7.8) against 135 ms (process, 5.0-6.1), the
    worker process's submit -> result p95 107 ms against 44 ms: on a loaded machine a second
    process waits for the scheduler at every job, and pickling the estimator both ways costs
    ~10 ms; a solve (5-10 ms) holds the GIL only in part.
    """

    vlp_hop: int = 10
    vlp_mode: str = "thread"  # "sync" | "thread" | "process" (tools.live.vlp_stage)
    max_imu_gap_s: float = 0.1
    # IMU holes longer than max_imu_gap_s but at most this long are bridged (the filter is kept,
    # docs/live.md "IMU holes"); longer ones reset the filter.  0 (or <= max_imu_gap_s): never bridge.
    max_imu_bridge_s: float = 1.0
    # handheld: the gyro of the samples filled into the step detector's buffer over a bridged hole:
    # "interpolate" (default: linear between the samples around it, i.e. the rate held, as the
    # offline AHRS's one long trapezoid step; on real walks its turn error over a 0.3 s / 0.8 s
    # hole is p90 3.7 / 17.6 deg against 13.0 / 35.6 deg for "zero", out/s12/imuholes/
    # hole_turn_real.py) or "zero" (the AHRS holds its attitude)
    imu_bridge_gyro: str = "interpolate"
    max_frame_gap_periods: float = 2.5
    max_pending_fixes: int = 64  # fixes waiting for the IMU; older ones are dropped (counted)

    def __post_init__(self) -> None:
        if self.vlp_hop < 1:
            raise ConfigError(f"vlp_hop must be >= 1, got {self.vlp_hop}")
        if self.vlp_mode not in VLP_MODES:
            raise ConfigError(f"vlp_mode must be one of {VLP_MODES}, got {self.vlp_mode!r}")
        if not (self.max_imu_gap_s > 0 and self.max_frame_gap_periods > 1):
            raise ConfigError("TrackerConfig needs max_imu_gap_s > 0 and max_frame_gap_periods > 1")
        if self.max_pending_fixes < 1:
            raise ConfigError(f"max_pending_fixes must be >= 1, got {self.max_pending_fixes}")
        if not (np.isfinite(self.max_imu_bridge_s) and 0 <= self.max_imu_bridge_s <= MAX_IMU_BRIDGE_S):
            raise ConfigError(f"max_imu_bridge_s must lie in [0, {MAX_IMU_BRIDGE_S:g}] s, got {self.max_imu_bridge_s!r}")
        if self.imu_bridge_gyro not in IMU_BRIDGE_GYRO:
            raise ConfigError(f"imu_bridge_gyro must be one of {IMU_BRIDGE_GYRO}, got {self.imu_bridge_gyro!r}")

    def bridges(self, hole_ns: int) -> bool:
        """Is an IMU hole of ``hole_ns`` (the interval between two samples) bridged?  (Only holes,
        i.e. longer than ``max_imu_gap_s``, are asked about.)"""
        return hole_ns <= self.max_imu_bridge_s * 1e9


class VlpFeed:
    """Frames -> ``tools.live.vlp_stage.VlpStage`` with the frame-hole rule of the module
    docstring: ``push`` returns the hole (ns) when it restarted the window, else None;
    ``take`` -> [(VlpResult, t_ns of the frame that closed its window)]."""

    def __init__(self, stage: Any, camera_rate_hz: float, max_frame_gap_periods: float):
        self.stage = stage
        self._max_gap_ns = max_frame_gap_periods * 1e9 / camera_rate_hz
        self._last_frame_t: int | None = None

    def push(self, t_ns: int, image: np.ndarray, gravity: tuple | None = None) -> int | None:
        """``gravity``: ``VlpStage.push``'s (``tools.live.gravity``)."""
        gap = None
        if self._last_frame_t is not None:
            d = t_ns - self._last_frame_t
            if d > self._max_gap_ns or d <= 0:
                self.stage.restart()
                gap = d
        self._last_frame_t = t_ns
        self.stage.push(t_ns, image, gravity)
        return gap

    def take(self) -> list:
        return self.stage.take()

    @property
    def last_poi_means(self) -> tuple[np.ndarray, dict] | None:
        """The newest frame's POI means and their settings (``VlpStage.last_poi_means``)."""
        return self.stage.last_poi_means

    def stats(self) -> dict:
        ms = np.asarray(self.stage.solve_ms)
        return {"vlp_skipped_busy": self.stage.counts["skipped_busy"],
                "vlp_phase_wait": self.stage.counts.get("phase_wait", 0),
                "vlp_unaligned": self.stage.counts.get("unaligned", 0),
                "vlp_worker_errors": self.stage.counts["worker_errors"],
                "vlp_solved": self.stage.counts["solved"],
                "vlp_solve_ms_p50": float(np.percentile(ms, 50)) if len(ms) else None,
                "vlp_solve_ms_p95": float(np.percentile(ms, 95)) if len(ms) else None}

    def close(self) -> None:
        self.stage.close()


@dataclass(frozen=True)
class _Pending:
    fix: PoseMeasurement
    frame_t_ns: int | None  # the frame that started it (None: an external fix)


class PipelineTracker:
    """VlpEstimator + Eskf on streams (module docstring)."""

    def __init__(self, room: Room | None, camera: CameraModel | None, imu_model: ImuModel, *, vlp_config: Any = None,
                 fusion_config: Any = None, config: TrackerConfig | None = None, pdr_config: Any = None):
        """``pdr_config`` (``pdr.config.PdrConfig``, default its defaults = the replay presets'
        ``ReplayConfig.pdr``): the AHRS whose gravity the VLP gets when ``vlp_config.
        gravity_sigma_rad`` is set (module docstring).  ``camera`` None: no VLP of its own, the
        fixes come through ``on_fix``."""
        # Import everything now: a first import inside the stream (filterpy pulls scipy.stats,
        # seconds) would stall the tracking loop and overflow the queues.
        from fusion.config import FusionConfig
        from fusion.eskf import Eskf, initial_state
        from vlp.config import VlpConfig

        from tools.live.vlp_stage import VlpStage

        self._Eskf, self._initial_state = Eskf, initial_state
        self.config = config or TrackerConfig()
        self.room, self.camera, self.imu_model = room, camera, imu_model
        self.vlp_config = replace(vlp_config or VlpConfig(), hop=self.config.vlp_hop)
        self.fusion_config = fusion_config or FusionConfig()
        fc = self.fusion_config
        step_speed = getattr(fc, "step_speed", None)
        if (fc.zero_velocity.enabled and not fc.zero_velocity.causal) or (step_speed is not None and step_speed.enabled):
            raise ConfigError("live tracking does not run the centred zero-velocity detector or the step-speed "
                              "pseudo-updates (they look ahead: whole-array detectors); disable them or use the "
                              "causal zero-velocity detector (zero_velocity.causal) in the fusion configuration")
        from fusion.run import OnlineStanding, SlotClock

        zv = fc.zero_velocity
        self._standing = self._zupt_slots = self._nhc_slots = None
        if zv.enabled:  # offline: fusion.run.causal_standing & _every, the same samples flagged
            self._standing = OnlineStanding(zv.detector, round(zv.detector.window_s * imu_model.rate_hz))
            self._zupt_slots = SlotClock(zv.rate_hz)
        if fc.nonholonomic.enabled:
            self._nhc_slots = SlotClock(fc.nonholonomic.rate_hz)
        from tools.live.gravity import GravityFeed

        self._feed = self._gravity = None
        if camera is not None:
            self._feed = VlpFeed(VlpStage(room, camera, self.vlp_config, mode=self.config.vlp_mode,
                                          hop=self.config.vlp_hop),
                                 camera.rate_hz, self.config.max_frame_gap_periods)
            self._gravity = GravityFeed(self.vlp_config, camera.rate_hz)
        self._pdr_config = pdr_config
        self._ahrs = self._new_ahrs()
        self._gravity_ns = int(self.fusion_config.init.gravity_window_s * 1e9)
        self._init_slack_ns = int(2e9 / imu_model.rate_hz)  # two IMU periods
        self._eskf = None
        self._window: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self._prev: tuple[int, np.ndarray, np.ndarray] | None = None
        self._pending: deque[_Pending] = deque()
        self._last_fix: PoseMeasurement | None = None
        self._events: list[TrackerEvent] = []
        self.counts = {"imu": 0, "frames": 0, "vlp_results": 0, "fixes": 0, "external_fixes": 0, "fixes_fused": 0,
                       "fixes_dropped": 0, "imu_gaps": 0, "imu_bridged": 0, "frame_gaps": 0, "filter_inits": 0}

    # -- protocol ------------------------------------------------------------------------------
    def drain_events(self) -> list[TrackerEvent]:
        events, self._events = self._events, []
        return events

    def stats(self) -> dict:
        own = {} if self._feed is None else {"vlp_mode": self.config.vlp_mode, "vlp_hop": self.config.vlp_hop,
                                             **self._feed.stats(), **self._gravity.stats()}
        return {**self.counts, "motion": "strapdown", "tracking": self._eskf is not None,
                "pending_fixes": len(self._pending), "camera": self._feed is not None, **own}

    def close(self) -> None:
        if self._feed is not None:
            self._feed.close()

    def poll(self) -> None:
        """Collect the VLP results that finished on the worker ("process" and "thread" modes)."""
        if self._feed is None:
            return
        for result, frame_t_ns in self._feed.take():
            self.counts["vlp_results"] += 1
            self._events.append(TrackerEvent("vlp", int(result.t_ns), result, frame_t_ns))
            if result.measurement is not None:
                self._queue_fix(result.measurement, frame_t_ns)

    @property
    def default_fix_sigma_m(self) -> float:
        """An external fix without sigma: the fusion configuration's, as a vlp0 file's offline."""
        return self.fusion_config.default_position_sigma_m

    def on_fix(self, fix: PoseMeasurement, frame_t_ns: int | None = None) -> None:
        """A fix from outside (an external receiver's), handed to the filter at the next IMU
        sample as the VLP's own are."""
        self.counts["external_fixes"] += 1
        self._queue_fix(fix, frame_t_ns)

    def _queue_fix(self, fix: PoseMeasurement, frame_t_ns: int | None) -> None:
        self.counts["fixes"] += 1
        if self._last_fix is None or fix.t_ns >= self._last_fix.t_ns:
            self._last_fix = fix
        self._pending.append(_Pending(fix, frame_t_ns))
        while len(self._pending) > self.config.max_pending_fixes:
            old = self._pending.popleft()
            self.counts["fixes_dropped"] += 1
            self._events.append(TrackerEvent("fix_dropped", old.fix.t_ns, old.fix, old.frame_t_ns))

    @property
    def filter_state(self):
        return None if self._eskf is None else self._eskf.state

    @property
    def last_poi_means(self) -> tuple[np.ndarray, dict] | None:
        """The newest frame's POI means and their settings, for the logs (``VlpFeed``); None
        without a camera or before a frame."""
        return None if self._feed is None else self._feed.last_poi_means

    def on_frame(self, t_ns: int, image: np.ndarray) -> Estimate | None:
        if self._feed is None:
            raise ConfigError("this tracker has no camera (it fuses external fixes): frames cannot be fed")
        self.counts["frames"] += 1
        gravity = None if self._ahrs is None else self._gravity.inputs(self._ahrs, int(t_ns))
        gap = self._feed.push(int(t_ns), image, gravity)
        if gap is not None:
            self.counts["frame_gaps"] += 1
            self._events.append(TrackerEvent("frame_gap", int(t_ns), gap, int(t_ns)))
        self.poll()
        return self.current()

    def current(self) -> Estimate | None:
        if self._eskf is not None:
            return self._estimate(self._eskf.state)
        fix = self._last_fix
        if fix is None:
            return None
        return Estimate.from_fix(fix)

    def on_imu(self, t_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> Estimate | None:
        t_ns = int(t_ns)
        gyro = np.asarray(gyro_rad_s, dtype=float)
        accel = np.asarray(accel_m_s2, dtype=float)
        self.counts["imu"] += 1
        self.poll()
        hole = None if self._prev is None else t_ns - self._prev[0]
        if hole is not None and hole > self.config.max_imu_gap_s * 1e9 and self.config.bridges(hole):
            # Bridge it (module docstring): the ESKF's next step spans the hole, as offline.
            self.counts["imu_bridged"] += 1
            self._events.append(TrackerEvent("imu_bridge", t_ns, hole))
        elif hole is not None and hole > self.config.max_imu_gap_s * 1e9:
            # Propagate nothing across the hole: drop the filter, start again when the IMU is back.
            self.counts["imu_gaps"] += 1
            self._events.append(TrackerEvent("imu_gap", t_ns, hole))
            self._eskf = None
            self._window.clear()
            self._ahrs = self._new_ahrs()  # as the handheld tracker: a fresh tilt after the hole
        if self._ahrs is not None and (self._ahrs.newest_t_ns is None or t_ns > self._ahrs.newest_t_ns):
            self._ahrs.push(t_ns, gyro, accel)
        self._window.append((t_ns, gyro, accel))
        while self._window[0][0] < t_ns - self._gravity_ns:
            self._window.popleft()
        prev, self._prev = self._prev, (t_ns, gyro, accel)
        # pseudo-updates of this sample, decided on every sample from the first one (as offline)
        zupt = nhc = False
        if self._standing is not None:
            still = self._standing.push(t_ns, gyro, accel)  # the detector sees every sample
            zupt = self._zupt_slots.tick(t_ns) and still
        if self._nhc_slots is not None:
            nhc = self._nhc_slots.tick(t_ns)
        if self._eskf is None:
            return self._try_init(t_ns)
        if self.fusion_config.imu_input == "mean":
            omega, f = 0.5 * (prev[1] + gyro), 0.5 * (prev[2] + accel)
        else:
            omega, f = gyro, accel
        arrived = []
        while self._pending and self._pending[0].fix.arrival_t_ns <= t_ns:
            arrived.append(self._pending.popleft())
        state = self._eskf.step(t_ns, omega, f, zero_velocity=bool(zupt), nonholonomic=bool(nhc),
                                fixes=[p.fix for p in arrived])
        for p in arrived:
            self.counts["fixes_fused"] += 1
            self._events.append(TrackerEvent("fix_fused", t_ns, p.fix, p.frame_t_ns))
        return self._estimate(state)

    # -- internals -----------------------------------------------------------------------------
    def _new_ahrs(self):
        """The replay's AHRS on the IMU stream (``pdr.online.OnlinePdr``, attitude only: its steps
        are never asked for), when the VLP takes a gravity prior; else None."""
        if self._gravity is None or not self._gravity.enabled:
            return None
        from pdr.config import PdrConfig
        from pdr.online import OnlinePdr

        return OnlinePdr(self._pdr_config or PdrConfig(), buffer_s=6.0)

    def _try_init(self, t_ns: int) -> Estimate | None:
        """``run_fused``'s start: the first IMU sample at or after the fix's arrival (and its
        instant), attitude from the mean specific force of the gravity window."""
        ready = [p for p in self._pending if max(p.fix.arrival_t_ns, p.fix.t_ns) <= t_ns]
        if not ready or t_ns - self._window[0][0] < self._gravity_ns - self._init_slack_ns:
            return None  # no fix yet, or (after an IMU hole) the gravity window is still filling
        first = ready[-1]  # the newest fix that has arrived (at start-up: the only one)
        while self._pending and self._pending[0] is not first:
            self._pending.popleft()  # older fixes describe instants before the filter starts
        self._pending.popleft()
        accel_mean = np.mean([a for _, _, a in self._window], axis=0)
        gyro_mean = np.mean([g for _, g, _ in self._window], axis=0)
        state0 = self._initial_state(first.fix, t_ns, accel_mean, gyro_mean, self.fusion_config)
        self._eskf = self._Eskf(self.imu_model, self.fusion_config, state0)
        self.counts["filter_inits"] += 1
        self.counts["fixes_fused"] += 1
        self._events.append(TrackerEvent("filter_init", t_ns, first.fix, first.frame_t_ns))
        self._events.append(TrackerEvent("fix_fused", t_ns, first.fix, first.frame_t_ns))
        return self._estimate(state0)

    @staticmethod
    def _estimate(state) -> Estimate:
        nom = state.nominal
        return Estimate("fused", int(nom.t_ns), nom.p_m, nom.R_world_from_body, state.P[0:3, 0:3])
