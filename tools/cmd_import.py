"""`refrec import FORMAT ... --out DIR`: other people's data into RECORDING.md folders.

Formats:
  ob-gins-vlp --vlp F --imu F --gt F --body-angles R P Y --out DIR
      photodiode VLP fixes + 200 Hz IMU + ground truth (../shared/data/ob-gins-vlp)
  indoor-competition FILE --out DIR
      a smartphone trace of the Indoor Location Competition 2020 (IMU + waypoints)
  sensor-logger EXPORT --out DIR [--platform android|ios] [--standardised-frames yes|no]
  phyphox EXPORT... --out DIR
  video VIDEO --imu IMU.csv (--frames FRAMES.csv | --video-start-ns T) --camera sensor.yaml --room room.yaml --out DIR
      phone exports (tools/cmd_import_phone.py; each prints what it assumed)
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    ob = sub.add_parser("ob-gins-vlp", help="photodiode VLP fixes + IMU + ground truth (OB_GINS_VLP dataset)")
    ob.add_argument("--vlp", required=True, help="VLP_*.txt fixes")
    ob.add_argument("--imu", required=True, help="*_imu.txt increments")
    ob.add_argument("--gt", required=True, help="ground_truth_*.txt")
    ob.add_argument("--body-angles", required=True, nargs=3, type=float, metavar=("R", "P", "Y"),
                    help="IMU-to-body angles in degrees (roll pitch yaw), from the dataset's README")
    ob.add_argument("--out", required=True)
    ic = sub.add_parser("indoor-competition", help="Indoor Location Competition 2020 trace (path_data_files/*.txt)")
    ic.add_argument("file")
    ic.add_argument("--out", required=True)
    from tools.cmd_import_phone import add_phone_formats

    add_phone_formats(sub)


def run(args: argparse.Namespace) -> int:
    from tools.cmd_import_phone import PHONE_FORMATS, run_phone

    if args.format in PHONE_FORMATS:
        return run_phone(args)
    if args.format == "ob-gins-vlp":
        from datasets.importers.ob_gins_vlp import import_ob_gins_vlp

        out = import_ob_gins_vlp(args.vlp, args.imu, args.gt, body_angles_deg=tuple(args.body_angles), out_dir=args.out)
    else:
        from datasets.importers.indoor_competition import import_indoor_competition

        out = import_indoor_competition(args.file, args.out)
    print(f"wrote {out}")
    return 0
