"""The stop-aware walk model of the PDR-propagated filter (``PdrFilterConfig.stop_model``).

A walker stops at a lane end, turns on the spot and walks on: PDR detects no step in the
speed ramps and a shuffle step inside the stop, and a filter that is linear between step
states cuts every corner.  ``still_intervals`` finds where the phone does not translate (the
accelerometer alone), ``stop_aware_steps`` turns the PDR steps into the filter's steps with the
stops modelled, ``filter_steps`` is what ``fusion.pdr_filter.run_pdr_fused`` walks.  Pure
functions; they know no file format.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from datasets.records import ImuData
from fusion.pdr_filter import PdrFilterConfig, PdrStep, pdr_steps_after


def still_intervals(imu: ImuData, config: PdrFilterConfig) -> np.ndarray:
    """(M, 2) int64 [start_ns, end_ns] where the phone does not translate: ``pdr.tracker.
    zero_velocity`` with the accelerometer test alone (``stop_accel_std_max_m_s2`` over
    ``stop_window_s``, stretches of at least ``stop_min_duration_s``); rotation is allowed (on the
    spot the walker turns, and the gyro test of the standing detector would miss the stop)."""
    from pdr.config import ZeroVelocityConfig
    from pdr.tracker import standing_intervals, zero_velocity

    zv = ZeroVelocityConfig(window_s=config.stop_window_s, accel_std_max_m_s2=config.stop_accel_std_max_m_s2,
                            gyro_max_rad_s=1e9, min_duration_s=config.stop_min_duration_s)  # no gyro test
    return standing_intervals(np.asarray(imu.t_ns, dtype=np.int64), zero_velocity(imu, zv))


def stop_aware_steps(steps: Sequence[PdrStep], still_ns: np.ndarray, config: PdrFilterConfig) -> list[PdrStep]:
    """The steps for the filter with the stops modelled (pure; ``PdrFilterConfig.stop_model``).

    For each still stretch [a, b] (``still_intervals``): steps at a <= t <= b are dropped (the
    phone does not move: a step detected there is the shuffle of an on-the-spot turn); a
    deceleration leg ends at a: with the last step before it (t_k, L_k, psi_k) and its period
    T_k (time since the step before, clamped to [stop_step_period_min_s, max]), a step at a of
    length min(L_k, g L_k / T_k (a - t_k)) along psi_k, g = ``stop_decel_gain`` (0.5 for a speed
    ramp from L_k / T_k to 0 that is linear or raised-cosine and starts at t_k); no leg when no
    step lies between the previous stretch and a.  A zero-length step at b (heading of the next
    step) holds the position through the stretch, so the first step after it covers [b, t_next]
    only.  Lengths are PDR lengths: the filter's scale k applies to the legs too."""
    steps = sorted(steps, key=lambda st: int(st.t_ns))
    t = np.array([int(st.t_ns) for st in steps], dtype=np.int64)
    keep = np.ones(len(steps), dtype=bool)
    extra: list[PdrStep] = []
    lo_s, hi_s = config.stop_step_period_min_s, config.stop_step_period_max_s
    prev_end = np.iinfo(np.int64).min
    for a, b in np.asarray(still_ns, dtype=np.int64).reshape(-1, 2):
        keep &= ~((t >= a) & (t <= b))
        before = np.flatnonzero((t < a) & (t > prev_end))
        if len(before):
            k = int(before[-1])
            period_s = (t[k] - t[k - 1]) * 1e-9 if k > 0 else hi_s
            period_s = float(np.clip(period_s, lo_s, hi_s))
            leg_m = min(steps[k].length_m, config.stop_decel_gain * steps[k].length_m / period_s * (a - t[k]) * 1e-9)
            extra.append(PdrStep(int(a), float(leg_m), float(steps[k].heading_rad)))
        after = np.flatnonzero(t > b)
        if len(after):
            j = int(after[0])
            extra.append(PdrStep(int(b), 0.0, float(steps[j].heading_rad)))
            if config.stop_accel_gain is not None:
                period_s = float(np.clip((t[j + 1] - t[j]) * 1e-9 if j + 1 < len(t) else hi_s, lo_s, hi_s))
                leg_m = min(steps[j].length_m, config.stop_accel_gain * steps[j].length_m / period_s * (t[j] - b) * 1e-9)
                steps[j] = PdrStep(int(t[j]), float(leg_m), float(steps[j].heading_rad))
        prev_end = int(b)
    out = [st for st, k in zip(steps, keep) if k] + extra
    return sorted(out, key=lambda st: int(st.t_ns))


def filter_steps(log, imu: ImuData, t_first_ns: int, config: PdrFilterConfig) -> list[PdrStep]:
    """The filter's steps after the first fix: ``pdr_steps_after`` and, with
    ``config.stop_model``, ``stop_aware_steps`` on ``still_intervals(imu)`` (only the legs after
    ``t_first_ns`` are kept)."""
    if not config.stop_model:
        return pdr_steps_after(log, t_first_ns)
    all_steps = pdr_steps_after(log, np.iinfo(np.int64).min)
    return [st for st in stop_aware_steps(all_steps, still_intervals(imu, config), config) if st.t_ns > int(t_first_ns)]
