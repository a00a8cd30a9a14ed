"""`refrec info REC`: read a whole recording (every frame decoded) and print its summary."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="recording folder (RECORDING.md layout)")
    parser.add_argument("--no-frames", action="store_true", help="do not decode every frame (faster)")


def run(args: argparse.Namespace) -> int:
    from datasets.recording import read_recording
    from datasets.summary import summarize

    rec = read_recording(args.recording, check_frames=not args.no_frames)
    print(summarize(rec))
    return 0
