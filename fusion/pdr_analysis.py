"""Covariance analysis of the PDR filter: the covariance of ITS error under a measured noise model.

A filter tuned for robustness (the handheld default: a 0.4 m floor on every fix, larger step
noise) reports its own covariance P, which is what its gains assume, not what its errors do:
on the simulated walks its horizontal NEES is about 0.5 (docs/walks.md).
The error of a linear(ised) filter with gains K_k under noise (Q_true, R_true) and the same
transition F_k has the covariance (Gelb 1974, "Applied Optimal Estimation", sec. 7.2;
Maybeck 1979 vol. 1, sec. 6.8)

    predict:  P_e <- F P_e F^T + Q_true
    update:   P_e <- (I - K H) P_e (I - K H)^T + K R_true K^T      (Joseph form, any K)

with K the filter's own gain (from its P and its R) and the filter's own accept / reject
decisions.  ``PdrFilterConfig.covariance_analysis`` names (Q_true, R_true) as values of the
noise fields (``ANALYSIS_NOISE_FIELDS``); the analysed covariance then becomes the output's
``cov_p``, and nothing else changes: not the estimates, not the gate, not the smoother.

``PdrFilter`` records what each event did (``StepOp`` / ``FixOp``, in ``_replay_from``) and
``analysed_covariances`` replays those operations on P_e.  F is the filter's own (the
correlation times are not analysis fields), so the error follows the same transition.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from datasets.records import PoseMeasurement
from fusion.pdr_config import PdrFilterConfig
from fusion.pdr_holes import HoleInflation, inflate
from fusion.pdr_model import (fix_heading_offset, heading_jacobian, heading_states, joseph, position_gain,
                              position_jacobian, predict_step, reanchored_covariance, state_layout, update_heading,
                              update_position)


@dataclass(frozen=True)
class StepOp:
    """A (part of a) step predicted from the state ``x``: ``predict_step``'s arguments."""

    x: np.ndarray
    length_m: float
    heading_rad: float
    dt_s: float
    fraction: float
    turn_rad: float


@dataclass(frozen=True)
class FixOp:
    """A fix applied to the state (``x``, ``P``) (``apply_fix``) with the AHRS attitude it was
    given and the filter's decision ("accepted" | "gated" | "reanchor" | "tilt")."""

    x: np.ndarray
    P: np.ndarray
    fix: PoseMeasurement
    R_ahrs: np.ndarray | None
    decision: str


def analysis_config(config: PdrFilterConfig) -> PdrFilterConfig | None:
    """The filter's configuration with the analysed noise (None without an analysis)."""
    if config.covariance_analysis is None:
        return None
    return replace(config, covariance_analysis=None, **dict(config.covariance_analysis))


def analysed_step(P_e: np.ndarray, op: StepOp, truth: PdrFilterConfig) -> np.ndarray:
    """P_e after the step ``op``: the filter's F at its state, the analysed Q."""
    return predict_step(op.x, P_e, op.length_m, op.heading_rad, op.dt_s, truth, fraction=op.fraction,
                        turn_rad=op.turn_rad)[1]


def analysed_fix(P_e: np.ndarray, op: FixOp, config: PdrFilterConfig, truth: PdrFilterConfig,
                 threshold_heading: float) -> np.ndarray:
    """P_e after the fix ``op``: the filter's gains (from its P and its R) in the Joseph form
    with the analysed R; a gated or tilt-dropped fix leaves it; a re-anchoring puts the position
    error at the fix's (analysed) error and leaves the heading error as it was (the filter's
    own re-anchoring raises its heading variance as a design margin; the heading estimate does
    not change)."""
    if op.decision in ("gated", "tilt"):
        return P_e
    fix = op.fix
    lay = state_layout(config, len(op.x))
    R = fix.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    R_e = fix.cov[:2, :2] + np.eye(2) * truth.fix_sigma_floor_m**2
    if op.decision == "reanchor":
        return reanchored_covariance(P_e, R_e, truth, 0.0)
    consider = heading_states(lay) if config.position_fix_consider_heading else ()
    H = position_jacobian(len(op.x), lay.position_bias)
    K = position_gain(op.P, H, H @ op.P @ H.T + R, consider)
    P_e = joseph(P_e, K, H, R_e)
    if config.fix_heading_sigma_floor_rad is None or fix.R_world_from_body is None or op.R_ahrs is None:
        return P_e
    # the heading update of ``apply_fix`` on the filter's state after its (accepted) position
    # update, both by the filter's own functions: its decision, and its gain on P_e
    x, P, _, _ = update_position(op.x, op.P, np.asarray(fix.p_m, float)[:2], R, np.inf, lay.position_bias, consider)
    z, var = fix_heading_offset(fix, op.R_ahrs)
    r = var + config.fix_heading_sigma_floor_rad**2
    if not update_heading(x, P, z, r, threshold_heading, lay.heading_bias)[3]:
        return P_e
    h = heading_jacobian(len(x), lay.heading_bias)
    k = (P @ h / float(h @ P @ h + r))[:, None]  # update_heading's gain
    return joseph(P_e, k, h[None, :], np.array([[var + truth.fix_heading_sigma_floor_rad**2]]))


def analysed_covariances(start: PoseMeasurement, ops: list[list[StepOp | FixOp]], config: PdrFilterConfig,
                         threshold_heading: float) -> np.ndarray | None:
    """(N + 1, n, n): the analysed error covariance at the start and after each event (the
    operations ``ops`` per event, in order); None without ``config.covariance_analysis``."""
    truth = analysis_config(config)
    if truth is None:
        return None
    from fusion.pdr_model import initial_state

    has_attitude = start.R_world_from_body is not None
    sig_h = truth.initial_sigma_heading_rad if has_attitude else truth.initial_sigma_heading_position_only_rad
    P_e = initial_state(start, truth, sig_h)[1]
    return np.array(analysed_after(P_e, ops, config, threshold_heading, truth=truth, out=[P_e]))


def analysed_after(P_e: np.ndarray, ops: list[list[StepOp | FixOp]], config: PdrFilterConfig,
                   threshold_heading: float, *, truth: PdrFilterConfig | None = None,
                   out: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """``out`` extended by the analysed covariance after each event of ``ops``, starting from
    ``P_e`` (the covariance before the first of them): the loop of ``analysed_covariances``, so
    a caller that keeps the covariances of an unchanged prefix of events continues from there
    (``PdrFilter.analysed_covariances``) with the same numbers."""
    truth = truth if truth is not None else analysis_config(config)
    out = [] if out is None else out
    for event in ops:
        for op in event:
            if isinstance(op, StepOp):
                P_e = analysed_step(P_e, op, truth)
            elif isinstance(op, HoleInflation):  # a bridged IMU hole: the same bounds (fusion.pdr_holes)
                P_e = inflate(P_e, op.var_p, op.var_psi)
            else:
                P_e = analysed_fix(P_e, op, config, truth, threshold_heading)
        out.append(P_e)
    return out
