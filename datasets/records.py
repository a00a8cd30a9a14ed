"""Typed, immutable records of a walk recording (../shared/docs/RECORDING.md).

These are what every other package consumes: ``vlp`` and ``pdr`` read ``Room``,
``CameraModel``, ``CameraFrames`` and ``ImuData``; ``fusion`` sees only arrays and poses.
Nothing here touches the file system except ``CameraFrames.load`` (lazy frame decoding,
delegated to ``datasets.recording``).

Array conventions: timestamps ``t_ns`` are int64 nanoseconds on the recording clock; positions
in metres in the room frame; quaternions scalar-first ``q_wxyz`` as in the EuRoC files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

MATERIALS = (
    "white_mat",
    "gray_mat",
    "black_mat",
    "matte_wood",
    "glossy_wood",
    "marble",
    "artificial_grass",
)


@dataclass(frozen=True)
class Led:
    """One ceiling LED (room.yaml ``leds`` entry)."""

    id: int
    position_m: np.ndarray  # (3,) room frame
    frequency_hz: float
    power: float | None = None  # relative emitted power, default 1 when absent
    lambertian_m: float | None = None  # generalized Lambertian order
    phase_rad: float | None = None
    calibration: Mapping[str, Any] | None = None  # written by `refrec calibrate`
    extra: Mapping[str, Any] = field(default_factory=dict)  # unknown keys, kept verbatim


@dataclass(frozen=True)
class FloorZone:
    material: str
    polygon_m: np.ndarray  # (K, 2) vertices in the floor plane

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Even-odd point-in-polygon test for (..., 2) points."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        inside = np.zeros(x.shape, dtype=bool)
        poly = self.polygon_m
        n = len(poly)
        for i in range(n):
            x0, y0 = poly[i]
            x1, y1 = poly[(i + 1) % n]
            crosses = (y0 > y) != (y1 > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            inside ^= crosses & (x < x_at)
        return inside


@dataclass(frozen=True)
class Room:
    """room.yaml: the lights and the floor."""

    ceiling_height_m: float
    floor_bounds_m: np.ndarray  # (2, 2): [min_xy, max_xy]
    leds: tuple[Led, ...]
    floor_default: str | None = None
    zones: tuple[FloorZone, ...] = ()
    frame: str = "room"
    extra: Mapping[str, Any] = field(default_factory=dict)  # unknown top-level keys

    @property
    def led_positions_m(self) -> np.ndarray:
        return np.array([led.position_m for led in self.leds], dtype=float).reshape(-1, 3)

    @property
    def led_frequencies_hz(self) -> np.ndarray:
        return np.array([led.frequency_hz for led in self.leds], dtype=float)

    def material_at(self, xy: np.ndarray) -> np.ndarray:
        """Material name per floor point (..., 2); later zones win over earlier ones."""
        xy = np.asarray(xy, dtype=float)
        out = np.full(xy.shape[:-1], self.floor_default or "white_mat", dtype=object)
        for zone in self.zones:
            out[zone.contains(xy)] = zone.material
        return out


@dataclass(frozen=True)
class CameraModel:
    """mav0/cam0/sensor.yaml."""

    rate_hz: float
    resolution: tuple[int, int]  # (width, height)
    intrinsics: np.ndarray  # (4,) fx, fy, cx, cy
    distortion: np.ndarray  # (4,) or (5,) k1, k2, p1, p2[, k3]
    T_body_from_camera: np.ndarray  # (4, 4)
    exposure_s: float | None = None
    line_time_s: float = 0.0  # rolling shutter: row r starts r * line_time_s later
    tone_curve: str = "linear"  # linear | srgb | gamma:<g>
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def width(self) -> int:
        return int(self.resolution[0])

    @property
    def height(self) -> int:
        return int(self.resolution[1])


@dataclass(frozen=True)
class CameraFrames:
    """mav0/cam0/data.csv plus lazy access to the PNG files.

    ``t_ns`` is the start of each frame's exposure.  ``load(i)`` returns the frame as a
    2-D uint8 or uint16 array, checked against the camera model.
    """

    t_ns: np.ndarray  # (N,) int64
    filenames: tuple[str, ...]
    folder: Path | None
    loader: Callable[[int], np.ndarray] | None = None
    bit_depth: int | None = None  # 8 or 16 when known (set by the reader from the first frame)

    def __len__(self) -> int:
        return len(self.t_ns)

    def load(self, i: int) -> np.ndarray:
        if self.loader is None:
            raise ValueError("these frames have no loader (in-memory record without images)")
        return self.loader(i)


@dataclass(frozen=True)
class ImuModel:
    """mav0/imu0/sensor.yaml noise figures (continuous-time densities)."""

    rate_hz: float
    gyroscope_noise_density: float  # rad/s/sqrt(Hz)
    gyroscope_random_walk: float  # rad/s^2/sqrt(Hz)
    accelerometer_noise_density: float  # m/s^2/sqrt(Hz)
    accelerometer_random_walk: float  # m/s^3/sqrt(Hz)
    T_body_from_imu: np.ndarray = field(default_factory=lambda: np.eye(4))
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ImuData:
    """mav0/imu0/data.csv: body-frame angular rate and specific force."""

    t_ns: np.ndarray  # (N,) int64
    gyro_rad_s: np.ndarray  # (N, 3)
    accel_m_s2: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class GroundTruth:
    """state_groundtruth_estimate0/data.csv: pose of the body in the room frame."""

    t_ns: np.ndarray  # (N,)
    p_m: np.ndarray  # (N, 3)
    q_wxyz: np.ndarray  # (N, 4), R_world_from_body
    v_m_s: np.ndarray  # (N, 3)
    bias_gyro_rad_s: np.ndarray  # (N, 3)
    bias_accel_m_s2: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class VlpFixes:
    """vlp0/data.csv: position fixes from another VLP receiver. ``sigma_m`` is NaN where unknown."""

    t_ns: np.ndarray
    p_m: np.ndarray  # (N, 3)
    sigma_m: np.ndarray  # (N, 3), NaN = unknown (written back as empty cells)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class Waypoints:
    """waypoints0/data.csv: surveyed positions. ``p_m[:, 2]`` is NaN where p_z was empty."""

    t_ns: np.ndarray
    p_m: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class Gap:
    """A hole in a stream: consecutive samples further apart than 1.5 nominal periods."""

    stream: str
    start_ns: int
    end_ns: int
    missing: int  # estimated number of missing samples


@dataclass(frozen=True)
class Recording:
    """A whole walk: what RECORDING.md allows, each optional part ``None`` when absent."""

    path: Path | None
    imu_model: ImuModel
    imu: ImuData
    room: Room | None = None
    camera: CameraModel | None = None
    frames: CameraFrames | None = None
    groundtruth: GroundTruth | None = None
    vlp: VlpFixes | None = None
    waypoints: Waypoints | None = None
    warnings: tuple[str, ...] = ()
    gaps: tuple[Gap, ...] = ()

    @property
    def t_start_ns(self) -> int:
        starts = [int(self.imu.t_ns[0])] if len(self.imu) else []
        if self.frames is not None and len(self.frames):
            starts.append(int(self.frames.t_ns[0]))
        return min(starts) if starts else 0

    @property
    def t_end_ns(self) -> int:
        ends = [int(self.imu.t_ns[-1])] if len(self.imu) else []
        if self.frames is not None and len(self.frames):
            ends.append(int(self.frames.t_ns[-1]))
        return max(ends) if ends else 0

    @property
    def duration_s(self) -> float:
        return (self.t_end_ns - self.t_start_ns) / 1e9


@dataclass(frozen=True)
class PoseMeasurement:
    """A pose (or position-only) fix handed to the filter.

    ``t_ns`` is the instant the fix describes (for VLP: the centre of its DFT window,
    CONVENTIONS.md "Time"); ``arrival_t_ns`` is when it became available (window end plus
    processing).  ``cov`` is 6x6 over [dp_world (m), dtheta_body (rad)] with the attitude error
    local, R_true = R_est Exp(dtheta); for position-only fixes ``R_world_from_body`` is None and
    ``cov`` is 3x3.
    """

    t_ns: int
    arrival_t_ns: int
    p_m: np.ndarray  # (3,) body (IMU) origin in the room frame
    R_world_from_body: np.ndarray | None
    cov: np.ndarray
    source: str = "vlp"

    @property
    def position_only(self) -> bool:
        return self.R_world_from_body is None


@dataclass(frozen=True)
class Trajectory:
    """An estimator's output: one row per estimate, on the recording clock.

    ``q_wxyz`` is None for position-only estimators (the TUM file then carries identity
    quaternions and a comment saying so).  ``cov_p`` optionally holds (N, 3, 3) position
    covariances (for 3-sigma plots).
    """

    name: str
    t_ns: np.ndarray
    p_m: np.ndarray  # (N, 3)
    q_wxyz: np.ndarray | None = None  # (N, 4)
    cov_p: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_ns)
