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
