"""The phone IMU: gyroscope and accelerometer from the true kinematics.

Measurement model (discrete time, sample period dt; e.g. Sola 2017, Section 5.3.3 and the
Kalibr "IMU noise model" wiki):

    omega_m = (I + S_g) omega_body + b_g(t) + n_g,   n_g ~ N(0, sigma_g^2 / dt)
    a_m     = (I + S_a) R^T (a_world - g_world) + b_a(t) + n_a
    b(t_k+1) = b(t_k) + N(0, sigma_bw^2 dt),   b(0) ~ N(0, sigma_b0^2) (turn-on bias)

with sigma_g, sigma_a the white-noise densities (rad/s/sqrt(Hz), m/s^2/sqrt(Hz)), sigma_bw the
bias random walks, S diagonal scale-factor errors, g_world = (0, 0, -9.80665): at rest the
accelerometer reads +g on the axis that points up.  Samples are taken at the nominal instants;
the written timestamps carry an rms jitter (Android sensor timestamps).

Presets: ``budget`` (MPU-6500-class: 300 ug/sqrt(Hz), 0.01 deg/s/sqrt(Hz)), ``mid`` (BMI160-class:
180 ug/sqrt(Hz) = 1.8e-3 m/s^2/sqrt(Hz), 0.007 deg/s/sqrt(Hz) = 1.2e-4 rad/s/sqrt(Hz)),
``flagship`` (ICM-42688-class: 70 ug/sqrt(Hz), 0.0028 deg/s/sqrt(Hz)), ``noiseless``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import ConfigError
from ..frames import GRAVITY_WORLD
from ..records import GroundTruth, ImuData, ImuModel
from .walker import Kinematics


@dataclass(frozen=True)
class ImuConfig:
    rate_hz: float = 200.0
    gyro_noise_density: float = 1.2e-4  # rad/s/sqrt(Hz)
    gyro_random_walk: float = 2.0e-5  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = 1.8e-3  # m/s^2/sqrt(Hz)
    accel_random_walk: float = 3.0e-4  # m/s^3/sqrt(Hz)
    gyro_bias_sigma: float = 5.0e-3  # rad/s, turn-on
    accel_bias_sigma: float = 0.05  # m/s^2, turn-on
    gyro_scale_sigma: float = 0.005
    accel_scale_sigma: float = 0.005
    timestamp_jitter_s: float = 5.0e-5

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ConfigError(f"imu.rate_hz must be > 0, got {self.rate_hz}")
        for key in ("gyro_noise_density", "gyro_random_walk", "accel_noise_density", "accel_random_walk",
                    "gyro_bias_sigma", "accel_bias_sigma", "gyro_scale_sigma", "accel_scale_sigma", "timestamp_jitter_s"):
            if getattr(self, key) < 0:
                raise ConfigError(f"imu.{key} must be >= 0")
        if self.timestamp_jitter_s * 4 >= 1.0 / self.rate_hz:
            raise ConfigError("imu.timestamp_jitter_s must be well below the sample period")

    def model(self) -> ImuModel:
        return ImuModel(self.rate_hz, self.gyro_noise_density, self.gyro_random_walk,
                        self.accel_noise_density, self.accel_random_walk)


IMU_PRESETS: dict[str, ImuConfig] = {
    "budget": ImuConfig(gyro_noise_density=1.75e-4, gyro_random_walk=4e-5, accel_noise_density=2.9e-3,
                        accel_random_walk=6e-4, gyro_bias_sigma=8.7e-3, accel_bias_sigma=0.08,
                        gyro_scale_sigma=0.01, accel_scale_sigma=0.01, timestamp_jitter_s=1e-4),
    "mid": ImuConfig(),
    "flagship": ImuConfig(gyro_noise_density=4.9e-5, gyro_random_walk=1e-5, accel_noise_density=6.9e-4,
                          accel_random_walk=1.5e-4, gyro_bias_sigma=1.7e-3, accel_bias_sigma=0.02,
                          gyro_scale_sigma=0.002, accel_scale_sigma=0.002, timestamp_jitter_s=2e-5),
    "noiseless": ImuConfig(gyro_noise_density=0, gyro_random_walk=0, accel_noise_density=0, accel_random_walk=0,
                           gyro_bias_sigma=0, accel_bias_sigma=0, gyro_scale_sigma=0, accel_scale_sigma=0,
                           timestamp_jitter_s=0),
}


def imu_preset(name: str, **overrides) -> ImuConfig:
    if name not in IMU_PRESETS:
        raise ConfigError(f"imu.preset must be one of {sorted(IMU_PRESETS)}, got {name!r}")
    return replace(IMU_PRESETS[name], **overrides)


def specific_force_body(kin: Kinematics) -> np.ndarray:
    """f = R^T (a - g): what an ideal accelerometer reads (CONVENTIONS.md)."""
    return np.einsum("nji,nj->ni", kin.R_world_from_body, kin.a_m_s2 - GRAVITY_WORLD)


@dataclass(frozen=True)
class ImuSimulation:
    imu: ImuData
    groundtruth: GroundTruth


def simulate_imu(kin: Kinematics, cfg: ImuConfig, t0_ns: int, rng: np.random.Generator) -> ImuSimulation:
    """IMU samples at ``kin.t_s`` (nominal instants, seconds after ``t0_ns``) and the truth."""
    n = len(kin.t_s)
    dt = 1.0 / cfg.rate_hz
    b_g = rng.normal(0.0, cfg.gyro_bias_sigma, 3) + np.cumsum(
        np.vstack([np.zeros(3), rng.normal(0.0, cfg.gyro_random_walk * np.sqrt(dt), (n - 1, 3))]), axis=0)
    b_a = rng.normal(0.0, cfg.accel_bias_sigma, 3) + np.cumsum(
        np.vstack([np.zeros(3), rng.normal(0.0, cfg.accel_random_walk * np.sqrt(dt), (n - 1, 3))]), axis=0)
    s_g = 1.0 + rng.normal(0.0, cfg.gyro_scale_sigma, 3)
    s_a = 1.0 + rng.normal(0.0, cfg.accel_scale_sigma, 3)
    n_g = rng.normal(0.0, cfg.gyro_noise_density / np.sqrt(dt), (n, 3))
    n_a = rng.normal(0.0, cfg.accel_noise_density / np.sqrt(dt), (n, 3))
    jitter = rng.normal(0.0, cfg.timestamp_jitter_s, n)
    gyro = s_g * kin.omega_body_rad_s + b_g + n_g
    accel = s_a * specific_force_body(kin) + b_a + n_a
    t_true_ns = t0_ns + np.rint(kin.t_s * 1e9).astype(np.int64)
    t_imu_ns = t_true_ns + np.rint(jitter * 1e9).astype(np.int64)
    q_xyzw = Rotation.from_matrix(kin.R_world_from_body).as_quat()
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    q_wxyz = q_wxyz * np.where(q_wxyz[:, :1] < 0, -1.0, 1.0)  # hemisphere w >= 0
    gt = GroundTruth(t_true_ns, kin.p_m.copy(), q_wxyz, kin.v_m_s.copy(), b_g, b_a)
    return ImuSimulation(ImuData(t_imu_ns, gyro, accel), gt)
