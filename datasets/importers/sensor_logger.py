"""Importer: a Sensor Logger export (Kelvin Choi's app, iOS and Android) to RECORDING.md.

Format followed (the app's own documentation, github.com/tszheichoi/awesome-sensor-logger, as
read at these commits: README.md 014c8fe "Understanding Timestamps" / "Accessing Recording
Metadata", UNITS.md 085a7bc (the version with the Camera section), COORDINATES.md 2347938,
CROSSPLATFORM.md 0a1734f ("Standardise Units & Frames", new in app 1.29),
VIDEO_SYNCHRONIZATION.md eb2725a; a later "1.63 units and frames" change (PR #68, "breaking")
was not available to check), for the unzipped CSV export, one folder per recording:

- one CSV per sensor, header ``time,seconds_elapsed,z,y,x`` (columns are found by name):
  ``time`` integer ns since the UNIX epoch (the clock we keep), ``seconds_elapsed`` ignored;
- ``Gyroscope.csv``: calibrated rotation rate, rad/s, right-handed about the device axes,
  the same definition on iOS and Android (COORDINATES.md) -> used as is;
- ``TotalAcceleration.csv`` (Android only): acceleration WITH gravity, m/s^2 -> specific force;
- ``Accelerometer.csv``: acceleration WITHOUT gravity (user acceleration) and ``Gravity.csv``:
  their sum is the specific force (UNITS.md: "create acceleration with gravity by combining
  the Accelerometer and Gravity sensor readings"); used when TotalAcceleration.csv is absent;
- axes x right, y up the screen, z out of the screen on both platforms = our body frame; but
  iOS acceleration and gravity carry the opposite sign to Android's in all three axes (flat on
  a table, iOS gravity points to -z) unless "Standardise Units & Frames" was on, in which case
  iOS is written in the Android convention.  Android's convention is ours (+9.81 on z flat,
  screen up), so iOS non-standardised acceleration is negated;
- ``Metadata.csv`` (header row + one row): ``platform`` (iOS or Android) is read when present;
- ``AccelerometerUncalibrated.csv`` (optional): on iOS it is in g when standardisation is off
  and in m/s^2 when on (UNITS.md), which tells the setting when Metadata.csv does not;
- ``Camera/``: ``<epoch ms>.jpg`` per frame (Images mode) or one ``<epoch ms>.mp4`` (Video
  mode; the file name is the session start, the video starts later - VIDEO_SYNCHRONIZATION.md
  measured ~695 ms on a slow phone - so per-frame times should come from the MP4's timed
  metadata, extracted with exiftool to a ``frame_index,timestamp_ns`` CSV and passed as
  ``frame_times``).

What cannot be told from the export (platform, standardisation) must be given; it is never
guessed.  Every assumption lands in ``ImportReport.assumptions`` and in imu0/sensor.yaml.
"""
from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np

from datasets.errors import RecordingError
from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S
from datasets.importers.phone_common import (
    CameraInputs,
    ImportReport,
    Stream,
    check_specific_force,
    check_within,
    extract_zip,
    interpolate_stream,
    load_camera_inputs,
    make_stream,
    parse_floats,
    parse_int_ns,
    read_header_csv,
    resample_to_gyro,
    timed_video_frames,
    to_gray8,
    write_phone_recording,
)

PLATFORMS = ("android", "ios")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi")


def read_sensor_csv(path: Path, notes: list[str]) -> Stream:
    """One Sensor Logger sensor file: ``time`` (ns epoch) and ``x``, ``y``, ``z`` by name; values
    within the recording reader's bounds (angular rate for Gyroscope*.csv, else acceleration)."""
    table = read_header_csv(path)
    t_ns = parse_int_ns(table, table.index("time"))
    xyz = np.column_stack([parse_floats(table, table.index(axis)) for axis in ("x", "y", "z")])
    if path.stem.lower().startswith("gyroscope"):
        check_within(path, xyz, table.lines, MAX_GYRO_RAD_S, "angular rate", "rad/s")
    else:
        check_within(path, xyz, table.lines, MAX_ACCEL_M_S2, "acceleration", "m/s^2")
    return make_stream(path, t_ns, xyz, table.lines, notes, path.stem)


def _truthy(path: Path, line: int, column: str, cell: str) -> bool:
    value = cell.strip().lower()
    if value in ("true", "1", "yes", "on"):
        return True
    if value in ("false", "0", "no", "off"):
        return False
    raise RecordingError(path, f"{cell!r} in column '{column}' is not true/false", line)


def read_metadata(folder: Path) -> tuple[str | None, bool | None, str]:
    """(platform, standardised, description) from Metadata.csv; None where it does not say."""
    path = folder / "Metadata.csv"
    if not path.is_file():
        return None, None, "no Metadata.csv"
    table = read_header_csv(path)
    row, line = table.rows[0], int(table.lines[0])
    platform = None
    if table.has("platform"):
        raw = row[table.index("platform")].strip().lower()
        if raw not in PLATFORMS:
            raise RecordingError(path, f"platform {row[table.index('platform')]!r} is neither iOS nor Android", line)
        platform = raw
    standardised = None
    for i, name in enumerate(table.columns):
        if re.search(r"standardi[sz]", name, flags=re.I):
            standardised = _truthy(path, line, name, row[i])
            break
    device = row[table.index("device name")] if table.has("device name") else "unknown device"
    version = row[table.index("version")] if table.has("version") else "?"
    return platform, standardised, f"Metadata.csv: {device}, schema version {version}"


def standardised_from_uncalibrated(folder: Path, notes: list[str]) -> bool | None:
    """iOS only: AccelerometerUncalibrated is in g (|a| ~ 1) unless standardised (|a| ~ 9.8)."""
    path = folder / "AccelerometerUncalibrated.csv"
    if not path.is_file():
        return None
    stream = read_sensor_csv(path, notes)
    magnitude = float(np.median(np.linalg.norm(stream.xyz, axis=1)))
    if 0.7 <= magnitude <= 1.3:
        return False
    if 7.0 <= magnitude <= 13.0:
        return True
    raise RecordingError(path, f"median |a| = {magnitude:.3f} is neither ~1 g nor ~9.81 m/s^2: cannot tell the units")


def resolve_platform(folder: Path, platform: str | None, standardised: bool | None,
                     notes: list[str]) -> tuple[str, bool]:
    """Platform and standardisation from the export, the caller's flags, or an error."""
    meta_platform, meta_std, meta_text = read_metadata(folder)
    notes.append(meta_text)
    if platform is not None:
        platform = platform.lower()
        if platform not in PLATFORMS:
            raise RecordingError(None, f"platform must be android or ios, got {platform!r}")
        if meta_platform is not None and meta_platform != platform:
            raise RecordingError(folder / "Metadata.csv", f"platform is {meta_platform} but --platform says {platform}")
    platform = platform or meta_platform
    if platform is None:
        raise RecordingError(folder, "the export does not say its platform (no 'platform' in Metadata.csv): "
                                     "pass --platform android|ios")
    if platform == "android":
        notes.append("platform android (Sensor Logger writes Android's own convention = ours; "
                     "'Standardise Units & Frames' changes nothing on Android)")
        return platform, bool(standardised)
    found = meta_std
    source = "Metadata.csv"
    if found is None:
        found = standardised_from_uncalibrated(folder, notes)
        source = "AccelerometerUncalibrated.csv units (g when off, m/s^2 when on)"
    if standardised is not None and found is not None and standardised != found:
        raise RecordingError(folder, f"{source} says 'Standardise Units & Frames' was {'on' if found else 'off'}, "
                                     f"but --standardised-frames says {'yes' if standardised else 'no'}")
    if found is None and standardised is None:
        raise RecordingError(folder, "iOS export: cannot tell whether 'Standardise Units & Frames' was on (it flips the "
                                     "sign of acceleration): pass --standardised-frames yes|no")
    value = found if found is not None else bool(standardised)
    told = source if found is not None else "--standardised-frames"
    notes.append(f"platform ios, 'Standardise Units & Frames' {'on' if value else 'off'} (from {told}): "
                 + ("acceleration already in the Android convention" if value
                    else "acceleration and gravity negated (iOS sign) to the Android convention"))
    return platform, value


def specific_force(folder: Path, sign: float, notes: list[str]) -> Stream:
    """Acceleration with gravity in the Android convention, m/s^2."""
    total = folder / "TotalAcceleration.csv"
    if total.is_file():
        stream = read_sensor_csv(total, notes)
        notes.append("specific force from TotalAcceleration.csv (acceleration with gravity)")
        return stream.scaled(sign)
    user, gravity = folder / "Accelerometer.csv", folder / "Gravity.csv"
    if not user.is_file():
        raise RecordingError(folder, "no TotalAcceleration.csv and no Accelerometer.csv: no accelerometer data")
    if not gravity.is_file():
        raise RecordingError(gravity, "missing file: Accelerometer.csv excludes gravity (user acceleration); "
                                      "without TotalAcceleration.csv or Gravity.csv the specific force is unknown")
    acc = read_sensor_csv(user, notes)
    grav = read_sensor_csv(gravity, notes)
    inside = (acc.t_ns >= grav.t_ns[0]) & (acc.t_ns <= grav.t_ns[-1])
    if inside.sum() < 2:
        raise RecordingError(gravity, "Gravity.csv does not overlap Accelerometer.csv in time")
    if not inside.all():
        notes.append(f"dropped {int((~inside).sum())} Accelerometer.csv samples outside Gravity.csv's span")
    same_clock = len(grav) == inside.sum() and np.array_equal(grav.t_ns, acc.t_ns[inside])
    total_xyz = acc.xyz[inside] + interpolate_stream(grav, acc.t_ns[inside])
    check_within(user, total_xyz, acc.lines[inside], MAX_ACCEL_M_S2, "specific force (with Gravity.csv)", "m/s^2")
    notes.append("specific force = Accelerometer.csv (user acceleration) + Gravity.csv"
                 + ("" if same_clock else " (gravity linearly interpolated onto the accelerometer's timestamps)"))
    return Stream(user, acc.t_ns[inside], sign * total_xyz, acc.lines[inside])


def _camera_files(folder: Path) -> tuple[list[Path], list[Path]]:
    cam = folder / "Camera"
    if not cam.is_dir():
        return [], []
    files = sorted(p for p in cam.iterdir() if p.is_file())
    images = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES]
    videos = [p for p in files if p.suffix.lower() in VIDEO_SUFFIXES]
    return images, videos


def _epoch_ms(path: Path) -> int:
    try:
        return int(path.stem)
    except ValueError:
        raise RecordingError(path, "file name is not '<UNIX epoch milliseconds>.<ext>' (Sensor Logger camera file)") from None


def _image_frames(images: list[Path]):
    import cv2

    stamped = sorted((_epoch_ms(p), p) for p in images)
    for (t0, p0), (t1, p1) in zip(stamped, stamped[1:]):
        if t0 == t1:
            raise RecordingError(p1, f"same millisecond timestamp as {p0.name}")
    for ms, path in stamped:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise RecordingError(path, "cannot decode the image")
        yield ms * 1_000_000, to_gray8(image, path)


def import_sensor_logger(
    folder: str | Path,
    out_dir: str | Path,
    *,
    platform: str | None = None,
    standardised: bool | None = None,
    camera_yaml: str | Path | None = None,
    room_yaml: str | Path | None = None,
    frame_times: str | Path | None = None,
    with_frames: bool = True,
    png_compression: int = 0,
    _shown: str | None = None,
) -> ImportReport:
    """Convert one Sensor Logger export (its folder or its .zip); see the module docstring.
    ``png_compression``: the frames' zlib level (``datasets.recording.png_write_params``)."""
    from datasets.recording import png_write_params

    png_write_params(png_compression)  # (checked before anything is read)
    folder = Path(folder)
    if folder.is_file() and folder.suffix.lower() == ".zip":
        with tempfile.TemporaryDirectory(prefix="sensor_logger_") as tmp:
            return import_sensor_logger(
                extract_zip(folder, Path(tmp)), out_dir, platform=platform, standardised=standardised,
                camera_yaml=camera_yaml, room_yaml=room_yaml, frame_times=frame_times, with_frames=with_frames,
                png_compression=png_compression, _shown=folder.name)
    if not folder.is_dir():
        raise RecordingError(folder, "not a Sensor Logger export (neither a folder nor a .zip)")
    notes: list[str] = [f"source: Sensor Logger CSV export {_shown or folder.name}; clock = the 'time' column (ns since the "
                        "UNIX epoch, the phone's system clock)"]
    platform, std = resolve_platform(folder, platform, standardised, notes)
    sign = -1.0 if platform == "ios" and not std else 1.0
    accel = specific_force(folder, sign, notes)
    check_specific_force(accel.path, accel.xyz)
    gyro = read_sensor_csv(folder / "Gyroscope.csv", notes)
    notes.append("gyroscope from Gyroscope.csv (calibrated, rad/s, same axes and sign on both platforms)")
    imu = resample_to_gyro(gyro, accel, notes)

    images, videos = _camera_files(folder)
    frames = cams = frames_path = None
    if images or videos:
        if not with_frames:
            notes.append(f"camera files in {folder.name}/Camera not imported (frames not requested)")
        else:
            cams: CameraInputs | None = load_camera_inputs(camera_yaml, room_yaml, f"{folder}/Camera")
            if images and videos:
                raise RecordingError(folder / "Camera", "both images and videos: import one kind (the video with the "
                                                        "'video' format)")
            if images:
                frames = _image_frames(images)
                frames_path = folder / "Camera"
                notes.append(f"{len(images)} frames from Camera/<epoch ms>.jpg: timestamps = file name (ms resolution, "
                             "taken as the start of exposure)")
            else:
                if len(videos) > 1:
                    raise RecordingError(folder / "Camera", f"{len(videos)} videos: import one with the 'video' format")
                video = videos[0]
                frames_path = video
                start_ns = None
                if frame_times is None:
                    start_ns = _epoch_ms(video) * 1_000_000
                    notes.append("video frame times from the file name (session start, ms) + container times: the video "
                                 "really starts some 100s of ms later (VIDEO_SYNCHRONIZATION.md); for exact times export "
                                 "the MP4 timed metadata to a frame-times CSV")
                frames = timed_video_frames(video, Path(frame_times) if frame_times else None, start_ns, notes)
    elif camera_yaml is not None:
        raise RecordingError(folder / "Camera", "--camera given but the export has no Camera/ frames")
    return write_phone_recording(out_dir, "sensor-logger", imu, notes, frames=frames, cams=cams, frames_path=frames_path,
                                 png_compression=png_compression, imu_path=gyro.path)
