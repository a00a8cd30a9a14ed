"""The live handheld filter's state and its pure transitions (``tools.live.pdr_tracker``).

``PdrState`` is the PDR-propagated filter's state between events; ``start_state``,
``apply_fix``, ``apply_step`` and ``split_at_fix`` are ``fusion.pdr_filter``'s update,
prediction and fix split on it, with the bookkeeping ``fusion.pdr_filter.PdrFilter`` keeps
(rejection count, the instant of the last step, the part of the next step already predicted).
``live_filter_config`` says which of the offline filter's switches run live.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from datasets.frames import euler_ypr_from_matrix
from datasets.records import PoseMeasurement


# ``heading_scale_sigma`` (the AHRS yaw scale state, session 5) needs the AHRS heading turned
# over each step and each split part (``fusion.pdr_filter.PdrFilter._turn``): not ported to the
# checkpoint / head replay, so set off live (None) and named
LIVE_UNSUPPORTED = ("smoother", "heading_scale_sigma", "covariance_analysis")
LIVE_PORTED = ("split_steps_at_fixes", "stop_model")
_OFF_IS_NONE = ("heading_scale_sigma", "covariance_analysis")  # switched off by None, not False


def live_filter_config(config: Any, live_switches: tuple[str, ...] = ()) -> tuple[Any, tuple[str, ...]]:
    """(the ``PdrFilterConfig`` the live tracker runs for ``config``, the names of the switches
    of ``config`` it set off: those of ``LIVE_UNSUPPORTED`` and of ``LIVE_PORTED`` not in
    ``live_switches`` that are on).  The soak's offline reference runs the first
    (``tools.live.soak``), so its ratio measures the streaming alone."""
    off = tuple(name for name in LIVE_PORTED + LIVE_UNSUPPORTED
                if getattr(config, name, False) and name not in live_switches)
    return (replace(config, **{name: None if name in _OFF_IS_NONE else False for name in off}) if off else config), off


# ---- the filter as pure functions on a small state (run_pdr_fused's loop, event by event) -----

@dataclass(frozen=True)
class PdrState:
    """Filter state after the events up to ``t_ns``; ``t_step_ns`` is the instant ``dt`` of the
    next step counts from (run_pdr_fused's ``t_prev``: the first fix, then each step)."""

    t_ns: int
    t_step_ns: int
    x: np.ndarray  # [p_x, p_y, dpsi, k] (+ rate, fix-bias states: ``fusion.pdr_filter.state_layout``)
    P: np.ndarray  # (n, n), n = state_layout(config).n
    rejections: int = 0
    # ``split_steps_at_fixes``: the part ``done`` of the next step already predicted, up to
    # ``t_part_ns`` (a fix's instant; None: nothing yet, the next step counts from t_step_ns)
    t_part_ns: int | None = None
    done: float = 0.0


@dataclass(frozen=True)
class FilterSetup:
    """What stays fixed from the first fix on: gate thresholds, initial heading sigma, start yaw."""

    config: Any  # PdrFilterConfig
    threshold: float
    threshold_heading: float
    sigma_heading_rad: float
    yaw0_rad: float  # heading of the AHRS frame in the room (the start yaw)


def start_state(fix: PoseMeasurement, config: Any, R_ahrs_at_fix: np.ndarray | None = None,
                right_axis_body=(1.0, 0.0, 0.0)) -> tuple[PdrState, FilterSetup]:
    """``run_pdr_fused``'s initial state at ``fix`` (``PdrFilter``'s start,
    ``fusion.pdr_filter.initial_state``): x = [fix xy, 0, initial_scale, ...];
    the start yaw is the fix's yaw, shifted like ``fusion.pdr_filter.start_pdr`` by the heading
    error at the fix's instant when that exceeds 5 deg (``R_ahrs_at_fix``: the AHRS-frame
    attitude of the first sample at or after the fix)."""
    from scipy.stats import chi2

    from datasets.frames import wrap_angle_rad
    from pdr.heading import heading_from_attitude

    has_attitude = fix.R_world_from_body is not None
    yaw0 = float(euler_ypr_from_matrix(fix.R_world_from_body)[0]) if has_attitude else 0.0
    if has_attitude and R_ahrs_at_fix is not None:
        delta = float(wrap_angle_rad(heading_from_attitude(fix.R_world_from_body, right_axis_body)
                                     - heading_from_attitude(rot_z(yaw0) @ R_ahrs_at_fix, right_axis_body)))
        if abs(delta) > np.radians(5.0):
            yaw0 += delta
    sig_h = config.initial_sigma_heading_rad if has_attitude else config.initial_sigma_heading_position_only_rad
    from fusion.pdr_filter import initial_state

    x, P = initial_state(fix, config, sig_h)  # PdrFilter's start (rate and fix-bias states included)
    setup = FilterSetup(config, float(chi2.ppf(config.gate_probability, df=2)),
                        float(chi2.ppf(config.gate_probability, df=1)), sig_h, yaw0)
    return PdrState(int(fix.t_ns), int(fix.t_ns), x, P), setup


def apply_fix(state: PdrState, fix: PoseMeasurement, setup: FilterSetup,
              R_ahrs: np.ndarray | None = None) -> tuple[PdrState, str, float]:
    """One fix as ``fusion.pdr_filter.PdrFilter`` applies it: the optional tilt test against the
    AHRS (``tilt_error_rad``), the gated position update (``update_position``), the optional
    heading update (``fix_heading_offset`` / ``update_heading``) and the re-anchoring after
    ``max_consecutive_rejections``.  ``R_ahrs``: the room-frame AHRS attitude at the fix's instant
    (needed by the two optional parts).  Returns (state, "accepted" | "gated" | "reanchor" |
    "tilt", NIS)."""
    from fusion.pdr_filter import apply_fix as filter_apply_fix

    x, P, rejections, decision, nis = filter_apply_fix(state.x, state.P, state.rejections, fix, R_ahrs, setup.config,
                                                       setup.threshold, setup.threshold_heading,
                                                       setup.sigma_heading_rad)
    return replace(state, t_ns=max(state.t_ns, int(fix.t_ns)), x=x, P=P, rejections=rejections), decision, nis


def apply_step(state: PdrState, t_ns: int, length_m: float, heading_rad: float, setup: FilterSetup) -> PdrState:
    """One step (``fusion.pdr_filter.predict_step``); ``heading_rad`` in the room frame.  With
    ``split_steps_at_fixes`` only the part of it not yet predicted at fixes (``split_at_fix``),
    from the last such fix's instant on (``PdrFilter._replay_from``)."""
    from fusion.pdr_filter import predict_step

    split = setup.config.split_steps_at_fixes
    t_from = state.t_part_ns if split and state.t_part_ns is not None else state.t_step_ns
    x, P = predict_step(state.x, state.P, float(length_m), float(heading_rad), (int(t_ns) - t_from) * 1e-9,
                        setup.config, fraction=1.0 - state.done if split else 1.0)
    return replace(state, t_ns=int(t_ns), t_step_ns=int(t_ns), x=x, P=P, t_part_ns=None, done=0.0)


def split_at_fix(state: PdrState, t_fix_ns: int, step: Any, setup: FilterSetup) -> PdrState:
    """``split_steps_at_fixes``: before a fix at ``t_fix_ns`` between the last step (t_step_ns)
    and the next one ``step``, predict the part alpha = (t_fix - t_step) / (t_next - t_step) of
    that step not yet predicted (``predict_step(fraction=alpha - done)``), so the fix meets the
    state at its own instant (``PdrFilter._replay_from``).  Without a next step yet (``step``
    None) the fix meets the state of the last step, and is applied split once the step comes
    (the head is replayed then).  Off, or a fix not after the last step: ``state`` itself."""
    if not setup.config.split_steps_at_fixes or step is None or not t_fix_ns > state.t_step_ns:
        return state
    from fusion.pdr_filter import predict_step

    alpha = min(1.0, (int(t_fix_ns) - state.t_step_ns) / (step.t_ns - state.t_step_ns))  # > 1: the head's guess
    if not alpha > state.done:
        return state
    t_from = state.t_part_ns if state.t_part_ns is not None else state.t_step_ns
    x, P = predict_step(state.x, state.P, float(step.length_m), float(step.heading_rad),
                        (int(t_fix_ns) - t_from) * 1e-9, setup.config, fraction=alpha - state.done)
    return replace(state, x=x, P=P, t_part_ns=int(t_fix_ns), done=alpha)


def rot_z(angle: float) -> np.ndarray:
    """The rotation about the room's z axis by ``angle`` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---- a bridged IMU hole (``TrackerConfig.max_imu_bridge_s``, docs/live.md "IMU holes") ----------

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
    """w of the inflation for ``TrackerConfig.imu_bridge_gyro`` (the bounds above)."""
    return TURN_RATE_CHANGE_BOUND_RAD_S if fill_gyro == "interpolate" else TURN_RATE_BOUND_RAD_S


def hole_inflation(hole_s: float, turn_bound_rad_s: float) -> tuple[float, float]:
    """(variance added to each of p_x and p_y (m^2), variance added to dpsi (rad^2)) over a
    bridged IMU hole of ``hole_s`` seconds: (v_max T)^2 / 4 and (w T)^2 / 3 (the bounds above)."""
    return (WALK_SPEED_BOUND_M_S * hole_s) ** 2 / 4.0, (turn_bound_rad_s * hole_s) ** 2 / 3.0


def apply_hole(state: PdrState, t_ns: int, hole_s: float, setup: FilterSetup, length_m: float = 0.0,
               heading_rad: float = 0.0, turn_bound_rad_s: float = TURN_RATE_BOUND_RAD_S) -> PdrState:
    """A bridged IMU hole of ``hole_s`` starting at ``t_ns``.  The walk over it is predicted as
    the motion model's step of ``length_m`` (the last step's length x hole / its period: its speed
    held; 0 when the walker stood) along ``heading_rad`` (room frame; ``predict_step`` with dt 0:
    its displacement k L u(heading + dpsi) and per-step noise, no drift of the rate or bias
    states, which the next step's dt still counts); then the covariance grows by
    ``hole_inflation`` (p_x, p_y, dpsi; no cross terms: the unseen motion is independent of what
    the filter knows).  No step is counted: the detector saw none."""
    from fusion.pdr_filter import predict_step

    x, P = state.x, state.P
    if length_m > 0:
        x, P = predict_step(x, P, float(length_m), float(heading_rad), 0.0, setup.config)
    var_p, var_psi = hole_inflation(hole_s, turn_bound_rad_s)
    P = P.copy()
    P[0, 0] += var_p
    P[1, 1] += var_p
    P[2, 2] += var_psi
    return replace(state, t_ns=max(state.t_ns, int(t_ns)), x=x, P=P)


def hole_fill(t0_ns: int, gyro0: np.ndarray, accel0: np.ndarray, t1_ns: int, gyro1: np.ndarray, accel1: np.ndarray,
              dt_ns: int, gyro: str = "interpolate") -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The samples ``PdrLiveTracker`` puts into the step detector's buffer over a bridged hole
    between the samples at ``t0_ns`` and ``t1_ns``: round(hole / dt) - 1 instants evenly inside it,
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
