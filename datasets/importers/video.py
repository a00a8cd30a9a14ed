"""Importer: a video file + a frame-timestamp CSV + an IMU CSV to RECORDING.md.

For phones or rigs whose app writes neither Sensor Logger nor phyphox exports.  Accepted
inputs (this project's own definition, not another app's):

``VIDEO`` - any file OpenCV's ``VideoCapture`` decodes (MP4/H.264, AVI/MJPG, ...).  Frames
are converted to single-channel 8-bit gray and must have the resolution of ``--camera``
(never resized: a portrait/landscape mismatch is an error, not a guess).

``--frames FRAMES.csv`` - one header line, then one row per frame to import::

    frame_index,timestamp_ns
    0,1700000000000000000
    1,1700000000033333333

``frame_index`` is the 0-based decode order (increasing; frames not listed are skipped);
``timestamp_ns`` the start of that frame's exposure on the IMU's clock (increasing).  A
leading ``#`` on the header is allowed.  Without the CSV, ``--video-start-ns`` gives the
clock time of the first frame and the container's presentation times are added (stated as
an assumption in the report).

``--imu IMU.csv`` - one header line, then one row per sample::

    timestamp_ns,gx,gy,gz,ax,ay,az
    1700000000000000000,0.001,-0.002,0.0005,0.02,0.01,9.81

``timestamp_ns`` integer ns on the same clock (increasing); ``gx..gz`` angular rate in rad/s
and ``ax..az`` specific force in m/s^2 (gravity included: +9.81 on z flat, screen up), both in
Android device axes (x right, y up the screen, z out of the screen) = our body frame.  Columns
are found by name; extra columns are ignored.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from datasets.errors import RecordingError
from datasets.importers.phone_common import (
    ImportReport,
    check_specific_force,
    check_within,
    load_camera_inputs,
    make_stream,
    parse_floats,
    parse_int_ns,
    read_header_csv,
    timed_video_frames,
    write_phone_recording,
)
from datasets.records import ImuData
from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S

IMU_COLUMNS = ("timestamp_ns", "gx", "gy", "gz", "ax", "ay", "az")


def read_imu_csv(path: str | Path, notes: list[str]) -> ImuData:
    """The IMU CSV of the module docstring, checked row by row."""
    path = Path(path)
    table = read_header_csv(path, comment_prefix="#")
    t_ns = parse_int_ns(table, table.index("timestamp_ns", "timestamp [ns]"))
    values = np.column_stack([parse_floats(table, table.index(c)) for c in IMU_COLUMNS[1:]])
    check_within(path, values[:, 0:3], table.lines, MAX_GYRO_RAD_S, "angular rate", "rad/s")
    check_within(path, values[:, 3:6], table.lines, MAX_ACCEL_M_S2, "specific force", "m/s^2")
    stream = make_stream(path, t_ns, values, table.lines, notes, "IMU")
    if len(stream) < 2:
        raise RecordingError(path, "fewer than two IMU samples")
    return ImuData(t_ns=stream.t_ns, gyro_rad_s=stream.xyz[:, 0:3], accel_m_s2=stream.xyz[:, 3:6])


def import_video(
    video: str | Path,
    imu_csv: str | Path,
    out_dir: str | Path,
    *,
    camera_yaml: str | Path | None,
    room_yaml: str | Path | None,
    frames_csv: str | Path | None = None,
    video_start_ns: int | None = None,
    png_compression: int = 0,
) -> ImportReport:
    """Convert a video + frame times + IMU CSV; see the module docstring.  ``png_compression``:
    the frames' zlib level (``datasets.recording.png_write_params``)."""
    from datasets.recording import png_write_params

    png_write_params(png_compression)  # (checked before anything is read)
    video = Path(video)
    if frames_csv is None and video_start_ns is None:
        raise RecordingError(video, "no frame timestamps: pass --frames FRAMES.csv or --video-start-ns NS")
    if frames_csv is not None and video_start_ns is not None:
        raise RecordingError(video, "--frames and --video-start-ns both given: choose one source of frame times")
    notes: list[str] = [f"source: video {video.name} + IMU {Path(imu_csv).name}",
                        "IMU CSV taken as rad/s and m/s^2 specific force in Android device axes (the format's definition)"]
    cams = load_camera_inputs(camera_yaml, room_yaml, str(video))
    imu = read_imu_csv(imu_csv, notes)
    check_specific_force(Path(imu_csv), imu.accel_m_s2)
    frames = timed_video_frames(video, Path(frames_csv) if frames_csv else None, video_start_ns, notes)
    return write_phone_recording(out_dir, "video", imu, notes, frames=frames, cams=cams, frames_path=video,
                                 png_compression=png_compression, imu_path=Path(imu_csv))
