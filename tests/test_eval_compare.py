"""`refrec compare`: the fused vs VLP-only vs PDR-only table across runs."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from datasets.records import Trajectory
from datasets.recording import write_tum
from datasets.errors import RefrecError
from tools import cmd_compare
from tools.evaluation.compare import compare_runs, format_table
from tools.evaluation.metrics import Truth, evaluate_run
from tools.evaluation.report import write_truth_tum


def _stats(p50, p90):
    return {"p50": p50, "p90": p90, "rmse": p90, "max": 2 * p90}


def _entry(h50, h90, coverage, count, yaw90=None):
    pos = {k: _stats(h50, h90) for k in ("x", "y", "z", "horizontal", "3d")}
    e = {"count": count, "coverage": coverage, "position_m": pos, "ape_rmse_m": h90, "rpe_m_per_m": 0.01}
    if yaw90 is not None:
        e["attitude_deg"] = {k: _stats(yaw90 / 2, yaw90) for k in ("yaw", "pitch", "roll", "total")}
    return e


RUN_A = {"recording": "paper-walk", "estimators": {
    "pdr": _entry(0.8123, 1.9456, 1.0, 1200),
    "vlp": _entry(0.1234, 0.3456, 0.8, 150, yaw90=4.321),
    "fused": _entry(0.0812, 0.2049, 0.99999, 1500, yaw90=2.0),
    "alt": _entry(0.5, 0.6, 0.5, 10),
}}
RUN_B = {"recording": "other", "estimators": {"fused": _entry(0.1, 0.25, 1.0, 30, yaw90=12.345)}}


def test_compare_rows_order_and_values():
    table = compare_runs({"A": RUN_A, "B": RUN_B})
    assert table["columns"] == ["run", "estimator", "horizontal_p50_m", "horizontal_p90_m", "yaw_p90_deg", "coverage", "count"]
    rows = table["rows"]
    assert [(r["run"], r["estimator"]) for r in rows] == [("A", "fused"), ("A", "vlp"), ("A", "pdr"), ("A", "alt"), ("B", "fused")]
    assert rows[0] == {"run": "A", "estimator": "fused", "horizontal_p50_m": 0.0812, "horizontal_p90_m": 0.2049,
                       "yaw_p90_deg": 2.0, "coverage": 0.99999, "count": 1500}
    assert rows[1]["yaw_p90_deg"] == 4.321 and rows[2]["yaw_p90_deg"] is None  # PDR: position only
    assert rows[4]["horizontal_p90_m"] == 0.25


def test_format_table_is_aligned_text():
    text = format_table(compare_runs({"A": RUN_A, "B": RUN_B}))
    lines = text.splitlines()
    assert lines[0].split() == ["run", "estimator", "horiz", "p50", "[m]", "horiz", "p90", "[m]", "yaw", "p90", "[deg]", "coverage", "count"]
    assert set(lines[1].replace(" ", "")) == {"-"}
    assert lines[2].split() == ["A", "fused", "0.081", "0.205", "2.00", "1.000", "1500"]
    assert lines[3].split() == ["A", "vlp", "0.123", "0.346", "4.32", "0.800", "150"]
    assert lines[4].split() == ["A", "pdr", "0.812", "1.946", "-", "1.000", "1200"]
    assert lines[6].split() == ["B", "fused", "0.100", "0.250", "12.35", "1.000", "30"]
    # Right-aligned numbers: every data row ends at the same column as the header.
    assert len({len(line) for line in lines[:2]}) == 1
    assert all(len(line) == len(lines[0]) for line in lines[2:])


def _args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cmd_compare.add_arguments(parser)
    return parser.parse_args([str(a) for a in argv])


def test_compare_command_over_report_dirs_and_a_tum_run(tmp_path: Path, capsys):
    (tmp_path / "walk1").mkdir()
    (tmp_path / "walk1" / "metrics.json").write_text(json.dumps(RUN_A))
    (tmp_path / "b.json").write_text(json.dumps(RUN_B))
    # A TUM run folder carrying its own truth, scored on the fly.
    t = 10**9 + np.arange(0, 201, dtype=np.int64) * 50_000_000
    p = np.column_stack([np.linspace(0, 4, 201), np.linspace(1, 2, 201), np.full(201, 1.0)])
    run = tmp_path / "run3"
    write_truth_tum(run / "groundtruth.tum", Truth("groundtruth", t, p, None))
    write_tum(run / "vlp.tum", Trajectory("vlp", t[::2], p[::2] + [0.3, 0.4, 0.0]))
    assert cmd_compare.run(_args([tmp_path / "walk1", tmp_path / "b.json", run])) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].split() == ["walk1", "fused", "0.081", "0.205", "2.00", "1.000", "1500"]
    assert lines[6].split() == ["b", "fused", "0.100", "0.250", "12.35", "1.000", "30"]
    # Constant 0.5 m horizontal offset; 101 estimates cover the whole span.
    assert lines[7].split() == ["run3", "vlp", "0.500", "0.500", "-", "1.000", "101"]
    assert cmd_compare.run(_args([run, "--json"])) == 0
    doc = json.loads(capsys.readouterr().out)
    expected = evaluate_run(Truth("groundtruth", t, p, None), {"vlp": Trajectory("vlp", t[::2], p[::2] + [0.3, 0.4, 0.0])})
    assert doc["rows"][0]["horizontal_p90_m"] == pytest.approx(expected["estimators"]["vlp"]["position_m"]["horizontal"]["p90"], abs=1e-12)


def test_compare_rejects_a_file_that_is_not_metrics(tmp_path: Path):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"hello": 1}))
    with pytest.raises(RefrecError, match="not a metrics.json"):
        cmd_compare.run(_args([bad]))
    with pytest.raises(RefrecError, match="no NAME.tum"):
        cmd_compare.run(_args([tmp_path]))
