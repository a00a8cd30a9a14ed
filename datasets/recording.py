"""Reader and writer of the walk-recording folder (../shared/docs/RECORDING.md).

Reading follows the page's rules: every problem is one ``RecordingError`` naming the file,
the line and what is wrong; unknown keys become warnings kept on the ``Recording``; gaps are
data and are reported, not errors.  Writing produces exactly the layout and headers of the
page (extensions, if any, only as optional keys).
"""
from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from datasets.csvio import check_within, increments_ns, parse_timestamp_ns, read_table, read_text, text_lines, write_table
from datasets import tonecurve
from datasets.png import decode_gray_png, png_codec, png_problem, png_size, png_write_params, read_frame_file  # noqa: F401 (re-exported)
from datasets.errors import ConfigError, RecordingError
from datasets.records import (
    CameraFrames,
    CameraModel,
    Gap,
    GroundTruth,
    ImuData,
    ImuModel,
    Recording,
    Room,
    VlpFixes,
    Waypoints,
)
from datasets.yamlio import Fields, flow_list, load_yaml, yaml_float, yaml_number
from datasets.room_yaml import read_room_yaml, room_yaml_text, write_room_yaml  # noqa: F401 (re-exported)
from datasets.tum import read_tum, write_tum  # noqa: F401 (re-exported)

IMU_HEADER = (
    "timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
)
CAM_HEADER = "timestamp [ns],filename"
GT_HEADER = (
    "timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
    "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
    "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
)
VLP_HEADER = "timestamp [ns],p_x [m],p_y [m],p_z [m],sigma_x [m],sigma_y [m],sigma_z [m]"
WAYPOINT_HEADER = "timestamp [ns],p_x [m],p_y [m],p_z [m]"


def _columns(header: str) -> tuple[str, ...]:
    return tuple(c.strip() for c in header.split(","))


# --------------------------------------------------------------------------------------------
# room.yaml


def _read_T_BS(f: Fields) -> np.ndarray:
    t = f.mapping("T_BS")
    rows, cols = t.integer("rows"), t.integer("cols")
    if (rows, cols) != (4, 4):
        raise t.error("rows" if rows != 4 else "cols", f"T_BS must be 4x4, got {rows}x{cols}")  # (the wrong key's line)
    data = t.vector("data", 16).reshape(4, 4)
    t.warn_unknown()
    R = data[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0 or not np.allclose(data[3], [0, 0, 0, 1]):
        raise t.error("data", "T_BS is not a rigid transform (rotation block not orthonormal or last row not 0 0 0 1)")
    return data


# The highest sample rates a sensor.yaml may state (Hz).  RECORDING.md sets no bound: these are
# this reader's extension (docs/limits.md, "Bad input").  A rate_hz of 1e300 was read, and the
# gap check divided every step by its period: each step "a gap of 5e297 samples".  The bounds
# are 3x or more beyond the fastest output rates of such sensors: MEMS IMUs up to 32 kHz (TDK
# ICM-42688-P; phones a few hundred Hz, tactical IMUs a few kHz); cameras a walk is recorded
# with up to 960 fps (phones' slow motion) and a few kHz (machine-vision cameras on a reduced
# window).  Scientific high-speed cameras film faster, but for seconds into their own memory.
MAX_IMU_RATE_HZ = 1e5
MAX_CAMERA_RATE_HZ = 1e4


def _rate(f: Fields, bound: float, sensor: str) -> float:
    """``rate_hz`` of a sensor.yaml: a number > 0 and at most ``bound`` (one error on its line)."""
    rate = f.number("rate_hz", positive=True)
    if rate > bound:
        raise f.error("rate_hz", f"{rate:g} Hz is beyond any {sensor} (at most {bound:g} Hz)")
    return rate


def read_camera_yaml(path: Path, warnings: list[str]) -> CameraModel:
    f = Fields(path, load_yaml(path), "", warnings)
    sensor_type = f.string("sensor_type")
    if sensor_type != "camera":
        raise f.error("sensor_type", f"expected 'camera', got {sensor_type!r}")
    f.string("comment", None)
    rate = _rate(f, MAX_CAMERA_RATE_HZ, "camera")
    res = f.vector("resolution", 2)
    if np.any(res < 1) or np.any(res != np.round(res)):
        raise f.error("resolution", f"expected two positive integers, got {res.tolist()}")
    f.string("camera_model", choices=("pinhole",))
    intr = f.vector("intrinsics", 4)
    if intr[0] <= 0 or intr[1] <= 0:
        raise f.error("intrinsics", "fx and fy must be > 0")
    f.string("distortion_model", choices=("radial-tangential", "radtan"))
    dist = f.vector("distortion_coefficients", (4, 5))
    T = _read_T_BS(f)
    exposure = f.number("exposure_s", None, positive=True)
    if exposure is not None and exposure > 1.0 / rate:
        raise f.error("exposure_s", f"exposure {exposure} s is longer than the frame period {1.0 / rate} s")
    line_time = f.number("line_time_s", 0.0, nonneg=True)
    tone = f.string("tone_curve", "linear")
    try:
        tonecurve.check(tone)
    except ConfigError:
        raise f.error("tone_curve", f"expected linear, srgb or gamma:<g> with g > 0, got {tone!r}") from None
    f.warn_unknown()
    return CameraModel(rate, (int(res[0]), int(res[1])), intr, dist, T, exposure, line_time, tone, extra=f.unknown())


def read_imu_yaml(path: Path, warnings: list[str]) -> ImuModel:
    f = Fields(path, load_yaml(path), "", warnings)
    sensor_type = f.string("sensor_type")
    if sensor_type != "imu":
        raise f.error("sensor_type", f"expected 'imu', got {sensor_type!r}")
    f.string("comment", None)
    model = ImuModel(
        rate_hz=_rate(f, MAX_IMU_RATE_HZ, "IMU"),
        gyroscope_noise_density=f.number("gyroscope_noise_density", nonneg=True),
        gyroscope_random_walk=f.number("gyroscope_random_walk", nonneg=True),
        accelerometer_noise_density=f.number("accelerometer_noise_density", nonneg=True),
        accelerometer_random_walk=f.number("accelerometer_random_walk", nonneg=True),
        T_body_from_imu=_read_T_BS(f),
    )
    f.warn_unknown()
    return ImuModel(**{**model.__dict__, "extra": f.unknown()})


def _matrix_yaml(T: np.ndarray) -> str:
    data = ", ".join(yaml_number(v) for v in np.asarray(T, dtype=float).ravel())
    return f"T_BS: {{cols: 4, rows: 4, data: [{data}]}}"


def camera_yaml_text(cam: CameraModel, comment: str | None = None) -> str:
    lines = []
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines += [
        "sensor_type: camera",
        f"rate_hz: {yaml_number(cam.rate_hz)}",
        f"resolution: [{cam.width}, {cam.height}]               # [width, height]",
        "camera_model: pinhole",
        f"intrinsics: {flow_list(cam.intrinsics.tolist())}   # fx, fy, cx, cy (pixels)",
        "distortion_model: radial-tangential",
        f"distortion_coefficients: {flow_list(cam.distortion.tolist())}",
        _matrix_yaml(cam.T_body_from_camera),
    ]
    if cam.exposure_s is not None:
        lines.append(f"exposure_s: {yaml_float(cam.exposure_s)}")
    lines.append(f"line_time_s: {yaml_float(cam.line_time_s)}")
    lines.append(f"tone_curve: {cam.tone_curve}")
    return "\n".join(lines) + "\n"


def imu_yaml_text(imu: ImuModel, comment: str | None = None) -> str:
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines += [
        "sensor_type: imu",
        f"rate_hz: {yaml_number(imu.rate_hz)}",
        f"gyroscope_noise_density: {yaml_float(imu.gyroscope_noise_density)}      # rad/s/sqrt(Hz)",
        f"gyroscope_random_walk: {yaml_float(imu.gyroscope_random_walk)}        # rad/s^2/sqrt(Hz)",
        f"accelerometer_noise_density: {yaml_float(imu.accelerometer_noise_density)}  # m/s^2/sqrt(Hz)",
        f"accelerometer_random_walk: {yaml_float(imu.accelerometer_random_walk)}  # m/s^3/sqrt(Hz)",
        _matrix_yaml(imu.T_body_from_imu),
    ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# reading a recording


def _gaps(stream: str, t_ns: np.ndarray, rate_hz: float) -> list[Gap]:
    if len(t_ns) < 2:
        return []
    period = 1e9 / rate_hz
    dt = increments_ns(t_ns)
    idx = np.nonzero(dt > 1.5 * period)[0]
    return [Gap(stream, int(t_ns[i]), int(t_ns[i + 1]), int(round(int(dt[i]) / period)) - 1) for i in idx]


def _shown(name: str) -> str:
    """A file name for a message: as it is, or quoted with escapes when it holds a character
    that does not print (a form feed or NEL in a name broke the message's one line)."""
    return name if name.isprintable() else repr(name)


def _check_filename(path: Path, name: str, line: int) -> None:
    if not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("~") or os.path.isabs(name):
        raise RecordingError(path, f"file name {name!r} leaves cam0/data/ (a bare file name is required)", line)


def _read_cam_csv(path: Path) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    t_list, names, lines = [], [], []
    header_seen = False
    raw_lines = text_lines(read_text(path))
    for index, line in enumerate(raw_lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if not header_seen and not t_list:
                header_seen = True
                if len(s.lstrip("#").split(",")) < 2:
                    raise RecordingError(path, "header lacks column 'filename'", index)
            continue
        if not header_seen:
            raise RecordingError(path, "missing '#' header line before the first row", index)
        cells = [c.strip() for c in s.split(",")]
        if len(cells) < 2:
            raise RecordingError(path, "missing column 'filename'", index)
        if len(cells) > 2:
            raise RecordingError(path, f"{len(cells)} values, expected 2", index)
        t = parse_timestamp_ns(path, cells[0], index)
        if t_list and t < t_list[-1]:
            raise RecordingError(path, f"timestamp goes backwards ({t} after {t_list[-1]})", index)
        if t_list and t == t_list[-1]:
            raise RecordingError(path, f"timestamp {t} repeats the previous row's", index)
        _check_filename(path, cells[1], index)
        t_list.append(t)
        names.append(cells[1])
        lines.append(index)
    if not header_seen:
        raise RecordingError(path, "missing '#' header line", 1)
    if not t_list:
        raise RecordingError(path, "no frames listed (a walk without a camera has no mav0/cam0 folder)", len(raw_lines))
    return np.array(t_list, dtype=np.int64), tuple(names), np.array(lines)


def _file_names(folder: Path) -> set[str]:
    """Names of the files in ``folder`` (symlinks followed), from one directory listing: the
    check that every frame of data.csv exists then costs one scandir instead of a stat per
    frame.  A name missing here is looked up once more by the caller."""
    try:
        with os.scandir(folder) as entries:
            return {e.name for e in entries if e.is_file()}
    except OSError:
        return set()


def _frame_loader(csv_path: Path, folder: Path, names: tuple[str, ...], lines: np.ndarray, cam: CameraModel):
    """``load(i)`` of the frames: plain grayscale PNGs through ``datasets.png.decode_gray_png`` (identical
    pixels; on the simulator's 640x360 frames about 3x faster than OpenCV's decoder with
    libdeflate, 1.4x with zlib), anything else through ``cv2.imread``; every check and message
    is the same either way.  ``load(i, rows=R)`` may undo the PNG filters on rows ``R`` only
    (``decode_gray_png``'s partial decode: those rows exact, the others 0) for a reader of
    those rows alone (``load.accepts_rows`` says the loader takes ``rows``)."""
    expected = {"depth": None, "first": None}
    inflate, crc32, _ = png_codec()
    work: dict = {}

    def load(i: int, rows: np.ndarray | None = None) -> np.ndarray:
        path = folder / names[i]
        data = read_frame_file(path, work)  # (None where path.is_file() is False)
        if data is None:
            raise RecordingError(csv_path, f"frame file cam0/data/{_shown(names[i])} is missing", int(lines[i]))
        size = png_size(data)
        if size is not None and size != (cam.width, cam.height):  # (before a partial decode of rows it may lack)
            raise RecordingError(
                path, f"frame is {size[0]}x{size[1]} but cam0/sensor.yaml says {cam.width}x{cam.height}")
        image = decode_gray_png(data, inflate, crc32, work, rows)
        if image is None:
            problem = png_problem(data, crc32)  # (libpng would print its own line on stderr for these)
            if problem is not None:
                raise RecordingError(path, f"cannot decode the image ({problem})")
        del data  # (a view of the loader's reused read buffer)
        if image is None:
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise RecordingError(path, "cannot decode the image (not a PNG/image file or corrupt)")
        if image.ndim != 2:
            raise RecordingError(path, f"expected a single-channel frame, got {image.shape[2]} channels")
        if image.shape != (cam.height, cam.width):
            raise RecordingError(
                path, f"frame is {image.shape[1]}x{image.shape[0]} but cam0/sensor.yaml says {cam.width}x{cam.height}"
            )
        depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(image.dtype)
        if depth is None:
            raise RecordingError(path, f"unsupported pixel type {image.dtype} (8- or 16-bit required)")
        if expected["depth"] is None:
            expected["depth"], expected["first"] = depth, names[i]
        elif depth != expected["depth"]:
            raise RecordingError(path, f"{depth}-bit frame among {expected['depth']}-bit frames "
                                       f"(the first frame read, {expected['first']}, is {expected['depth']}-bit)")
        return image

    load.accepts_rows = True
    return load


# Magnitudes no IMU produces (a phone's gyroscope saturates near 35 rad/s, its accelerometer near
# 160 m/s^2; these bounds are 30-60x beyond): a sample above them is a corrupt value, and the
# attitude integration would overflow on it.
MAX_GYRO_RAD_S = 1e3
MAX_ACCEL_M_S2 = 1e4


def _check_imu_magnitudes(table) -> None:
    """One RecordingError naming the line of the first imu0 sample beyond ``MAX_GYRO_RAD_S`` /
    ``MAX_ACCEL_M_S2`` (finite, but not a measurement; ``csvio.check_within``)."""
    check_within(table.path, table.values[:, 0:3], table.lines, MAX_GYRO_RAD_S, "angular rate", "rad/s")
    check_within(table.path, table.values[:, 3:6], table.lines, MAX_ACCEL_M_S2, "specific force", "m/s^2")


# A coordinate or position sigma beyond this (1e9 m: beyond any room, and beyond any terrestrial
# coordinate an importer could pass on) is a corrupt value: the filters square it (a sigma of
# 1e300 m overflowed to an infinite covariance and crashed the fused replay on a zero quaternion).
MAX_POSITION_M = 1e9


def _check_positions(table, cols: slice, what: str) -> None:
    """One RecordingError naming the line of the first row whose ``what`` (columns ``cols`` of
    ``table``, empty cells ignored) exceeds ``MAX_POSITION_M`` in size on an axis."""
    check_within(table.path, table.values[:, cols], table.lines, MAX_POSITION_M, what, "m", empty_ok=True)


# A ground-truth velocity beyond this (m/s per axis: 13x the orbital speed, beyond anything that
# moves on or over the Earth) is a corrupt value, as a position beyond MAX_POSITION_M; its bias
# columns are bounded as the IMU's samples (a bias beyond what any IMU measures is no bias).
MAX_VELOCITY_M_S = 1e5


def _check_groundtruth_rates(table) -> None:
    """One RecordingError naming the line of the first ground-truth row whose velocity exceeds
    ``MAX_VELOCITY_M_S``, then the same for its gyroscope and accelerometer bias columns
    (``MAX_GYRO_RAD_S``, ``MAX_ACCEL_M_S2``), in the columns' order."""
    v = table.values
    check_within(table.path, v[:, 7:10], table.lines, MAX_VELOCITY_M_S, "velocity", "m/s", beyond="vehicle")
    check_within(table.path, v[:, 10:13], table.lines, MAX_GYRO_RAD_S, "gyroscope bias", "rad/s")
    check_within(table.path, v[:, 13:16], table.lines, MAX_ACCEL_M_S2, "accelerometer bias", "m/s^2")


# How far outside the IMU's span a fix or waypoint may lie before the reader says so (s): the
# estimators use nothing there, and a stamp that far off is usually another clock.
OUTSIDE_IMU_WARN_S = 1.0


def _warn_outside_imu(table, imu_t_ns: np.ndarray, what: str, warnings: list[str]) -> None:
    """A warning naming the first row of ``table`` more than ``OUTSIDE_IMU_WARN_S`` before the
    first IMU sample or after the last one (a valid file; the estimators cannot use the rows)."""
    lo, hi = int(imu_t_ns[0]), int(imu_t_ns[-1])
    margin = int(OUTSIDE_IMU_WARN_S * 1e9)
    off = np.flatnonzero((table.t_ns < lo - margin) | (table.t_ns > hi + margin))
    if off.size:
        k = int(off[0])
        t = int(table.t_ns[k])
        by = (lo - t) if t < lo else (t - hi)
        side = "before the first IMU sample" if t < lo else "after the last IMU sample"
        warnings.append(f"{table.path}:{int(table.lines[k])}: {off.size} of {len(table.t_ns)} {what} lie more "
                        f"than {OUTSIDE_IMU_WARN_S:g} s outside the IMU's span (this one {by / 1e9:.3f} s "
                        f"{side}): no estimator uses them; another clock?")


def read_recording(path: str | Path, *, check_frames: bool = False) -> Recording:
    """Read a recording folder; ``check_frames`` also decodes and checks every frame."""
    root = Path(path)
    if not root.is_dir():
        raise RecordingError(root, "not a recording folder (a file)" if root.exists() else
                             "not a recording folder (no such directory)")
    mav = root / "mav0"
    if not mav.is_dir():
        raise RecordingError(root, "not a recording folder (no mav0/ folder in it)")
    warnings: list[str] = []
    imu_model = read_imu_yaml(mav / "imu0" / "sensor.yaml", warnings)
    imu_table = read_table(mav / "imu0" / "data.csv", _columns(IMU_HEADER))
    if not len(imu_table.t_ns):
        raise RecordingError(imu_table.path, "no samples (imu0 needs at least one row)",
                             len(text_lines(read_text(imu_table.path))))
    _check_imu_magnitudes(imu_table)
    imu = ImuData(imu_table.t_ns, imu_table.values[:, 0:3], imu_table.values[:, 3:6])
    gaps = _gaps("imu0", imu.t_ns, imu_model.rate_hz)

    room = camera = frames = None
    cam_dir = mav / "cam0"
    if cam_dir.exists():
        camera = read_camera_yaml(cam_dir / "sensor.yaml", warnings)
        if not (root / "room.yaml").is_file():
            raise RecordingError(root / "room.yaml", "missing file (required when mav0/cam0 exists)")
        csv_path = cam_dir / "data.csv"
        t_ns, names, lines = _read_cam_csv(csv_path)
        folder = cam_dir / "data"
        present = _file_names(folder)
        for name, line in zip(names, lines):
            if name not in present and not (folder / name).is_file():
                raise RecordingError(csv_path, f"frame file cam0/data/{_shown(name)} is missing", int(line))
        loader = _frame_loader(csv_path, folder, names, lines, camera)
        depth = None
        if check_frames:
            for i in range(len(names)):
                depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}[loader(i).dtype]
        frames = CameraFrames(t_ns, names, folder, loader, depth)
        gaps += _gaps("cam0", t_ns, camera.rate_hz)
    if (root / "room.yaml").is_file():
        room = read_room_yaml(root / "room.yaml", warnings)

    groundtruth = vlp = waypoints = None
    gt_path = mav / "state_groundtruth_estimate0" / "data.csv"
    if gt_path.parent.exists():
        table = read_table(gt_path, _columns(GT_HEADER))
        _check_positions(table, slice(0, 3), "position")
        v = table.values
        q = v[:, 3:7]
        with np.errstate(over="ignore"):  # (a component near 1e300: the norm is inf, and the error says so, alone)
            norms = np.linalg.norm(q, axis=1)
        bad = np.nonzero(np.abs(norms - 1.0) > 1e-3)[0]
        if len(bad):
            raise RecordingError(gt_path, f"quaternion norm {norms[bad[0]]:.6f} is not 1", int(table.lines[bad[0]]))
        _check_groundtruth_rates(table)
        groundtruth = GroundTruth(table.t_ns, v[:, 0:3], q / norms[:, None], v[:, 7:10], v[:, 10:13], v[:, 13:16])
    vlp_path = mav / "vlp0" / "data.csv"
    if vlp_path.parent.exists():
        table = read_table(vlp_path, _columns(VLP_HEADER), optional_empty=(4, 5, 6))
        sigma = table.values[:, 3:6]
        neg = np.nonzero(np.nan_to_num(sigma, nan=1.0) <= 0)[0]
        if len(neg):
            raise RecordingError(vlp_path, "sigma must be > 0 (or empty where unknown)", int(table.lines[neg[0]]))
        _check_positions(table, slice(0, 3), "position")
        _check_positions(table, slice(3, 6), "sigma")
        vlp = VlpFixes(table.t_ns, table.values[:, 0:3], sigma)
        _warn_outside_imu(table, imu.t_ns, "fixes", warnings)
    wp_path = mav / "waypoints0" / "data.csv"
    if wp_path.parent.exists():
        table = read_table(wp_path, _columns(WAYPOINT_HEADER), optional_empty=(3,))
        _check_positions(table, slice(0, 3), "position")
        waypoints = Waypoints(table.t_ns, table.values[:, 0:3])
        _warn_outside_imu(table, imu.t_ns, "waypoints", warnings)
    return Recording(
        path=root,
        imu_model=imu_model,
        imu=imu,
        room=room,
        camera=camera,
        frames=frames,
        groundtruth=groundtruth,
        vlp=vlp,
        waypoints=waypoints,
        warnings=tuple(warnings),
        gaps=tuple(gaps),
    )


# --------------------------------------------------------------------------------------------
# writing


def _write_streams(root: Path, imu_model: ImuModel, imu: ImuData, groundtruth, vlp, waypoints, imu_comment=None) -> None:
    mav = root / "mav0"
    (mav / "imu0").mkdir(parents=True, exist_ok=True)
    (mav / "imu0" / "sensor.yaml").write_text(imu_yaml_text(imu_model, imu_comment), encoding="utf-8")
    write_table(mav / "imu0" / "data.csv", IMU_HEADER, imu.t_ns, np.hstack([imu.gyro_rad_s, imu.accel_m_s2]))
    if groundtruth is not None:
        gt = groundtruth
        values = np.hstack([gt.p_m, gt.q_wxyz, gt.v_m_s, gt.bias_gyro_rad_s, gt.bias_accel_m_s2])
        write_table(mav / "state_groundtruth_estimate0" / "data.csv", GT_HEADER, gt.t_ns, values)
    if vlp is not None:
        write_table(mav / "vlp0" / "data.csv", VLP_HEADER, vlp.t_ns, np.hstack([vlp.p_m, vlp.sigma_m]))
    if waypoints is not None:
        write_table(mav / "waypoints0" / "data.csv", WAYPOINT_HEADER, waypoints.t_ns, waypoints.p_m)


def _check_empty_target(root: Path) -> None:
    if root.exists() and any(root.iterdir()):
        raise RecordingError(root, "output folder exists and is not empty (refusing to overwrite a recording)")


class RecordingWriter:
    """Streams a recording to disk: frames as they are rendered, the rest at ``finish``.

    ``png_compression``: the frames' zlib level, 0 (stored, the default: fastest to replay) to
    9 (about 30 % smaller files); ``png_write_params``."""

    def __init__(self, out_dir: str | Path, *, room: Room | None, camera: CameraModel | None,
                 imu_model: ImuModel, camera_comment: str | None = None, imu_comment: str | None = None,
                 png_compression: int = 0):
        self.root = Path(out_dir)
        self._png_params = png_write_params(png_compression)
        _check_empty_target(self.root)
        self.room, self.camera, self.imu_model = room, camera, imu_model
        self.imu_comment = imu_comment
        self._t: list[int] = []
        self._names: list[str] = []
        self.root.mkdir(parents=True, exist_ok=True)
        if room is not None:
            write_room_yaml(self.root / "room.yaml", room)
        if camera is not None:
            if room is None:
                raise RecordingError(self.root / "room.yaml", "a recording with cam0 needs a room")
            cam_dir = self.root / "mav0" / "cam0"
            (cam_dir / "data").mkdir(parents=True, exist_ok=True)
            (cam_dir / "sensor.yaml").write_text(camera_yaml_text(camera, camera_comment), encoding="utf-8")

    def add_frame(self, t_ns: int, image: np.ndarray) -> None:
        if self.camera is None:
            raise RecordingError(self.root, "this writer has no camera")
        if self._t and t_ns <= self._t[-1]:
            raise RecordingError(self.root / "mav0/cam0/data.csv", f"frame timestamp {t_ns} not after {self._t[-1]}")
        if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
            raise RecordingError(self.root, f"frames must be 2-D uint8/uint16, got {image.dtype} {image.shape}")
        if image.shape != (self.camera.height, self.camera.width):
            raise RecordingError(self.root, f"frame shape {image.shape} disagrees with the camera model")
        name = f"{int(t_ns)}.png"
        if not cv2.imwrite(str(self.root / "mav0" / "cam0" / "data" / name), image, self._png_params):
            raise RecordingError(self.root / "mav0/cam0/data" / name, "could not write the frame")
        self._t.append(int(t_ns))
        self._names.append(name)

    def _write_cam_csv(self) -> None:
        path = self.root / "mav0" / "cam0" / "data.csv"
        lines = ["#" + CAM_HEADER] + [f"{t},{n}" for t, n in zip(self._t, self._names)]
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")

    def finish(self, imu: ImuData, groundtruth: GroundTruth | None = None, vlp: VlpFixes | None = None,
               waypoints: Waypoints | None = None) -> Path:
        if self.camera is not None:
            self._write_cam_csv()
        _write_streams(self.root, self.imu_model, imu, groundtruth, vlp, waypoints, self.imu_comment)
        return self.root


@contextlib.contextmanager
def removed_on_error(path: str | Path):
    """The block writes a recording to ``path``; on any error inside it, what it wrote is removed
    again and the error goes on, so nothing half-written is left behind (a full disk, an
    importer's late check).  Only when ``path`` was absent or an empty folder at the start (then
    it is left absent, or empty); a folder with files in it is never touched (the writer refuses
    it before writing)."""
    out = Path(path)
    existed = out.exists()
    clean = not existed or (out.is_dir() and not any(out.iterdir()))
    try:
        yield out
    except BaseException:
        if clean:
            shutil.rmtree(out, ignore_errors=True)
            if existed:
                out.mkdir(parents=True, exist_ok=True)
        raise


def write_recording(path: str | Path, rec: Recording, *, frames: Iterable[np.ndarray] | None = None,
                    imu_comment: str | None = None) -> Path:
    """Write a whole ``Recording``; frames come from ``frames`` or from ``rec.frames.load``."""
    writer = RecordingWriter(path, room=rec.room, camera=rec.camera, imu_model=rec.imu_model, imu_comment=imu_comment)
    if rec.camera is not None and rec.frames is not None:
        images = frames if frames is not None else (rec.frames.load(i) for i in range(len(rec.frames)))
        for t, image in zip(rec.frames.t_ns, images):
            writer.add_frame(int(t), image)
    return writer.finish(rec.imu, rec.groundtruth, rec.vlp, rec.waypoints)
