"""IMU strapdown kinematics and the discrete error-state transition (Sola 2017, sec. 5.3-5.4).

Pure functions.  One step integrates a constant body rate ``omega`` and specific force ``f``
(bias-corrected inside) over ``dt``:

    a_w   = R (f - b_a) + g                              Sola (2017) eq. (260b)
    p'    = p + v dt + a_w dt^2 / 2                      eq. (260a)
    v'    = v + a_w dt
    R'    = R Exp((omega - b_g) dt)                      eq. (260c)

and the error transition ``F`` is the exact Jacobian of this discrete map with the local
attitude error (eq. 269-270, plus the dt^2/2 terms of p and the right Jacobian on dbg so the
finite-difference test holds to round-off).  Process noise enters as impulses on v, theta,
b_a, b_g (eq. 271-272): variances density^2 * dt, from imu0/sensor.yaml.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datasets.errors import ConfigError
from datasets.records import ImuModel
from fusion.state import (
    DBFIX,
    ERROR_DIM,
    FilterState,
    NominalState,
    skew,
    so3_exp,
    so3_right_jacobian,
)


@dataclass(frozen=True)
class ProcessNoise:
    """Continuous-time densities of the IMU (RECORDING.md imu0/sensor.yaml units)."""

    accel_noise_density: float  # m/s^2/sqrt(Hz)
    gyro_noise_density: float  # rad/s/sqrt(Hz)
    accel_random_walk: float  # m/s^3/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)

    def __post_init__(self) -> None:
        for name in ("accel_noise_density", "gyro_noise_density"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"ProcessNoise.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("accel_random_walk", "gyro_random_walk"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"ProcessNoise.{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_imu_model(cls, model: ImuModel, *, noise_scale: float = 1.0,
                       walk_scale: float = 1.0) -> "ProcessNoise":
        return cls(
            accel_noise_density=model.accelerometer_noise_density * noise_scale,
            gyro_noise_density=model.gyroscope_noise_density * noise_scale,
            accel_random_walk=model.accelerometer_random_walk * walk_scale,
            gyro_random_walk=model.gyroscope_random_walk * walk_scale,
        )

    @property
    def rate_vector(self) -> np.ndarray:
        """Diagonal of Q per second of propagation (15,), computed once per instance."""
        cached = self.__dict__.get("_rate_vector")
        if cached is None:
            cached = np.zeros(ERROR_DIM)
            cached[3:6] = self.accel_noise_density**2
            cached[6:9] = self.gyro_noise_density**2
            cached[9:12] = self.accel_random_walk**2
            cached[12:15] = self.gyro_random_walk**2
            cached.flags.writeable = False
            object.__setattr__(self, "_rate_vector", cached)
        return cached

    def impulse_matrix(self, dt: float) -> np.ndarray:
        """diag(impulse_variances(dt)) as a read-only 15x15, cached per dt (IMU steps repeat
        the same few intervals, so the hot loop adds a ready matrix)."""
        cache = self.__dict__.get("_q_cache")
        if cache is None:
            cache = {}
            object.__setattr__(self, "_q_cache", cache)
        Q = cache.get(dt)
        if Q is None:
            if len(cache) > 256:
                cache.clear()
            Q = np.diag(self.rate_vector * dt)
            Q.flags.writeable = False
            cache[dt] = Q
        return Q

    def impulse_variances(self, dt: float) -> np.ndarray:
        """Diagonal of Q (15,): Sola (2017) eq. (272) with sigma^2 = density^2 * dt."""
        return self.rate_vector * dt


@dataclass(frozen=True)
class FixBiasModel:
    """First-order Gauss-Markov bias of the position fixes (the augmented block ``DBFIX``).

    b' = -b / tau + w, stationary 1-sigma ``sigma_m`` per axis; discretised exactly:
    b_k+1 = phi b_k + w_k, phi = exp(-dt / tau), var(w_k) = sigma^2 (1 - phi^2).
    ``axes`` selects which world axes carry a bias; the others keep a negligible variance
    (1e-8 of it: the covariance stays invertible for the RTS smoother).

    ``correlation_distance_m`` (L, optional) adds decorrelation with the distance moved: a VLP
    fix's error is a function of where the receiver is (LED-model mismatch, reflections), so
    it stays put at rest and changes as the receiver moves.  The decay rate becomes
    1 / tau + s / L with s the horizontal speed, phi = exp(-dt (1 / tau + s / L)), and the
    same stationary variance.  The speed is taken from the nominal state before the step and
    treated as a known input (the Jacobian term d(phi b) / dv, of order |b| dt / L, is left
    out).
    """

    sigma_m: float
    correlation_time_s: float
    axes: tuple[int, ...] = (0, 1)
    correlation_distance_m: float | None = None

    def __post_init__(self) -> None:
        if not self.sigma_m > 0.0 or not self.correlation_time_s > 0.0:
            raise ConfigError("FixBiasModel needs sigma_m > 0 and correlation_time_s > 0, got "
                              f"{self.sigma_m!r}, {self.correlation_time_s!r}")
        if self.correlation_distance_m is not None and not self.correlation_distance_m > 0.0:
            raise ConfigError("FixBiasModel.correlation_distance_m must be > 0 or None, got "
                              f"{self.correlation_distance_m!r}")

    def mask(self) -> np.ndarray:
        m = np.full(3, 1e-8)
        m[list(self.axes)] = 1.0
        return m

    def decay(self, dt: float, speed_m_s: float = 0.0) -> float:
        if self.correlation_distance_m is None:
            return math.exp(-dt / self.correlation_time_s)  # time only (bit-identical to before)
        return math.exp(-dt * (1.0 / self.correlation_time_s
                               + abs(speed_m_s) / self.correlation_distance_m))

    def step_variance(self, dt: float, speed_m_s: float = 0.0) -> np.ndarray:
        phi = self.decay(dt, speed_m_s)
        return self.mask() * self.sigma_m**2 * (1.0 - phi * phi)


def continuous_noise_model(noise: ProcessNoise, nominal: NominalState):
    """(A, G) of the continuous error dynamics dx' = A dx + G w, w unit white noise.

    Used to cross-check the discrete Q against filterpy's Van Loan discretisation.
    """
    A = np.zeros((ERROR_DIM, ERROR_DIM))
    G = np.zeros((ERROR_DIM, 12))
    R = nominal.R_world_from_body
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 9:12] = -R
    A[6:9, 12:15] = -np.eye(3)
    G[3:6, 0:3] = -R * noise.accel_noise_density
    G[6:9, 3:6] = -np.eye(3) * noise.gyro_noise_density
    G[9:12, 6:9] = np.eye(3) * noise.accel_random_walk
    G[12:15, 9:12] = np.eye(3) * noise.gyro_random_walk
    return A, G


def integrate_nominal(nominal: NominalState, omega_rad_s: np.ndarray, f_m_s2: np.ndarray,
                      dt: float, gravity_world: np.ndarray, t_end_ns: int) -> NominalState:
    """The nominal kinematics above (Sola 2017 eq. 260); biases are constant."""
    R = nominal.R_world_from_body
    a_w = R @ (f_m_s2 - nominal.accel_bias_m_s2) + gravity_world
    return NominalState(
        t_ns=int(t_end_ns),
        p_m=nominal.p_m + nominal.v_m_s * dt + (0.5 * dt * dt) * a_w,
        v_m_s=nominal.v_m_s + a_w * dt,
        R_world_from_body=R @ so3_exp((omega_rad_s - nominal.gyro_bias_rad_s) * dt),
        accel_bias_m_s2=nominal.accel_bias_m_s2,
        gyro_bias_rad_s=nominal.gyro_bias_rad_s,
        fix_bias_m=nominal.fix_bias_m,
    )


def error_transition(nominal: NominalState, omega_rad_s: np.ndarray, f_m_s2: np.ndarray,
                     dt: float) -> np.ndarray:
    """F = d(dx')/d(dx) of ``integrate_nominal`` at dx = 0, Sola (2017) eq. (269)-(270).

        dp'  = dp + dv dt - R[a]x dtheta dt^2/2 - R dba dt^2/2
        dv'  = dv - R[a]x dtheta dt - R dba dt
        dth' = Exp(w dt)^T dtheta - J_r(w dt) dt dbg
    with a = f - b_a, w = omega - b_g.
    """
    R = nominal.R_world_from_body
    a = f_m_s2 - nominal.accel_bias_m_s2
    phi = (omega_rad_s - nominal.gyro_bias_rad_s) * dt
    RA = R @ skew(a)
    F = np.eye(ERROR_DIM)
    h = 0.5 * dt * dt
    F[0:3, 3:6] = np.eye(3) * dt
    F[0:3, 6:9] = -RA * h
    F[0:3, 9:12] = -R * h
    F[3:6, 6:9] = -RA * dt
    F[3:6, 9:12] = -R * dt
    F[6:9, 6:9] = so3_exp(phi).T
    F[6:9, 12:15] = -so3_right_jacobian(phi) * dt
    return F


_EYE15 = np.eye(ERROR_DIM)
_EYE15.flags.writeable = False
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def _exp_and_right_jacobian(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exp(phi) and J_r(phi) sharing [phi]x and [phi]x^2 (Sola 2017 eq. 77 and 143)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    K = np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))
    K2 = K @ K
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        a, b, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = math.sqrt(theta2)
        s, co = math.sin(theta), math.cos(theta)
        a, b, c = s / theta, (1.0 - co) / theta2, (theta - s) / (theta2 * theta)
    return _EYE3 + a * K + b * K2, _EYE3 - b * K + c * K2


def propagate(state: FilterState, omega_rad_s: np.ndarray, f_m_s2: np.ndarray, t_end_ns: int,
              noise: ProcessNoise, gravity_world: np.ndarray,
              fix_bias: FixBiasModel | None = None) -> FilterState:
    """One strapdown step of nominal state and covariance (see ``propagate_with_transition``)."""
    return propagate_with_transition(state, omega_rad_s, f_m_s2, t_end_ns, noise,
                                     gravity_world, fix_bias)[0]


def _propagate_fix_bias(state: FilterState, F: np.ndarray, new_nominal: NominalState,
                        dt: float, noise: ProcessNoise,
                        fix_bias: FixBiasModel) -> tuple[FilterState, np.ndarray]:
    """The augmented step: F_aug = blockdiag(F, phi I), Q_aug = blockdiag(Q, q I)."""
    n = state.P.shape[0]
    v = state.nominal.v_m_s
    speed = math.hypot(float(v[0]), float(v[1])) if fix_bias.correlation_distance_m else 0.0
    phi = fix_bias.decay(dt, speed)
    F_aug = np.eye(n)
    F_aug[:ERROR_DIM, :ERROR_DIM] = F
    F_aug[DBFIX.slice, DBFIX.slice] *= phi
    P = F_aug @ state.P @ F_aug.T
    P[:ERROR_DIM, :ERROR_DIM] += noise.impulse_matrix(dt)
    idx = np.arange(DBFIX.offset, DBFIX.offset + DBFIX.size)
    P[idx, idx] += fix_bias.step_variance(dt, speed)
    nominal = NominalState(new_nominal.t_ns, new_nominal.p_m, new_nominal.v_m_s,
                           new_nominal.R_world_from_body, new_nominal.accel_bias_m_s2,
                           new_nominal.gyro_bias_rad_s, state.nominal.fix_bias_m * phi)
    return FilterState(nominal, P), F_aug


def propagate_with_transition(state: FilterState, omega_rad_s: np.ndarray, f_m_s2: np.ndarray,
                              t_end_ns: int, noise: ProcessNoise,
                              gravity_world: np.ndarray,
                              fix_bias: FixBiasModel | None = None
                              ) -> tuple[FilterState, np.ndarray]:
    """One strapdown step of nominal state and covariance from ``state.t_ns`` to ``t_end_ns``.

    Same maths as ``integrate_nominal`` + ``error_transition`` + ``impulse_variances`` (the
    tests hold them equal), written with few numpy calls: this is the hot loop
    (``tools/bench_fusion.py``).  Exp(phi) and J_r(phi) are formed from scalars.  Returns
    the new state and the transition F of the step (read-only identity for dt = 0).  With an
    18x18 state (fix bias, ``FixBiasModel``) the bias block decays as a Gauss-Markov process
    and F is the 18x18 augmented transition.
    """
    dt = (int(t_end_ns) - state.nominal.t_ns) * 1e-9
    if dt < 0.0:
        raise ValueError(f"cannot propagate backwards ({dt:.3e} s)")
    if dt == 0.0:
        return state, (_EYE15 if state.P.shape[0] == ERROR_DIM else np.eye(state.P.shape[0]))
    nominal = state.nominal
    R = nominal.R_world_from_body
    a = f_m_s2 - nominal.accel_bias_m_s2
    x, y, z = ((omega_rad_s - nominal.gyro_bias_rad_s) * dt).tolist()
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    theta2 = xx + yy + zz
    if theta2 < 1e-12:
        c1, c2, c3 = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = math.sqrt(theta2)
        sn = math.sin(theta)
        c1, c2, c3 = sn / theta, (1.0 - math.cos(theta)) / theta2, (theta - sn) / (theta2 * theta)
    # [phi]x^2 = phi phi^T - theta^2 I; Exp = I + c1 K + c2 K^2; J_r = I - c2 K + c3 K^2.
    k00, k11, k22 = -(yy + zz), -(xx + zz), -(xx + yy)
    # Rows dtheta of F: [Exp(phi)^T, 0, -J_r(phi) dt], Sola (2017) eq. (269).
    nd = -dt
    rot_rows = np.array((
        (1.0 + c2 * k00, c1 * z + c2 * xy, -c1 * y + c2 * xz, 0.0, 0.0, 0.0,
         nd * (1.0 + c3 * k00), nd * (c2 * z + c3 * xy), nd * (-c2 * y + c3 * xz)),
        (-c1 * z + c2 * xy, 1.0 + c2 * k11, c1 * x + c2 * yz, 0.0, 0.0, 0.0,
         nd * (-c2 * z + c3 * xy), nd * (1.0 + c3 * k11), nd * (c2 * x + c3 * yz)),
        (c1 * y + c2 * xz, -c1 * x + c2 * yz, 1.0 + c2 * k22, 0.0, 0.0, 0.0,
         nd * (c2 * y + c3 * xz), nd * (-c2 * x + c3 * yz), nd * (1.0 + c3 * k22))))
    R_step = rot_rows[:, 0:3].T  # Exp(phi)
    dv = (R @ a + gravity_world) * dt  # a_w dt
    h = 0.5 * dt * dt
    v = nominal.v_m_s
    new_nominal = NominalState(
        t_ns=int(t_end_ns),
        p_m=nominal.p_m + (v + 0.5 * dv) * dt,  # p + v dt + a_w dt^2 / 2
        v_m_s=v + dv,
        R_world_from_body=R @ R_step,
        accel_bias_m_s2=nominal.accel_bias_m_s2,
        gyro_bias_rad_s=nominal.gyro_bias_rad_s,
    )
    ax, ay, az = a.tolist()
    # [R [a]x, R] in one product; rows dp and dv of F differ only by the factor h vs dt.
    M = R @ np.array(((0.0, -az, ay, 1.0, 0.0, 0.0),
                      (az, 0.0, -ax, 0.0, 1.0, 0.0),
                      (-ay, ax, 0.0, 0.0, 0.0, 1.0)))
    F = _EYE15.copy()
    F[0, 3] = F[1, 4] = F[2, 5] = dt
    np.multiply(M, -h, out=F[0:3, 6:12])
    np.multiply(M, nd, out=F[3:6, 6:12])
    F[6:9, 6:15] = rot_rows
    if state.P.shape[0] > ERROR_DIM:
        if fix_bias is None or state.nominal.fix_bias_m is None:
            raise ValueError("an augmented (fix-bias) state needs its FixBiasModel")
        return _propagate_fix_bias(state, F, new_nominal, dt, noise, fix_bias)
    # F P F^T is symmetric up to round-off; updates re-symmetrise (state.joseph_update).
    P = np.dot(np.dot(F, state.P), F.T)
    P += noise.impulse_matrix(dt)
    return FilterState(new_nominal, P), F


_DIAG = np.diag_indices(ERROR_DIM)
