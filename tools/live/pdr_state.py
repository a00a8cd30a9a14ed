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
    hole_gate: Any = None  # ``fusion.pdr_holes.HoleGate`` after a bridged IMU hole (``apply_fix``)


@dataclass(frozen=True)
class FilterSetup:
    """What stays fixed from the first fix on: gate thresholds, initial heading sigma, start yaw."""

    config: Any  # PdrFilterConfig
    threshold: float
    threshold_heading: float
    sigma_heading_rad: float
    yaw0_rad: float  # heading of the AHRS frame in the room (the start yaw)


def start_state(fix: PoseMeasurement, config: Any, R_ahrs_at_fix: np.ndarray | None = None,
                right_axis_body=(1.0, 0.0, 0.0), sigma_heading_rad: float | None = None) -> tuple[PdrState, FilterSetup]:
    """``run_pdr_fused``'s initial state at ``fix`` (``PdrFilter``'s start,
    ``fusion.pdr_filter.initial_state``): x = [fix xy, 0, initial_scale, ...];
    the start yaw is the fix's yaw, shifted like ``fusion.pdr_filter.start_pdr`` by the heading
    error at the fix's instant when that exceeds 5 deg (``R_ahrs_at_fix``: the AHRS-frame
    attitude of the first sample at or after the fix).  ``sigma_heading_rad``: the start heading's
    std instead of the config's (the live restart after an IMU hole, ``PdrLiveTracker._restart_yaw``);
    the setup keeps the config's for later re-anchoring."""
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

    x, P = initial_state(fix, config, sig_h if sigma_heading_rad is None else float(sigma_heading_rad))  # PdrFilter's start (rate and fix-bias states included)
    setup = FilterSetup(config, float(chi2.ppf(config.gate_probability, df=2)),
                        float(chi2.ppf(config.gate_probability, df=1)), sig_h, yaw0)
    return PdrState(int(fix.t_ns), int(fix.t_ns), x, P), setup


def apply_fix(state: PdrState, fix: PoseMeasurement, setup: FilterSetup,
              R_ahrs: np.ndarray | None = None) -> tuple[PdrState, str, float]:
    """One fix as ``fusion.pdr_filter.PdrFilter`` applies it: the optional tilt test against the
    AHRS (``tilt_error_rad``), the gated position update (``update_position``), the optional
    heading update (``fix_heading_offset`` / ``update_heading``) and the re-anchoring after
    ``max_consecutive_rejections``; after a bridged IMU hole the gate of
    ``fusion.pdr_holes.gate_after_hole`` (``state.hole_gate``).  ``R_ahrs``: the room-frame AHRS
    attitude at the fix's instant (needed by the two optional parts).  Returns (state,
    "accepted" | "gated" | "reanchor" | "tilt", NIS)."""
    from fusion.pdr_holes import gate_after_hole

    x, P, rejections, decision, nis, gate = gate_after_hole(state.x, state.P, state.rejections, state.hole_gate, fix,
                                                            R_ahrs, setup.config, setup.threshold,
                                                            setup.threshold_heading, setup.sigma_heading_rad)
    return (replace(state, t_ns=max(state.t_ns, int(fix.t_ns)), x=x, P=P, rejections=rejections, hole_gate=gate),
            decision, nis)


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
# The bounds, the inflation and the fill are ``fusion.pdr_holes``'s (one implementation for the live
# tracker and the offline replay); re-exported here.

from fusion.pdr_holes import (TURN_RATE_BOUND_RAD_S, TURN_RATE_CHANGE_BOUND_RAD_S,  # noqa: E402,F401
                              WALK_SPEED_BOUND_M_S, anchors_after_long_hole, gate_after, hold_after_fixes,
                              hole_fill, hole_inflation, hole_turn_bound_rad_s, predict_hole)


def apply_hole(state: PdrState, t_ns: int, hole_s: float, setup: FilterSetup, length_m: float = 0.0,
               heading_rad: float = 0.0, turn_bound_rad_s: float = TURN_RATE_BOUND_RAD_S) -> PdrState:
    """A bridged IMU hole of ``hole_s`` starting at ``t_ns``: ``fusion.pdr_holes.predict_hole``
    (the walk over it, ``length_m`` along ``heading_rad`` (room frame), then ``hole_inflation``),
    as ``fusion.pdr_filter.PdrFilter`` applies a hole event offline, and the gate after it
    (``fusion.pdr_holes.gate_after``).  No step is counted: the detector saw none."""
    x, P, _ = predict_hole(state.x, state.P, hole_s, setup.config, length_m, heading_rad, turn_bound_rad_s)
    gate = gate_after(state.hole_gate, hole_inflation(hole_s, turn_bound_rad_s)[0])
    return replace(state, t_ns=max(state.t_ns, int(t_ns)), x=x, P=P, hole_gate=gate)
