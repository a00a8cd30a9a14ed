"""Is the truth on the IMU's clock?  A check `refrec evaluate --recording REC` runs.

A truth from another system (a motion-capture log, a total station, a reference receiver)
carries that system's clock.  If its rows describe instants other than their stamps, every error
is measured against the wrong instant: an along-track error of |v| x offset that no estimator
can remove.  ``truth_clock`` reads the offset from the truth and the IMU alone (no estimator):

- a truth with attitude (``groundtruth``): its angular rate against the gyro
  (``fusion.time_offset.rate_time_offset``), valid for any motion;
- a position-only truth (``waypoints``, e.g. the ob-gins-vlp cart's): where its turns fall
  against the gyro's yaw rate about the vertical (``fusion.time_offset.heading_time_offset``, the
  gyro rotated by the replay's AHRS, ``pdr.tracker.ahrs_attitude``).  That assumes the body
  heads where it moves (a cart): for a handheld phone the sway fakes about +0.3 s (measured on
  the simulator), and its warning says what it assumes.  It needs at least ``MIN_CHORDS``
  chords: sparse waypoints (a surveyor's taps) give no clock.

The warning needs the offset to be ``WARN_OFFSET_S`` or more AND the cost at zero offset to be
``CLEAR_RATIO`` times the best one (a flat cost curve is no evidence).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from datasets.errors import ConfigError

WARN_OFFSET_S = 0.1  # at walking speed 0.1 s is 0.1 m along the track
CLEAR_RATIO = 1.5
MIN_CHORDS = 20  # position-only truth: fewer chords (sparse waypoints) give no clock
MIN_RATE_RAD_S = 0.05  # truth with attitude: only the intervals where it turns (3 deg/s) carry a clock
MIN_SPACING_S = {"rate": 0.02, "heading": 1.0}  # truth rows thinned to this spacing first


def _thin(t_ns: np.ndarray, min_spacing_s: float) -> np.ndarray:
    """Indices of rows at least ``min_spacing_s`` apart, from the first."""
    keep, last = [], None
    for i, t in enumerate(np.asarray(t_ns, dtype=np.int64)):
        if last is None or (t - last) * 1e-9 >= min_spacing_s:
            keep.append(i)
            last = t
    return np.asarray(keep, dtype=int)


def truth_clock(recording: Any) -> dict | None:
    """{"offset_s", "cost_at_zero", "cost", "unit", "n_intervals", "method", "source"} of the
    recording's truth (ground truth, else waypoints) against its IMU, or None when there is no
    IMU or too little truth to read a clock from.  ``offset_s``: a truth row stamped t describes
    the instant t + offset_s on the IMU's clock."""
    from fusion.time_offset import heading_time_offset, rate_time_offset

    imu = getattr(recording, "imu", None)
    if imu is None or len(imu) < 2:
        return None
    gt = getattr(recording, "groundtruth", None)
    if gt is not None and len(gt) >= 3:
        truth, source, method = gt, "groundtruth", "rate"
    else:
        truth, source, method = getattr(recording, "waypoints", None), "waypoints", "heading"
        if truth is None or len(truth) < 3:
            return None
    rows = _thin(truth.t_ns, MIN_SPACING_S[method])
    rows = rows[(truth.t_ns[rows] >= imu.t_ns[0]) & (truth.t_ns[rows] <= imu.t_ns[-1])]
    if len(rows) < 3:
        return None
    try:
        if method == "rate":
            clock = rate_time_offset(imu.t_ns, imu.gyro_rad_s, truth.t_ns[rows], truth.q_wxyz[rows],
                                     min_rate_rad_s=MIN_RATE_RAD_S)
        else:
            from pdr.tracker import ahrs_attitude

            R = ahrs_attitude(imu).R_world_from_body
            vertical_rate = np.einsum("nij,nj->ni", R, imu.gyro_rad_s)[:, 2]
            clock = heading_time_offset(imu.t_ns, vertical_rate, truth.t_ns[rows], truth.p_m[rows])
    except ConfigError:  # the truth neither moves nor turns: no clock to read
        return None
    if method == "heading" and clock.n_intervals < MIN_CHORDS:
        return None
    zero = int(np.argmin(np.abs(np.asarray(clock.grid_s))))
    return {"offset_s": clock.offset_s, "cost": round(clock.rms, 3),
            "cost_at_zero": round(clock.cost[zero], 3),
            "unit": "deg/s rms" if method == "rate" else "deg rms", "n_intervals": clock.n_intervals,
            "method": method, "source": source}


def clock_warning(clock: dict | None) -> str | None:
    """The line `refrec evaluate` prints when the truth looks off the IMU's clock, else None."""
    if clock is None or abs(clock["offset_s"]) < WARN_OFFSET_S:
        return None
    if clock["cost_at_zero"] < CLEAR_RATIO * clock["cost"]:
        return None
    basis = ("its angular rate against the gyro" if clock["method"] == "rate" else
             "its turns against the gyro, assuming the body heads where it moves")
    return (f"the truth ({clock['source']}) looks {clock['offset_s']:+.2f} s off the IMU's clock "
            f"({basis}: {clock['cost']:.2f} {clock['unit']} there, {clock['cost_at_zero']:.2f} at 0 s): "
            f"every error is measured at shifted instants, |v| x {abs(clock['offset_s']):.2f} s along the track")
