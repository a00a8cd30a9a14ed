"""The `refrec` command line: parser -> run(args) glue -> library call (STYLE.md point 8).

Each sub-command lives in its own ``tools/cmd_*.py`` module with ``add_parser(subparsers)``
and ``run(args) -> int``; modules are imported only for the command being run, so
``refrec --help`` stays instant.  Known errors (``RefrecError``) print one line and exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module, one-line help).  Order is the order of `refrec --help`.
COMMANDS = {
    "scenarios": ("tools.cmd_scenarios", "list the simulator's named scenarios"),
    "simulate": ("tools.cmd_simulate", "simulate a scenario into a recording folder"),
    "info": ("tools.cmd_info", "read a whole recording and print its summary"),
    "import": ("tools.cmd_import", "convert other formats (real data, phone exports) to recordings"),
    "calibrate": ("tools.cmd_calibrate", "fit per-LED parameters from a calibration walk into a copy of room.yaml"),
    "replay": ("tools.cmd_replay", "run estimators over a recording and write trajectories"),
    "experiment": ("tools.cmd_experiment", "reproduce one of the paper's experiments on the simulator (JSON)"),
    "evaluate": ("tools.cmd_evaluate", "score trajectories against the truth; --report writes metrics.json, plots, report.html"),
    "compare": ("tools.cmd_compare", "fused vs VLP-only vs PDR-only table across runs"),
    "sweep": ("tools.cmd_sweep", "tune replay parameters over a grid on some recordings; report held-out ones"),
    "live": ("tools.cmd_live", "track live from camera + IMU streams, or a walk played through 127.0.0.1 (--sim)"),
    "bench": ("tools.cmd_bench", "print speed figures (simulation, VLP latency, ESKF)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="refrec", description="RefRec+ visible-light 6DoF tracking fused with IMU/PDR.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    from tools.blas import limit_blas_threads

    limit_blas_threads()  # before any command imports numpy (tools/blas.py)
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser = build_parser()
        if not argv or argv[0] in ("-h", "--help"):
            parser.print_help()
            return 0
        parser.error(f"unknown command {argv[0]!r} (see refrec --help)")
    name = argv[0]
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"refrec {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    from datasets.errors import run_main

    return run_main(lambda: module.run(args), f"refrec {name}")


if __name__ == "__main__":
    sys.exit(main())
