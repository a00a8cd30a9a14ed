"""`refrec evaluate RUN [--recording REC] [--report DIR] [--align none|se2]`: score estimator trajectories.

RUN is one of
  * a directory of TUM files ``NAME.tum`` (one per estimator; ``groundtruth.tum`` is the truth,
    not an estimator), or a report directory (its ``tum/`` sub-folder is used);
  * ``RUN.mcap`` written by ``refrec replay`` (read with ``tools.logs.mcap_io.read_run``).
The truth is ``--recording REC`` (ground truth, else waypoints; its room for the plots); without
it, the run's own truth (``groundtruth.tum`` or the MCAP's) is used.  With ``--recording`` the
truth's clock is checked against the IMU's (``tools.evaluation.clock``: metrics.json
``truth_clock``, a warning when the truth clearly looks 0.1 s or more off).  Without ``--report`` the
summary table is printed; with it DIR gets metrics.json, the PNGs, report.html and tum/.
An estimator that cannot be scored (no estimate inside the truth's span, ...) is left out with a
warning; the command fails only when none can be scored.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="RUN.mcap, a folder of NAME.tum files, or a report folder")
    parser.add_argument("--recording", help="recording folder with the truth (and the room)")
    parser.add_argument("--report", metavar="DIR", help="write metrics.json, plots, report.html and tum/ here")
    parser.add_argument("--estimators", help="comma-separated subset of estimators to score")
    parser.add_argument("--name", help="recording name in metrics.json (default: the recording folder's name)")
    parser.add_argument("--cell", type=float, default=0.25, help="heat-map cell size in metres (default 0.25)")
    parser.add_argument("--align", choices=("none", "se2"), default="none",
                        help="move each estimator by the 2-D rigid transform (rotation about z + "
                             "horizontal translation) that best fits it to the truth before scoring "
                             "(se2: e.g. PDR-only from an unknown start heading); default none")


@dataclass(frozen=True)
class LoadedRun:
    """What a run provides: truth (or None), trajectories, room (or None), and a name."""

    truth: Any
    trajectories: dict
    room: Any
    name: str | None


def _tum_folder(path: Path) -> Path:
    if not any(path.glob("*.tum")) and (path / "tum").is_dir():
        return path / "tum"
    return path


def load_run(run: str | Path) -> LoadedRun:
    """Trajectories (and the truth where the run carries one) of a TUM folder or RUN.mcap."""
    from datasets.errors import RecordingError
    from datasets.recording import read_tum
    from tools.evaluation.report import TRUTH_TUM, read_truth_tum

    path = Path(run)
    if path.suffix == ".mcap":
        if not path.is_file():
            raise RecordingError(path, "missing file")
        try:
            from tools.logs.mcap_io import read_run
        except ImportError:
            raise RecordingError(path, "reading MCAP runs needs tools.logs.mcap_io, which is not installed") from None
        log = read_run(path)
        if isinstance(log, tuple):  # (Recording-like truth, trajectories, config)
            truth, trajectories = log[0], log[1]
            rec_path = getattr(truth, "path", None)
        else:  # RunLog: truth streams, room and trajectories as attributes
            truth, trajectories = log, log.trajectories
            rec_path = getattr(log, "recording_path", None)
        has_truth = getattr(truth, "groundtruth", None) is not None or getattr(truth, "waypoints", None) is not None
        name = Path(rec_path).name if rec_path else path.stem
        return LoadedRun(truth if has_truth else None, dict(trajectories), getattr(truth, "room", None), name)
    if not path.is_dir():
        raise RecordingError(path, "not a run (expected RUN.mcap or a folder of NAME.tum files)")
    folder = _tum_folder(path)
    files = sorted(p for p in folder.glob("*.tum") if p.name != TRUTH_TUM)
    if not files:
        raise RecordingError(folder, "no NAME.tum trajectory files in this folder")
    trajectories = {}
    for f in files:
        trajectories[f.stem] = read_tum(f, name=f.stem)
    truth_file = folder / TRUTH_TUM
    truth = read_truth_tum(truth_file) if truth_file.is_file() else None
    return LoadedRun(truth, trajectories, None, None)


def evaluate_path(run: str | Path, recording: str | Path | None = None, estimators: list[str] | None = None,
                  name: str | None = None, align: str = "none"):
    """Library entry: (RunEvaluation, trajectories, room) for a run and an optional recording;
    ``align`` as ``tools.evaluation.metrics.EvalConfig.align``."""
    from datasets.errors import RefrecError
    from tools.evaluation.metrics import EvalConfig, evaluate_run_detailed

    loaded = load_run(run)
    room = loaded.room
    truth = loaded.truth
    rec_name = loaded.name
    if recording is not None:
        from datasets.recording import read_recording

        rec = read_recording(recording)
        truth, room, rec_name = rec, rec.room, Path(recording).name
    if truth is None:
        raise RefrecError(f"{run}: the run carries no truth; pass --recording REC")
    trajectories = loaded.trajectories
    if estimators:
        missing = [e for e in estimators if e not in trajectories]
        if missing:
            raise RefrecError(f"{run}: no estimator {', '.join(missing)} (have {', '.join(sorted(trajectories))})")
        trajectories = {e: trajectories[e] for e in estimators}
    evaluation = evaluate_run_detailed(truth, trajectories, room, name or rec_name, EvalConfig(align=align),
                                       skip_unscorable=True)
    if recording is not None:
        from tools.evaluation.clock import truth_clock

        clock = truth_clock(truth)
        if clock is not None:  # optional key: the truth's clock against the IMU's
            evaluation.metrics["truth_clock"] = clock
    for est, reason in evaluation.skipped.items():
        print(f"refrec evaluate: warning: {est} not scored: {reason}", file=sys.stderr)
    scored = {k: v for k, v in trajectories.items() if k in evaluation.metrics["estimators"]}
    return evaluation, scored, room


def run(args: argparse.Namespace) -> int:
    from tools.evaluation.compare import compare_runs, format_table

    estimators = [e.strip() for e in args.estimators.split(",") if e.strip()] if args.estimators else None
    evaluation, trajectories, room = evaluate_path(args.run, args.recording, estimators, args.name, args.align)
    metrics = evaluation.metrics
    print(format_table(compare_runs({metrics["recording"]: metrics})), end="")
    for est, entry in metrics["estimators"].items():
        rpe = entry.get("rpe_m_per_m")
        rpe_text = "-" if rpe is None else f"{rpe:.4f}"
        nees = entry.get("nees_horizontal")
        nees_text = "" if nees is None else (f", horizontal NEES mean {nees['mean']:.2f} (2 if the covariance "
                                             f"is right), {100 * nees['inside_95']:.0f} % inside the 95 % bounds")
        pct = entry.get("horizontal_error_pct_of_distance")
        pct_text = "" if pct is None else f", mean horizontal error {pct:.2f} % of the distance"
        al = entry.get("alignment")
        al_text = "" if al is None else (f" (aligned: rotated {al['yaw_deg']:+.2f} deg, moved "
                                         f"({al['translation_m'][0]:+.3f}, {al['translation_m'][1]:+.3f}) m)")
        print(f"{est}: APE rmse {entry['ape_rmse_m']:.4f} m, RPE {rpe_text} m/m{pct_text}{nees_text}{al_text}")
    clock = metrics.get("truth_clock")
    if clock is not None:
        from tools.evaluation.clock import clock_warning

        print(f"truth clock ({clock['method']}): the truth's rows describe their stamps "
              f"{clock['offset_s']:+.2f} s on the IMU's clock ({clock['cost']:.2f} {clock['unit']} "
              f"over {clock['n_intervals']} intervals; {clock['cost_at_zero']:.2f} at 0 s)")
        warning = clock_warning(clock)
        if warning:
            print(f"refrec evaluate: warning: {warning}", file=sys.stderr)
    if args.report:
        from tools.evaluation.report import write_evaluation

        written = write_evaluation(args.report, evaluation, trajectories, room, cell_m=args.cell)
        print(f"report: {written['report']}")
    return 0
