"""IMU holes in the PDR-propagated filter, offline and live (docs/live.md "IMU holes").

A hole is two IMU samples more than ``max_imu_gap_s`` apart (a phone streaming over Wi-Fi loses
0.1-0.5 s routinely); one of at most ``max_imu_bridge_s`` is BRIDGED, the same way by the live
tracker (``tools.live.pdr_tracker.PdrLiveTracker._bridge``) and the offline replay
(``fusion.pdr_filter.run_pdr_fused``, ``PdrFilterConfig.max_imu_gap_s`` / ``max_imu_bridge_s``):

- the step detector and the AHRS get samples over it at the recording's rate (``hole_fill``:
  specific force and gyro linear between the samples around it: the rate held, which is what one
  trapezoid step of the AHRS over the hole does too), so the detector does not splice its two
  sides;
- a peak inside the hole is not a step (``drop_steps_in_holes``);
- a HOLE event at the sample before it predicts the walk over it (``walk_over_hole``: the newest
  step's length x hole / its period along its heading, nothing when the walker stood) and inflates
  the covariance (``predict_hole``, ``hole_inflation``): (v_max T)^2 / 4 on x and y, (w T)^2 / 3 on
  dpsi (the bounds below);
- until the next accepted fix, the gate after it (``gate_after_hole``, ``HoleGate``; session 13):
  a fix that only the inflation lets through (its NIS without the holes' position inflation
  above the chi-square gate) is held, not applied, until the next such fix agrees with it (a
  2.1-m outlier inside a 0.8-s hole had passed the widened gate and the track followed it).

Offline, a hole longer than ``max_imu_bridge_s`` is filled and its peaks dropped too, but no walk
is predicted and nothing inflated: the filter re-anchors (``reanchor_at``) whatever its NIS, the
counterpart of the live restart (measured against leaving it spliced and against bridging it
anyway: docs/live.md), at a fix that agrees with the one before it since the hole
(``reanchor_after_long_hole``, ``fixes_agree``: within v_max dt and the two fixes' noise; session
13: the first fix re-anchored, an outlier there was followed for 2.5 s); inside the hole every
agreeing fix re-anchors, and when one did, the rest of the hole after it is bridged
(``end_of_long_hole``).  Live restarts at such a fix (``anchors_after_long_hole``, the same
rule; the fixes inside the hole only agreed with).  One longer than ``MAX_FILL_S`` is not
filled (a recording paused for hours would be filled with millions of samples), the AHRS takes
one step over it and the detector sees its sides spliced.  Pure functions; they know no file
format.  The live names (``tools.live.pdr_state``, ``tools.live.pdr_events``) are these.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from datasets.records import ImuData

# Bounds on what a walker does unseen during a hole of T seconds, and the variance they give:
# the unseen part is taken as uniform within its bound (the maximum-entropy distribution on a
# bounded support): the walk over the hole about the predicted one uniform on a disc of radius
# v_max T (variance (v_max T)^2 / 4 on each of x and y), the turn about the AHRS's prediction
# uniform on [-w T, w T] (variance (w T)^2 / 3 on dpsi).  (The bound itself as the standard
# deviation, the largest variance any distribution within it can have, gated in the 1.5-m
# outliers and let them turn dpsi: on 0.8-s holes every ~5 s horizontal p90 1.43 m and yaw p90
# 55 deg against 0.65 m / 17 deg, out/s12/imuholes/variants3.py.)
# v_max: the fastest "maximum" walking speed of adults, 2.53 m/s (men in their 20s; 1.75-2.53 m/s
# over the groups aged 20-79; comfortable speed 1.27-1.46 m/s), Bohannon, "Comfortable and maximum
# walking speed of adults aged 20-79 years", Age and Ageing 26:15-19 (1997).  It bounds the walk
# over the hole about the predicted one (the last step's speed along its heading) as long as the
# walker's velocity changes by at most v_max (stopping, or turning by up to 60 deg at a constant
# speed).  w: the turn over the hole about the AHRS's prediction, per second of hole, on the 15
# real handheld walks of indoor-location-competition-20/site1 (OPPO PBCM10; 0.3 s and 0.8 s holes
# at every 0.1 s, out/s12/imuholes/hole_turn_real.py): with the rate held over the hole (fill gyro
# "interpolate") at most 68 deg/s (p99.9 39-53), so 70 deg/s; with no rotation over the hole
# ("zero") the turn rate itself, at most 142 deg/s (turn_rate_bound.py: 141 deg/s averaged over
# the worst 0.3 s), so 150 deg/s.
WALK_SPEED_BOUND_M_S = 2.53
TURN_RATE_BOUND_RAD_S = float(np.radians(150.0))  # fill gyro "zero"
TURN_RATE_CHANGE_BOUND_RAD_S = float(np.radians(70.0))  # fill gyro "interpolate" (the rate held)


def hole_turn_bound_rad_s(fill_gyro: str) -> float:
    """w of the inflation for the fill's gyro (``TrackerConfig.imu_bridge_gyro``; offline always
    "interpolate")."""
    return TURN_RATE_CHANGE_BOUND_RAD_S if fill_gyro == "interpolate" else TURN_RATE_BOUND_RAD_S


def hole_inflation(hole_s: float, turn_bound_rad_s: float) -> tuple[float, float]:
    """(variance added to each of p_x and p_y (m^2), variance added to dpsi (rad^2)) over a
    bridged IMU hole of ``hole_s`` seconds: (v_max T)^2 / 4 and (w T)^2 / 3 (the bounds above)."""
    return (WALK_SPEED_BOUND_M_S * hole_s) ** 2 / 4.0, (turn_bound_rad_s * hole_s) ** 2 / 3.0


def inflate(P: np.ndarray, var_p: float, var_psi: float) -> np.ndarray:
    """P with ``var_p`` added to p_x and p_y and ``var_psi`` to dpsi (no cross terms: the unseen
    motion is independent of what the filter knows)."""
    P = np.array(P, dtype=float, copy=True)
    P[0, 0] += var_p
    P[1, 1] += var_p
    P[2, 2] += var_psi
    return P


@dataclass(frozen=True)
class HoleEvent:
    """A bridged IMU hole in the filter's events (``PdrFilter.hole``): ``t_ns`` the last sample
    before it (or the first fix, if later), ``hole_ns`` the interval between the samples around
    it, the walk predicted over it (``walk_over_hole``) and the w of its inflation."""

    t_ns: int
    hole_ns: int
    length_m: float = 0.0
    heading_rad: float = 0.0  # room frame
    turn_bound_rad_s: float = TURN_RATE_CHANGE_BOUND_RAD_S
    # a hole longer than ``max_imu_bridge_s``: no walk predicted, no inflation; the filter
    # re-anchors at a fix that agrees with the one before it (``reanchor_after_long_hole``:
    # as live restarts), ``end_t_ns`` the first sample after the hole (None: t_ns + hole_ns)
    reanchor: bool = False
    end_t_ns: int | None = None
    # the end of such a hole (``t_ns`` its first sample after): when a fix inside it was re-anchored
    # at, the rest of the hole is bridged from there (``end_of_long_hole``)
    long_hole_end: bool = False


@dataclass(frozen=True)
class HoleInflation:
    """What a hole added to the covariance (``fusion.pdr_analysis``: the analysed error grows by
    the same, the bounds are not analysis fields)."""

    var_p: float
    var_psi: float


def predict_hole(x: np.ndarray, P: np.ndarray, hole_s: float, config, length_m: float = 0.0,
                 heading_rad: float = 0.0, turn_bound_rad_s: float = TURN_RATE_BOUND_RAD_S
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, P, F) after a bridged IMU hole of ``hole_s``: the walk over it as the motion model's
    step of ``length_m`` (the last step's length x hole / its period; 0 when the walker stood)
    along ``heading_rad`` (room frame; ``predict_step`` with dt 0: its displacement k L u(heading +
    dpsi) and per-step noise, no drift of the rate or bias states, which the next step's dt still
    counts), then ``hole_inflation`` on p_x, p_y, dpsi.  F: the walk's Jacobian (identity when
    none).  No step is counted: the detector saw none."""
    from fusion.pdr_model import predict_step, step_jacobian

    F = np.eye(len(x))
    if length_m > 0:
        F = step_jacobian(x, float(length_m), float(heading_rad), 1.0, 0.0, config, 0.0)
        x, P = predict_step(x, P, float(length_m), float(heading_rad), 0.0, config)
    return x, inflate(P, *hole_inflation(hole_s, turn_bound_rad_s)), F


@dataclass(frozen=True)
class HoleGate:
    """The gate after bridged IMU holes, until a fix is accepted or the filter re-anchors
    (``gate_after_hole``; offline ``PdrFilter``, live ``tools.live.pdr_state.PdrState``):
    ``var_p`` the position variance the holes added (``hole_inflation``), and the last fix that
    only the inflation let through, held, not applied: its innovation ``held_nu``, its
    covariance ``held_R`` (fix + floor) and the filter's position covariance ``held_HPH`` there
    (H P H^T)."""

    var_p: float
    held_nu: np.ndarray | None = None
    held_R: np.ndarray | None = None
    held_HPH: np.ndarray | None = None
    # after a hole longer than ``max_imu_bridge_s`` (``reanchor_after_long_hole``): re-anchoring
    # until a fix at or after ``reanchor_until_ns`` (the hole's end) re-anchors; the last fix
    # since the hole ``held_fix`` and how many fixes in a row were held
    reanchor_until_ns: int | None = None
    held_fix: object = None
    n_held: int = 0
    anchored_t_ns: int | None = None  # the last fix inside the hole re-anchored at


def gate_after(gate: HoleGate | None, var_p: float) -> HoleGate:
    """``gate`` after one more bridged hole adding ``var_p`` to p_x and p_y (a held fix stays
    held: its innovation is against the same walk model, the covariance growth counts the hole)."""
    return HoleGate(var_p) if gate is None else replace(gate, var_p=gate.var_p + float(var_p))


def gate_after_hole(x: np.ndarray, P: np.ndarray, rejections: int, gate: HoleGate | None, fix, R_ahrs, config,
                    threshold: float, threshold_heading: float, sigma_heading_rad: float):
    """``fusion.pdr_model.apply_fix`` with the gate after bridged IMU holes (docs/live.md "IMU
    holes"; ``gate`` None: ``apply_fix`` itself).  The hole's inflation (a Gaussian of the
    variance of a uniform disc of radius v_max T) widens the chi-square gate past what the
    motion explains best: a 2.1-m outlier (the walks' 1.5 m on x and y) 0.36 s into a 0.8-s
    hole had NIS 4.8 (gate 13.8) and the track followed it for 2.5 s (out/s13/holegate).  So a
    fix whose NIS without the holes' position inflation (S - var_p I: the covariance without it,
    the heading inflation's growth over the steps since still in) exceeds the gate is taken only
    when the previous such fix agrees with it: d = nu - nu_held within the gate of
    R + R_held + (H P H^T - H P_held H^T) (the two fixes' noise and the walk's covariance growth
    between them); else it is held (decision "gated": not applied, counted towards
    ``max_consecutive_rejections`` like a gated fix) for the next one.  A fix within the
    un-inflated gate is accepted with the inflated covariance as before; the gate ends at the
    first accepted fix or re-anchoring.  Returns (x, P, rejections, decision, NIS, gate)."""
    from fusion.pdr_model import apply_fix, position_jacobian, state_layout

    args = (R_ahrs, config)
    rest = (threshold_heading, sigma_heading_rad)
    if gate is None:
        return (*apply_fix(x, P, rejections, fix, *args, threshold, *rest), None)
    H = position_jacobian(len(x), state_layout(config, len(x)).position_bias)
    R = np.asarray(fix.cov, float)[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    nu = np.asarray(fix.p_m, float)[:2] - H @ x
    HPH = H @ P @ H.T
    S = HPH + R
    hold = (float(nu @ np.linalg.solve(S - gate.var_p * np.eye(2), nu)) > threshold
            and float(nu @ np.linalg.solve(S, nu)) <= threshold)
    if hold and gate.held_nu is not None:
        grow = np.linalg.eigh(0.5 * (HPH - gate.held_HPH + (HPH - gate.held_HPH).T))
        S_d = R + gate.held_R + (grow.eigenvectors * np.clip(grow.eigenvalues, 0.0, None)) @ grow.eigenvectors.T
        d = nu - gate.held_nu
        hold = float(d @ np.linalg.solve(S_d, d)) > threshold
    x, P, rejections, decision, nis = apply_fix(x, P, rejections, fix, *args, -np.inf if hold else threshold, *rest)
    if decision in ("accepted", "reanchor"):
        return x, P, rejections, decision, nis, None
    if hold and decision == "gated":
        gate = replace(gate, held_nu=nu, held_R=R, held_HPH=HPH)
    return x, P, rejections, decision, nis, gate


def hole_fill(t0_ns: int, gyro0: np.ndarray, accel0: np.ndarray, t1_ns: int, gyro1: np.ndarray, accel1: np.ndarray,
              dt_ns: int, gyro: str = "interpolate") -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The samples put into the step detector's (and AHRS's) input over a bridged hole between
    the samples at ``t0_ns`` and ``t1_ns``: round(hole / dt) - 1 instants evenly inside it,
    specific force linear between the two, gyro linear too ("interpolate") or zero ("zero")."""
    hole = int(t1_ns) - int(t0_ns)
    n = max(0, int(round(hole / max(int(dt_ns), 1))) - 1)
    out = []
    for j in range(1, n + 1):
        t = int(t0_ns) + (hole * j) // (n + 1)
        w = (t - int(t0_ns)) / hole
        g = (1.0 - w) * gyro0 + w * gyro1 if gyro == "interpolate" else np.zeros(3)
        out.append((t, g, (1.0 - w) * accel0 + w * accel1))
    return out


def walk_over_hole(steps, t0_ns: int, hole_ns: int, max_step_interval_s: float) -> tuple[float, float]:
    """(length, room heading) of the walk predicted over a bridged IMU hole of ``hole_ns`` after
    the sample ``t0_ns``: the newest of ``steps`` (records with ``t_ns``, ``start_t_ns``,
    ``length_m``, ``heading_rad``) with a peak at or before ``t0_ns`` at its speed, length x hole /
    its period, along its heading; (0, 0) when there is none within ``max_step_interval_s`` (the
    walker stood)."""
    before = [st for st in steps if st.t_ns <= t0_ns]
    if not before:
        return 0.0, 0.0
    last = max(before, key=lambda st: st.t_ns)
    period = last.t_ns - last.start_t_ns
    if t0_ns - last.t_ns > max_step_interval_s * 1e9 or period <= 0:
        return 0.0, 0.0
    return float(last.length_m) * hole_ns / period, float(last.heading_rad)


# ---- offline (``run_pdr_fused``) ----------------------------------------------------------------

# ``fusion.pdr_filter.PdrFilter``'s rejection count after a long IMU hole: the next fix re-anchors (``reanchor_at``)
REANCHOR_NEXT = -1


def reanchor_at(x: np.ndarray, P: np.ndarray, fix, R_ahrs, config,
                sigma_heading_rad: float) -> tuple[np.ndarray, np.ndarray, int, str, float]:
    """``apply_fix``'s re-anchoring at ``fix`` without the gate (the first fix after an IMU hole
    longer than ``max_imu_bridge_s``); a fix the tilt test drops leaves the state waiting
    (``REANCHOR_NEXT``).  Returns (x, P, rejections, decision, NIS = 0)."""
    from fusion.pdr_model import reanchored_covariance, state_layout, tilt_error_rad

    if (config.max_tilt_error_rad is not None and fix.R_world_from_body is not None and R_ahrs is not None
            and tilt_error_rad(fix.R_world_from_body, R_ahrs) > config.max_tilt_error_rad):
        return x, P, REANCHOR_NEXT, "tilt", float("nan")
    lay = state_layout(config, len(x))
    x = x.copy()
    x[:2] = fix.p_m[:2]
    if lay.position_bias is not None:
        x[lay.position_bias:lay.position_bias + 2] = 0.0
    R = fix.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    return x, reanchored_covariance(P, R, config, sigma_heading_rad), 0, "reanchor", 0.0


def fixes_agree(held, fix, config) -> bool:
    """Two fixes after a long IMU hole agree (``reanchor_after_long_hole``, the live restart):
    their distance beyond what the walker can cover between them, v_max |dt|
    (``WALK_SPEED_BOUND_M_S``), within the chi-square gate (``gate_probability``, 2 dof) of both
    fixes' own covariances.  (With ``fix_sigma_floor_m`` (0.3 m) added to each the radius at
    2 Hz would be 1.27 + 1.6 m: every 2.1-m outlier of the walks, at most 2.1 + 0.65 m from the
    fix 0.5 s before or after it, would agree.)"""
    from scipy.stats import chi2

    d = np.asarray(fix.p_m, float)[:2] - np.asarray(held.p_m, float)[:2]
    reach = WALK_SPEED_BOUND_M_S * abs(int(fix.t_ns) - int(held.t_ns)) * 1e-9
    dist = float(np.hypot(*d))
    if dist <= reach:
        return True
    e = d * (1.0 - reach / dist)
    S = np.asarray(held.cov, float)[:2, :2] + np.asarray(fix.cov, float)[:2, :2] + np.eye(2) * 1e-12
    return float(e @ np.linalg.solve(S, e)) <= float(chi2.ppf(config.gate_probability, df=2))


def anchors_after_long_hole(held, n_held: int, fix, config) -> bool:
    """Does ``fix`` re-anchor the filter (offline) / restart it (live) after a long IMU hole?
    When it agrees with ``held``, the fix before it since the hole (``fixes_agree``), or when
    ``max_consecutive_rejections`` fixes in a row have been held (``n_held``: fixes whose
    noise is larger than their covariance says would else never agree)."""
    return held is not None and (n_held >= config.max_consecutive_rejections or fixes_agree(held, fix, config))


def hold_after_long_hole(held, n_held: int, fix, config) -> tuple[object, int]:
    """(the fix to agree with, fixes held in a row) after ``fix`` (``anchors_after_long_hole``
    with ``held``, ``n_held`` before it) was held, or re-anchored at inside the hole: ``fix``,
    and 0 when it anchored, else ``n_held`` + 1.  Live: the fixes before the restart."""
    return fix, (0 if anchors_after_long_hole(held, n_held, fix, config) else n_held + 1)


def hold_after_fixes(held: tuple[object, int], fixes, config, t0_ns: float = -np.inf) -> tuple[object, int]:
    """``hold_after_long_hole`` over ``fixes`` in order, from ``held`` = (fix, n_held); those
    before ``t0_ns`` (the hole's start) skipped (``tools.live.pdr_tracker``'s restart)."""
    for fix in fixes:
        if int(fix.t_ns) >= t0_ns:
            held = hold_after_long_hole(*held, fix, config)
    return held


def reanchor_after_long_hole(x: np.ndarray, P: np.ndarray, gate: HoleGate | None, fix, R_ahrs, config,
                             sigma_heading_rad: float):
    """A fix after an IMU hole longer than ``max_imu_bridge_s`` (``PdrFilter``; ``gate`` from the
    hole event: ``reanchor_until_ns`` the hole's end).  The first fix after the hole used to
    re-anchor whatever it was: a 2.1-m outlier there was followed until the fifth gated fix
    re-anchored again (2.5 s at 2 Hz; p90 1.3-2.4 m on 1.2 / 2.0-s holes, out/s13/longhole).
    Now a fix re-anchors (``reanchor_at``) only when ``anchors_after_long_hole`` (it agrees with
    the fix before it since the hole), else it is held (decision "gated", not applied) for the
    next one.  Inside the hole (the filter has no step there) this goes on at every fix, until
    the hole's end (``end_of_long_hole``) or a re-anchoring at a fix after it.  The tilt test
    drops a fix as before.  Returns (x, P, rejections, decision, NIS, gate); rejections
    ``REANCHOR_NEXT`` while it goes on."""
    if gate is None or gate.reanchor_until_ns is None:  # no hole event: re-anchor here
        return (*reanchor_at(x, P, fix, R_ahrs, config, sigma_heading_rad), None)
    from fusion.pdr_model import position_jacobian, state_layout, tilt_error_rad

    if (config.max_tilt_error_rad is not None and fix.R_world_from_body is not None and R_ahrs is not None
            and tilt_error_rad(fix.R_world_from_body, R_ahrs) > config.max_tilt_error_rad):
        return x, P, REANCHOR_NEXT, "tilt", float("nan"), gate
    held, n_held = hold_after_long_hole(gate.held_fix, gate.n_held, fix, config)
    if n_held:
        H = position_jacobian(len(x), state_layout(config, len(x)).position_bias)
        nu = np.asarray(fix.p_m, float)[:2] - H @ x
        S = H @ P @ H.T + np.asarray(fix.cov, float)[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
        return x, P, REANCHOR_NEXT, "gated", float(nu @ np.linalg.solve(S, nu)), replace(
            gate, held_fix=held, n_held=n_held)
    x, P, rej, decision, nis = reanchor_at(x, P, fix, R_ahrs, config, sigma_heading_rad)
    if int(fix.t_ns) >= gate.reanchor_until_ns:
        return x, P, rej, decision, nis, None
    return x, P, REANCHOR_NEXT, decision, nis, replace(gate, held_fix=held, n_held=0, anchored_t_ns=int(fix.t_ns))


def end_of_long_hole(P: np.ndarray, rejections: int, gate: HoleGate | None, event: HoleEvent):
    """At the end of a hole longer than ``max_imu_bridge_s`` (``event.long_hole_end``): when a fix
    inside it was re-anchored at (``gate.anchored_t_ns``), the rest of the hole from there is
    bridged: no walk predicted (none is known), the covariance inflated by ``hole_inflation`` of
    its length, and the fixes after it meet the gate after a bridged hole (``gate_after_hole``:
    agreeing with the fix before, within v_max dt, had let a 2.1-m outlier 0.5 s after the last
    fix inside the hole re-anchor: p90 1.47 m without this, 0.50 m with it, on walk 3, hole seed
    3004, 1.2-s holes, out/s13/longhole after.json / after3.json); else the re-anchoring goes on.  Returns (P, rejections, gate, the
    ``HoleInflation`` or None)."""
    if rejections != REANCHOR_NEXT or gate is None or gate.anchored_t_ns is None:
        return P, rejections, gate, None
    rest = HoleInflation(*hole_inflation(max(0, int(event.t_ns) - gate.anchored_t_ns) * 1e-9, event.turn_bound_rad_s))
    return inflate(P, rest.var_p, rest.var_psi), 0, HoleGate(rest.var_p), rest


def imu_holes(t_ns: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Indices i of the samples followed by a hole: t[i+1] - t[i] > max_gap_s."""
    return np.flatnonzero(np.diff(np.asarray(t_ns, dtype=np.int64)) > max_gap_s * 1e9)


MAX_FILL_S = 5.0  # longer holes are not filled (``fill_holes``): the live bridge's upper limit


def fill_holes(imu: ImuData, holes: np.ndarray) -> tuple[ImuData, tuple[tuple[int, int], ...]]:
    """``imu`` with ``hole_fill`` samples (gyro "interpolate") over each hole after the sample
    indices ``holes`` of at most ``MAX_FILL_S``, at the recording's median interval; and the
    holes' spans (t0, t1): the samples around each (all of them)."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    dt_ns = int(np.median(np.diff(t)))
    ts, gs, as_ = [t], [imu.gyro_rad_s], [imu.accel_m_s2]
    spans = []
    for i in holes:
        i = int(i)
        spans.append((int(t[i]), int(t[i + 1])))
        if t[i + 1] - t[i] > MAX_FILL_S * 1e9:
            continue
        fill = hole_fill(int(t[i]), imu.gyro_rad_s[i], imu.accel_m_s2[i], int(t[i + 1]), imu.gyro_rad_s[i + 1],
                         imu.accel_m_s2[i + 1], dt_ns, "interpolate")
        if fill:
            ts.append(np.array([f[0] for f in fill], dtype=np.int64))
            gs.append(np.array([f[1] for f in fill]))
            as_.append(np.array([f[2] for f in fill]))
    t_all = np.concatenate(ts)
    order = np.argsort(t_all, kind="stable")
    filled = ImuData(t_all[order], np.concatenate(gs)[order], np.concatenate(as_)[order])
    return filled, tuple(spans)


def in_holes(t_ns: np.ndarray, spans: Sequence[tuple[int, int]]) -> np.ndarray:
    """Per instant: inside a hole (strictly between the samples around it)?"""
    t = np.asarray(t_ns, dtype=np.int64)
    out = np.zeros(len(t), dtype=bool)
    for a, b in spans:
        out |= (t > a) & (t < b)
    return out


def drop_steps_in_holes(pdr, spans: Sequence[tuple[int, int]]):
    """The ``pdr.tracker.PdrResult`` ``pdr`` without the steps whose peak lies inside a hole (a
    peak of the fill, not a step; the live tracker's ``steps_in_holes``): its ``steps`` and
    ``log`` (the log's positions keep the dropped steps' displacements: the filter reads only the
    lengths and headings)."""
    keep = ~in_holes(pdr.steps.t_ns, spans)
    if keep.all():
        return pdr
    log = pdr.log
    log = type(log)(log.t_ns[keep], log.length_m[keep], log.heading_rad[keep], log.displacement_m[keep], log.p_m[keep])
    return replace(pdr, steps=pdr.steps.select(keep), log=log)


@dataclass(frozen=True)
class _Step:
    t_ns: int
    start_t_ns: int
    length_m: float
    heading_rad: float


def hole_events(pdr, spans: Sequence[tuple[int, int]], t_first_ns: int, max_step_interval_s: float,
                still_ns: np.ndarray | None = None, max_bridge_s: float = np.inf) -> list[HoleEvent]:
    """The HOLE events of the holes ``spans`` ending after the first fix ``t_first_ns`` (at the
    sample before each, or the first fix if later), the walk over each from the steps of ``pdr``
    (after ``drop_steps_in_holes``) as the live tracker knows them: those after the first fix, or
    with the stop model (``still_ns``: its still intervals) all of them and none while the phone is
    still at the hole (``PdrLiveTracker._walk_over``).  A hole longer than ``max_bridge_s``: a
    re-anchoring event instead (``HoleEvent.reanchor``)."""
    steps = [_Step(int(t), int(s), float(L), float(h))
             for t, s, L, h in zip(pdr.steps.t_ns, pdr.steps.start_t_ns, pdr.log.length_m, pdr.log.heading_rad)]
    if still_ns is None:
        steps = [st for st in steps if st.t_ns > t_first_ns]
    out = []
    for t0, t1 in spans:
        if t1 <= t_first_ns:
            continue
        hole = t1 - t0
        if hole > max_bridge_s * 1e9:
            out.append(HoleEvent(max(int(t0), int(t_first_ns)), int(hole), reanchor=True, end_t_ns=int(t1)))
            out.append(HoleEvent(int(t1), int(hole), long_hole_end=True))
            continue
        still = still_ns is not None and any(a <= t0 <= b for a, b in np.asarray(still_ns).reshape(-1, 2))
        length, heading = (0.0, 0.0) if still else walk_over_hole(steps, t0, hole, max_step_interval_s)
        out.append(HoleEvent(max(int(t0), int(t_first_ns)), int(hole), length, heading, TURN_RATE_CHANGE_BOUND_RAD_S))
    return out
