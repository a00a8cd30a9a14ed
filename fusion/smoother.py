"""The ``smoothed`` estimator: an error-state Rauch-Tung-Striebel smoother for replay.

Forward: the same kernels as the filter (``propagation.propagate``, ``update.update``), with
every fix applied at the first IMU sample at or after the instant it describes (offline, so
latency does not matter).  Each IMU sample keeps the predicted state x_k^-, the corrected
state x_k^+ and the transition F_k of the interval (t_{k-1}, t_k].

Backward (Rauch, Tung and Striebel 1965; error-state form as in Sola 2017 sec. 7 with the
local attitude error):

    C_k   = P_k^+ F_{k+1}^T (P_{k+1}^-)^-1
    dx_k  = C_k (x_{k+1}^s [-] x_{k+1}^-)              (box-minus, local at x_{k+1}^-)
    x_k^s = x_k^+ [+] dx_k
    P_k^s = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T

The reset Jacobian of the forward injections is neglected in the backward pass (first order).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.frames import xyzw_to_wxyz
from datasets.records import ImuData, ImuModel, PoseMeasurement, Trajectory
from fusion.config import FusionConfig
from fusion.eskf import initial_state
from fusion.propagation import ProcessNoise, propagate_with_transition
from fusion.eskf import fix_bias_model
from fusion.run import FusionInputError, _every, imu_inputs, standing_mask
from fusion.state import FilterState, difference, inject
from fusion.update import nonholonomic_model, pose_model, position_model, update
from fusion.update import zero_velocity_model


def run_smoothed(imu: ImuData, imu_model: ImuModel, fixes: Sequence[PoseMeasurement],
                 config: FusionConfig = FusionConfig()) -> tuple[Trajectory, Trajectory]:
    """(smoothed, forward-filtered) trajectories at the IMU rate from the first fix's instant.

    The forward pass handles fixes, zero-velocity and non-holonomic updates of ``config``
    (PDR step speed is not used here).
    """
    if len(imu) < 2 or not fixes:
        raise FusionInputError("run_smoothed needs two IMU samples and at least one fix")
    t = np.asarray(imu.t_ns, dtype=np.int64)
    fx = sorted(fixes, key=lambda f: int(f.t_ns))
    k0 = int(np.searchsorted(t, int(fx[0].t_ns), side="left"))
    if k0 >= len(t) - 1:
        raise FusionInputError("no IMU samples after the first fix")
    lo = int(np.searchsorted(t, t[k0] - int(config.init.gravity_window_s * 1e9), side="left"))
    state = initial_state(fx[0], int(t[k0]), np.mean(imu.accel_m_s2[lo:k0 + 1], axis=0),
                          np.mean(imu.gyro_rad_s[lo:k0 + 1], axis=0), config)
    noise = ProcessNoise.from_imu_model(imu_model, noise_scale=config.imu_noise_scale,
                                        walk_scale=config.imu_bias_walk_scale)
    g = np.array([0.0, 0.0, -config.gravity_m_s2])
    gate = config.gate_probability if config.gate_enabled else None
    omega_in, f_in = imu_inputs(imu, config.imu_input)
    n = len(t)
    zupt = np.zeros(n, dtype=bool)
    if config.zero_velocity.enabled:
        zupt = standing_mask(imu, config) & _every(t, config.zero_velocity.rate_hz)
    nhc = _every(t, config.nonholonomic.rate_hz) if config.nonholonomic.enabled else zupt & False
    R_zupt = np.eye(3) * config.zero_velocity.sigma_m_s**2
    R_nhc = np.eye(2) * config.nonholonomic.sigma_m_s**2
    fix_t = np.array([int(f.t_ns) for f in fx], dtype=np.int64)
    j = 1
    priors: list[FilterState] = [state]
    posts: list[FilterState] = [state]
    Fs: list[np.ndarray] = [np.eye(state.P.shape[0])]
    bias_model = fix_bias_model(config)
    for k in range(k0 + 1, n):
        state, F = propagate_with_transition(state, omega_in[k], f_in[k], int(t[k]), noise, g,
                                             bias_model)
        priors.append(state)
        Fs.append(F)
        if zupt[k]:
            y, H = zero_velocity_model(state)
            state, _ = update(state, y, H, R_zupt, kind="zero_velocity", gate_probability=gate)
        if nhc[k]:
            y, H = nonholonomic_model(state, omega_in[k], config.nonholonomic.lever_forward_m)
            state, _ = update(state, y, H, R_nhc, kind="nonholonomic", gate_probability=gate)
        hi = int(np.searchsorted(fix_t, int(t[k]), side="right"))
        for fix in fx[j:hi]:
            if fix.position_only:
                y, H = position_model(state, fix.p_m)
            else:
                y, H = pose_model(state, fix.p_m, fix.R_world_from_body)
            state, _ = update(state, y, H, np.asarray(fix.cov, dtype=float), kind="fix",
                              gate_probability=gate)
        j = max(j, hi)
        posts.append(state)

    m = len(posts)
    smooth_nom = [None] * m
    smooth_P = [None] * m
    smooth_nom[-1], smooth_P[-1] = posts[-1].nominal, posts[-1].P
    for i in range(m - 2, -1, -1):
        prior_next = priors[i + 1]
        C = np.linalg.solve(prior_next.P.T, (posts[i].P @ Fs[i + 1].T).T).T
        dx = C @ difference(smooth_nom[i + 1], prior_next.nominal)
        smooth_nom[i] = inject(posts[i].nominal, dx)
        P = posts[i].P + C @ (smooth_P[i + 1] - prior_next.P) @ C.T
        smooth_P[i] = 0.5 * (P + P.T)
    tt = t[k0:].copy()

    def as_traj(name, noms, Ps):
        p = np.array([x.p_m for x in noms])
        q = xyzw_to_wxyz(Rotation.from_matrix(np.array([x.R_world_from_body for x in noms]))
                         .as_quat())
        return Trajectory(name=name, t_ns=tt, p_m=p, q_wxyz=q,
                          cov_p=np.array([P[0:3, 0:3] for P in Ps]))

    return (as_traj("smoothed", smooth_nom, smooth_P),
            as_traj("filtered", [s.nominal for s in posts], [s.P for s in posts]))


# -- the PDR-propagated filter's smoother (fusion.pdr_filter, ``PdrFilterConfig.smoother``) --

def rts_gains(P: np.ndarray, P_pred: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Rauch-Tung-Striebel gains C_n = P_n F_n+1^T P_pred,n+1^-1 (n = 0 .. N-2) from the filtered
    covariances P (N, 4, 4), the predicted ones P_pred and the transitions F (F[n], P_pred[n]:
    from state n-1 to n; index 0 unused)."""
    A = np.einsum("nij,nkj->nik", P[:-1], F[1:])  # P_n F_n+1^T
    return np.linalg.solve(P_pred[1:], np.transpose(A, (0, 2, 1))).transpose(0, 2, 1)


def fixed_lag_smooth(x: np.ndarray, x_pred: np.ndarray, C: np.ndarray, t_ns: np.ndarray,
                     lag_s: float | None) -> np.ndarray:
    """Smoothed states (pure): state n from the data up to t_n + lag (None: all data, the RTS
    smoother), by the RTS recursion x_s,n = x_n + C_n (x_s,n+1 - x_pred,n+1) (Rauch, Tung &
    Striebel 1965; the fixed-lag form runs it back from the last state inside the lag)."""
    N = len(x)
    out = np.array(x, dtype=float, copy=True)
    if N < 2:
        return out
    if lag_s is None:
        for n in range(N - 2, -1, -1):
            out[n] = x[n] + C[n] @ (out[n + 1] - x_pred[n + 1])
        return out
    last = np.searchsorted(t_ns, np.asarray(t_ns) + int(lag_s * 1e9), side="right") - 1
    for n in range(N - 1):
        xs = x[last[n]]
        for m in range(last[n] - 1, n - 1, -1):
            xs = x[m] + C[m] @ (xs - x_pred[m + 1])
        out[n] = xs
    return out


def rts_covariances(P: np.ndarray, P_pred: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Smoothed covariances of the RTS smoother (pure; the whole run, ``lag_s=None``):
    P_s,n = P_n + C_n (P_s,n+1 - P_pred,n+1) C_n^T (Rauch, Tung & Striebel 1965), from the
    filtered P (N, d, d), the predicted P_pred (index 0 unused) and the gains of ``rts_gains``."""
    out = np.array(P, dtype=float, copy=True)
    for n in range(len(P) - 2, -1, -1):
        out[n] = P[n] + C[n] @ (out[n + 1] - P_pred[n + 1]) @ C[n].T
        out[n] = 0.5 * (out[n] + out[n].T)
    return out
