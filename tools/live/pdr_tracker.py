"""The live tracker of ``--motion handheld``: the PDR-propagated filter of the offline replay on streams.

Offline, ``fusion.pdr_filter.run_pdr_fused`` walks the steps of ``pdr.tracker.run_pdr`` in time
order: before each step (instant t_k) it applies the fixes with t_fix <= t_k (gated update,
re-anchoring after ``max_consecutive_rejections``), then predicts the step.  Live, steps come
from ``pdr.online.OnlinePdr`` (the same detector on a ring buffer; a step is final
``final_lag_s`` after its peak) and fixes from the VLP worker (in the order of their t_ns,
~0.5 s + solve time after the instant they describe).  ``PdrLiveTracker`` keeps

- a CHECKPOINT: the filter state after every event (fix or final step) up to the horizon
  H = min(step horizon of ``OnlinePdr``, fix horizon) -- the fix horizon is the newest VLP
  result's instant, or ``max_fix_delay_s`` before the newest frame when results stall (the IMU
  clock instead of the frames' when the camera is silent) -- no event before H can still
  come, so the checkpoint is what ``run_pdr_fused`` computes at H, up to rounding;
- the events after H (received fixes, final steps) and the provisional steps, replayed from the
  checkpoint in ``run_pdr_fused``'s order whenever one of them changes: the HEAD state.
  Replaying costs ``predict_step`` / ``update_position`` per event (a few per second of lag).

A fix describing an instant before H (a solve that took longer than ``max_fix_delay_s`` minus
half a window) is "late": it is applied at H, where offline would have applied it earlier
(counted).

Output: one ``Estimate`` ("fused") per IMU sample from the first fix on, the head state plus the
walk since the instant it describes (``output_delay_s`` D = 0, the default; in time at the
step speed with the walk model live, the default since session 14, else a fraction of a step),
or the knots interpolated at t - D (D > 0): ``tools.live.pdr_estimate`` (the formulas).

Fixes are applied as ``fusion.pdr_filter.PdrFilter`` applies them (``apply_fix`` and its bookkeeping).

Start and IMU holes: the filter starts at the newest fix received once the AHRS has its tilt
(``run_pdr_fused``'s start: x = [fix xy, 0, 1], the fix yaw as the heading at the AHRS's first
sample, shifted by the heading error at the fix's instant when it exceeds 5 deg as in
``fusion.pdr_filter.start_pdr``).  An IMU hole of at most ``TrackerConfig.max_imu_bridge_s`` (1 s)
is BRIDGED (``_bridge``, docs/live.md "IMU holes").  A longer one drops the filter and the IMU
buffer; it starts again like that at a fix after the hole that agrees with the fix before it
(``fusion.pdr_holes.anchors_after_long_hole``, the offline re-anchoring's rule); meanwhile the
estimates are the fixes themselves (runner).  Frame holes restart the VLP window (``VlpFeed``).

Gravity prior (``VlpConfig.gravity_sigma_rad``, the tracker's joint VLP): before each frame the
VLP gets the up vector and window rotation of ``OnlinePdr.attitude_at`` at the replay's
instants (``tools.live.gravity``); None until the AHRS has its tilt.

``committed_steps()`` returns the checkpointed state after every step: the rows of
``run_pdr_fused``'s ``step_state`` for the same steps and fixes (tests/test_live_pdr.py).

The ported switches of session 4's walk model (``live_switches``: ``split_steps_at_fixes``,
``stop_model``; both on by default since session 14) and session 5's delayed output
(``output_delay_s`` > 0, ``tools.live.pdr_output``): docs/live.md, "The PDR tracker's switches
and delayed output".  The event records and their order: ``tools.live.pdr_events``; the replay,
commit and stop-model step bookkeeping as pure functions: ``tools.live.pdr_replay``.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from datasets.errors import ConfigError
from datasets.frames import euler_ypr_from_matrix, wrap_angle_rad
from datasets.records import CameraModel, ImuModel, PoseMeasurement, Room
from fusion.config import FusionConfig
from tools.live.gravity import GravityFeed
from tools.live.pdr_live_config import MAX_OUTPUT_DELAY_S, PdrLiveConfig  # noqa: F401 (re-exported)
from tools.live.pdr_estimate import head_estimate, head_event_instant, is_knot, knot_arrays, knot_estimate
from tools.live.pdr_output import AttitudeHistory, KnotHistory, quat_to_matrix
from tools.live.pdr_replay import (fix_horizon, head_step_and_z, n_committable, replay, still_now,
                                   stop_aware_split)
from tools.live.pdr_state import (LIVE_PORTED, LIVE_UNSUPPORTED, FilterSetup,  # noqa: F401 (re-exported)
                                  PdrState, anchors_after_long_hole, hold_after_fixes, hole_fill,
                                  hole_inflation, hole_turn_bound_rad_s, live_filter_config, rot_z, start_state)
from tools.live.pdr_events import (FIX, HOLE, STEP, OUTCOME_COUNT, DoneEvent, FixEntry, HoleEntry, LiveStep,
                                   events_in_order, split_steps, walk_over_hole)
from tools.live.tracker import Estimate, TrackerConfig, TrackerEvent, VlpFeed


# ---- which parts of the offline filter run live (tools.live.pdr_state) ----------------------

# ``PdrFilterConfig`` switches the live tracker does not run: ``live_filter_config`` sets them
# off and ``PdrLiveTracker.stats()["filter_off_live"]`` names the ones a configuration asked for
# (never ignored silently).  ``smoother`` is not causal.  ``LIVE_PORTED`` are ported to the
# checkpoint / head replay and run live when named in ``PdrLiveConfig.live_switches``.  ``fix_knots`` shapes the delayed output
# (``output_delay_s`` > 0: its knots, as offline); the undelayed output is the head state,
# fixes after the last step included, plus the extrapolated fraction of a step (``pdr_estimate``).  The heading-rate state
# (``heading_rate_walk_rad_s_per_sqrt_s``) and the fix-bias states (``fix_bias_sigma_m``,
# ``fix_heading_bias_sigma_rad``) always run live (``start_state``, ``predict_step``, ``apply_fix``);
# the AHRS yaw scale state (``heading_scale_sigma``) does not (``LIVE_UNSUPPORTED``).


class PdrLiveTracker:
    """``LiveTracker`` (tools.live.tracker protocol) on the PDR-propagated filter (module docstring).

    ``vlp=False`` builds it without a VLP stage: fixes then come through ``on_fix`` only (tests,
    or fixes from another source)."""

    def __init__(self, room: Room | None, camera: CameraModel | None, imu_model: ImuModel | None = None, *,
                 vlp_config: Any = None, pdr_config: Any = None, pdr_filter_config: Any = None,
                 config: TrackerConfig | None = None, live: PdrLiveConfig | None = None, vlp: bool = True):
        from fusion.pdr_filter import PdrFilterConfig
        from pdr.config import PdrConfig
        from pdr.online import OnlinePdr

        self.config = config or TrackerConfig()
        self.live = live or PdrLiveConfig()
        self.pdr_config = pdr_config or PdrConfig()
        self.requested_filter_config = pdr_filter_config or PdrFilterConfig()
        self.filter_config, self.filter_off_live = live_filter_config(self.requested_filter_config,
                                                                      self.live.live_switches)
        self._OnlinePdr = OnlinePdr
        self._pdr = self._new_pdr()
        self._still = self._new_still()
        self._raw: deque[LiveStep] = deque(maxlen=512)  # stop model: final PDR steps (room frame)
        self._feed = self._gravity = None
        if vlp:
            if room is None or camera is None:
                raise ConfigError("PdrLiveTracker with VLP needs a room and a camera model")
            from tools.live.vlp_stage import VlpStage
            from tools.pipeline import tracker_vlp_config

            vcfg = replace(vlp_config or tracker_vlp_config(), hop=self.config.vlp_hop)
            self.vlp_config = vcfg
            self._gravity = GravityFeed(vcfg, camera.rate_hz)  # the replay's set_gravity feed
            self._feed = VlpFeed(VlpStage(room, camera, vcfg, mode=self.config.vlp_mode, hop=self.config.vlp_hop),
                                 camera.rate_hz, self.config.max_frame_gap_periods)
        self._events: list[TrackerEvent] = []
        self._prev_t: int | None = None
        self._prev_sample: tuple[np.ndarray, np.ndarray] | None = None  # (gyro, accel) at _prev_t
        self._dt_ns: deque[int] = deque(maxlen=64)  # recent sample intervals (a bridged hole's fill rate)
        self._holes: list[HoleEntry] = []  # bridged holes after the checkpoint
        self._hole_spans: deque[tuple[int, int]] = deque(maxlen=64)  # (last sample before, first after)
        self._restart_t: int | None = None  # first IMU sample after the last hole (None: start-up)
        self._waiting: deque[tuple[PoseMeasurement, int | None]] = deque()  # fixes before the start
        self._held: tuple = (None, 0)  # ``fusion.pdr_holes.hold_after_fixes`` (fix, n held) since a long hole
        self._last_fix: PoseMeasurement | None = None
        self._last_result_t: int | None = None
        self._last_frame_t: int | None = None
        self._late_examples: list[dict] = []
        self._setup: FilterSetup | None = None
        self._ck: PdrState | None = None
        self._fixes: list[FixEntry] = []  # received after the checkpoint, by (t_ns, seq)
        self._steps: list[LiveStep] = []  # final, after the checkpoint
        self._provisional: list[LiveStep] = []
        self._seq = 0
        self._z_committed: deque[float] = deque(maxlen=self.live.max_z_values)
        self._committed: deque[tuple[int, np.ndarray]] = deque(maxlen=self.live.max_committed_steps)
        self._head: PdrState | None = None
        self._cache: list[DoneEvent] = []
        self._head_step: LiveStep | None = None
        self._last_committed_step: LiveStep | None = None
        self._unannounced: list[FixEntry] = []
        self._head_z = float("nan")
        self._still_now = False
        # the undelayed output's walk in time (tools.live.pdr_estimate): the first still output's
        # instant while the stop model finds the phone still, the newest committed step's or applied
        # fix's instant, the PDR's latest step's speed (m/s)
        self._still_since: int | None = None
        self._ck_event_t: int | None = None
        self._walk_speed = 0.0
        self._restart_pose: Estimate | None = None  # ``start_pose``: the newest pose before an unbridged hole
        self._start_fix: PoseMeasurement | None = None  # ``start_pose``: the last stand-in fix
        self._hole_ns = 0  # the last unbridged IMU hole (``start_pose``: a restart's uncertainty)
        # (room yaw [rad], its variance) of the newest pose before an unbridged hole, the hole's
        # turn included: the start yaw of a restart at a fix without attitude (``_restart_yaw``)
        self._restart_heading: tuple[float, float] | None = None
        self._position_only_checked: int | None = None  # the newest waiting fix at the last ``_position_only_yaw``
        # delayed output (output_delay_s > 0, tools.live.pdr_output)
        self._delay_ns = int(round(self.live.output_delay_s * 1e9))
        self._knots = KnotHistory()
        self._att = AttitudeHistory()
        self._t0: int | None = None  # the filter's start (the first knot)
        self._head_version = 0
        self._knot_arrays: tuple | None = None
        self._awaiting_output: deque[FixEntry] = deque()  # fused, the output not yet at their instant
        self._dirty = False
        self._since_update = 0
        self._R_ahrs: np.ndarray | None = None
        self._q_ahrs: np.ndarray | None = None
        self._update_ms: deque[float] = deque(maxlen=2000)
        self.counts = {"imu": 0, "frames": 0, "vlp_results": 0, "fixes": 0, "fixes_fused": 0, "fixes_dropped": 0,
                       "fixes_late": 0, "fixes_accepted": 0, "fixes_gated": 0, "fixes_reanchored": 0,
                       "fixes_tilt_rejected": 0, "fixes_unsplit": 0,
                       "steps_final": 0, "imu_gaps": 0, "imu_bridged": 0, "imu_fill_samples": 0,
                       "steps_in_holes": 0, "frame_gaps": 0, "filter_inits": 0,
                       "output_interpolated": 0, "output_extrapolated": 0, "start_pose_fixes": 0}

    def _new_still(self):
        if not self.filter_config.stop_model:
            return None
        from fusion.pdr_online_stops import OnlineStill

        return OnlineStill(self.filter_config)

    def _new_pdr(self):
        return self._OnlinePdr(self.pdr_config, buffer_s=self.live.buffer_s, final_lag_s=self.live.final_lag_s,
                               rate_hz=self.live.detector_rate_hz)

    # -- protocol ----------------------------------------------------------------------------
    def drain_events(self) -> list[TrackerEvent]:
        events, self._events = self._events, []
        return events

    def stats(self) -> dict:
        from fusion.pdr_filter import state_layout

        upd = np.asarray(self._update_ms)
        out = {**self.counts, "motion": "handheld", "tracking": self._ck is not None,
               "pending_fixes": len(self._fixes), "pending_steps": len(self._steps),
               "provisional_steps": len(self._provisional), "vlp_mode": self.config.vlp_mode,
               "vlp_hop": self.config.vlp_hop,
               "pdr_update_ms_p50": float(np.median(upd)) if len(upd) else None,
               "pdr_update_ms_max": float(upd.max()) if len(upd) else None,
               "late_fix_examples": list(self._late_examples), "filter_off_live": list(self.filter_off_live),
               "filter_states": state_layout(self.filter_config).n,
               # the published pose describes t - output_delay_s (latency = the delay + processing)
               "output_delay_s": self.live.output_delay_s}
        if self._feed is not None:
            out.update(self._feed.stats())
            out.update(self._gravity.stats())
        return out

    def close(self) -> None:
        if self._feed is not None:
            self._feed.close()

    def poll(self) -> None:
        if self._feed is None:
            return
        for result, frame_t_ns in self._feed.take():
            self.counts["vlp_results"] += 1
            self._events.append(TrackerEvent("vlp", int(result.t_ns), result, frame_t_ns))
            self._last_result_t = max(self._last_result_t or int(result.t_ns), int(result.t_ns))
            if result.measurement is not None:
                self.on_fix(result.measurement, frame_t_ns)

    @property
    def last_poi_means(self) -> tuple[np.ndarray, dict] | None:
        """The newest frame's POI means and their settings, for the logs (``VlpFeed``); None
        without a camera or before a frame."""
        return None if self._feed is None else self._feed.last_poi_means

    def on_frame(self, t_ns: int, image: np.ndarray) -> Estimate | None:
        self.counts["frames"] += 1
        self._last_frame_t = int(t_ns)
        if self._feed is not None:
            gravity = self._gravity.inputs(self._pdr, int(t_ns))  # the online AHRS (tools.live.gravity)
            gap = self._feed.push(int(t_ns), image, gravity)
            if gap is not None:
                self.counts["frame_gaps"] += 1
                self._events.append(TrackerEvent("frame_gap", int(t_ns), gap, int(t_ns)))
        self.poll()
        return self.current()

    # an external fix without sigma (tools.live.tracker protocol): the replay's for vlp0
    default_fix_sigma_m = FusionConfig.default_position_sigma_m

    def on_fix(self, fix: PoseMeasurement, frame_t_ns: int | None = None) -> None:
        """A fix (in t_ns order, as the VLP worker delivers them) for the filter."""
        self.counts["fixes"] += 1
        t = int(fix.t_ns)
        self._last_result_t = max(self._last_result_t or t, t)
        if self._last_fix is None or t >= self._last_fix.t_ns:
            self._last_fix = fix
        if self._ck is None:
            self._waiting.append((fix, frame_t_ns))
            while len(self._waiting) > self.config.max_pending_fixes:
                self._drop(*self._waiting.popleft())
            return
        if t <= self._ck.t_ns:
            self.counts["fixes_late"] += 1
            if len(self._late_examples) < 5:  # ms behind the checkpoint / newest IMU / newest frame
                self._late_examples.append({k: round((v - t) * 1e-6, 1) for k, v in (
                    ("checkpoint", self._ck.t_ns), ("imu", self._pdr.newest_t_ns or t),
                    ("frame", self._last_frame_t or t), ("result", self._last_result_t or t))})
            t = self._ck.t_ns
        c = self.filter_config
        needs_ahrs = (getattr(c, "max_tilt_error_rad", None) is not None
                      or getattr(c, "fix_heading_sigma_floor_rad", None) is not None)
        entry = FixEntry(t, self._seq, fix, frame_t_ns, self._ahrs_room_at(int(fix.t_ns)) if needs_ahrs else None)
        self._seq += 1
        self._fixes.append(entry)
        self._unannounced.append(entry)
        self._fixes.sort(key=lambda e: (e.t_ns, e.seq))
        self._dirty = True
        if len(self._fixes) > self.live.max_pending_fixes:  # bounded: commit up to the oldest
            if self.filter_config.split_steps_at_fixes:  # before its step is final: not split
                self._fixes[0] = replace(self._fixes[0], unsplit=True)
                self.counts["fixes_unsplit"] += 1
            self._commit(max(self._fixes[0].t_ns, self._ck.t_ns + 1))

    def current(self) -> Estimate | None:
        if self._ck is not None and self._head is not None and self._prev_t is not None:
            return self._estimate(self._prev_t, count=False)
        fix = self._last_fix
        if fix is None:
            return None
        return Estimate.from_fix(fix)

    def on_imu(self, t_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> Estimate | None:
        t_ns = int(t_ns)
        self.counts["imu"] += 1
        self.poll()
        hole = None if self._prev_t is None else t_ns - self._prev_t
        if hole is not None and hole > self.config.max_imu_gap_s * 1e9 and self.config.bridges(hole):
            self._bridge(t_ns, np.asarray(gyro_rad_s, dtype=float), np.asarray(accel_m_s2, dtype=float))
        elif hole is not None and hole > self.config.max_imu_gap_s * 1e9:
            self.counts["imu_gaps"] += 1
            self._events.append(TrackerEvent("imu_gap", t_ns, hole))
            self._hole_ns = int(hole)
            self._reset(t_ns, np.asarray(gyro_rad_s, dtype=float))
        elif hole is not None and hole <= 0:
            return None  # out of order or repeated: the buffer needs increasing time
        elif hole is not None:
            self._dt_ns.append(hole)
        self._prev_t = t_ns
        self._prev_sample = (np.asarray(gyro_rad_s, dtype=float), np.asarray(accel_m_s2, dtype=float))
        self._pdr.push(t_ns, gyro_rad_s, accel_m_s2)
        self._since_update += 1
        if self._ck is None:
            if self.live.start_pose is not None and not self._waiting and self._pdr.ready:
                self._start_at_pose(t_ns)
            if not self._try_start():
                return None
        elif self._since_update >= self.live.update_every:
            self._update()
        if self._dirty:
            self._replay()
        est = self._estimate(t_ns)
        for e in self._unannounced:  # the pose just made includes them: latency ends here
            self.counts["fixes_fused"] += 1
            self._events.append(TrackerEvent("fix_fused", t_ns, e.fix, e.frame_t_ns))
            if self._delay_ns:
                self._awaiting_output.append(e)
        self._unannounced = []
        while self._awaiting_output and self._awaiting_output[0].fix.t_ns <= t_ns - self._delay_ns:
            e = self._awaiting_output.popleft()  # the delayed output reached the fix's instant
            self._events.append(TrackerEvent("fix_output", t_ns, e.fix, e.frame_t_ns))
        return est

    # -- internals ---------------------------------------------------------------------------
    def _drop(self, fix: PoseMeasurement, frame_t_ns: int | None) -> None:
        self.counts["fixes_dropped"] += 1
        self._events.append(TrackerEvent("fix_dropped", int(fix.t_ns), fix, frame_t_ns))

    def _bridge(self, t_ns: int, gyro: np.ndarray, accel: np.ndarray) -> None:
        """An IMU hole of at most ``max_imu_bridge_s`` before the sample ``t_ns`` (docs/live.md "IMU
        holes"): the filter is kept.  The step detector's buffer gets samples at the recent rate
        (``detector_rate_hz``, else the median of the last 64 intervals) over the hole -- specific
        force linear between the samples around it (monotone: no peak of its own, but the
        low-pass can put one inside), gyro linear too (``imu_bridge_gyro`` "interpolate": the
        rate held, as the offline AHRS's one trapezoid step over the hole) or zero (the AHRS holds
        its attitude) -- so the detector's filters and the AHRS chunks stay on an even grid;
        steps with a peak inside the hole are dropped (``_update``: none is invented), and a HOLE
        event at the sample before it (replayed in order with the fixes and steps) predicts the
        walk over it and inflates the covariance (``apply_hole``)."""
        t0, (g0, a0) = int(self._prev_t), self._prev_sample
        hole = t_ns - t0
        self.counts["imu_bridged"] += 1
        self._events.append(TrackerEvent("imu_bridge", t_ns, hole))
        rate_hz = self.live.detector_rate_hz
        dt = int(round(1e9 / rate_hz)) if rate_hz else (int(np.median(self._dt_ns)) if self._dt_ns else hole)
        fill = hole_fill(t0, g0, a0, t_ns, gyro, accel, dt, self.config.imu_bridge_gyro)
        for t, g, a in fill:
            self._pdr.push(t, g, a)
        self.counts["imu_fill_samples"] += len(fill)
        self._hole_spans.append((t0, t_ns))
        if self._ck is not None:
            length, heading = self._walk_over(t0, hole)
            self._holes.append(HoleEntry(max(t0, int(self._ck.t_ns)), hole, length, heading,
                                         hole_turn_bound_rad_s(self.config.imu_bridge_gyro)))
            self._dirty = True

    def _walk_over(self, t0: int, hole_ns: int) -> tuple[float, float]:
        """``pdr_events.walk_over_hole`` of the steps detected so far; (0, 0) while the stop
        model finds the phone still."""
        if self._still_now:
            return 0.0, 0.0
        steps = self._steps + self._provisional + list(self._raw)
        if self._last_committed_step is not None:
            steps.append(self._last_committed_step)
        return walk_over_hole(steps, t0, hole_ns, self.pdr_config.steps.max_step_interval_s)

    def _in_hole(self, t_ns: int) -> bool:
        return any(a < t_ns < b for a, b in self._hole_spans)

    def _reset(self, t_ns: int, gyro_after: np.ndarray | None = None) -> None:
        """Drop the filter and the IMU buffer (an IMU hole): start again at a fix (``_try_start``).
        ``gyro_after``: the first sample's gyro after the hole, for the yaw the restart starts at
        (``_restart_heading``: the newest pose's yaw before the hole, turned on over it as a bridge's
        fill turns, ``imu_bridge_gyro``: "interpolate" the mean of the yaw rates around it x the
        hole, "zero" none; its variance that of the pose plus ``hole_inflation``'s for that fill)."""
        self._restart_heading = None
        if self._head is not None and self._R_ahrs is not None:
            before = self._head_estimate(self._prev_t, self._R_ahrs, self._q_ahrs, undelayed=True)
            if self.live.start_pose is not None:
                self._restart_pose = before
            hole_s = self._hole_ns * 1e-9
            turn = 0.0
            if self.config.imu_bridge_gyro == "interpolate" and gyro_after is not None and self._prev_sample is not None:
                R = before.R_world_from_body
                turn = 0.5 * hole_s * float((R @ self._prev_sample[0])[2] + (R @ gyro_after)[2])
            var_turn = hole_inflation(hole_s, hole_turn_bound_rad_s(self.config.imu_bridge_gyro))[1]
            self._restart_heading = (float(euler_ypr_from_matrix(before.R_world_from_body)[0]) + turn,
                                     float(self._head.P[2, 2]) + var_turn)
        self._held = hold_after_fixes((None, 0), [e.fix for e in self._fixes] + [f for f, _ in self._waiting],
                                      self.filter_config, self._prev_t)  # (fix, n held) since the hole's start
        self._pdr = self._new_pdr()
        self._still = self._new_still()
        self._raw.clear()
        for e in self._unannounced:
            self._drop(e.fix, e.frame_t_ns)
        self._ck = self._head = self._setup = self._head_step = self._last_committed_step = None
        self._fixes, self._steps, self._provisional, self._unannounced, self._cache = [], [], [], [], []
        self._holes = []
        self._hole_spans.clear()
        self._committed.clear()
        self._knots.clear()
        self._att.clear()
        self._t0, self._knot_arrays = None, None
        self._still_since, self._ck_event_t, self._walk_speed = None, None, 0.0
        self._awaiting_output.clear()
        while self._waiting:
            self._drop(*self._waiting.popleft())
        self._z_committed.clear()
        self._restart_t = t_ns
        self._R_ahrs = self._q_ahrs = None
        self._dirty = False

    def _ahrs_room_at(self, t_ns: int) -> np.ndarray | None:
        """Room-frame AHRS attitude at the first sample at or after ``t_ns`` (clamped to the
        buffer), as ``PdrFilter.ahrs_at``."""
        R = self._pdr.attitude_at(t_ns)
        if R is None or self._setup is None:
            return None
        return rot_z(self._setup.yaw0_rad) @ R

    def _position_only_yaw(self) -> float | None:
        """``PdrFilterConfig.position_only_start_m`` (fixes without attitude): the yaw that turns
        the AHRS frame onto the room, from the PDR steps in the buffer and the fixes waiting since
        the first (``fusion.pdr_start.position_only_start``, as ``run_pdr_fused`` starts), once
        the walk since the first is long enough; None before (checked again at each new fix)."""
        from fusion.pdr_start import position_only_start

        newest = int(self._waiting[-1][0].t_ns)
        if newest == self._position_only_checked:
            return None
        self._position_only_checked = newest
        steps = self._pdr.buffer_steps()  # (not ``update``: the start's first update reports them)
        if not len(steps):
            return None
        from pdr.tracker import step_displacements

        d = step_displacements(steps.length_m, steps.heading_rad)
        t = np.concatenate([[int(self._pdr.oldest_t_ns)], np.asarray(steps.t_ns, np.int64)])
        xy = np.vstack([np.zeros((1, 2)), np.cumsum(d, axis=0)])  # the track from yaw 0, AHRS frame
        fixes = [f for f, _ in self._waiting if f.t_ns >= t[0]]  # (older ones: before the buffer)
        got = position_only_start(t, xy, np.array([f.t_ns for f in fixes], np.int64),
                                  np.array([f.p_m[:2] for f in fixes]).reshape(-1, 2),
                                  self.filter_config.position_only_start_m)
        return None if got is None else got[1]

    def _restart_yaw(self) -> tuple[float | None, float | None]:
        """(theta, sigma) for a restart after an unbridged IMU hole at a fix without attitude:
        theta turns the new AHRS frame onto the room so that the phone's yaw at the first sample
        after the hole is the one ``_reset`` predicted over it, sigma its std, at most
        ``initial_sigma_heading_position_only_rad``.  (None, None) at
        the first start, or when a second hole came before the restart (the AHRS started again,
        the turn between is lost).  Before session 15 such a restart took yaw 0 of the new AHRS
        frame, an arbitrary heading."""
        if self._restart_t is None or self._restart_heading is None:
            return None, None
        R0 = self._pdr.attitude_at(int(self._restart_t))
        if R0 is None:
            return None, None
        yaw, var = self._restart_heading
        sigma = min(float(np.sqrt(var)), self.filter_config.initial_sigma_heading_position_only_rad)
        return float(wrap_angle_rad(yaw - euler_ypr_from_matrix(R0)[0])), sigma

    def _start_at_pose(self, t_ns: int) -> None:
        """``PdrLiveConfig.start_pose``: a stand-in fix at ``t_ns`` for ``_try_start``, with the
        AHRS's tilt and the given position and yaw (0.05 m, 0.05 rad), or after an unbridged IMU
        hole the newest pose before it (undelayed), its yaw turned on over the hole as ``_reset``
        predicts and then as the new AHRS turned (since session 15; an IMU-only walk with 1.2-s
        holes every ~6 s: yaw p90 162 -> 24 deg), its uncertainty grown by a walk of 1.5 m/s and a
        turn of 0.5 rad/s over the hole (the filter restarts there: no fix says otherwise)."""
        from datasets.frames import matrix_from_euler_ypr

        R_ahrs = self._pdr.attitude_at(t_ns)
        if R_ahrs is None:
            return
        _, pitch, roll = euler_ypr_from_matrix(R_ahrs)
        sigma_p, sigma_a = 0.05, 0.05
        last = self._restart_pose
        if self.counts["filter_inits"] == 0 or last is None or last.R_world_from_body is None:
            x, y, z, yaw_deg = self.live.start_pose
            p, yaw = np.array([x, y, z], float), np.radians(yaw_deg)
        else:
            p, yaw = last.p_m.copy(), float(euler_ypr_from_matrix(last.R_world_from_body)[0])
            theta, _ = self._restart_yaw()  # turned on over the hole (``_reset``), then as the new AHRS turned
            if theta is not None:
                yaw = float(wrap_angle_rad(theta + euler_ypr_from_matrix(R_ahrs)[0]))
            sigma_p += 1.5 * self._hole_ns * 1e-9
            sigma_a += 0.5 * self._hole_ns * 1e-9
            self._restart_t = None  # no fix to agree with: the stand-in starts it (``_try_start``)
        cov = np.diag([sigma_p**2] * 3 + [sigma_a**2] * 3)
        self._start_fix = PoseMeasurement(int(t_ns), int(t_ns), p, matrix_from_euler_ypr(yaw, pitch, roll), cov)
        self._waiting.append((self._start_fix, None))
        self.counts["start_pose_fixes"] += 1

    def _try_start(self) -> bool:
        """Start at the newest fix received once the AHRS has its tilt (after an IMU hole: one agreeing with
        the fix before it; with ``max_tilt_error_rad``: its tilt with the AHRS's, ``first_consistent_fix``)."""
        def drop(fix, frame_t):  # after a hole the fixes since its start are agreed with (``fusion.pdr_holes``)
            self._held = hold_after_fixes(self._held, [fix] if self._restart_t is not None else [], self.filter_config)
            self._drop(fix, frame_t)
        while self._waiting and self._restart_t is not None and self._waiting[0][0].t_ns < self._restart_t:
            drop(*self._waiting.popleft())
        if not self._waiting or not self._pdr.ready:
            return False
        theta = None
        if (self.filter_config.position_only_start_m is not None and self._restart_t is None
                and self._waiting[-1][0].R_world_from_body is None):
            theta = self._position_only_yaw()
            if theta is None:
                return False  # the fixes keep waiting (bounded: ``on_fix``) until the walk is long enough
        first, frame_t = self._waiting.pop()
        while self._waiting:
            drop(*self._waiting.popleft())
        R_fix = self._pdr.attitude_at(int(first.t_ns))  # AHRS frame (yaw of the first sample 0)
        sigma_heading = None
        if theta is None and first.R_world_from_body is None and R_fix is not None:
            theta, sigma_heading = self._restart_yaw()
        if theta is not None and R_fix is not None:
            from fusion.pdr_start import with_start_yaw

            sigma = self.filter_config.initial_sigma_heading_rad if sigma_heading is None else sigma_heading
            first = with_start_yaw(first, theta, R_fix, sigma)
        max_tilt = getattr(self.filter_config, "max_tilt_error_rad", None)
        if max_tilt is not None and first.R_world_from_body is not None and R_fix is not None:
            from fusion.pdr_filter import tilt_error_rad

            if tilt_error_rad(first.R_world_from_body, R_fix) > max_tilt:
                self._drop(first, frame_t)
                return False
        if self._restart_t is not None and not anchors_after_long_hole(*self._held, first, self.filter_config):
            drop(first, frame_t)
            return False
        self._ck, self._setup = start_state(first, self.filter_config, R_fix, self.pdr_config.right_axis_body,
                                            sigma_heading_rad=sigma_heading)
        self._restart_heading = None
        if theta is not None:  # the AHRS frame's yaw in the room, exactly (no start_state shift)
            self._setup = replace(self._setup, yaw0_rad=float(theta))
        self._t0 = self._ck_event_t = int(self._ck.t_ns)
        if self._delay_ns:
            self._knots.append(self._t0, self._ck.x, self._ck.P)
        self._z_committed.append(float(first.p_m[2]))
        self.counts["filter_inits"] += 1
        self.counts["fixes_fused"] += 1
        self.counts["fixes_accepted"] += 1
        self._events.append(TrackerEvent("filter_init", int(self._prev_t), first, frame_t))
        self._events.append(TrackerEvent("fix_fused", int(self._prev_t), first, frame_t))
        if self._delay_ns:
            self._awaiting_output.append(FixEntry(int(first.t_ns), -1, first, frame_t, None))
        self._update()
        self._replay()
        return True

    def _update(self) -> None:
        """AHRS chunk + step detection, new final steps into the events, commit, mark the head dirty."""
        t0 = time.perf_counter()
        self._since_update = 0
        steps = self._pdr.update()
        att = self._pdr.attitude()
        self._R_ahrs, self._q_ahrs = (None, None) if att is None else (att[1], att[2])
        if self._delay_ns:
            buf_att = self._pdr.buffer()[1]
            self._att.set(buf_att.t_ns, buf_att.q_wxyz)
        yaw0 = self._setup.yaw0_rad
        rows = [LiveStep(int(t), int(s), float(L), float(h) + yaw0, bool(f))
                for t, s, L, h, f in zip(steps.t_ns, steps.start_t_ns, steps.length_m, steps.heading_rad, steps.final)]
        if self._hole_spans:  # a peak inside a bridged hole is the fill's, not a step (_bridge)
            kept = [r for r in rows if not self._in_hole(r.t_ns)]
            self.counts["steps_in_holes"] += sum(r.final for r in rows) - sum(r.final for r in kept)
            rows = kept
        if rows:  # the undelayed output's walking speed (the PDR's own latest step)
            r = rows[-1]
            self._walk_speed = r.length_m / max((r.t_ns - r.start_t_ns) * 1e-9, 1e-3)
        horizon = self._pdr.final_horizon_t_ns()
        if self._still is not None:
            horizon = self._stop_aware(rows, horizon)
        else:
            for row in rows:
                if row.final and row.t_ns > self._ck.t_step_ns:  # run_pdr_fused: steps after the first fix
                    self._steps.append(row)
                    self.counts["steps_final"] += 1
            self._provisional = [r for r in rows if not r.final and r.t_ns > self._ck.t_step_ns]
        self._dirty = True
        if horizon is not None:
            self._commit(min(horizon, self._fix_horizon()))
        self._update_ms.append((time.perf_counter() - t0) * 1e3)

    def _stop_aware(self, rows: list[LiveStep], horizon: int | None) -> int | None:
        """``stop_model``: the steps after the checkpoint, final and provisional
        (``pdr_replay.stop_aware_split`` of the PDR steps and the still stretches found so far,
        ``fusion.pdr_online_stops.OnlineStill`` on the IMU buffer).  Returns the checkpoint's step horizon."""
        buf = self._pdr.buffer()[0]
        self._still.update(buf)
        self._still_now = still_now(buf, self.filter_config)
        for row in rows:
            if row.final:
                self._raw.append(row)
                self.counts["steps_final"] += row.t_ns > self._ck.t_step_ns
        if horizon is None:
            return None
        self._steps, self._provisional, h = stop_aware_split(list(self._raw), [r for r in rows if not r.final], horizon,
                                                             self._still, self._ck.t_step_ns, self._steps,
                                                             self.filter_config)
        return h

    def _prune_stop_history(self) -> None:
        """Forget PDR steps and still stretches that no longer bear on steps after the checkpoint:
        before the newest stretch that ended 10 s before the checkpoint's last step."""
        if self._still is None:
            return
        self._still.prune(self._ck.t_step_ns - 10_000_000_000)
        if self._still.closed and self._still.closed[0][1] < self._ck.t_step_ns - 10_000_000_000:
            a = self._still.closed[0][0]
            while self._raw and self._raw[0].t_ns < a:
                self._raw.popleft()

    def _fix_horizon(self) -> int:
        """``pdr_replay.fix_horizon``: no fix still to come describes an instant before this."""
        return fix_horizon(self._pdr.newest_t_ns, self._last_frame_t, self._last_result_t, self.live)

    def _replay(self) -> None:
        """The head: ``pdr_replay.replay`` of the events after the checkpoint."""
        events = events_in_order(self._fixes, self._steps + self._provisional, self._holes)
        standing = None if self._still is None else self._still.open_start_ns
        split_by = split_steps(events, self._last_committed_step, self.filter_config.split_steps_at_fixes, standing)
        self._head = replay(events, split_by, self._cache, self._ck, self._setup)
        self._head_step, self._head_z = head_step_and_z(self._cache, self._last_committed_step, self._z_committed)
        self._head_version += 1
        self._dirty = False

    def _commit(self, horizon_ns: int) -> None:
        """Make every event up to ``horizon_ns`` part of the checkpoint, for good (its states are
        the head's cached ones: the same functions on the same events in the same order)."""
        if self._ck is None or horizon_ns <= self._ck.t_ns:
            return
        if self._dirty:
            self._replay()
        n = n_committable(self._cache, horizon_ns, self.filter_config.split_steps_at_fixes)
        for done in self._cache[:n]:
            if self._delay_ns and is_knot(done, self.filter_config.fix_knots):
                self._knots.append(done.item.t_ns, done.state.x, done.state.P)
            if done.kind == FIX:
                self.counts[OUTCOME_COUNT[done.outcome]] += 1
                if done.outcome == "accepted":
                    self._z_committed.append(float(done.item.fix.p_m[2]))
            elif done.kind == STEP:
                self._committed.append((done.item.t_ns, done.state.x.copy()))
                self._last_committed_step = done.item
        self._ck_event_t = head_event_instant(self._cache[:n], self._ck_event_t)
        self._head_version += 1
        state = self._cache[n - 1].state if n else self._ck
        self._ck = replace(state, t_ns=max(state.t_ns, int(horizon_ns)))
        done_fixes = {id(d.item) for d in self._cache[:n] if d.kind == FIX}
        done_steps = {id(d.item) for d in self._cache[:n] if d.kind == STEP}
        done_holes = {id(d.item) for d in self._cache[:n] if d.kind == HOLE}
        del self._cache[:n]
        self._fixes = [e for e in self._fixes if id(e) not in done_fixes]
        self._steps = [st for st in self._steps if id(st) not in done_steps]
        self._holes = [h for h in self._holes if id(h) not in done_holes]
        lo = self._pdr.oldest_t_ns
        while self._hole_spans and lo is not None and self._hole_spans[0][1] < lo:
            self._hole_spans.popleft()  # out of the detector's buffer
        self._prune_stop_history()

    def _estimate(self, t_ns: int, count: bool = True) -> Estimate | None:
        """The output at the IMU sample ``t_ns``: without a delay the head state extrapolated
        (``_head_estimate``); with ``output_delay_s`` D the knots interpolated at t - D
        (``tools.live.pdr_estimate.knot_estimate``; None while t - D is before the filter's start)."""
        if not self._delay_ns:
            return self._head_estimate(t_ns, self._R_ahrs, self._q_ahrs, undelayed=True)
        t_q = int(t_ns) - self._delay_ns
        if self._t0 is None or t_q < self._t0:
            return None
        q_a = self._att.at(t_q)
        if q_a is None:
            q_a = self._q_ahrs
        self._knots.prune(t_q)
        est = knot_estimate(t_q, self._t0, self._knot_arrays_now(), q_a, self._head_z, self._setup,
                            self.filter_config.fix_sigma_floor_m)
        if est is None:  # after every knot: the undelayed rule at t - D
            self.counts["output_extrapolated"] += count
            return self._head_estimate(t_q, None if q_a is None else quat_to_matrix(q_a), q_a)
        self.counts["output_interpolated"] += count
        return est

    def _knot_arrays_now(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``pdr_estimate.knot_arrays`` of the committed knots and the head's, rebuilt when either changed."""
        key = (self._knots.version, self._head_version)
        if self._knot_arrays is None or self._knot_arrays[0] != key:
            self._knot_arrays = (key, *knot_arrays(self._knots.items(), self._cache, self.filter_config.fix_knots))
        return self._knot_arrays[1:]

    def _head_estimate(self, t_ns: int, R_ahrs: np.ndarray | None, q_ahrs: np.ndarray | None,
                       undelayed: bool = False) -> Estimate:
        """``pdr_estimate.head_estimate``.  The undelayed output (``undelayed``) with
        ``split_steps_at_fixes`` live walks on in time, and while the stop model finds the phone
        still its walk ends where the stop began (``stop_window_s`` before the first still
        output); otherwise, and for the delayed output's fallback after every knot (whose t_q is
        D in the past, where the phone's stillness now says nothing; the time rule there was
        measured worse: RMSE 0.155 against 0.116 m on the demo walk), in steps."""
        horizon = self.live.extrapolate_horizon_s if undelayed and self.filter_config.split_steps_at_fixes else None
        until = t_head = None
        if horizon is not None:
            if not self._still_now:
                self._still_since = None
            elif self._still_since is None:
                self._still_since = int(t_ns)
            if self._still_since is not None:
                until = self._still_since - int(self.filter_config.stop_window_s * 1e9)
            t_head = head_event_instant(self._cache, self._ck_event_t)
        return head_estimate(self._head, self._head_step, self._head_z, t_ns, R_ahrs, q_ahrs, self._setup,
                             max_steps=self.live.extrapolate_max_steps, still=self._still_now,
                             pdr_config=self.pdr_config, z_sigma_m=self.filter_config.fix_sigma_floor_m,
                             horizon_s=horizon, t_head_ns=t_head, speed_m_s=self._walk_speed, until_ns=until)

    def committed_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (K,), state after each committed step (K, 4), or (K, 5) with the heading-rate
        state) since the last (re)start."""
        if not self._committed:
            return np.zeros(0, np.int64), np.zeros((0, 5 if self.filter_config.heading_rate_walk_rad_s_per_sqrt_s
                                                        is not None else 4))
        t, x = zip(*self._committed)
        return np.array(t, np.int64), np.array(x)
