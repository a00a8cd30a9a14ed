"""Measurement models, the chi-square gate and the Kalman correction (pure functions).

Every update goes through ``update``: innovation y = z (-) h(x), S = H P H^T + R, NIS =
y^T S^-1 y (filterpy's ``mahalanobis`` squared), a chi-square gate at a chosen quantile, then
K = P H^T S^-1, the Joseph-form covariance and injection + reset (Sola 2017 sec. 6, eq.
274-287).  The decision and NIS come back as an ``Innovation`` for logging.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from filterpy.stats import mahalanobis
from scipy.stats import chi2

from fusion.state import (
    DBFIX,
    DBG,
    DP,
    DTHETA,
    DV,
    ERROR_DIM,
    FilterState,
    correct,
    joseph_update,
)
from fusion.state import skew, so3_log


@dataclass(frozen=True)
class Innovation:
    """One update's innovation and gate decision."""

    t_ns: int
    kind: str  # "position", "pose", "zero_velocity", "nonholonomic", "step_speed"
    y: np.ndarray
    S: np.ndarray
    nis: float  # y^T S^-1 y
    threshold: float  # chi-square quantile for len(y) degrees of freedom (inf: gate off)
    accepted: bool
    reason: str  # "ok", "gate", "forced" (accepted although gated: re-anchoring)

    @property
    def dof(self) -> int:
        return int(len(self.y))


@lru_cache(maxsize=64)
def gate_threshold(probability: float, dof: int) -> float:
    """Chi-square quantile: the NIS below which an innovation is accepted."""
    return float(chi2.ppf(probability, dof))


# ---- measurement models: (y, H) with y = z (-) h(x) ------------------------------------------

def position_model(state: FilterState, p_meas_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z = p (world): H = [I 0 0 0 0]; with a modelled fix bias (18-state) z = p + b_fix:
    H = [I 0 0 0 0 I]."""
    fix_bias = state.nominal.fix_bias_m
    H = np.zeros((3, state.P.shape[0] if fix_bias is not None else ERROR_DIM))
    H[:, DP.slice] = np.eye(3)
    y = np.asarray(p_meas_m, dtype=float) - state.nominal.p_m
    if fix_bias is not None:
        H[:, DBFIX.slice] = np.eye(3)
        y = y - fix_bias
    return y, H


def pad_columns(H: np.ndarray, dim: int) -> np.ndarray:
    """A 15-column Jacobian widened with zero columns for augmented states (the fix bias)."""
    if H.shape[1] == dim:
        return H
    out = np.zeros((H.shape[0], dim))
    out[:, :H.shape[1]] = H
    return out


def pose_model(state: FilterState, p_meas_m: np.ndarray,
               R_meas_world_from_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z = (p, R) with R_meas = R_true Exp(n): y = [p_meas - p, Log(R^T R_meas)] (local
    attitude residual, wrapped by construction); H = [[I 0 0 0 0], [0 0 I 0 0]]."""
    H = np.zeros((6, ERROR_DIM))
    H[0:3, DP.slice] = np.eye(3)
    H[3:6, DTHETA.slice] = np.eye(3)
    y = np.empty(6)
    y[0:3] = np.asarray(p_meas_m, dtype=float) - state.nominal.p_m
    y[3:6] = so3_log(state.nominal.R_world_from_body.T @ R_meas_world_from_body)
    if state.nominal.fix_bias_m is not None:  # z_p = p + b_fix, as in ``position_model``
        H = pad_columns(H, state.P.shape[0])
        H[0:3, DBFIX.slice] = np.eye(3)
        y[0:3] -= state.nominal.fix_bias_m
    return y, H


def zero_velocity_model(state: FilterState) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-measurement v = 0 while still (ZUPT): H = [0 I 0 0 0]."""
    H = np.zeros((3, ERROR_DIM))
    H[:, DV.slice] = np.eye(3)
    return -state.nominal.v_m_s, H


def nonholonomic_model(state: FilterState, omega_rad_s: np.ndarray | None = None,
                       lever_forward_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Cart constraint: body velocity v_b = R^T v has zero x (sideways) and z (up) parts.

    With R_true = R Exp(dtheta): v_b,true ~ v_b + R^T dv + [v_b]x dtheta, so
    H = rows x and z of [0, R^T, [v_b]x, 0, 0].

    Lever arm: an IMU ``lever_forward_m`` ahead (body +y) of the point that does not slip
    (the rear axle) moves sideways at w x r = (-w_z l, 0, 0) when the cart turns, so the x row
    becomes v_b,x + w_z l = 0 with w_z = omega_z - b_g,z (measured rate, ``omega_rad_s``):
    its Jacobian gains -l on dbg_z.
    """
    R = state.nominal.R_world_from_body
    v_b = R.T @ state.nominal.v_m_s
    H_full = np.zeros((3, ERROR_DIM))
    H_full[:, DV.slice] = R.T
    H_full[:, DTHETA.slice] = skew(v_b)
    rows = [0, 2]
    h = v_b[rows]
    if lever_forward_m != 0.0 and omega_rad_s is not None:
        w_z = float(omega_rad_s[2] - state.nominal.gyro_bias_rad_s[2])
        h = h + np.array([w_z * lever_forward_m, 0.0])
        H_full[0, DBG.offset + 2] = -lever_forward_m
    return -h, H_full[rows]


def horizontal_speed_model(state: FilterState,
                           speed_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """z = |v_xy| (PDR step speed): H = [0, v_xy^T / |v_xy|, 0, 0, 0, 0].

    Near standstill the direction is undefined; the body +y axis (the phone's head, the
    walking direction of CONVENTIONS.md's zero pose) projected on the floor stands in.
    """
    v = state.nominal.v_m_s
    s = float(np.hypot(v[0], v[1]))
    if s > 1e-3:
        u = v[:2] / s
    else:
        head = state.nominal.R_world_from_body[:2, 1]
        u = head / max(float(np.hypot(head[0], head[1])), 1e-9)
    H = np.zeros((1, ERROR_DIM))
    H[0, DV.offset:DV.offset + 2] = u
    return np.array([float(speed_m_s) - s]), H


# ---- the update ------------------------------------------------------------------------------

def innovation(state: FilterState, y: np.ndarray, H: np.ndarray, R: np.ndarray, *, kind: str,
               gate_probability: float | None) -> Innovation:
    """NIS and gate decision; ``gate_probability=None`` accepts everything (threshold inf)."""
    H = pad_columns(H, state.P.shape[0])
    S = H @ state.P @ H.T + R
    S = 0.5 * (S + S.T)
    nis = float(mahalanobis(y, np.zeros(len(y)), S) ** 2)
    threshold = float("inf") if gate_probability is None else gate_threshold(
        float(gate_probability), len(y))
    accepted = nis <= threshold
    return Innovation(state.t_ns, kind, y, S, nis, threshold, accepted,
                      "ok" if accepted else "gate")


def apply_innovation(state: FilterState, inn: Innovation, H: np.ndarray,
                     R: np.ndarray) -> FilterState:
    """K = P H^T S^-1, dx = K y, Joseph covariance, inject and reset (Sola 2017 eq. 274-287)."""
    H = pad_columns(H, state.P.shape[0])
    PHt = state.P @ H.T
    K = np.linalg.solve(inn.S, PHt.T).T
    dx = K @ inn.y
    P_post = joseph_update(state.P, K, H, R)
    return correct(state, dx, P_post)


def update(state: FilterState, y: np.ndarray, H: np.ndarray, R: np.ndarray, *, kind: str,
           gate_probability: float | None, force: bool = False
           ) -> tuple[FilterState, Innovation]:
    """Gate, then correct if accepted (or ``force``: accepted with reason "forced")."""
    inn = innovation(state, y, H, R, kind=kind, gate_probability=gate_probability)
    if not inn.accepted and force:
        inn = Innovation(inn.t_ns, kind, inn.y, inn.S, inn.nis, inn.threshold, True, "forced")
    if not inn.accepted:
        return state, inn
    return apply_innovation(state, inn, H, R), inn
