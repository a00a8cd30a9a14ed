"""The delayed live output of the handheld tracker (``PdrLiveConfig.output_delay_s``).

With a delay D > 0 the pose published when the IMU sample at t arrives describes the instant
t_q = t - D (its ``Estimate.t_ns`` is t_q): the filter's states at its knots -- the start, the
state after every step, and with ``PdrFilterConfig.fix_knots`` after every accepted fix (the
knots of ``fusion.pdr_filter.PdrFilter._trajectory``) -- interpolated linearly in time at t_q,

    x_xy(t_q), dpsi(t_q) = np.interp(t_q - t0, knot_t - t0, knot_x)   (as ``_trajectory``)
    R(t_q)               = Rz(yaw0 + dpsi(t_q)) R_ahrs(first sample at or after t_q)
    cov_xy(t_q)          = the knots' horizontal blocks interpolated the same way

so once the states up to the knot after t_q are committed it is the offline trajectory of the
same filter at t_q (the horizontal position, heading and covariance; the height is the median
of the accepted fixes' heights SO FAR, offline that of the whole run).  The knots come from
the committed states (``KnotHistory``) and the head's replayed events (final and provisional
steps, fixes after the checkpoint).  After the newest knot (t_q later than every detected step
and fix) the tracker falls back to its undelayed rule at t_q (head state + at most
``extrapolate_max_steps`` of a step; ``PdrLiveTracker._estimate``), counted as
"output_extrapolated".

There is no fused output while t - D is before the filter's start (the first D seconds after
it, and after each restart at an IMU hole): the runner shows the VLP fixes meanwhile.

The output is D late by construction: the pose for instant t_q is published at t_q + D +
processing.  The fix latency the runner measures (frame arrival -> the first pose whose filter
state includes the fix, ``fix_fused``) is the state's; the delayed pose reaches the fix's own
instant when t - D passes it (the ``fix_output`` event, measured as "frame_to_output").
"""
from __future__ import annotations

from collections import deque

import numpy as np

from fusion.pdr_filter import interpolate_knots as _interpolate


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """R(q) of a unit quaternion (w, x, y, z), Sola (2017) eq. 115."""
    w, x, y, z = q_wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def interpolate_knots(t_ns: int, t0_ns: int, knot_t_ns: np.ndarray, knot_x: np.ndarray,
                      knot_P: np.ndarray) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(p_xy, dpsi, cov_xy) at one instant ``t_ns`` between the knots: the offline output's own
    interpolation (``fusion.pdr_filter.interpolate_knots``, so the same knots give the same
    floats); None after the last knot, the first knot before it (clamped, as offline)."""
    if not len(knot_t_ns) or t_ns > knot_t_ns[-1]:
        return None
    xy, dpsi, cov = _interpolate([int(t_ns)], int(t0_ns), knot_t_ns, knot_x, knot_P)
    return xy[0], float(dpsi[0]), cov[0]


class KnotHistory:
    """The committed knots (t_ns, x, P_xy) the delayed output still needs: appended in time order
    as the checkpoint moves on, pruned to the last one at or before the oldest instant still to
    be output (bounded by ``maxlen`` too)."""

    def __init__(self, maxlen: int = 4096):
        self._knots: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=maxlen)
        self.version = 0  # bumped on every change (the tracker caches its knot arrays on it)

    def __len__(self) -> int:
        return len(self._knots)

    def clear(self) -> None:
        self._knots.clear()
        self.version += 1

    def append(self, t_ns: int, x: np.ndarray, P: np.ndarray) -> None:
        self._knots.append((int(t_ns), np.array(x[:3], float), np.array(P[:2, :2], float)))
        self.version += 1

    def prune(self, t_ns: int) -> None:
        """Keep the last knot at or before ``t_ns`` and every later one."""
        k = self._knots
        n = len(k)
        while len(k) >= 2 and k[1][0] <= t_ns:
            k.popleft()
        if len(k) != n:
            self.version += 1

    def items(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        return list(self._knots)


class AttitudeHistory:
    """The AHRS attitudes (AHRS frame) of the IMU buffer at the last AHRS chunk, for the
    delayed output's attitude at t_q (the first sample at or after it, clamped, as
    ``PdrFilter.ahrs_at``)."""

    def __init__(self) -> None:
        self.t_ns = np.zeros(0, np.int64)
        self.q_wxyz = np.zeros((0, 4))

    def set(self, t_ns: np.ndarray, q_wxyz: np.ndarray) -> None:
        self.t_ns, self.q_wxyz = np.asarray(t_ns, np.int64), np.asarray(q_wxyz, float)

    def clear(self) -> None:
        self.set(np.zeros(0, np.int64), np.zeros((0, 4)))

    def at(self, t_ns: int) -> np.ndarray | None:
        if not len(self.t_ns):
            return None
        i = int(np.clip(np.searchsorted(self.t_ns, int(t_ns)), 0, len(self.t_ns) - 1))
        return self.q_wxyz[i]
