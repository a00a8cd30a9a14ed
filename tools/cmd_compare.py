"""`refrec compare RUN...`: the fused vs VLP-only vs PDR-only table across runs.

Each RUN is a report folder (with metrics.json, from ``refrec evaluate --report``), a
metrics.json file, or a run that ``refrec evaluate`` accepts (RUN.mcap or a folder of TUM
files, scored on the fly against ``--recording REC`` or the run's own truth).  Rows are
labelled by the RUN's folder (or file stem) name.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", metavar="RUN", help="report folder, metrics.json, RUN.mcap or TUM folder")
    parser.add_argument("--recording", help="truth for runs that are not report folders")
    parser.add_argument("--json", action="store_true", help="print the table as JSON instead of text")


def read_metrics(path: str | Path) -> dict[str, Any]:
    """A metrics.json document, checked for the top-level shape."""
    from datasets.errors import RecordingError

    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise RecordingError(path, f"cannot read metrics ({err})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("estimators"), dict) or "recording" not in doc:
        raise RecordingError(path, "not a metrics.json (needs 'recording' and 'estimators')")
    return doc


def metrics_of(run: str | Path, recording: str | Path | None = None) -> dict[str, Any]:
    path = Path(run)
    if path.is_file() and path.suffix == ".json":
        return read_metrics(path)
    if path.is_dir() and (path / "metrics.json").is_file():
        return read_metrics(path / "metrics.json")
    from tools.cmd_evaluate import evaluate_path

    evaluation, _, _ = evaluate_path(path, recording)
    return evaluation.metrics


def _label(path: Path) -> str:
    return path.parent.name if path.name == "metrics.json" else (path.stem if path.suffix else path.name)


def compare_paths(runs: list[str | Path], recording: str | Path | None = None) -> dict[str, Any]:
    """Library entry: the comparison table (``compare.compare_runs``) of several runs."""
    from tools.evaluation.compare import compare_runs

    documents: dict[str, dict[str, Any]] = {}
    for run in runs:
        label = _label(Path(run))
        if label in documents:
            label = str(run)
        documents[label] = metrics_of(run, recording)
    return compare_runs(documents)


def run(args: argparse.Namespace) -> int:
    from tools.evaluation.compare import format_table

    table = compare_paths(args.runs, args.recording)
    if args.json:
        print(json.dumps(table, indent=2))
    else:
        print(format_table(table), end="")
    return 0
