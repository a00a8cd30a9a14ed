"""Importer: one trace of the Indoor Location Competition 2.0 (Microsoft, 2020) to RECORDING.md.

Source format (../shared/data/README.md): tab-separated text, ``#`` header lines, rows
``t_ms TYPE_<SENSOR> values...``.  This importer keeps

- ``TYPE_ACCELEROMETER`` (m/s^2, gravity included) and ``TYPE_GYROSCOPE`` (rad/s, Android's
  calibrated rate), both in the Android device frame, which is our body frame
  (CONVENTIONS.md), resampled onto the accelerometer's timestamps (the gyroscope linearly
  interpolated; on this phone the two streams share timestamps, so nothing is changed);
- ``TYPE_WAYPOINT`` ``t_ms x_m y_m`` as ``waypoints0`` (p_z empty), in the floor plan's metres;
- optionally ``TYPE_ROTATION_VECTOR`` as the extra file ``mav0/orientation0/data.csv``
  (``#timestamp [ns],q_w,q_x,q_y,q_z``, the Android rotation vector as given: device to the
  East-North-Up frame; readers ignore the file, RECORDING.md "Files that are not listed").

The clock is the source's: t_ns = t_ms * 1_000_000.  Every other row type is skipped.  A bad
row of a kept type raises ``RecordingError`` naming the file, the line and the problem.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets.csvio import INT64_MAX, check_within, text_lines
from datasets.errors import RecordingError
from datasets.records import ImuData, ImuModel, Recording, Waypoints
from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S, MAX_POSITION_M

# Bosch BMI160 datasheet (BST-BMI160-DS000, 2020): gyroscope output noise 0.007 deg/s/sqrt(Hz),
# accelerometer 180 ug/sqrt(Hz).  The random walks are not in the datasheet: ASSUMED values
# typical of consumer MEMS.  None of these were measured on this phone.
BMI160_MODEL_COMMENT = (
    "Imported from the Indoor Location Competition 2.0 (OPPO PBCM10, Bosch BMI160).\n"
    "Noise figures are ASSUMED, not measured: white-noise densities from the BMI160 datasheet\n"
    "(gyro 0.007 deg/s/sqrt(Hz), accel 180 ug/sqrt(Hz)); random walks typical of consumer MEMS."
)
BMI160_GYRO_NOISE = math.radians(0.007)  # rad/s/sqrt(Hz)
BMI160_ACCEL_NOISE = 180e-6 * 9.80665  # m/s^2/sqrt(Hz)
ASSUMED_GYRO_RANDOM_WALK = 4.0e-5  # rad/s^2/sqrt(Hz)
ASSUMED_ACCEL_RANDOM_WALK = 1.0e-3  # m/s^3/sqrt(Hz)

ORIENTATION_HEADER = "#timestamp [ns],q_w,q_x,q_y,q_z"

_N_VALUES = {"TYPE_ACCELEROMETER": 3, "TYPE_GYROSCOPE": 3, "TYPE_WAYPOINT": 2, "TYPE_ROTATION_VECTOR": 3}
# Per-axis bounds of the recording reader (datasets.recording), as ``csvio.check_within``'s (bound,
# what, unit): a value beyond them is refused here, naming its source line, rather than written
# into a recording that cannot be read back.  (The rotation vector has its norm check instead.)
_WITHIN = {"TYPE_ACCELEROMETER": (MAX_ACCEL_M_S2, "TYPE_ACCELEROMETER specific force", "m/s^2"),
           "TYPE_GYROSCOPE": (MAX_GYRO_RAD_S, "TYPE_GYROSCOPE angular rate", "rad/s"),
           "TYPE_WAYPOINT": (MAX_POSITION_M, "TYPE_WAYPOINT position", "m")}
# The rotation vector's x, y, z are a unit quaternion's: their norm is at most 1 (1 + 2.8e-8 on the
# real traces of ../shared/data, float32 rounding); beyond this slack a row is corrupt.
ROTATION_VECTOR_SLACK = 1e-6


@dataclass(frozen=True)
class IndoorTrace:
    """The parsed parts of one trace, on the source clock in ns."""

    path: Path
    imu: ImuData
    waypoints: Waypoints
    rotation_t_ns: np.ndarray  # (M,)
    rotation_q_wxyz: np.ndarray  # (M, 4) Android rotation vector: R_enu_from_device
    header: dict


def _parse_rows(path: Path) -> tuple[dict[str, list], dict[str, list], dict]:
    try:
        text = path.read_text(encoding="utf-8-sig")  # (a leading BOM dropped)
    except FileNotFoundError:
        raise RecordingError(path, "missing file") from None
    except UnicodeDecodeError as err:
        raise RecordingError(path, f"not UTF-8 text ({err.reason})") from None
    times: dict[str, list] = {k: [] for k in _N_VALUES}
    values: dict[str, list] = {k: [] for k in _N_VALUES}
    header: dict[str, str] = {}
    widths: dict[str, tuple[int, int]] = {}  # kind -> (cells of its first row, that row's line)
    for number, line in enumerate(text_lines(text), start=1):  # (newlines only: ``csvio.text_lines``)
        if not line.strip():
            continue
        if line.startswith("#"):
            for item in line.lstrip("#").split("\t"):
                if ":" in item:
                    key, _, value = item.strip().partition(":")
                    header.setdefault(key, value)
            continue
        cells = line.rstrip("\r\n").split("\t")
        if len(cells) < 2:
            raise RecordingError(path, f"expected 't_ms<TAB>TYPE_...<TAB>values', got {line[:60]!r}", number)
        kind = cells[1].strip()
        if kind not in _N_VALUES:
            continue
        n = _N_VALUES[kind]
        if len(cells) < 2 + n:
            raise RecordingError(path, f"{kind} row has {len(cells) - 2} values, needs {n}", number)
        width, first = widths.setdefault(kind, (len(cells), number))
        if len(cells) != width:  # a cut or merged line: every row of a kind has one width
            raise RecordingError(path, f"{kind} row has {len(cells) - 2} values, its first row (line {first}) "
                                       f"has {width - 2}", number)
        text_t = cells[0].strip()
        if not (text_t.isascii() and text_t.isdigit()):  # Unix time in ms
            raise RecordingError(path, f"timestamp {cells[0]!r} is not an integer number of milliseconds "
                                       "(Unix time, >= 0)", number)
        t_ms = int(text_t)
        if t_ms * 1_000_000 > INT64_MAX:
            raise RecordingError(path, f"timestamp {cells[0]!r} ms does not fit in 64-bit nanoseconds", number)
        try:
            row = [float(c) for c in cells[2 : 2 + n]]
        except ValueError:
            raise RecordingError(path, f"{kind} row has a value that is not a number: {cells[2:2 + n]}", number) from None
        if not all(math.isfinite(v) for v in row):
            raise RecordingError(path, f"{kind} row has a non-finite value: {cells[2:2 + n]}", number)
        within = _WITHIN.get(kind)
        # the reader's check and words, in file order; the plain test first spares a numpy call per row
        if within is not None and max(abs(v) for v in row) > within[0]:
            check_within(path, np.array([row]), np.array([number]), *within)
        if kind == "TYPE_ROTATION_VECTOR" and math.hypot(*row) > 1.0 + ROTATION_VECTOR_SLACK:
            raise RecordingError(path, f"{kind} row {cells[2:2 + n]} has a norm of {math.hypot(*row):.6g}: not the "
                                       "x, y, z of a unit quaternion (at most 1)", number)
        if times[kind] and t_ms <= times[kind][-1]:
            raise RecordingError(path, f"{kind} timestamp {t_ms} ms does not increase (previous {times[kind][-1]} ms)", number)
        times[kind].append(t_ms)
        values[kind].append(row)
    return times, values, header


def read_indoor_competition(path: str | Path) -> IndoorTrace:
    """Parse one competition trace: IMU on common timestamps, waypoints, rotation vector."""
    path = Path(path)
    times, values, header = _parse_rows(path)
    for kind in ("TYPE_ACCELEROMETER", "TYPE_GYROSCOPE"):
        if len(times[kind]) < 2:
            raise RecordingError(path, f"needs at least two {kind} rows, found {len(times[kind])}")
    t_acc = np.array(times["TYPE_ACCELEROMETER"], dtype=np.int64) * 1_000_000
    acc = np.array(values["TYPE_ACCELEROMETER"], dtype=float)
    t_gyr = np.array(times["TYPE_GYROSCOPE"], dtype=np.int64) * 1_000_000
    gyr = np.array(values["TYPE_GYROSCOPE"], dtype=float)
    # Common timestamps: the accelerometer's, inside the gyroscope's span (no extrapolation).
    keep = (t_acc >= t_gyr[0]) & (t_acc <= t_gyr[-1])
    if keep.sum() < 2:
        raise RecordingError(path, "TYPE_ACCELEROMETER and TYPE_GYROSCOPE rows do not overlap in time")
    t_ns = t_acc[keep]
    gyro = np.column_stack([np.interp(t_ns, t_gyr, gyr[:, i]) for i in range(3)])
    imu = ImuData(t_ns=t_ns, gyro_rad_s=gyro, accel_m_s2=acc[keep])

    t_wp = np.array(times["TYPE_WAYPOINT"], dtype=np.int64) * 1_000_000
    wp = np.array(values["TYPE_WAYPOINT"], dtype=float).reshape(-1, 2)
    p_wp = np.column_stack([wp, np.full(len(wp), np.nan)])
    waypoints = Waypoints(t_ns=t_wp, p_m=p_wp)

    t_rv = np.array(times["TYPE_ROTATION_VECTOR"], dtype=np.int64) * 1_000_000
    rv = np.array(values["TYPE_ROTATION_VECTOR"], dtype=float).reshape(-1, 3)
    w = np.sqrt(np.maximum(0.0, 1.0 - np.sum(rv**2, axis=1)))
    q_wxyz = np.column_stack([w, rv])
    return IndoorTrace(path=path, imu=imu, waypoints=waypoints, rotation_t_ns=t_rv, rotation_q_wxyz=q_wxyz, header=header)


def bmi160_imu_model(rate_hz: float) -> ImuModel:
    """imu0/sensor.yaml figures for the competition phone (assumed, see the module constants)."""
    return ImuModel(
        rate_hz=float(rate_hz),
        gyroscope_noise_density=BMI160_GYRO_NOISE,
        gyroscope_random_walk=ASSUMED_GYRO_RANDOM_WALK,
        accelerometer_noise_density=BMI160_ACCEL_NOISE,
        accelerometer_random_walk=ASSUMED_ACCEL_RANDOM_WALK,
    )


def import_indoor_competition(path: str | Path, out_dir: str | Path, *, with_orientation: bool = False) -> Path:
    """Write one competition trace as a RECORDING.md folder; returns ``out_dir``.

    ``with_orientation`` also writes the rotation vector to ``mav0/orientation0/data.csv``
    (an optional extension; the project's PDR does not use it).
    """
    from datasets.recording import removed_on_error, write_recording

    trace = read_indoor_competition(path)
    dt = np.diff(trace.imu.t_ns)  # (exact: ms stamps * 1e6 within int64, increasing)
    rate_hz = round(1e9 / float(np.median(dt)), 3)
    if not rate_hz > 0:  # (sensor.yaml keeps 3 decimals; the reader needs a rate > 0)
        raise RecordingError(path, f"median TYPE_ACCELEROMETER step of {float(np.median(dt)) / 1e9:.4g} s: not an "
                                   "IMU stream (its rate is 0 to the 3 decimals of sensor.yaml)")
    rec = Recording(
        path=None,
        imu_model=bmi160_imu_model(rate_hz),
        imu=trace.imu,
        waypoints=trace.waypoints if len(trace.waypoints) else None,
    )
    comment = BMI160_MODEL_COMMENT + f"\nSource file: {Path(path).name}"
    with removed_on_error(out_dir):
        out = write_recording(out_dir, rec, imu_comment=comment)
        if with_orientation and len(trace.rotation_t_ns):
            folder = Path(out) / "mav0" / "orientation0"
            folder.mkdir(parents=True, exist_ok=True)
            rows = [ORIENTATION_HEADER] + [
                f"{int(t)},{q[0]:.9g},{q[1]:.9g},{q[2]:.9g},{q[3]:.9g}"
                for t, q in zip(trace.rotation_t_ns, trace.rotation_q_wxyz)
            ]
            (folder / "data.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    return Path(out)
