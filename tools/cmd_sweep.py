"""`refrec sweep REC [REC ...] --grid GRID.json [--held-out REC ...]`: tune replay parameters.

GRID.json maps dotted configuration paths (the shape of the logged configuration,
``ReplayConfig.to_dict``) to lists of values, e.g.
``{"pdr_filter.fix_sigma_floor_m": [0.2, 0.3, 0.4], "vlp.hop": [5, 10]}``; the sweep replays
every point of their product on every REC (recording folders or refrec MCAPs) and scores the
``--estimator`` against each recording's truth by ``--metric``.  The point with the lowest mean
over the RECs is chosen; the ``--held-out`` recordings are then replayed at the chosen point and
at the baseline (the base configuration: the ``--motion`` preset with ``--config`` merged in, as
`refrec replay`; an MCAP's logged configuration is not used) and reported beside it, without
influencing the choice.  ``--jobs N`` replays in N processes (the same numbers as one);
``--json OUT.json`` writes every score.  The library is ``tools.sweep``.
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tools.pipeline import ESTIMATORS, MOTIONS
    from tools.sweep import METRICS

    parser.add_argument("recordings", nargs="+", metavar="REC",
                        help="tune recordings: folders (RECORDING.md) or RUN.mcap written by refrec")
    parser.add_argument("--grid", required=True, metavar="GRID.json",
                        help='a JSON object of dotted configuration paths to lists of values, in a file or as the '
                             'text itself, e.g. \'{"pdr_filter.fix_sigma_floor_m": [0.2, 0.3]}\'; the sweep '
                             'runs their product')
    parser.add_argument("--config", metavar="BASE.json",
                        help="override parts of the base configuration, as `refrec replay --config`")
    parser.add_argument("--room", metavar="ROOM.yaml", help="room file overriding every recording's")
    parser.add_argument("--motion", default=None, choices=MOTIONS,
                        help="the base configuration's motion preset, as `refrec replay` (default handheld)")
    parser.add_argument("--estimator", default="fused", choices=ESTIMATORS, help="the estimator scored (default fused)")
    parser.add_argument("--metric", default="horizontal_p90_m", choices=tuple(METRICS),
                        help="what the choice minimises, averaged over the tune recordings (default horizontal_p90_m)")
    parser.add_argument("--held-out", nargs="+", default=[], metavar="REC",
                        help="recordings scored at the chosen point and the baseline only, never used to choose")
    parser.add_argument("--jobs", type=int, default=1, metavar="N", help="replays in N processes (default 1)")
    parser.add_argument("--json", metavar="OUT.json", help="write every score here")
    parser.add_argument("--no-progress", action="store_true")


def read_grid(path: str) -> dict:
    """The grid JSON of ``--grid``; a file that cannot be read or is not a JSON object is a
    ConfigError naming the file (and the line)."""
    from tools.cmd_replay import read_json_object

    return read_json_object(path, "grid", "mapping dotted configuration paths to lists of values")


def base_config(motion: str | None, estimator: str, config_path: str | None):
    """The base ReplayConfig: `refrec replay`'s preset and ``--config`` merge, scoring ``estimator`` only."""
    from dataclasses import replace

    from tools.cmd_replay import apply_config_file
    from tools.pipeline import ReplayConfig

    config = ReplayConfig.preset(motion or "handheld", (estimator,))
    if config_path:
        config = apply_config_file(config, config_path)
    return replace(config, estimators=(estimator,))


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from datasets.errors import ConfigError
    from datasets.recording import read_room_yaml
    from tools.sweep import format_table, run_sweep

    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    grid = read_grid(args.grid)
    base = base_config(args.motion, args.estimator, args.config)
    warnings: list[str] = []
    room = read_room_yaml(args.room, warnings) if args.room else None
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    result = run_sweep(args.recordings, grid, base_config=base, room=room, estimator=args.estimator,
                       metric=args.metric, held_out=args.held_out, jobs=args.jobs, progress=not args.no_progress,
                       grid_source=args.grid)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(format_table(result), end="")
    if args.json:
        path = Path(args.json)
        if path.parent != Path(""):
            path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n", encoding="utf-8")
        print(f"json: {path}")
    return 0
