"""The error-state Kalman filter: a thin stateful shell over the pure kernels.

It sequences ``propagation.propagate``, the updates of ``update`` and the out-of-sequence
buffer of ``buffer``; it knows no file format (STYLE.md points 1 and 4).  Usage::

    state0 = initial_state(fix0, accel_mean, gyro_mean, config)
    f = Eskf(imu_model, config, state0)
    for each IMU interval (t_prev, t_k]:
        f.step(t_k, omega, f_specific, fixes=fixes_arrived_in_interval)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.records import ImuModel, PoseMeasurement
from fusion.buffer import FixStep, ImuStep, StateBuffer, Step
from fusion.config import FusionConfig
from fusion.propagation import FixBiasModel, ProcessNoise, propagate
from fusion.state import (
    AUGMENTED_DIM,
    DBFIX,
    DP,
    DV,
    ERROR_DIM,
    FilterState,
    NominalState,
    inflate,
    initial_covariance,
)
from fusion.update import (
    Innovation,
    horizontal_speed_model,
    nonholonomic_model,
    pose_model,
    position_model,
    update,
    zero_velocity_model,
)


@dataclass(frozen=True)
class FixLog:
    """What happened to one fix (the last decision, after any replay)."""

    index: int
    t_ns: int  # the instant the fix describes
    arrival_t_ns: int
    applied_t_ns: int  # where the filter applied it (t_ns, or arrival in "at_arrival" mode)
    kind: str  # "position" | "pose"
    nis: float
    threshold: float
    accepted: bool
    reason: str  # "ok" | "gate" | "forced" | "too_old" | "before_start"


def attitude_from_gravity(accel_mean_body: np.ndarray, yaw_rad: float) -> np.ndarray:
    """R_world_from_body whose body z matches the measured specific force (pointing up).

    With R = Rz(yaw) Rx(pitch) Ry(roll) (CONVENTIONS.md), R^T e_z = (-sin r cos p, sin p,
    cos r cos p), so pitch = asin(f_y / |f|), roll = atan2(-f_x, f_z).
    """
    f = np.asarray(accel_mean_body, dtype=float)
    u = f / np.linalg.norm(f)
    pitch = float(np.arcsin(np.clip(u[1], -1.0, 1.0)))
    roll = float(np.arctan2(-u[0], u[2]))
    return Rotation.from_euler("ZXY", [yaw_rad, pitch, roll]).as_matrix()


def initial_state(fix: PoseMeasurement, t_ns: int, accel_mean_body: np.ndarray,
                  gyro_mean_body: np.ndarray, config: FusionConfig) -> FilterState:
    """Position from the first fix, roll/pitch from the gravity direction, yaw from a pose
    fix (or ``config.init.initial_yaw_rad``, or 0), zero velocity, zero (or averaged) biases."""
    ic = config.init
    if ic.initial_yaw_rad is not None:
        yaw = float(ic.initial_yaw_rad)
    elif fix.R_world_from_body is not None:
        yaw = float(Rotation.from_matrix(fix.R_world_from_body).as_euler("ZXY")[0])
    else:
        yaw = 0.0
    R0 = attitude_from_gravity(accel_mean_body, yaw)
    bg = np.asarray(gyro_mean_body, dtype=float) if ic.gyro_bias_from_window else np.zeros(3)
    known_p = ic.initial_position_m is not None
    p0 = np.asarray(ic.initial_position_m if known_p else fix.p_m, dtype=float).copy()
    nominal = NominalState(int(t_ns), p0, np.zeros(3), R0, np.zeros(3), bg.copy())
    if ic.sigma_p_m is not None:
        sp = np.full(3, ic.sigma_p_m)
    else:
        sp = np.sqrt(np.clip(np.diag(np.asarray(fix.cov))[:3], 1e-12, None))
    sig = np.concatenate([
        sp, np.full(3, ic.sigma_v_m_s),
        [ic.sigma_roll_pitch_rad, ic.sigma_roll_pitch_rad, ic.sigma_yaw_rad],
        np.full(3, ic.sigma_accel_bias_m_s2), np.full(3, ic.sigma_gyro_bias_rad_s)])
    P0 = initial_covariance(sig)
    model = fix_bias_model(config)
    if model is None:
        return FilterState(nominal, P0)
    # From the first fix: z0 = p + b + w with b ~ N(0, sb^2), so p = z0 - b - w: var(p) =
    # var(w) + sb^2 and cov(p, b) = -sb^2 (the first fix's bias is unknown, not zero).  From
    # a known start position p and b are independent.
    var_b = model.mask() * model.sigma_m**2
    P = np.zeros((AUGMENTED_DIM, AUGMENTED_DIM))
    P[:ERROR_DIM, :ERROR_DIM] = P0
    ib = np.arange(DBFIX.offset, DBFIX.offset + 3)
    P[ib, ib] = var_b
    if not known_p:
        ip = np.arange(DP.offset, DP.offset + 3)
        P[ip, ip] += var_b
        P[ip, ib] = P[ib, ip] = -var_b
    return FilterState(NominalState(nominal.t_ns, nominal.p_m, nominal.v_m_s,
                                    nominal.R_world_from_body, nominal.accel_bias_m_s2,
                                    nominal.gyro_bias_rad_s, np.zeros(3)), P)


def fix_bias_model(config: FusionConfig) -> FixBiasModel | None:
    """The Gauss-Markov fix-bias model of ``config.fix_bias`` (None when disabled)."""
    fb = config.fix_bias
    if not fb.enabled:
        return None
    return FixBiasModel(fb.sigma_m, fb.correlation_time_s, (0, 1) if fb.horizontal_only
                        else (0, 1, 2), fb.correlation_distance_m)


class Eskf:
    """Sequences propagation, updates, gating and out-of-sequence replay."""

    def __init__(self, imu_model: ImuModel, config: FusionConfig, initial: FilterState):
        self.config = config
        self.noise = ProcessNoise.from_imu_model(imu_model, noise_scale=config.imu_noise_scale,
                                                 walk_scale=config.imu_bias_walk_scale)
        self._gravity = np.array([0.0, 0.0, -config.gravity_m_s2])
        self._fix_bias = fix_bias_model(config)
        self._gate = config.gate_probability if config.gate_enabled else None
        self._state = initial
        self._buffer = StateBuffer(initial, int(config.buffer_horizon_s * 1e9))
        self._logs: dict[int, FixLog] = {}
        self._consecutive_rejections = 0
        self._n_fixes = 0
        self.pseudo_counts = {"zero_velocity": [0, 0], "nonholonomic": [0, 0],
                              "step_speed": [0, 0]}  # [accepted, gated]
        self._R_step = np.eye(1) * config.step_speed.sigma_m_s**2
        self._R_zupt = np.eye(3) * config.zero_velocity.sigma_m_s**2
        self._R_nhc = np.eye(2) * config.nonholonomic.sigma_m_s**2

    @property
    def state(self) -> FilterState:
        return self._state

    @property
    def logs(self) -> list[FixLog]:
        return [self._logs[k] for k in sorted(self._logs)]

    # -- public sequencing ---------------------------------------------------------------------

    def step(self, t_end_ns: int, omega_rad_s: np.ndarray, f_m_s2: np.ndarray, *,
             zero_velocity: bool = False, nonholonomic: bool = False,
             step_speed_m_s: float | None = None,
             fixes: Sequence[PoseMeasurement] = ()) -> FilterState:
        """Propagate over (now, t_end_ns] with one input and apply the fixes that arrived.

        Late fixes (their time <= now) are inserted into the buffer and the later steps are
        replayed ("rollback" mode); fixes inside the interval split it.
        """
        imu = ImuStep(int(t_end_ns), omega_rad_s, f_m_s2, zero_velocity, nonholonomic, True,
                      step_speed_m_s)
        inside: list[FixStep] = []
        for fix in fixes:
            fstep = self._fix_step(fix)
            if fstep is None:
                continue
            if fstep.t_ns <= self._state.t_ns:
                self._insert_late(fstep)
            else:
                inside.append(fstep)
        for fstep in sorted(inside, key=lambda s: (s.t_ns, s.index)):
            if fstep.t_ns > imu.t_ns:  # arrived before the instant it describes: clamp
                fstep = FixStep(imu.t_ns, fstep.index, fstep.fix, fstep.force)
            self._advance(imu.first_half(fstep.t_ns))
            self._advance(fstep)
        self._advance(imu)
        self._buffer.trim(self._state.t_ns)
        return self._state

    # -- internals -----------------------------------------------------------------------------

    def _fix_step(self, fix: PoseMeasurement) -> FixStep | None:
        index = self._n_fixes
        self._n_fixes += 1
        t_apply = int(fix.t_ns) if self.config.oos_mode == "rollback" else int(fix.arrival_t_ns)
        if t_apply < self._buffer.earliest_ns:
            reason = "too_old"
            self._logs[index] = FixLog(index, int(fix.t_ns), int(fix.arrival_t_ns), t_apply,
                                       "position" if fix.position_only else "pose",
                                       float("nan"), float("nan"), False, reason)
            return None
        force = self._consecutive_rejections >= self.config.max_consecutive_rejections
        return FixStep(t_apply, index, fix, force)

    def _insert_late(self, fstep: FixStep) -> None:
        state, pre, post = self._buffer.rewind(fstep.t_ns)
        self._state = state
        for s in pre:
            self._advance(s)
        self._advance(fstep)
        for s in post:
            self._advance(s, replay=True)

    def _advance(self, step: Step, replay: bool = False) -> None:
        if isinstance(step, ImuStep):
            state = propagate(self._state, step.omega_rad_s, step.f_m_s2, step.t_ns, self.noise,
                              self._gravity, self._fix_bias)
            if step.zero_velocity:
                y, H = zero_velocity_model(state)
                state, inn = update(state, y, H, self._R_zupt, kind="zero_velocity",
                                    gate_probability=self._gate)
                self._count(inn, replay)
            if step.nonholonomic:
                y, H = nonholonomic_model(state, step.omega_rad_s,
                                          self.config.nonholonomic.lever_forward_m)
                R_nhc = self._R_nhc
                lever = self.config.nonholonomic.turn_lever_m
                if lever > 0.0:
                    w_z = float(step.omega_rad_s[2] - state.nominal.gyro_bias_rad_s[2])
                    R_nhc = R_nhc + np.eye(2) * (w_z * lever) ** 2
                state, inn = update(state, y, H, R_nhc, kind="nonholonomic",
                                    gate_probability=self._gate)
                self._count(inn, replay)
            if step.step_speed_m_s is not None:
                y, H = horizontal_speed_model(state, step.step_speed_m_s)
                state, inn = update(state, y, H, self._R_step, kind="step_speed",
                                    gate_probability=self._gate)
                self._count(inn, replay)
        else:
            state = self._apply_fix(step, replay)
        self._state = state
        self._buffer.append(step, state)

    def _count(self, inn: Innovation, replay: bool) -> None:
        if not replay:
            self.pseudo_counts[inn.kind][0 if inn.accepted else 1] += 1

    def _apply_fix(self, step: FixStep, replay: bool) -> FilterState:
        fix = step.fix
        state = self._state
        cov = np.asarray(fix.cov, dtype=float)
        if fix.position_only:
            y, H = position_model(state, fix.p_m)
            kind = "position"
        else:
            y, H = pose_model(state, fix.p_m, fix.R_world_from_body)
            kind = "pose"
        if step.force:
            # Re-anchor: the track is lost, so widen position and velocity before accepting.
            state = FilterState(state.nominal,
                                inflate(inflate(state.P, DP, y[:3] ** 2), DV,
                                        np.full(3, self.config.init.sigma_v_m_s**2)))
        new_state, inn = update(state, y, H, cov, kind=kind, gate_probability=self._gate,
                                force=step.force)
        if not replay:
            if inn.accepted and inn.reason == "ok":
                self._consecutive_rejections = 0
            elif inn.reason == "forced":
                self._consecutive_rejections = 0
            else:
                self._consecutive_rejections += 1
        self._logs[step.index] = FixLog(step.index, int(fix.t_ns), int(fix.arrival_t_ns),
                                        step.t_ns, kind, inn.nis, inn.threshold, inn.accepted,
                                        inn.reason)
        return new_state
