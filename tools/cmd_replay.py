"""`refrec replay INPUT [--estimators fused,vlp,pdr] [--tum-dir DIR] [--room ROOM.yaml]`."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording folder (RECORDING.md)")
    parser.add_argument("--estimators", default="fused,vlp,pdr", help="comma-separated: fused, vlp, pdr")
    parser.add_argument("--tum-dir", metavar="DIR", help="write DIR/NAME.tum for each estimator")
    parser.add_argument("--room", metavar="ROOM.yaml", help="room file overriding the recording's (e.g. from `refrec calibrate`)")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from datasets.recording import read_recording, read_room_yaml, write_tum
    from tools.pipeline import ReplayConfig, replay

    names = tuple(n.strip() for n in args.estimators.split(",") if n.strip())
    config = ReplayConfig(estimators=names)
    rec = read_recording(args.input)
    warnings: list[str] = []
    room = read_room_yaml(args.room, warnings) if args.room else None
    for warning in (*rec.warnings, *warnings):
        print(f"warning: {warning}")
    result = replay(rec, config, room=room, progress=not args.no_progress)
    for note in result.notes:
        print(note)
    for name, traj in result.trajectories.items():
        line = f"{name}: {len(traj)} estimates"
        if args.tum_dir:
            path = write_tum(Path(args.tum_dir) / f"{name}.tum", traj)
            line += f" -> {path}"
        print(line)
    return 0
