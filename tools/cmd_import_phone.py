"""`refrec import sensor-logger|phyphox|video ... --out DIR`: phone recordings in (issue 7).

Wiring (tools/cmd_import.py): call ``add_phone_formats(sub)`` on the ``refrec import``
sub-parsers, and ``run_phone(args)`` when ``args.format in PHONE_FORMATS``.

  sensor-logger FOLDER|ZIP --out DIR [--platform android|ios] [--standardised-frames [yes|no]]
                [--camera CAMERA.yaml --room ROOM.yaml [--frame-times CSV] | --no-frames]
  phyphox INPUT [INPUT ...] --out DIR          (export folder, .zip, or set CSVs)
  video VIDEO --imu IMU.csv --camera CAMERA.yaml --room ROOM.yaml --out DIR
        (--frames FRAMES.csv | --video-start-ns NS)

Each prints what it wrote and every assumption it made (also written as comments at the top
of mav0/imu0/sensor.yaml).  Imports are lazy so `--help` stays instant.
"""
from __future__ import annotations

import argparse

PHONE_FORMATS = ("sensor-logger", "phyphox", "video")


def _yes_no(text: str) -> bool:
    value = text.strip().lower()
    if value in ("yes", "y", "true", "on", "1"):
        return True
    if value in ("no", "n", "false", "off", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected yes or no, got {text!r}")


def add_phone_formats(subparsers) -> None:
    """Add the three phone formats to the `refrec import` sub-parsers."""
    sl = subparsers.add_parser("sensor-logger", help="Sensor Logger CSV export (iOS/Android; folder or .zip)")
    sl.add_argument("folder", help="the export folder or its .zip (Gyroscope.csv, TotalAcceleration.csv or Accelerometer.csv + "
                                   "Gravity.csv, Metadata.csv, Camera/)")
    sl.add_argument("--out", required=True, help="new recording folder")
    sl.add_argument("--platform", "--phone-platform", choices=("android", "ios"),
                    help="phone platform, when Metadata.csv does not say it (must agree when it does)")
    sl.add_argument("--standardised-frames", nargs="?", const=True, type=_yes_no, default=None, metavar="yes|no",
                    help="iOS only: was 'Standardise Units & Frames' on? (needed when the export cannot tell)")
    sl.add_argument("--camera", help="cam0/sensor.yaml-format camera model (required with Camera/ frames)")
    sl.add_argument("--room", help="room.yaml (required with frames)")
    sl.add_argument("--frame-times", help="frame_index,timestamp_ns CSV for a Camera/*.mp4 (from its timed metadata)")
    sl.add_argument("--no-frames", action="store_true", help="ignore Camera/ and write an IMU-only recording")

    ph = subparsers.add_parser("phyphox", help="phyphox CSV export (folder, .zip or set CSVs; accelerometer with g + "
                                               "gyroscope)")
    ph.add_argument("inputs", nargs="+", help="export folder(s), .zip file(s) or CSV files")
    ph.add_argument("--out", required=True, help="new recording folder")

    vi = subparsers.add_parser("video", help="a video + frame-timestamp CSV + IMU CSV (formats in "
                                             "datasets/importers/video.py)")
    vi.add_argument("video", help="video file OpenCV can decode")
    vi.add_argument("--imu", required=True, help="timestamp_ns,gx,gy,gz,ax,ay,az CSV (rad/s, m/s^2, Android axes)")
    times = vi.add_mutually_exclusive_group(required=True)
    times.add_argument("--frames", help="frame_index,timestamp_ns CSV (start of exposure, the IMU clock)")
    times.add_argument("--video-start-ns", type=int, help="clock time of the first frame; container times are added")
    vi.add_argument("--camera", required=True, help="cam0/sensor.yaml-format camera model")
    vi.add_argument("--room", required=True, help="room.yaml")
    vi.add_argument("--out", required=True, help="new recording folder")
    for sub_parser in (sl, vi):
        sub_parser.add_argument("--png-compression", type=int, default=0, metavar="LEVEL",
                                help="zlib level of the frame PNGs, 0 (stored: the default, fastest to replay) to 9 "
                                     "(smaller files); the pixels are the same")


def run_phone(args: argparse.Namespace) -> int:
    """Run one phone import; RefrecErrors propagate to the CLI's one-line handler."""
    if args.format == "sensor-logger":
        from datasets.importers.sensor_logger import import_sensor_logger

        report = import_sensor_logger(
            args.folder, args.out, platform=args.platform, standardised=args.standardised_frames,
            camera_yaml=args.camera, room_yaml=args.room, frame_times=args.frame_times, with_frames=not args.no_frames,
            png_compression=args.png_compression,
        )
    elif args.format == "phyphox":
        from datasets.importers.phyphox import import_phyphox

        report = import_phyphox(list(args.inputs), args.out)
    elif args.format == "video":
        from datasets.importers.video import import_video

        report = import_video(args.video, args.imu, args.out, camera_yaml=args.camera, room_yaml=args.room,
                              frames_csv=args.frames, video_start_ns=args.video_start_ns,
                              png_compression=args.png_compression)
    else:
        raise ValueError(f"not a phone format: {args.format!r}")
    for line in report.summary_lines():
        print(line)
    return 0
