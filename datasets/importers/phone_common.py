"""Shared parts of the phone-recording importers (sensor-logger, phyphox, video).

- ``read_header_csv``: a CSV with one header line of column names (quoted or not; comma, tab
  or semicolon separated), every later problem named by file and line;
- ``Stream``: one 3-axis sensor stream on int64 ns timestamps, checked to increase;
- ``resample_to_gyro``: gyroscope and accelerometer onto common timestamps, the gyroscope's,
  the accelerometer linearly interpolated; the non-overlapping ends and the gyro samples that
  fall inside accelerometer holes are dropped and said so (no extrapolation, no bridging);
- ``default_phone_imu_model``: a BMI160-class noise model, stated as assumed;
- frames from a video file (``cv2.VideoCapture``) or image files, as single-channel 8-bit gray,
  timestamps from a CSV (``frame_index,timestamp_ns``) or from the container's frame times;
- ``ImportReport``: what was written and every assumption made, printed by the CLI and
  written as ``#`` comments at the top of ``mav0/imu0/sensor.yaml``.

Conventions (../shared/docs/CONVENTIONS.md): body = Android sensor frame (x right, y up the
screen, z out of the screen); accelerometer = specific force (+9.81 m/s^2 on the up axis at
rest); gyroscope rad/s; timestamps int64 ns on one clock.
"""
from __future__ import annotations

import contextlib
import csv
import math
import os
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

import cv2
import numpy as np

from datasets.csvio import check_within, increments_ns, read_text, text_lines  # noqa: F401 (check_within re-exported)
from datasets.errors import RecordingError
from datasets.records import CameraModel, ImuData, ImuModel, Room

# Bosch BMI160 datasheet (BST-BMI160-DS000): gyroscope output noise 0.007 deg/s/sqrt(Hz),
# accelerometer 180 ug/sqrt(Hz).  The random walks are not in the datasheet: typical
# consumer-MEMS values.  ASSUMED for every imported phone; none of this is measured.
BMI160_GYRO_NOISE_RAD_S_SQRT_HZ = math.radians(0.007)
BMI160_ACCEL_NOISE_M_S2_SQRT_HZ = 180e-6 * 9.80665
ASSUMED_GYRO_RANDOM_WALK = 4.0e-5  # rad/s^2/sqrt(Hz)
ASSUMED_ACCEL_RANDOM_WALK = 1.0e-3  # m/s^3/sqrt(Hz)

# An accelerometer hole longer than this many median periods is not bridged by interpolation.
MAX_BRIDGED_GAP_PERIODS = 3.0


# --------------------------------------------------------------------------------------------
# the report


@dataclass(frozen=True)
class ImportReport:
    """What an importer wrote, and what it had to assume to write it."""

    out_dir: Path
    source_format: str  # "sensor-logger" | "phyphox" | "video"
    n_imu: int
    n_frames: int
    imu_rate_hz: float
    t_start_ns: int
    t_end_ns: int
    assumptions: tuple[str, ...] = ()

    def summary_lines(self) -> list[str]:
        span_s = (self.t_end_ns - self.t_start_ns) / 1e9
        lines = [
            f"wrote {self.out_dir} ({self.source_format}): {self.n_imu} IMU samples at {self.imu_rate_hz:.1f} Hz, "
            f"{self.n_frames} frames, {span_s:.3f} s",
            "assumed:",
        ]
        return lines + [f"  - {a}" for a in self.assumptions]


# --------------------------------------------------------------------------------------------
# CSV with a header of column names


@dataclass(frozen=True)
class HeaderCsv:
    """Cells of a CSV whose first non-empty line names the columns."""

    path: Path
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    lines: np.ndarray  # 1-based file line of each row
    delimiter: str
    header_line: int

    def index(self, *names: str) -> int:
        """Index of the first column whose name (case-insensitive, trimmed) is one of ``names``."""
        wanted = [n.strip().lower() for n in names]
        for i, col in enumerate(self.columns):
            if col.strip().lower() in wanted:
                return i
        raise RecordingError(self.path, f"missing column '{names[0]}' (columns: {', '.join(self.columns)})", self.header_line)

    def has(self, *names: str) -> bool:
        wanted = [n.strip().lower() for n in names]
        return any(col.strip().lower() in wanted for col in self.columns)


def _pick_delimiter(header: str) -> str:
    counts = {d: 0 for d in (",", ";", "\t")}
    quoted = False
    for ch in header:
        if ch == '"':
            quoted = not quoted
        elif not quoted and ch in counts:
            counts[ch] += 1
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] else ","


def read_header_csv(path: str | Path, *, comment_prefix: str | None = None) -> HeaderCsv:
    """Read ``path``; ``comment_prefix`` lines (other than a header starting with it) are skipped."""
    path = Path(path)
    text = read_text(path, encoding="utf-8-sig")
    raw = text_lines(text)  # (newlines only: ``csvio.text_lines``)
    header_line = None
    for number, line in enumerate(raw, start=1):
        if line.strip():
            header_line = number
            break
    if header_line is None:
        raise RecordingError(path, "empty file (no header line)", 1)
    header_text = raw[header_line - 1].strip()
    if comment_prefix and header_text.startswith(comment_prefix):
        header_text = header_text[len(comment_prefix):]
    delimiter = _pick_delimiter(header_text)
    columns = tuple(c.strip() for c in next(csv.reader([header_text], delimiter=delimiter)))
    rows, lines = [], []
    for number in range(header_line + 1, len(raw) + 1):
        line = raw[number - 1]
        if not line.strip() or (comment_prefix and line.lstrip().startswith(comment_prefix)):
            continue
        cells = tuple(c.strip() for c in next(csv.reader([line], delimiter=delimiter)))
        if len(cells) < len(columns):
            raise RecordingError(path, f"missing column '{columns[len(cells)]}' ({len(cells)} of {len(columns)} values)", number)
        if len(cells) > len(columns):
            raise RecordingError(path, f"{len(cells)} values but the header names {len(columns)} columns", number)
        rows.append(cells)
        lines.append(number)
    if not rows:
        raise RecordingError(path, "no data rows after the header", header_line)
    return HeaderCsv(path, columns, tuple(rows), np.array(lines, dtype=np.int64), delimiter, header_line)


def parse_floats(table: HeaderCsv, column: int, *, decimal_comma: bool = False) -> np.ndarray:
    """One column as finite floats; the first bad cell raises with its file and line."""
    out = np.empty(len(table.rows))
    name = table.columns[column]
    for k, row in enumerate(table.rows):
        cell = row[column]
        text = cell.replace(",", ".") if decimal_comma else cell
        try:
            value = float(text)
        except ValueError:
            if cell == "":
                raise RecordingError(table.path, f"empty value in column '{name}'", int(table.lines[k])) from None
            raise RecordingError(table.path, f"{cell!r} in column '{name}' is not a number", int(table.lines[k])) from None
        if not math.isfinite(value):
            raise RecordingError(table.path, f"non-finite number {cell!r} in column '{name}'", int(table.lines[k]))
        out[k] = value
    return out


def parse_int_ns(table: HeaderCsv, column: int, unit: str = "nanoseconds") -> np.ndarray:
    """One column of integer timestamps (exact: never through float)."""
    out = np.empty(len(table.rows), dtype=np.int64)
    name = table.columns[column]
    for k, row in enumerate(table.rows):
        cell = row[column]
        try:
            out[k] = int(cell)
        except ValueError:
            raise RecordingError(
                table.path, f"{cell!r} in column '{name}' is not an integer number of {unit}", int(table.lines[k])
            ) from None
        except OverflowError:  # (beyond int64)
            raise RecordingError(
                table.path, f"{cell!r} in column '{name}' does not fit in 64 bits (int64 {unit})", int(table.lines[k])
            ) from None
    return out


def extract_zip(archive: Path, target: Path) -> Path:
    """Unpack an app's zip export into ``target`` (members may not leave it); returns the folder
    holding the files (``target``, or its single sub-folder when the zip wraps one)."""
    try:
        with zipfile.ZipFile(archive) as z:
            for member in z.namelist():
                name = Path(member)
                if name.is_absolute() or ".." in name.parts:
                    raise RecordingError(archive, f"zip member {member!r} leaves the archive folder")
            z.extractall(target)
    except zipfile.BadZipFile:
        raise RecordingError(archive, "not a zip file") from None
    entries = [p for p in target.iterdir() if p.name != "__MACOSX"]
    if len(entries) == 1 and entries[0].is_dir():
        return entries[0]
    return target


# --------------------------------------------------------------------------------------------
# streams


@dataclass(frozen=True)
class Stream:
    """One 3-axis sensor stream; ``lines`` keeps the source line of each sample."""

    path: Path
    t_ns: np.ndarray  # (N,) int64, strictly increasing
    xyz: np.ndarray  # (N, 3) (or (N, k) for a multi-column stream)
    lines: np.ndarray  # (N,)

    def __len__(self) -> int:
        return len(self.t_ns)

    def scaled(self, factor: float) -> "Stream":
        return Stream(self.path, self.t_ns, self.xyz * factor, self.lines)


def make_stream(path: Path, t_ns: np.ndarray, xyz: np.ndarray, lines: np.ndarray, notes: list[str], what: str) -> Stream:
    """Check the timestamps: backwards or repeated-with-other-values raise; exact duplicates go.

    A row that repeats the previous row exactly (same time, same values: Sensor Logger can log
    a buffered sample twice) is dropped and counted in ``notes``.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    xyz = np.asarray(xyz, dtype=float).reshape(len(t_ns), -1)
    if len(t_ns) == 0:
        raise RecordingError(path, f"no {what} samples")
    # (compared, not np.diff: a step beyond 2**63 - 1 ns wrapped round negative in int64, and a
    # forward step from -2**63 was called "backwards")
    back = np.nonzero(t_ns[1:] < t_ns[:-1])[0]
    if len(back):
        i = back[0] + 1
        raise RecordingError(path, f"timestamp goes backwards ({t_ns[i]} ns after {t_ns[i - 1]} ns)", int(lines[i]))
    same = np.nonzero(t_ns[1:] == t_ns[:-1])[0]
    keep = np.ones(len(t_ns), dtype=bool)
    for i in same:
        if not np.array_equal(xyz[i + 1], xyz[i]):
            raise RecordingError(path, f"timestamp {t_ns[i + 1]} ns repeats the previous row's with other values", int(lines[i + 1]))
        keep[i + 1] = False
    if not keep.all():
        notes.append(f"{path.name}: dropped {int((~keep).sum())} rows that repeat the previous row exactly (duplicated samples)")
    return Stream(path, t_ns[keep], xyz[keep], np.asarray(lines)[keep])


def median_rate_hz(t_ns: np.ndarray) -> float:
    if len(t_ns) < 2:
        return 0.0
    return float(1e9 / np.median(increments_ns(np.asarray(t_ns, dtype=np.int64))))


def check_rate(path: Path, rate_hz: float) -> None:
    """imu0/sensor.yaml keeps the median rate to 3 decimals and the reader needs it > 0 and at
    most ``datasets.recording.MAX_IMU_RATE_HZ``: a median step of more than 2000 s or of less
    than 10 us (no IMU's) is refused, not written as a rate_hz the reader refuses."""
    from datasets.recording import MAX_IMU_RATE_HZ

    if not round(rate_hz, 3) > 0:
        raise RecordingError(path, f"median IMU sample step of {1.0 / rate_hz:.4g} s (a rate of {rate_hz:.3g} Hz, 0 to "
                                   "the 3 decimals of sensor.yaml): not an IMU stream")
    if round(rate_hz, 3) > MAX_IMU_RATE_HZ:
        raise RecordingError(path, f"median IMU sample step of {1e9 / rate_hz:.4g} ns (a rate of {rate_hz:.3g} Hz, "
                                   f"beyond any IMU: at most {MAX_IMU_RATE_HZ:g} Hz): not an IMU stream")


def _offsets_ns(t_ns: np.ndarray, t0: int) -> np.ndarray:
    """``t_ns - t0`` as floats, exact in int64 terms even when the difference exceeds 2**63 - 1
    (int64 subtraction wrapped round: a stream from -2**63 interpolated at wrong instants)."""
    t = np.asarray(t_ns, dtype=np.int64)
    u, u0 = t.view(np.uint64), np.int64(t0).view(np.uint64)
    ahead = t >= t0
    return np.where(ahead, (u - u0).astype(float), -((u0 - u).astype(float)))


def interpolate_stream(stream: Stream, t_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``stream`` at ``t_ns`` (inside its span; int64 offsets keep ns exact)."""
    t0 = int(stream.t_ns[0])
    src = _offsets_ns(stream.t_ns, t0)
    dst = _offsets_ns(t_ns, t0)
    return np.column_stack([np.interp(dst, src, stream.xyz[:, i]) for i in range(3)])


def resample_to_gyro(gyro: Stream, accel: Stream, notes: list[str],
                     max_gap_periods: float = MAX_BRIDGED_GAP_PERIODS) -> ImuData:
    """Gyro and accel on the gyro's timestamps, the accelerometer linearly interpolated.

    Gyro samples before the first or after the last accelerometer sample are dropped (no
    extrapolation); so are those inside an accelerometer hole longer than ``max_gap_periods``
    median accelerometer periods (no bridging).  Each drop is appended to ``notes``.
    """
    t = gyro.t_ns
    before = t < accel.t_ns[0]
    after = t > accel.t_ns[-1]
    keep = ~(before | after)
    if before.any() or after.any():
        lead_s = (int(accel.t_ns[0]) - int(t[0])) / 1e9 if before.any() else 0.0
        tail_s = (int(t[-1]) - int(accel.t_ns[-1])) / 1e9 if after.any() else 0.0
        notes.append(
            f"dropped {int(before.sum())} gyroscope samples before the accelerometer starts ({lead_s:.3f} s) and "
            f"{int(after.sum())} after it ends ({tail_s:.3f} s): only the overlap is kept"
        )
    if len(accel) >= 2:
        dt = increments_ns(accel.t_ns)
        limit = max_gap_periods * float(np.median(dt))
        holes = np.nonzero(dt > limit)[0]
        in_hole = np.zeros(len(t), dtype=bool)
        for h in holes:
            in_hole |= (t > accel.t_ns[h]) & (t < accel.t_ns[h + 1])
        if in_hole.any():
            notes.append(
                f"dropped {int(in_hole.sum())} gyroscope samples inside {len(holes)} accelerometer holes longer than "
                f"{max_gap_periods:g} periods (not interpolated across)"
            )
        keep &= ~in_hole
    if keep.sum() < 2:
        raise RecordingError(accel.path, f"the accelerometer and the gyroscope ({gyro.path.name}) do not overlap in time")
    t_common = t[keep]
    if not np.array_equal(t_common, accel.t_ns) or len(t_common) != len(accel):
        notes.append(
            f"resampled onto the gyroscope's timestamps ({median_rate_hz(t_common):.1f} Hz); the accelerometer "
            f"({median_rate_hz(accel.t_ns):.1f} Hz) linearly interpolated"
        )
    return ImuData(t_ns=t_common, gyro_rad_s=gyro.xyz[keep], accel_m_s2=interpolate_stream(accel, t_common))


def check_specific_force(path: Path, accel_m_s2: np.ndarray, lo: float = 7.0, hi: float = 13.0) -> float:
    """The median |specific force| must look like gravity (catches g units, or gravity removed)."""
    with np.errstate(over="ignore"):  # (values near 1e200: inf, refused as not ~9.81)
        magnitude = float(np.median(np.linalg.norm(accel_m_s2, axis=1)))
    if not lo <= magnitude <= hi:
        raise RecordingError(
            path,
            f"median |acceleration| is {magnitude:.3f} m/s^2, not ~9.81: the file is not specific force in m/s^2 "
            "(gravity removed, or units of g?)",
        )
    return magnitude


# --------------------------------------------------------------------------------------------
# the IMU noise model


def default_phone_imu_model(rate_hz: float) -> tuple[ImuModel, str]:
    """A BMI160-class model at ``rate_hz`` and the sentence that says it is assumed."""
    model = ImuModel(
        rate_hz=round(float(rate_hz), 3),
        gyroscope_noise_density=BMI160_GYRO_NOISE_RAD_S_SQRT_HZ,
        gyroscope_random_walk=ASSUMED_GYRO_RANDOM_WALK,
        accelerometer_noise_density=BMI160_ACCEL_NOISE_M_S2_SQRT_HZ,
        accelerometer_random_walk=ASSUMED_ACCEL_RANDOM_WALK,
    )
    text = (
        "noise figures ASSUMED (BMI160-class phone IMU, not measured): white noise from the Bosch BMI160 datasheet "
        "(gyro 0.007 deg/s/sqrt(Hz), accel 180 ug/sqrt(Hz)), random walks typical of consumer MEMS "
        f"(gyro {ASSUMED_GYRO_RANDOM_WALK:g} rad/s^2/sqrt(Hz), accel {ASSUMED_ACCEL_RANDOM_WALK:g} m/s^3/sqrt(Hz)); "
        f"rate_hz {model.rate_hz:g} is the median sample rate"
    )
    return model, text


# --------------------------------------------------------------------------------------------
# frames


GRAY_NOTE = ("frames converted to single-channel 8-bit gray with OpenCV (BGR to gray, ITU-R BT.601 luma); "
             "the codec's tone curve is kept as decoded (say so in camera.yaml tone_curve)")


def to_gray8(image: np.ndarray, path: Path) -> np.ndarray:
    """Single-channel 8-bit gray from a decoded image (gray, BGR or BGRA; 8- or 16-bit)."""
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        code = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}.get(image.shape[2])
        if code is None:
            raise RecordingError(path, f"cannot convert a {image.shape[2]}-channel image to gray")
        image = cv2.cvtColor(image, code)
    if image.dtype == np.uint16:
        image = np.round(image.astype(float) / 257.0).astype(np.uint8)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise RecordingError(path, f"unsupported image type {image.dtype} {image.shape}")
    return np.ascontiguousarray(image)


@dataclass(frozen=True)
class VideoFrame:
    index: int  # 0-based decode order
    container_ms: float  # the container's presentation time (CAP_PROP_POS_MSEC)
    gray: np.ndarray


class _Held:
    text = ""


@contextlib.contextmanager
def _stderr_held():
    """Hold what native code writes to file descriptor 2 while the block runs (``.text`` after
    it), so that a refused input still gives one error line.  Only around a call that can print
    (opening a video); the CLI is single-threaded there."""
    held = _Held()
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 (embedded use): nothing to hold
        yield held
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            held.text = sink.read().decode("utf-8", "replace")


def iter_video_frames(path: str | Path) -> Iterator[VideoFrame]:
    """Decode every frame of a video file, in order, as 8-bit gray."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "missing file")
    with _stderr_held() as held:  # a damaged file makes OpenCV's demuxers print their own lines
        cap = cv2.VideoCapture(str(path))
        opened = cap.isOpened()
    if not opened:  # (what OpenCV printed is dropped: the one error line says it)
        raise RecordingError(path, "OpenCV cannot open this video (unknown container or codec, or a damaged file)")
    if held.text:
        sys.stderr.write(held.text)  # opened after all: its remarks are passed on
    try:
        index = 0
        while True:
            ok, image = cap.read()
            if not ok:
                break
            ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            yield VideoFrame(index, ms, to_gray8(image, path))
            index += 1
    finally:
        cap.release()
    if index == 0:
        raise RecordingError(path, "the video has no decodable frame")


FRAME_TIMES_HEADER = ("frame_index", "timestamp_ns")


def read_frame_times_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``frame_index,timestamp_ns`` (header required, optional leading '#'): indices, t_ns, lines.

    Indices are 0-based decode order and must increase; frames not listed are skipped;
    timestamps (start of exposure, the IMU's clock) must increase strictly.
    """
    table = read_header_csv(path, comment_prefix="#")
    i_col = table.index("frame_index")
    t_col = table.index("timestamp_ns", "timestamp [ns]")
    idx = parse_int_ns(table, i_col, unit="frames")
    t_ns = parse_int_ns(table, t_col)
    for k in range(len(idx)):
        if idx[k] < 0:
            raise RecordingError(table.path, f"frame_index {idx[k]} is negative", int(table.lines[k]))
        if k and idx[k] <= idx[k - 1]:
            raise RecordingError(table.path, f"frame_index {idx[k]} does not increase (previous {idx[k - 1]})", int(table.lines[k]))
        if k and t_ns[k] <= t_ns[k - 1]:
            raise RecordingError(table.path, f"timestamp_ns {t_ns[k]} does not increase (previous {t_ns[k - 1]})", int(table.lines[k]))
    return idx, t_ns, table.lines


def timed_video_frames(video: Path, frame_times: Path | None, start_ns: int | None,
                       notes: list[str]) -> Iterator[tuple[int, np.ndarray]]:
    """(t_ns, gray) per frame: from the frame-times CSV, or start_ns + the container's time.

    With a CSV, a listed index the video does not have raises (naming the CSV line).
    """
    if frame_times is not None:
        idx, t_ns, lines = read_frame_times_csv(frame_times)
        wanted = {int(i): (int(t), int(line)) for i, t, line in zip(idx, t_ns, lines)}
        seen = 0
        last_index = -1
        for frame in iter_video_frames(video):
            last_index = frame.index
            if frame.index in wanted:
                seen += 1
                yield wanted[frame.index][0], frame.gray
        missing = [i for i in wanted if i > last_index]
        if missing:
            raise RecordingError(frame_times, f"frame_index {missing[0]} but the video has only {last_index + 1} frames",
                                 wanted[missing[0]][1])
        skipped = last_index + 1 - seen
        notes.append(f"frame timestamps from {Path(frame_times).name} (start of exposure, the IMU clock)"
                     + (f"; {skipped} video frames not listed there were skipped" if skipped else ""))
        return
    if start_ns is None:
        raise RecordingError(video, "no frame timestamps: give a frame-times CSV or the clock time of the first frame")
    notes.append(
        f"frame timestamps = {start_ns} ns + the container's presentation time of each frame (assumes the container "
        "clock runs at the IMU clock's rate and its first frame starts exposing at that instant)"
    )
    previous = None
    for frame in iter_video_frames(video):
        t = int(start_ns) + int(round(frame.container_ms * 1e6))
        if previous is not None and t <= previous:
            raise RecordingError(video, f"container time of frame {frame.index} ({frame.container_ms} ms) does not increase")
        previous = t
        yield t, frame.gray


# --------------------------------------------------------------------------------------------
# writing


@dataclass(frozen=True)
class CameraInputs:
    """``--camera`` and ``--room``: needed whenever frames are written (RECORDING.md)."""

    camera: CameraModel
    room: Room
    warnings: tuple[str, ...] = field(default=())


def load_camera_inputs(camera_yaml: str | Path | None, room_yaml: str | Path | None, what: str) -> CameraInputs:
    from datasets.recording import read_camera_yaml, read_room_yaml

    if camera_yaml is None:
        raise RecordingError(None, f"{what} has frames: --camera CAMERA.yaml (cam0/sensor.yaml format) is required")
    if room_yaml is None:
        raise RecordingError(None, f"{what} has frames: --room ROOM.yaml is required (RECORDING.md: room.yaml comes with cam0)")
    warnings: list[str] = []
    camera = read_camera_yaml(Path(camera_yaml), warnings)
    room = read_room_yaml(Path(room_yaml), warnings)
    return CameraInputs(camera, room, tuple(warnings))


def write_phone_recording(
    out_dir: str | Path,
    source_format: str,
    imu: ImuData,
    assumptions: Sequence[str],
    *,
    frames: Iterable[tuple[int, np.ndarray]] | None = None,
    cams: CameraInputs | None = None,
    frames_path: Path | None = None,
    imu_model_fn: Callable[[float], tuple[ImuModel, str]] = default_phone_imu_model,
    png_compression: int = 0,
    imu_path: Path | None = None,
) -> ImportReport:
    """Write the RECORDING.md folder; on any error leave ``out_dir`` as it was (absent or empty).
    ``png_compression``: the frames' zlib level (``datasets.recording.png_write_params``);
    ``imu_path``: the source file of the IMU's timestamps, for the messages."""
    from datasets.recording import RecordingWriter, removed_on_error

    out = Path(out_dir)
    if len(imu) < 2:
        raise RecordingError(out, "fewer than two IMU samples to write")
    rate = median_rate_hz(imu.t_ns)
    check_rate(imu_path if imu_path is not None else out, rate)
    model, model_note = imu_model_fn(rate)
    # ``assumptions`` is read again after the frames are consumed: frame iterators append to it.
    later = [model_note]
    if cams is not None:
        later += [f"camera input: {w}" for w in cams.warnings]
        later.append("camera model (intrinsics, extrinsic T_BS, exposure) taken as given in --camera, not calibrated here")
        later.append(GRAY_NOTE)
    with removed_on_error(out):  # (a non-empty folder: the writer refuses it, and it is left as it was)
        writer = RecordingWriter(out, room=cams.room if cams else None, camera=cams.camera if cams else None,
                                 imu_model=model, camera_comment=f"imported from {source_format}" if cams else None,
                                 png_compression=png_compression)
        n_frames = 0
        t_frames: list[int] = []
        if frames is not None and cams is not None:
            cam = cams.camera
            for t_ns, gray in frames:
                if gray.shape != (cam.height, cam.width):
                    raise RecordingError(frames_path, f"frame at {t_ns} ns is {gray.shape[1]}x{gray.shape[0]} but "
                                                      f"--camera says {cam.width}x{cam.height} (not resized)")
                if t_frames and t_ns <= t_frames[-1]:
                    raise RecordingError(frames_path, f"frame timestamp {t_ns} ns not after the previous {t_frames[-1]} ns")
                writer.add_frame(int(t_ns), gray)
                t_frames.append(int(t_ns))
                n_frames += 1
            if n_frames == 0:
                raise RecordingError(frames_path, "no frames to write")
            frame_rate = median_rate_hz(np.array(t_frames, dtype=np.int64))
            if n_frames > 1 and abs(frame_rate - cam.rate_hz) > 0.1 * cam.rate_hz:
                later.append(f"frames arrive at {frame_rate:.2f} Hz but --camera says rate_hz {cam.rate_hz:g} (kept as given)")
            outside = sum(1 for t in t_frames if t < imu.t_ns[0] or t > imu.t_ns[-1])
            if outside:
                later.append(f"{outside} of {n_frames} frames lie outside the IMU's time span (kept)")
        notes = list(assumptions) + later
        writer.imu_comment = "\n".join([f"imported from {source_format}; assumptions:"] + notes)
        writer.finish(imu)
    starts = [int(imu.t_ns[0])] + t_frames[:1]
    ends = [int(imu.t_ns[-1])] + t_frames[-1:]
    return ImportReport(out, source_format, len(imu), n_frames, rate, min(starts), max(ends), tuple(notes))
