"""The stop model of ``fusion.pdr_stops`` on a stream (the live tracker, ``tools.live.pdr_tracker``).

``fusion.pdr_stops.still_intervals`` runs ``pdr.tracker.zero_velocity`` (accelerometer test
alone) over the whole recording.  Its flag at a sample depends on the samples within
``stop_window_s`` of it (the centred window of |a|: half a window each side; the gap closing:
half a window more) and, through the minimum duration, on whether its stretch lasts
``stop_min_duration_s``.  ``OnlineStill`` runs the same detector over a ring buffer of the
newest samples and keeps a sample's flag once it lies ``margin_s`` = stop_window_s +
stop_min_duration_s + 0.1 s inside both ends of the buffer: then the flag is the whole
recording's, and so are the stretches built from these flags (``intervals``); while the buffer
still holds the stream's first sample, that end is the recording's too (no margin there).

``final_horizon_ns`` says up to which instant the steps of ``stop_aware_steps`` no longer
change: not past the newest final PDR step nor the flags' horizon, not past the start of a
stretch still open (its end is unknown), not past the end of a stretch without a final step
after it (the hold step at its end exists only once a step follows), and not past the first
step after a stretch while the step after that, which sets its period
(``stop_accel_gain``), is not final and could still lie within ``stop_step_period_max_s``.
Pure functions under a small stateful class; they know no file format.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from datasets.records import ImuData
from fusion.pdr_filter import PdrFilterConfig


def still_flags(imu: ImuData, config: PdrFilterConfig) -> np.ndarray:
    """Per sample: does the phone not translate (``fusion.pdr_stops.still_intervals``'s test)."""
    from pdr.config import ZeroVelocityConfig
    from pdr.tracker import zero_velocity

    zv = ZeroVelocityConfig(window_s=config.stop_window_s, accel_std_max_m_s2=config.stop_accel_std_max_m_s2,
                            gyro_max_rad_s=1e9, min_duration_s=config.stop_min_duration_s)  # no gyro test
    return zero_velocity(imu, zv)


class OnlineStill:
    """``still_intervals`` over a stream of IMU buffers (module docstring).

    ``update(buffer)`` with the newest samples (consecutive calls overlapping by more than
    2 ``margin_s``); ``intervals()``: (M, 2) int64 [start, end] of the closed stretches, then the
    open one as [start, ``horizon_ns``] when the newest final flag is still; ``open_start_ns``."""

    def __init__(self, config: PdrFilterConfig, max_intervals: int = 10_000):
        self.config = config
        self.margin_ns = int((config.stop_window_s + config.stop_min_duration_s + 0.1) * 1e9)
        self.closed: deque[tuple[int, int]] = deque(maxlen=max_intervals)
        self.open_start_ns: int | None = None
        self.horizon_ns: int | None = None  # the flags are final up to this sample's instant
        self._last_still_ns: int | None = None
        self._first_ns: int | None = None  # the stream's first sample (its edge is the recording's)

    def update(self, imu: ImuData) -> None:
        t = np.asarray(imu.t_ns, dtype=np.int64)
        if len(t) < 3:
            return
        if self._first_ns is None:
            self._first_ns = int(t[0])
        lo = int(t[0]) if int(t[0]) == self._first_ns else int(t[0]) + self.margin_ns
        hi = int(t[-1]) - self.margin_ns
        sel = (t >= lo) & (t <= hi)
        if self.horizon_ns is not None:
            sel &= t > self.horizon_ns
        if not sel.any():
            return
        ts, flags = t[sel], still_flags(imu, self.config)[sel]
        for ti, f in zip(ts.tolist(), flags.tolist()):
            if f:
                if self.open_start_ns is None:
                    self.open_start_ns = ti
                self._last_still_ns = ti
            elif self.open_start_ns is not None:
                self.closed.append((self.open_start_ns, self._last_still_ns))
                self.open_start_ns = None
        self.horizon_ns = int(ts[-1])

    def intervals(self) -> np.ndarray:
        rows = list(self.closed)
        if self.open_start_ns is not None:
            rows.append((self.open_start_ns, self.horizon_ns))
        return np.array(rows, dtype=np.int64).reshape(-1, 2)

    def prune(self, before_ns: int) -> None:
        """Forget the closed stretches ending before ``before_ns`` but the newest of them (it
        bounds the deceleration leg of the next one: ``stop_aware_steps``' ``prev_end``)."""
        while len(self.closed) > 1 and self.closed[1][1] < before_ns:
            self.closed.popleft()


def final_horizon_ns(step_t_ns: np.ndarray, step_horizon_ns: int, still: OnlineStill,
                     config: PdrFilterConfig) -> int:
    """The instant up to which ``stop_aware_steps`` of the final PDR steps (``step_t_ns``, every
    step with a peak up to ``step_horizon_ns``) and ``still.intervals()`` is final (module
    docstring)."""
    if still.horizon_ns is None:
        return -(2**62)
    h = min(int(step_horizon_ns), int(still.horizon_ns))
    if still.open_start_ns is not None:
        h = min(h, int(still.open_start_ns))
    t = np.asarray(step_t_ns, dtype=np.int64)
    hi_ns = int(config.stop_step_period_max_s * 1e9)
    for _, b in still.closed:
        after = np.flatnonzero(t > b)
        if not len(after):
            h = min(h, int(b) - 1)
            break
        j = int(after[0])
        if config.stop_accel_gain is not None and j + 1 >= len(t) and step_horizon_ns < t[j] + hi_ns:
            h = min(h, int(t[j]) - 1)
    return h
