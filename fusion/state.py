"""Nominal state, the 15-dim error state as a type, and every covariance operation.

CONVENTIONS.md "Error-state filter": nominal [p, v, R_world_from_body, b_a, b_g]; error
[dp, dv, dtheta, dba, dbg] with the attitude error local, R_true = R_est Exp(dtheta)
(Sola 2017, "Quaternion kinematics for the error-state Kalman filter", sec. 5 and 7 with the
local-error variant of sec. 7.2.3).  This module is the only one that writes a covariance
(STYLE.md point 5): propagation, Joseph update and reset all live here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ERROR_DIM = 15


@dataclass(frozen=True)
class Block:
    """One block of the error state: name, offset, size and its slice."""

    name: str
    offset: int
    size: int = 3

    @property
    def slice(self) -> slice:
        return slice(self.offset, self.offset + self.size)


# Error-state layout, covariance order follows it (CONVENTIONS.md).
DP = Block("dp", 0)
DV = Block("dv", 3)
DTHETA = Block("dtheta", 6)
DBA = Block("dba", 9)
DBG = Block("dbg", 12)
BLOCKS = (DP, DV, DTHETA, DBA, DBG)
# Optional augmented block (present when P is 18 x 18): a first-order Gauss-Markov bias of the
# position fixes, z = p + b_fix + w (``FusionConfig.fix_bias``; state augmentation with a shaping
# filter for time-correlated measurement noise, Gelb 1974 "Applied Optimal Estimation").  Its nominal value lives in
# ``NominalState.fix_bias_m``.
DBFIX = Block("dbfix", ERROR_DIM)
AUGMENTED_DIM = ERROR_DIM + DBFIX.size


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x with [v]x u = v x u."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, Sola (2017) eq. (77); Taylor form for tiny angles."""
    theta2 = float(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = skew(phi)
    if theta2 < 1e-16:
        return np.eye(3) + K + 0.5 * (K @ K)
    theta = np.sqrt(theta2)
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta2) * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of ``so3_exp`` (rotation vector), Sola (2017) eq. (79).

    theta = atan2(sin, cos) from the skew part and the trace (accurate near 0); within ~8 deg
    of pi, where the skew part vanishes, scipy's quaternion-based conversion takes over.
    """
    w = np.array((R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]))  # 2 sin(theta) u
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    if c < -0.99:
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(R).as_rotvec()
    s2 = float(np.sqrt(w @ w))  # 2 sin(theta)
    if s2 < 1e-12:
        return 0.5 * w
    theta = math.atan2(0.5 * s2, c)
    return w * (theta / s2)


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(phi): Exp(phi + dphi) ~ Exp(phi) Exp(J_r(phi) dphi), Sola (2017) eq. (143)."""
    theta2 = float(phi @ phi)
    K = skew(phi)
    if theta2 < 1e-12:
        return np.eye(3) - 0.5 * K + (K @ K) / 6.0
    theta = np.sqrt(theta2)
    return (np.eye(3) - ((1.0 - np.cos(theta)) / theta2) * K
            + ((theta - np.sin(theta)) / (theta2 * theta)) * (K @ K))


@dataclass(frozen=True)
class NominalState:
    """The large-signal state; arrays are never mutated after construction."""

    t_ns: int
    p_m: np.ndarray  # (3,) body origin in world
    v_m_s: np.ndarray  # (3,) in world
    R_world_from_body: np.ndarray  # (3, 3)
    accel_bias_m_s2: np.ndarray  # (3,) body
    gyro_bias_rad_s: np.ndarray  # (3,) body
    fix_bias_m: np.ndarray | None = None  # (3,) world: bias of the position fixes, if modelled


@dataclass(frozen=True)
class FilterState:
    """Nominal state plus the 15x15 error covariance (order of ``BLOCKS``), or 18x18 with the
    fix-bias block ``DBFIX`` appended when ``nominal.fix_bias_m`` is set."""

    nominal: NominalState
    P: np.ndarray

    @property
    def t_ns(self) -> int:
        return self.nominal.t_ns


def inject(nominal: NominalState, dx: np.ndarray) -> NominalState:
    """Box-plus: x_true = x_nominal [+] dx, Sola (2017) eq. (283) with the local dtheta.

    A 15-vector leaves the fix bias (if any) unchanged; an 18-vector also corrects it."""
    fix_bias = nominal.fix_bias_m
    if fix_bias is not None and dx.shape[0] > ERROR_DIM:
        fix_bias = fix_bias + dx[DBFIX.slice]
    return NominalState(
        t_ns=nominal.t_ns,
        p_m=nominal.p_m + dx[DP.slice],
        v_m_s=nominal.v_m_s + dx[DV.slice],
        R_world_from_body=nominal.R_world_from_body @ so3_exp(dx[DTHETA.slice]),
        accel_bias_m_s2=nominal.accel_bias_m_s2 + dx[DBA.slice],
        gyro_bias_rad_s=nominal.gyro_bias_rad_s + dx[DBG.slice],
        fix_bias_m=fix_bias,
    )


def difference(a: NominalState, b: NominalState) -> np.ndarray:
    """Box-minus: the error dx with a = b [+] dx (attitude error local to b); 18-vector when
    both carry a fix bias."""
    both = a.fix_bias_m is not None and b.fix_bias_m is not None
    dx = np.empty(AUGMENTED_DIM if both else ERROR_DIM)
    dx[DP.slice] = a.p_m - b.p_m
    dx[DV.slice] = a.v_m_s - b.v_m_s
    dx[DTHETA.slice] = so3_log(b.R_world_from_body.T @ a.R_world_from_body)
    dx[DBA.slice] = a.accel_bias_m_s2 - b.accel_bias_m_s2
    dx[DBG.slice] = a.gyro_bias_rad_s - b.gyro_bias_rad_s
    if both:
        dx[DBFIX.slice] = a.fix_bias_m - b.fix_bias_m
    return dx


def reset_jacobian(dtheta: np.ndarray, dim: int = ERROR_DIM) -> np.ndarray:
    """G = d(dx_new)/d(dx) after injecting dtheta, Sola (2017) eq. (287): I - [dtheta/2]x.

    After injection the true attitude is R_new Exp(dtheta_new) with R_new = R Exp(dtheta);
    so dtheta_new = Log(Exp(-dtheta) Exp(dtheta + d)) ~ (I - [dtheta]x / 2) d to first order.
    """
    G = np.eye(dim)  # the fix-bias block (dim 18) is additive: its reset is the identity
    G[DTHETA.slice, DTHETA.slice] -= 0.5 * skew(dtheta)
    return G


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def propagate_covariance(P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P <- F P F^T + Q, Sola (2017) eq. (269)."""
    return symmetrize(F @ P @ F.T + Q)


def joseph_update(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Joseph form (I - KH) P (I - KH)^T + K R K^T, Sola (2017) eq. (276): stays symmetric
    positive definite under round-off, unlike P - KSK^T."""
    IKH = np.eye(P.shape[0]) - K @ H
    return symmetrize(IKH @ P @ IKH.T + K @ R @ K.T)


def reset_covariance(P: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """P <- G P G^T after injection, Sola (2017) eq. (285)."""
    G = reset_jacobian(dtheta, P.shape[0])
    return symmetrize(G @ P @ G.T)


def correct(state: FilterState, dx: np.ndarray, P_post: np.ndarray) -> FilterState:
    """Inject the estimated error and reset it to zero (Sola 2017 sec. 6.2-6.3)."""
    return FilterState(inject(state.nominal, dx), reset_covariance(P_post, dx[DTHETA.slice]))


def initial_covariance(sigmas: np.ndarray) -> np.ndarray:
    """Diagonal P from 15 one-sigma values (order of ``BLOCKS``)."""
    sigmas = np.asarray(sigmas, dtype=float)
    if sigmas.shape != (ERROR_DIM,):
        raise ValueError(f"need {ERROR_DIM} sigmas, got shape {sigmas.shape}")
    return np.diag(sigmas**2)


def inflate(P: np.ndarray, block: Block, variances: np.ndarray) -> np.ndarray:
    """Add ``variances`` to the diagonal of one block (re-anchoring after a lost track)."""
    out = P.copy()
    idx = np.arange(block.offset, block.offset + block.size)
    out[idx, idx] += np.asarray(variances, dtype=float)
    return out
