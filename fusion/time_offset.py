"""A constant clock offset between the fixes and the IMU, estimated from the filter's innovations.

Fixes from another device carry that device's clock; the ob-gins-vlp runs stamp their 1 Hz
VLP fixes in whole seconds, so each run's fixes sit at an unknown sub-second phase from the
IMU.  A fix stamped ``t`` that describes the instant ``t + offset`` is a position the filter
compares against the wrong instant: an along-track error of |v| x offset.

``estimate_fix_time_offset`` replays the fused filter (``fusion.run.run_fused``) with every fix
moved by each candidate offset (``shift_fixes``: the instant described and the arrival alike)
and keeps the offset whose fixes agree best with the IMU-propagated track: the lowest sum of
the fixes' normalised innovation squared, each clipped at its gate threshold so that an
outlier fix counts once as "rejected" and not by how far off it is
(``innovation_cost``).  No ground truth is used.  The grid search is the maximum-likelihood
estimate up to the log-determinant of S, which hardly changes with the offset (the fixes'
covariance is the same; only the track moves); a filter state for the offset (Li and Mourikis
2014, OpenVINS' camera-IMU ``t_d``) would give the same information online.

This is an offline calibration: the offset comes from the whole recording, then the causal
filter runs with it.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from datasets.errors import ConfigError
from datasets.records import ImuData, ImuModel, PoseMeasurement

from .config import FusionConfig
from .run import run_fused

DEFAULT_GRID_S = tuple(float(x) for x in np.round(np.arange(-0.6, 0.6001, 0.05), 3))


@dataclass(frozen=True)
class TimeOffsetEstimate:
    """The chosen offset (s: a fix stamped t describes t + offset_s) and the cost curve."""

    offset_s: float
    grid_s: tuple[float, ...]
    cost: tuple[float, ...]  # ``innovation_cost`` per grid point
    n_scored: int  # fixes that entered the cost at the chosen offset


def shift_fixes(fixes: Sequence[PoseMeasurement], offset_s: float) -> list[PoseMeasurement]:
    """Every fix moved ``offset_s`` later (its instant and its arrival), nothing else changed."""
    d = int(round(float(offset_s) * 1e9))
    return [replace(f, t_ns=int(f.t_ns) + d, arrival_t_ns=int(f.arrival_t_ns) + d) for f in fixes]


def innovation_cost(logs) -> tuple[float, int]:
    """(sum over the fixes of min(NIS, gate threshold), how many) from a ``FusedResult.logs``;
    the fix that started the filter and fixes without a NIS (too old) are left out."""
    total, n = 0.0, 0
    for log in logs:
        if log.reason != "init" and np.isfinite(log.nis):
            total += min(float(log.nis), float(log.threshold))
            n += 1
    return total, n


def estimate_fix_time_offset(imu: ImuData, imu_model: ImuModel,
                             fixes: Sequence[PoseMeasurement], config: FusionConfig,
                             grid_s: Sequence[float] = DEFAULT_GRID_S) -> TimeOffsetEstimate:
    """The grid offset with the lowest ``innovation_cost`` of ``run_fused`` (module docstring).

    Ties go to the offset nearest zero.  Every grid point is one fused run over the recording.
    """
    grid = tuple(float(g) for g in grid_s)
    if not grid or not all(np.isfinite(grid)):
        raise ConfigError(f"time-offset grid must be finite seconds, got {grid_s!r}")
    costs, counts = [], []
    for g in grid:
        res = run_fused(imu, imu_model, shift_fixes(fixes, g), config)
        c, n = innovation_cost(res.logs)
        costs.append(c)
        counts.append(n)
    best = min(range(len(grid)), key=lambda k: (costs[k], abs(grid[k])))
    return TimeOffsetEstimate(grid[best], grid, tuple(costs), counts[best])


# -- the clock of a position track against the IMU, from headings ---------------------------------

HEADING_GRID_S = tuple(float(x) for x in np.round(np.arange(-1.5, 1.5001, 0.02), 3))


@dataclass(frozen=True)
class ClockFit:
    """A truth's clock against the IMU's: a row stamped t describes t + ``offset_s`` on the IMU
    clock.  ``rms`` is the residual there (deg for ``heading_time_offset``, deg/s for
    ``rate_time_offset``), ``cost`` the same per grid point, ``n_intervals`` the intervals used."""

    offset_s: float
    rms: float
    grid_s: tuple[float, ...]
    cost: tuple[float, ...]
    n_intervals: int


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(a, dtype=float)))


def _checked_grid(grid_s: Sequence[float], who: str) -> np.ndarray:
    grid = np.asarray(tuple(grid_s), dtype=float)
    if grid.size == 0 or not np.all(np.isfinite(grid)):
        raise ConfigError(f"{who}: the grid must be finite and non-empty, got {tuple(grid_s)}")
    return grid


def _best(grid: np.ndarray, cost: list[float], n: int) -> ClockFit:
    i = int(np.argmin(cost))
    return ClockFit(offset_s=float(grid[i]), rms=cost[i], grid_s=tuple(float(g) for g in grid),
                    cost=tuple(cost), n_intervals=int(n))


def heading_time_offset(t_ns: np.ndarray, yaw_rate_rad_s: np.ndarray, track_t_ns: np.ndarray,
                        track_xy_m: np.ndarray, *, grid_s: Sequence[float] = HEADING_GRID_S,
                        min_chord_m: float = 0.05) -> ClockFit:
    """The time offset of a position track (e.g. a ground truth at 1 Hz) against the IMU clock,
    from where its turns happen: no position error of any estimator enters.

    The chord between consecutive track rows i, i+1 points along the mean heading of the
    interval; on the IMU clock that is the integrated yaw rate averaged over
    [t_i + d, t_i+1 + d] plus a constant (the heading at the IMU's start) and a linear drift
    (a constant yaw-rate bias).  For each candidate offset d the wrapped residuals of the chords
    longer than ``min_chord_m`` get that constant and slope by least squares around their
    circular mean; the offset with the lowest rms residual wins.  For a vehicle whose body z
    is vertical (a cart) ``yaw_rate_rad_s`` is the gyro's z; otherwise the rate about the
    vertical.  The chord heading equals the interval's mean heading to second order in the
    turn over the interval, so the estimate is biased only where the track turns fast
    compared with its row rate.

    It assumes the body heads where it moves (a wheeled vehicle).  A handheld phone sways in
    yaw and sideways at half the step frequency a quarter period apart, which reads as a clock
    offset of about a quarter of that period (+0.24 to +0.34 s on the simulator's walks, whose
    truth is on the IMU's clock): use ``rate_time_offset`` where the truth has an attitude.
    """
    t = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    w = np.asarray(yaw_rate_rad_s, dtype=float)
    tt = (np.asarray(track_t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    p = np.asarray(track_xy_m, dtype=float)[:, :2]
    if len(t) < 2 or len(t) != len(w) or len(tt) != len(p) or len(tt) < 3:
        raise ConfigError("heading_time_offset needs >= 2 IMU samples with one rate each and "
                          ">= 3 track rows with one position each")
    grid = _checked_grid(grid_s, "heading_time_offset")
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    yaw_area = np.concatenate([[0.0], np.cumsum(0.5 * (yaw[1:] + yaw[:-1]) * np.diff(t))])
    dp = np.diff(p, axis=0)
    use = np.hypot(dp[:, 0], dp[:, 1]) > float(min_chord_m)
    if use.sum() < 3:
        raise ConfigError(f"heading_time_offset: only {int(use.sum())} track chords longer than "
                          f"{min_chord_m} m; the track must move")
    chord = np.arctan2(dp[use, 1], dp[use, 0])
    a0, b0 = tt[:-1][use], tt[1:][use]
    mid = 0.5 * (a0 + b0)
    design = np.column_stack([np.ones_like(mid), mid - mid.mean()])
    cost = []
    for d in grid:
        a, b = a0 + d, b0 + d
        mean_yaw = (np.interp(b, t, yaw_area) - np.interp(a, t, yaw_area)) / (b - a)
        r = _wrap(chord - mean_yaw)
        r = _wrap(r - np.angle(np.mean(np.exp(1j * r))))  # around the circular mean
        coef, *_ = np.linalg.lstsq(design, r, rcond=None)
        cost.append(float(np.degrees(np.sqrt(np.mean(_wrap(r - design @ coef) ** 2)))))
    return _best(grid, cost, use.sum())


def rate_time_offset(t_ns: np.ndarray, gyro_rad_s: np.ndarray, truth_t_ns: np.ndarray,
                     truth_q_wxyz: np.ndarray, *, grid_s: Sequence[float] = HEADING_GRID_S,
                     min_rate_rad_s: float = 0.0) -> ClockFit:
    """The time offset of a truth with attitude (motion capture, the simulator's ground truth)
    against the IMU clock, from its angular rate: any motion, no estimator.

    Between consecutive truth rows i, i+1 the body-frame mean rate is Log(R_i^T R_i+1) / dt
    (exact for a rotation about a fixed axis over the interval); on the IMU's clock it is the
    gyro averaged over [t_i + d, t_i+1 + d] plus a constant bias.  The offset d with the lowest
    rms residual (bias removed per axis) wins; ``rms`` is then in deg/s.  The same
    quantity Kalibr and OpenVINS align camera and IMU clocks with (Furgale et al. 2013).
    """
    from scipy.spatial.transform import Rotation

    t = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    w = np.asarray(gyro_rad_s, dtype=float)
    tt = (np.asarray(truth_t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    q = np.asarray(truth_q_wxyz, dtype=float)
    if len(t) < 2 or w.shape != (len(t), 3) or q.shape != (len(tt), 4) or len(tt) < 3:
        raise ConfigError("rate_time_offset needs >= 2 IMU samples with 3 rates each and >= 3 "
                          "truth rows with a quaternion each")
    grid = _checked_grid(grid_s, "rate_time_offset")
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    dt = np.diff(tt)
    ok = dt > 0
    rate_truth = (R[:-1].inv() * R[1:]).as_rotvec()[ok] / dt[ok, None]
    a0, b0 = tt[:-1][ok], tt[1:][ok]
    use = np.linalg.norm(rate_truth, axis=1) >= float(min_rate_rad_s)
    if use.sum() < 3:
        raise ConfigError("rate_time_offset: fewer than 3 truth intervals turn; the truth must rotate")
    rate_truth, a0, b0 = rate_truth[use], a0[use], b0[use]
    area = np.vstack([np.zeros(3), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None], axis=0)])
    cost = []
    for d in grid:
        a, b = a0 + d, b0 + d
        mean_gyro = np.column_stack([(np.interp(b, t, area[:, k]) - np.interp(a, t, area[:, k]))
                                     for k in range(3)]) / (b - a)[:, None]
        r = rate_truth - mean_gyro
        r -= r.mean(axis=0)
        cost.append(float(np.degrees(np.sqrt(np.mean(np.sum(r * r, axis=1))))))
    return _best(grid, cost, use.sum())
