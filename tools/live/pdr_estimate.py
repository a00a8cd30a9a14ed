"""The output of ``tools.live.pdr_tracker.PdrLiveTracker``: pure functions of its head state and knots.

Output (``PdrLiveConfig.output_delay_s`` D; default 0, the undelayed output; D > 0 is the opt-in
delayed output below): with D = 0, one ``Estimate`` ("fused") per IMU sample from the first fix
on, the head state x = [p_x, p_y, dpsi, k] plus the walk since the instant it describes, along the
current AHRS heading psi(t) + dpsi (u of fusion.pdr_filter), z the median height of the fixes
accepted so far, R(t) = Rz(dpsi) Rz(yaw0) R_ahrs(t).  The walk since the head (its last step:
instant t_s, length L, duration T):

- with ``split_steps_at_fixes`` live (the default), in TIME (``extrapolate_horizon_s`` h): the
  head describes one instant t_h, that of the newest step or fix it applied (a split fix's state
  is the walker's at the fix's instant), and the walker is taken on at the speed v of the PDR's
  latest step (its length over its duration; the stop model's shortened legs are not a walking
  speed) for at most h,

      p_xy(t) = p_xy + k v min(t - t_h, h) u;

  while the stop model's newest ``stop_window_s`` is still, the walk ends where the stop began
  (t replaced by the first still sample's instant less ``stop_window_s``; snapping back to the
  head instead put the output 0.4 m behind at every stop);
- without the split (the output of sessions 2-4), in STEPS (``extrapolate_max_steps`` f_max):
  the fixes after t_s were applied to the state after the step, so the head sits partway into
  the next one and p_xy(t) = p_xy + min(f_max, (t - t_s) / T) k L u; still: no walk.

Why and how h = 0.5 s and f_max = 0.25 were measured: docs/live.md.  R_ahrs is the attitude of
the newest sample integrated (the AHRS runs in chunks of ``update_every`` samples).  ``cov_p``:
the head's xy covariance, z at the fix floor sigma.

With D > 0: the knots interpolated at t - D (``knot_estimate``, ``tools.live.pdr_output``).
The tracker sequences these (``PdrLiveTracker._estimate``) and keeps the state they read.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tools.live.pdr_events import HOLE, STEP, DoneEvent, LiveStep, qz_times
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


def head_event_instant(cache: list[DoneEvent], committed_ns: int | None) -> int | None:
    """The instant of the newest event the head state includes: a step, a fix it applied
    (accepted or re-anchoring; with ``split_steps_at_fixes`` the state after it describes the
    fix's instant) or a bridged hole's end, among the head's replayed events ``cache``, else
    ``committed_ns`` (the last committed one's)."""
    for done in reversed(cache):
        if done.kind == HOLE:  # a bridged hole: the state after its predicted walk, at its end
            return int(done.item.t_ns + done.item.hole_ns)
        if done.kind == STEP or done.outcome in ("accepted", "reanchor"):
            return int(done.item.t_ns)
    return committed_ns


def head_estimate(head: PdrState, step: LiveStep | None, z_m: float, t_ns: int, R_ahrs: np.ndarray | None,
                  q_ahrs: np.ndarray | None, setup: FilterSetup, *, max_steps: float, still: bool,
                  pdr_config: Any, z_sigma_m: float, horizon_s: float | None = None, t_head_ns: int | None = None,
                  speed_m_s: float = 0.0, until_ns: int | None = None) -> Estimate:
    """The head state (after its last step ``step``) at ``t_ns`` plus the walk since (module
    docstring), with the AHRS attitude ``R_ahrs`` / ``q_ahrs``.  ``horizon_s`` None: in steps, at
    most ``max_steps`` of the next one, none while ``still``; else in time: from ``t_head_ns``
    (``head_event_instant``) at ``speed_m_s`` (the PDR's latest step, times the filter's scale)
    up to ``t_ns`` or, while ``still``, up to ``until_ns`` (when the stop began; None: no walk),
    for at most ``horizon_s``."""
    x = head.x
    p = np.array([x[0], x[1], z_m])
    R = q = None
    if R_ahrs is not None:
        yaw = x[2] + setup.yaw0_rad
        R = rot_z(yaw) @ R_ahrs
        q = qz_times(yaw, q_ahrs)
    s = step
    walked = 0.0
    if horizon_s is None:
        if s is not None and R is not None and max_steps > 0:
            period = max(s.t_ns - s.start_t_ns, 1)
            frac = min(max_steps, max(0.0, (t_ns - s.t_ns) / period))
            if head.t_step_ns == s.t_ns:  # the part of the next step the head already has (split at fixes)
                frac = max(0.0, frac - head.done)
            walked = 0.0 if still else frac * x[3] * s.length_m
    elif R is not None and t_head_ns is not None and not (still and until_ns is None):
        end = min(int(t_ns), int(until_ns)) if still else int(t_ns)
        walked = x[3] * speed_m_s * min(horizon_s, max(0, end - t_head_ns) * 1e-9)
    if walked:
        from pdr.heading import heading_from_attitude

        psi = float(heading_from_attitude(R, pdr_config.right_axis_body)) + pdr_config.heading_offset_rad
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
