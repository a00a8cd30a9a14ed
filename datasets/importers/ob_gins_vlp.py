"""Importer: one run of OB_GINS_VLP (photodiode VLP + i300 IMU on a cart) to RECORDING.md.

Source files (../shared/data/README.md, "ob-gins-vlp/1203"), whitespace separated:

- ``VLP_*.txt``: ``t_unix_s x_m y_m z_m rss_1..rss_5 rss_std_1..rss_std_5`` -> ``vlp0``
  (positions as given, room frame z up; sigma columns left empty: the file gives none);
- ``ground_truth_*.txt``: same layout, true positions -> ``waypoints0`` (position only);
- the ``rss_*`` and ``rss_std_*`` columns of both files are NOT READ: the recording has no place
  for them (vlp0 and waypoints0 hold positions) and the import does not use them, so a value
  there is neither checked nor kept (garbage in them imports without a word); only each row's
  width is checked, against a cut or merged line.  (``led_rss_model`` serves
  tests/test_real_ob_gins_frame.py, which reads the ground truth's RSS itself.)
- ``*_imu.txt``: ``t_unix_s dv_x dv_y dv_z dtheta_x dtheta_y dtheta_z``, increments over the
  interval ending at ``t`` (m/s and DEGREES) in the IMU's forward-right-down axes -> ``imu0``.

Conversions and what was ASSUMED:

- Clock kept: t_ns = t_unix_s * 1e9, parsed from the decimal text exactly (no float round-off).
- Increments -> rates: divided by the interval to the previous sample (the first sample uses
  the median interval); degrees -> radians.
- Axes: ``body_angles_deg = (roll, pitch, yaw)`` rotate the IMU axes into the cart's
  forward-right-down frame; ASSUMED as R_cart_from_imu = Rz(yaw) Ry(pitch) Rx(roll) (the usual
  ZYX aerospace order; with the 180 deg yaw of these runs the other order gives the same level
  gravity at rest).  Then the cart frame is mapped onto the body frame of CONVENTIONS.md: body
  x = cart right, body y = cart forward (the phone's "head"), body z = up.  The rates and
  specific forces are written already in the body frame, so imu0 T_BS is the identity.
- Room axes: the source's x, y are north and east of the upstream north-east-down navigation
  frame (its configs start the cart at yaw 90 deg "heading along +y", and the gyroscope turns
  the wrong way for a right-handed x-y-up frame), with z given as height up.  x-y-z_up is thus
  LEFT-handed; the importer swaps x and y (NED -> ENU: world = (y_src, x_src, z_src)) so the
  room frame is right-handed with z up (CONVENTIONS.md).  Fixes and ground truth are swapped
  alike, so horizontal errors are unchanged.  The start heading (source +y) becomes world +x,
  i.e. ZXY yaw -90 deg.
- The swap is confirmed by the LEDs, independently of the gyroscope: the RSS columns of the
  ground-truth files are the LED model of ../shared/data/README.md evaluated at the true
  position, and they match it (runs A and C on every row to 0.3 %, run B at rest) only with
  the LED positions as that README lists them taken as room (east, north, up) coordinates and
  the positions swapped as here
  (``LEDS_ROOM_M``, ``led_rss_model``; tests/test_real_ob_gins_frame.py).  The README's LED
  list is thus in the room frame, its fix and truth columns in the source's (north, east).
- The photodiode-to-IMU lever arm is unknown and taken as zero (the fixes are used as the
  body origin).
- Noise figures of imu0/sensor.yaml: white-noise densities MEASURED as std * sqrt(dt) over the
  first 5 s (cart at rest) of the three runs: gyro 1.4e-4..2.0e-4 rad/s/sqrt(Hz), accel
  8.1e-4..1.0e-3 m/s^2/sqrt(Hz); the values below are rounded up.  The bias random walks
  come from the upstream i300 configuration (config/1203c0.yaml: gbstd 5 deg/h, abstd
  30 mGal, first-order Gauss-Markov with corrtime 1 h), as density sigma * sqrt(2 / tau);
  not measured here.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.csvio import INT64_MAX, check_within, increments_ns, text_lines
from datasets.errors import RecordingError
from datasets.records import ImuData, ImuModel, Recording, VlpFixes, Waypoints
from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S, MAX_POSITION_M

RATE_HZ = 200.0
START_YAW_RAD = -np.pi / 2.0  # heading along source +y = room +x (ZXY yaw)
GYRO_NOISE_DENSITY = 2.0e-4  # rad/s/sqrt(Hz), measured (see module docstring)
ACCEL_NOISE_DENSITY = 1.0e-3  # m/s^2/sqrt(Hz), measured
GYRO_RANDOM_WALK = 5.7e-7  # rad/s^2/sqrt(Hz): 5 deg/h * sqrt(2 / 3600 s), upstream config
ACCEL_RANDOM_WALK = 7.1e-6  # m/s^3/sqrt(Hz): 30 mGal * sqrt(2 / 3600 s), upstream config
UPSTREAM_GYRO_BIAS_STD = 2.4e-5  # rad/s (5 deg/h), upstream config
UPSTREAM_ACCEL_BIAS_STD = 2.9e-4  # m/s^2 (30 mGal), upstream config

# The five LEDs in the room frame (x = east, y = north, z = up), their emission power (model
# units) and Lambertian order, as ../shared/data/README.md lists them (upstream config
# 1203c0.yaml for the power and order); see the module docstring on the frame.
LEDS_ROOM_M = np.array([(0.351, 1.342, 2.832), (3.56, 1.15, 2.841), (1.711, 3.305, 2.840),
                        (3.5, 6.249, 2.833), (0.352, 5.972, 2.839)])
LED_POWER = np.array([260.37, 292.37, 203.21, 247.67, 229.12])
LED_LAMBERTIAN_M = np.array([0.7, 0.9, 0.9, 1.0, 1.0])

# cart forward-right-down -> body (x right, y forward, z up)
R_BODY_FROM_CART = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

IMU_COMMENT = (
    "Imported from OB_GINS_VLP (i300 industrial MEMS IMU on a cart), rotated into the body frame.\n"
    "White-noise densities MEASURED on the first 5 s at rest; bias random walks from the\n"
    "upstream OB_GINS_VLP i300 configuration (gbstd 5 deg/h, abstd 30 mGal, corrtime 1 h)."
)


def _parse_time_ns(text: str, path: Path, line: int) -> int:
    """Decimal seconds -> integer ns without float round-off ("1670059047.388301")."""
    s = text.strip()
    if s.startswith("-"):  # the source clock is Unix time
        raise RecordingError(path, f"negative timestamp {text!r} (need Unix time in decimal seconds)", line)
    s = s.removeprefix("+")
    whole, _, frac = s.partition(".")
    if not (whole.isascii() and whole.isdigit()) or (frac and not (frac.isascii() and frac.isdigit())) or len(frac) > 9:
        raise RecordingError(path, f"bad timestamp {text!r} (need decimal seconds)", line)
    ns = int(whole) * 1_000_000_000 + int((frac or "0").ljust(9, "0"))
    if ns > INT64_MAX:
        raise RecordingError(path, f"timestamp {text!r} does not fit in 64-bit nanoseconds", line)
    return ns


def _read_rows(path: Path, min_columns: int, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, values, 1-based file line of each row) of a whitespace table; checks columns
    (every row as many as the first, at least ``min_columns``), finiteness and time order."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, f"missing {what} file")
    t_list: list[int] = []
    rows: list[list[float]] = []
    numbers: list[int] = []
    width = None
    with path.open("r", encoding="utf-8-sig", errors="strict") as fh:  # (a leading BOM dropped)
        try:
            lines = text_lines(fh.read())  # (newlines only, as the recording reader: ``csvio.text_lines``)
        except UnicodeDecodeError as err:
            raise RecordingError(path, f"not UTF-8 text ({err.reason})") from None
    for number, line in enumerate(lines, start=1):
        cells = line.split()
        if not cells or cells[0].startswith("#"):
            continue
        if len(cells) < min_columns:
            raise RecordingError(path, f"{len(cells)} columns, {what} needs at least "
                                       f"{min_columns}", number)
        if width is None:
            width = len(cells)
        elif len(cells) != width:  # a cut or merged line (the file's rows all have one width)
            raise RecordingError(path, f"{len(cells)} columns, the rows before have {width}", number)
        t = _parse_time_ns(cells[0], path, number)
        try:
            values = [float(c) for c in cells[1:min_columns]]
        except ValueError:
            bad = next(c for c in cells[1:min_columns] if not _is_float(c))
            raise RecordingError(path, f"not a number: {bad!r}", number) from None
        if not all(np.isfinite(values)):
            raise RecordingError(path, "non-finite number", number)
        if t_list and t <= t_list[-1]:
            raise RecordingError(path, f"timestamp {cells[0]} does not increase", number)
        t_list.append(t)
        rows.append(values)
        numbers.append(number)
    if not t_list:
        raise RecordingError(path, f"no {what} rows")
    return np.array(t_list, dtype=np.int64), np.array(rows, dtype=float), np.array(numbers, dtype=np.int64)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def R_body_from_imu(body_angles_deg: Sequence[float]) -> np.ndarray:
    """Rotation taking IMU (forward-right-down) vectors to the body frame (see docstring)."""
    roll, pitch, yaw = np.radians(np.asarray(body_angles_deg, dtype=float))
    R_cart_from_imu = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return R_BODY_FROM_CART @ R_cart_from_imu


def room_from_source(p_src_m: np.ndarray) -> np.ndarray:
    """Source (north, east, height) -> right-handed room (x = east, y = north, z = up)."""
    p = np.asarray(p_src_m, dtype=float)
    return p[..., [1, 0, 2]].copy()


def led_rss_model(p_room_m: np.ndarray) -> np.ndarray:
    """(n, 5) RSS of the five LEDs that the upstream model predicts for an upward-facing
    photodiode at room positions ``p_room_m`` (n, 3): P (h/D)^(m+1) / D^2 with h the height
    of the LED above the receiver and D their distance (../shared/data/README.md)."""
    d = LEDS_ROOM_M[None] - np.atleast_2d(np.asarray(p_room_m, dtype=float))[:, None]
    h = d[..., 2]
    dist = np.linalg.norm(d, axis=-1)
    return LED_POWER * (h / dist) ** (LED_LAMBERTIAN_M + 1.0) / dist ** 2


def read_vlp(path: str | Path) -> VlpFixes:
    t_ns, v, lines = _read_rows(Path(path), 4, "VLP")
    check_within(Path(path), v[:, 0:3], lines, MAX_POSITION_M, "position", "m")
    return VlpFixes(t_ns=t_ns, p_m=room_from_source(v[:, 0:3]),
                    sigma_m=np.full((len(t_ns), 3), np.nan))


def read_groundtruth(path: str | Path) -> Waypoints:
    t_ns, v, lines = _read_rows(Path(path), 4, "ground-truth")
    check_within(Path(path), v[:, 0:3], lines, MAX_POSITION_M, "position", "m")
    return Waypoints(t_ns=t_ns, p_m=room_from_source(v[:, 0:3]))


def read_imu(path: str | Path, body_angles_deg: Sequence[float]) -> ImuData:
    """Increments -> body-frame rates (rad/s) and specific forces (m/s^2)."""
    path = Path(path)
    t_ns, v, lines = _read_rows(path, 7, "IMU")
    if len(t_ns) < 2:
        raise RecordingError(path, "need at least two IMU rows")
    dt = np.empty(len(t_ns))
    dt[1:] = increments_ns(t_ns) * 1e-9  # (exact steps: np.diff wraps round beyond 2**63 ns)
    dt[0] = float(np.median(dt[1:]))
    R = R_body_from_imu(body_angles_deg)
    with np.errstate(over="ignore"):  # (an increment near 1e308 over a short step: inf, refused below)
        accel_imu = v[:, 0:3] / dt[:, None]
        gyro_imu = np.radians(v[:, 3:6]) / dt[:, None]
    # only rates the recording reader accepts are written (checked on the body-frame values written)
    R_accel, R_gyro = accel_imu @ R.T, gyro_imu @ R.T
    check_within(path, R_gyro, lines, MAX_GYRO_RAD_S, "angular rate", "rad/s")
    check_within(path, R_accel, lines, MAX_ACCEL_M_S2, "specific force", "m/s^2")
    return ImuData(t_ns=t_ns, gyro_rad_s=R_gyro, accel_m_s2=R_accel)


def imu_model() -> ImuModel:
    return ImuModel(rate_hz=RATE_HZ, gyroscope_noise_density=GYRO_NOISE_DENSITY,
                    gyroscope_random_walk=GYRO_RANDOM_WALK,
                    accelerometer_noise_density=ACCEL_NOISE_DENSITY,
                    accelerometer_random_walk=ACCEL_RANDOM_WALK, T_body_from_imu=np.eye(4))


def load_ob_gins_vlp(vlp_path: str | Path, imu_path: str | Path, gt_path: str | Path,
                     body_angles_deg: Sequence[float]) -> Recording:
    """The three files as one in-memory ``Recording`` (no file written)."""
    if len(body_angles_deg) != 3:
        raise RecordingError(None, f"body angles need 3 values (roll pitch yaw), got "
                                   f"{len(body_angles_deg)}")
    imu = read_imu(imu_path, body_angles_deg)
    return Recording(path=None, imu_model=imu_model(), imu=imu, vlp=read_vlp(vlp_path),
                     waypoints=read_groundtruth(gt_path))


def import_ob_gins_vlp(vlp_path: str | Path, imu_path: str | Path, gt_path: str | Path,
                       body_angles_deg: Sequence[float], out_dir: str | Path) -> Path:
    """Write the run as a RECORDING.md folder (imu0, vlp0, waypoints0); returns the folder."""
    from datasets.recording import removed_on_error, write_recording

    rec = load_ob_gins_vlp(vlp_path, imu_path, gt_path, body_angles_deg)
    with removed_on_error(out_dir):
        return write_recording(out_dir, rec, imu_comment=IMU_COMMENT)
