"""`refrec bench [--json OUT]`: speed figures, each a ratio or rate measured in this run.

Each part lives in ``tools/bench_*.py`` with ``bench() -> dict``; a part whose module is not
there is reported as absent rather than guessed.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
from pathlib import Path

PARTS = ("sim", "vlp", "fusion", "replay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    parser.add_argument("--only", choices=PARTS, action="append", help="run only these parts")


def _one_core() -> bool:
    """Pin to one core (the targets are per core) where the OS allows it; True if pinned."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except OSError:
        return False
    return True


def run(args: argparse.Namespace) -> int:
    pinned = _one_core()
    print(f"pinned to one core: {'yes' if pinned else 'no (the OS refused; figures may use more cores)'}")
    results: dict[str, dict] = {}
    for part in args.only or PARTS:
        try:
            module = importlib.import_module(f"tools.bench_{part}")
        except ModuleNotFoundError as err:
            if err.name != f"tools.bench_{part}":
                raise
            results[part] = {"status": "not available in this build"}
            continue
        results[part] = module.bench()
        print(f"[{part}]")
        for key, value in results[part].items():
            shown = f"{value:.4g}" if isinstance(value, float) else value
            print(f"  {key}: {shown}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0
