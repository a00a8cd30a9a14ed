"""The output of ``tools.live.pdr_tracker.PdrLiveTracker``: pure functions of its head state and knots.

Output (``PdrLiveConfig.output_delay_s`` D; default 0, the undelayed output of sessions 2-4,
bit for bit; D > 0 is the opt-in delayed output below): with D = 0,
one ``Estimate`` ("fused") per IMU sample from the first fix on: with the head state
x = [p_x, p_y, dpsi, k] after its last step (instant t_s, length L, duration T),

    p_xy(t) = p_xy + min(f_max, (t - t_s) / T) k L u(psi(t) + dpsi)    (u of fusion.pdr_filter)
    z       = median height of the fixes accepted so far
    R(t)    = Rz(dpsi) Rz(yaw0) R_ahrs(t)

i.e. the latest state plus the fraction of the next step walked since, along the current AHRS
heading, at most ``extrapolate_max_steps`` (f_max, default 0.25) of a step (offline interpolates
between step states instead, which needs the next step). Why a fraction, and how the 0.25 was
measured: docs/live.md.
R_ahrs is the attitude of the newest sample integrated (the AHRS runs in chunks of
``update_every`` samples).  ``cov_p``: the head's xy covariance, z at the fix floor sigma.

With D > 0: the knots interpolated at t - D (``knot_estimate``, ``tools.live.pdr_output``).
The tracker sequences these (``PdrLiveTracker._estimate``) and keeps the state they read.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tools.live.pdr_events import STEP, DoneEvent, LiveStep, qz_times
from tools.live.pdr_output import interpolate_knots, quat_to_matrix
from tools.live.pdr_state import FilterSetup, PdrState, rot_z
from tools.live.tracker import Estimate


def is_knot(done: DoneEvent, fix_knots: bool) -> bool:
    """A knot of the offline output (``PdrFilter._trajectory``): every step, and with
    ``fix_knots`` every accepted (or re-anchoring) fix."""
    return done.kind == STEP or (fix_knots and done.outcome in ("accepted", "reanchor"))


def knot_arrays(committed: list[tuple], cache: list[DoneEvent],
                fix_knots: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns (K,), x (K, 3), P_xy (K, 2, 2)) of the committed knots (``KnotHistory.items()``) and
    the knots among the head's replayed events ``cache``."""
    rows = committed + [(d.item.t_ns, d.state.x[:3], d.state.P[:2, :2]) for d in cache if is_knot(d, fix_knots)]
    t = np.array([r[0] for r in rows], np.int64)
    x = np.array([r[1] for r in rows]).reshape(len(rows), 3)
    P = np.array([r[2] for r in rows]).reshape(len(rows), 2, 2)
    return t, x, P


def _cov(cov_xy: np.ndarray, z_sigma_m: float) -> np.ndarray:
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov_xy
    cov[2, 2] = z_sigma_m**2
    return cov


def head_estimate(head: PdrState, step: LiveStep | None, z_m: float, t_ns: int, R_ahrs: np.ndarray | None,
                  q_ahrs: np.ndarray | None, setup: FilterSetup, *, max_steps: float, still: bool,
                  pdr_config: Any, z_sigma_m: float) -> Estimate:
    """The head state (after its last step ``step``) at ``t_ns`` plus at most ``max_steps``
    (``extrapolate_max_steps``) of the next step along the AHRS heading (module docstring), with
    the AHRS attitude ``R_ahrs`` / ``q_ahrs``; ``still`` (stop model: the newest
    ``stop_window_s`` is still): no translation."""
    x = head.x
    p = np.array([x[0], x[1], z_m])
    R = q = None
    if R_ahrs is not None:
        yaw = x[2] + setup.yaw0_rad
        R = rot_z(yaw) @ R_ahrs
        q = qz_times(yaw, q_ahrs)
    s = step
    if s is not None and R is not None and max_steps > 0:
        from pdr.heading import heading_from_attitude

        period = max(s.t_ns - s.start_t_ns, 1)
        frac = min(max_steps, max(0.0, (t_ns - s.t_ns) / period))
        if head.t_step_ns == s.t_ns:  # the part of the next step the head already has (split at fixes)
            frac = max(0.0, frac - head.done)
        if still:
            frac = 0.0
        psi = float(heading_from_attitude(R, pdr_config.right_axis_body)) + pdr_config.heading_offset_rad
        walked = frac * x[3] * s.length_m
        p[:2] += walked * np.array([-np.sin(psi), np.cos(psi)])
    return Estimate("fused", int(t_ns), p, R, _cov(head.P[:2, :2], z_sigma_m), q)


def knot_estimate(t_q: int, t0_ns: int, knots: tuple[np.ndarray, np.ndarray, np.ndarray], q_ahrs: np.ndarray | None,
                  z_m: float, setup: FilterSetup, z_sigma_m: float) -> Estimate | None:
    """The delayed output at ``t_q`` (= t - D, at or after the filter's start ``t0_ns``): the
    ``knots`` (``knot_arrays``) interpolated (``tools.live.pdr_output``), the attitude
    Rz(yaw0 + dpsi) R(q_ahrs); None after every knot (the caller falls back to
    ``head_estimate`` at t_q)."""
    got = interpolate_knots(t_q, t0_ns, *knots)
    if got is None:
        return None
    xy, dpsi, cov_xy = got
    R = q = None
    if q_ahrs is not None:
        yaw = dpsi + setup.yaw0_rad
        R, q = rot_z(yaw) @ quat_to_matrix(q_ahrs), qz_times(yaw, q_ahrs)
    return Estimate("fused", t_q, np.array([xy[0], xy[1], z_m]), R, _cov(cov_xy, z_sigma_m), q)
