"""Typed configuration of the error-state Kalman filter (STYLE.md point 6).

Every field carries its unit in the name or the comment; ``FusionConfig`` validates itself on
construction and raises ``ConfigError`` with one clear line.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from datasets.errors import ConfigError
from pdr.config import StepDetectorConfig, StepLengthConfig
from pdr.config import ZeroVelocityConfig as PdrZeroVelocityConfig

OOS_MODES = ("rollback", "at_arrival")
IMU_INPUTS = ("end", "mean")


def _positive(name: str, value: float) -> None:
    if not (value > 0.0):
        raise ConfigError(f"FusionConfig.{name} must be > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not (value >= 0.0):
        raise ConfigError(f"FusionConfig.{name} must be >= 0, got {value!r}")


@dataclass(frozen=True)
class InitConfig:
    """Initial state and its 1-sigma uncertainties."""

    gravity_window_s: float = 0.5  # accelerometer average before the first fix -> roll, pitch
    initial_yaw_rad: float | None = None  # ZXY yaw; None -> from a pose fix, else 0
    sigma_p_m: float | None = None  # None -> the first fix's own covariance
    # A known start position (world, m), e.g. from the run's set-up; None -> the first fix
    initial_position_m: tuple[float, float, float] | None = None
    sigma_v_m_s: float = 1.0  # a walker may already move at the first fix
    sigma_roll_pitch_rad: float = 0.02
    sigma_yaw_rad: float = 0.1
    sigma_accel_bias_m_s2: float = 0.05
    sigma_gyro_bias_rad_s: float = 0.002
    gyro_bias_from_window: bool = False  # average gyro over the gravity window as initial bias

    def __post_init__(self) -> None:
        _positive("init.gravity_window_s", self.gravity_window_s)
        for name in ("sigma_v_m_s", "sigma_roll_pitch_rad", "sigma_yaw_rad",
                     "sigma_accel_bias_m_s2", "sigma_gyro_bias_rad_s"):
            _positive(f"init.{name}", getattr(self, name))
        if self.sigma_p_m is not None:
            _positive("init.sigma_p_m", self.sigma_p_m)
        if self.initial_position_m is not None:
            if len(self.initial_position_m) != 3:
                raise ConfigError("FusionConfig.init.initial_position_m needs 3 values (x, y, z),"
                                  f" got {self.initial_position_m!r}")
            # a list from a JSON/MCAP round trip becomes the tuple again
            object.__setattr__(self, "initial_position_m",
                               tuple(float(v) for v in self.initial_position_m))


@dataclass(frozen=True)
class ZeroVelocityConfig:
    """Zero-velocity pseudo-measurements (ZUPT) where ``pdr.tracker.zero_velocity`` (the PDR
    standing detector, thresholds in ``detector``) flags the IMU as still."""

    enabled: bool = False
    sigma_m_s: float = 0.01  # 1-sigma of the v = 0 pseudo-measurement
    rate_hz: float = 20.0  # at most this many ZUPTs per second
    detector: PdrZeroVelocityConfig = field(default_factory=PdrZeroVelocityConfig)
    # True: a trailing window (``fusion.run.causal_standing``): a sample is flagged only after
    # the IMU has been still for ``detector.min_duration_s`` up to it, so no future data is
    # used.  False: PDR's centred, offline detector.
    causal: bool = False

    def __post_init__(self) -> None:
        _positive("zero_velocity.sigma_m_s", self.sigma_m_s)
        _positive("zero_velocity.rate_hz", self.rate_hz)


@dataclass(frozen=True)
class StepSpeedConfig:
    """PDR pseudo-measurement: at each detected step (``pdr.steps.detect_steps``), the
    horizontal speed is the Weinberg step length (``pdr.length.StepLengthModel``) over the
    step's duration.  Speed only, so the phone's heading need not be the walking direction."""

    enabled: bool = False
    sigma_m_s: float = 0.15
    detector: StepDetectorConfig = field(default_factory=StepDetectorConfig)
    length: StepLengthConfig = field(default_factory=StepLengthConfig)

    def __post_init__(self) -> None:
        _positive("step_speed.sigma_m_s", self.sigma_m_s)


@dataclass(frozen=True)
class NonHolonomicConfig:
    """Wheeled-cart constraint: no body-frame velocity sideways (x) or up (z); body y forward."""

    enabled: bool = False
    sigma_m_s: float = 0.05
    rate_hz: float = 10.0
    # The IMU is not on the rear axle: turning at rate w moves it sideways at ~w * lever, so
    # the constraint's sigma grows to sqrt(sigma^2 + (|w_z| lever)^2).
    turn_lever_m: float = 0.0
    # Or model it: the IMU sits this far ahead (body +y, m; negative = behind) of the point
    # that does not slip sideways, so the constraint is v_b,x + w_z l = 0
    # (``fusion.update.nonholonomic_model``).
    lever_forward_m: float = 0.0

    def __post_init__(self) -> None:
        _positive("nonholonomic.sigma_m_s", self.sigma_m_s)
        _positive("nonholonomic.rate_hz", self.rate_hz)
        _non_negative("nonholonomic.turn_lever_m", self.turn_lever_m)
        if not abs(self.lever_forward_m) < 10.0:
            raise ConfigError("FusionConfig.nonholonomic.lever_forward_m must lie in (-10, 10) m,"
                              f" got {self.lever_forward_m!r}")


@dataclass(frozen=True)
class FixBiasConfig:
    """Time-correlated error of the position fixes as a first-order Gauss-Markov bias state.

    Real VLP errors are correlated over seconds (they depend on where the receiver is): a
    filter that treats them as white follows them.  Enabled, the error state grows to 18
    (``fusion.state.DBFIX``): z = p + b + w with b' = -b / tau + noise (stationary 1-sigma
    ``sigma_m``) and w white with the fix's own covariance.  ``horizontal_only`` keeps z
    unbiased (a VLP receiver on a cart has a known height)."""

    enabled: bool = False
    sigma_m: float = 0.15  # stationary 1-sigma of the bias per axis
    correlation_time_s: float = 10.0
    horizontal_only: bool = True
    # None: time only.  Else the bias also decorrelates over this distance moved (m): decay
    # rate 1 / correlation_time_s + speed / correlation_distance_m (``FixBiasModel``).
    correlation_distance_m: float | None = None

    def __post_init__(self) -> None:
        _positive("fix_bias.sigma_m", self.sigma_m)
        _positive("fix_bias.correlation_time_s", self.correlation_time_s)
        if self.correlation_distance_m is not None:
            _positive("fix_bias.correlation_distance_m", self.correlation_distance_m)


@dataclass(frozen=True)
class FusionConfig:
    """Everything the fused estimator needs besides the data."""

    gate_enabled: bool = True
    gate_probability: float = 0.999  # chi-square quantile of the NIS gate
    max_consecutive_rejections: int = 8  # then re-anchor on the next fix (reason "reanchor")
    default_position_sigma_m: float = 0.1  # fixes whose sigma is unknown
    oos_mode: str = "rollback"  # rollback | at_arrival (apply late fixes as if current)
    buffer_horizon_s: float = 3.0  # how far back a late fix may reach
    imu_input: str = "mean"  # "mean" of the two samples bounding an interval, or its "end" one
    imu_noise_scale: float = 1.0  # multiplies the imu0 white-noise densities
    imu_bias_walk_scale: float = 1.0  # multiplies the imu0 random-walk densities
    gravity_m_s2: float = 9.80665
    init: InitConfig = field(default_factory=InitConfig)
    zero_velocity: ZeroVelocityConfig = field(default_factory=ZeroVelocityConfig)
    nonholonomic: NonHolonomicConfig = field(default_factory=NonHolonomicConfig)
    step_speed: StepSpeedConfig = field(default_factory=StepSpeedConfig)
    fix_bias: FixBiasConfig = field(default_factory=FixBiasConfig)

    def __post_init__(self) -> None:
        if not (0.0 < self.gate_probability < 1.0):
            raise ConfigError(
                f"FusionConfig.gate_probability must lie in (0, 1), got {self.gate_probability!r}")
        if self.max_consecutive_rejections < 1:
            raise ConfigError("FusionConfig.max_consecutive_rejections must be >= 1, got "
                              f"{self.max_consecutive_rejections!r}")
        _positive("default_position_sigma_m", self.default_position_sigma_m)
        if self.oos_mode not in OOS_MODES:
            raise ConfigError(f"FusionConfig.oos_mode must be one of {OOS_MODES}, got "
                              f"{self.oos_mode!r}")
        if self.imu_input not in IMU_INPUTS:
            raise ConfigError(f"FusionConfig.imu_input must be one of {IMU_INPUTS}, got "
                              f"{self.imu_input!r}")
        _positive("buffer_horizon_s", self.buffer_horizon_s)
        _positive("imu_noise_scale", self.imu_noise_scale)
        _non_negative("imu_bias_walk_scale", self.imu_bias_walk_scale)
        _positive("gravity_m_s2", self.gravity_m_s2)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration, to be saved with every run."""
        return asdict(self)
