"""``report.html``: one self-contained page with the metrics table and the plots (issue 6).

The page has inline CSS and no scripts; images are the PNG files next to it, linked by
relative paths, so the report folder can be moved or zipped as a whole.
"""
from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any, Mapping

_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th { background: #eee; } td.name, th.name { text-align: left; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; } p.note { font-size: 0.85em; color: #555; }
"""

_CAPTIONS = {
    "trajectories": "Truth and estimates over the room plan (stars: LEDs).",
    "error_cdf": "CDFs of absolute position errors per axis (as RefRec+ Figure 17).",
    "attitude_time": "Attitude errors (yaw, pitch, roll; intrinsic Z-X-Y) against time.",
}


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, int):
        return str(value)
    return f"{float(value):.{digits}f}"


def _get(entry: Mapping[str, Any], *keys: str) -> Any:
    for key in keys:
        if not isinstance(entry, Mapping) or key not in entry:
            return None
        entry = entry[key]
    return entry


def summary_rows(metrics: Mapping[str, Any]) -> list[list[str]]:
    """Header and one row per estimator of the summary table (HTML-escaped cells)."""
    header = ["estimator", "count", "coverage", "horiz p50 [m]", "horiz p90 [m]", "3-D p90 [m]",
              "APE rmse [m]", "RPE [m/m]", "yaw p90 [deg]", "total rot p90 [deg]"]
    rows = [header]
    for name, e in metrics["estimators"].items():
        rows.append([
            html.escape(name), _fmt(e["count"]), _fmt(e["coverage"]),
            _fmt(_get(e, "position_m", "horizontal", "p50")), _fmt(_get(e, "position_m", "horizontal", "p90")),
            _fmt(_get(e, "position_m", "3d", "p90")), _fmt(e["ape_rmse_m"]), _fmt(e.get("rpe_m_per_m")),
            _fmt(_get(e, "attitude_deg", "yaw", "p90"), 2), _fmt(_get(e, "attitude_deg", "total", "p90"), 2),
        ])
    return rows


def _table(rows: list[list[str]]) -> str:
    out = ["<table>", "<tr>" + "".join(f'<th class="name">{rows[0][0]}</th>' if i == 0 else f"<th>{c}</th>"
                                      for i, c in enumerate(rows[0])) + "</tr>"]
    for row in rows[1:]:
        out.append("<tr>" + "".join(f'<td class="name">{c}</td>' if i == 0 else f"<td>{c}</td>"
                                    for i, c in enumerate(row)) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _detail_table(entry: Mapping[str, Any], block: str, unit: str) -> str:
    rows = [[f"{block} [{unit}]", "p50", "p90", "rmse", "max"]]
    for key, stats in entry[block].items():
        rows.append([html.escape(key)] + [_fmt(stats[s], 3 if unit == "m" else 2) for s in ("p50", "p90", "rmse", "max")])
    return _table(rows)


def report_html(metrics: Mapping[str, Any], plots: Mapping[str, str], title: str | None = None,
                skipped: Mapping[str, str] | None = None) -> str:
    """The page as text; ``plots`` maps plot key -> path relative to the page; ``skipped`` names
    the estimators left out of the metrics, with the reason."""
    name = html.escape(str(metrics["recording"]))
    title = html.escape(title) if title else f"Evaluation of {name}"
    parts = [
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{title}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
        f"<h1>{title}</h1>",
        f"<p>Recording: <b>{name}</b>. Errors are estimate minus truth in the room frame, no alignment; "
        "percentiles of absolute errors (numpy linear); attitude angles yaw, pitch, roll with "
        "R_world_from_body = Rz(yaw) Rx(pitch) Ry(roll), wrapped to (-180, 180] deg.</p>",
        "<h2>Summary</h2>", _table(summary_rows(metrics)),
    ]
    notes = []
    for est, e in metrics["estimators"].items():
        if "3d" not in e["position_m"]:
            notes.append(f"{html.escape(est)}: the truth has no z, so z and 3-D are omitted and APE is horizontal.")
        if "rpe_m_per_m" not in e:
            notes.append(f"{html.escape(est)}: the truth travels less than the RPE segment, so RPE is omitted.")
    for est, reason in (skipped or {}).items():
        notes.append(f"{html.escape(est)}: not scored ({html.escape(reason)}).")
    clock = metrics.get("truth_clock")
    if clock is not None:
        from tools.evaluation.clock import clock_warning

        warning = clock_warning(clock)
        notes.append(html.escape(
            f"Truth clock ({clock['method']}, tools/evaluation/clock.py): the truth's rows describe "
            f"their stamps {clock['offset_s']:+.2f} s on the IMU's clock ({clock['cost']:.2f} "
            f"{clock['unit']} over {clock['n_intervals']} intervals, {clock['cost_at_zero']:.2f} at 0 s)."
            + (f" Warning: {warning}." if warning else "")))
    if notes:
        parts.append("".join(f'<p class="note">{n}</p>' for n in notes))
    for key in ("trajectories", "error_cdf", "attitude_time"):
        if key in plots:
            parts.append(_figure(plots[key], _CAPTIONS[key]))
    for est, e in metrics["estimators"].items():
        parts.append(f"<h2>{html.escape(est)}</h2>")
        parts.append(_detail_table(e, "position_m", "m"))
        if "attitude_deg" in e:
            parts.append(_detail_table(e, "attitude_deg", "deg"))
        if "nees_horizontal" in e:
            n = e["nees_horizontal"]
            parts.append(f'<p class="note">Consistency: horizontal NEES mean {_fmt(n["mean"], 2)}, median '
                         f'{_fmt(n["median"], 2)} (2 dof: mean 2 when the claimed covariance is right, '
                         f'below when it is conservative); {_fmt(100 * n["inside_95"], 1)} % of the pairs inside '
                         "the 95 % chi-square interval.</p>")
        if f"error_time_{est}" in plots:
            caption = f"{est}: position error against time (band: +-3 sigma where the estimator gives a covariance)."
            parts.append(_figure(plots[f"error_time_{est}"], caption))
        if f"heatmap_{est}" in plots:
            caption = (f"{est}: mean absolute horizontal error and its standard deviation per floor cell "
                       "(as RefRec+ Figure 19B/C).")
            parts.append(_figure(plots[f"heatmap_{est}"], caption))
    parts.append("<h2>metrics.json</h2>")
    parts.append("<pre>" + html.escape(json.dumps(metrics, indent=1)) + "</pre>")
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"


def _figure(src: str, caption: str) -> str:
    src_attr = html.escape(Path(src).as_posix(), quote=True)
    alt = html.escape(caption, quote=True)
    return f'<figure><img src="{src_attr}" alt="{alt}"><figcaption>{html.escape(caption)}</figcaption></figure>'


def write_report(metrics: Mapping[str, Any], plots: Mapping[str, str | Path], out_dir: str | Path,
                 title: str | None = None, skipped: Mapping[str, str] | None = None) -> Path:
    """Write ``out_dir/report.html``; plot paths become links relative to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    relative = {}
    for key, path in plots.items():
        p = Path(path)
        if not p.is_absolute():
            p = (out / p) if not p.exists() else p.resolve()
        relative[key] = os.path.relpath(p.resolve(), out.resolve())
    target = out / "report.html"
    target.write_text(report_html(metrics, relative, title, skipped), encoding="utf-8")
    return target


# --------------------------------------------------------------------------------------------
# the whole report folder

TRUTH_TUM = "groundtruth.tum"
SPARSE_TRUTH_MARK = "# refrec: sparse waypoint truth"
UNKNOWN_Z_MARK = "# refrec: truth z unknown, written as 0 (compare in the xy plane: evo --project_to_plane xy)"


def write_truth_tum(path: str | Path, truth) -> Path:
    """The truth as a TUM file for evo; waypoints are marked sparse, unknown z written as 0."""
    import numpy as np

    from datasets.records import Trajectory
    from datasets.recording import write_tum

    p = np.array(truth.p_m, dtype=float)
    unknown_z = not np.all(np.isfinite(p[:, 2]))
    p[~np.isfinite(p[:, 2]), 2] = 0.0
    path = write_tum(path, Trajectory(truth.name, truth.t_ns, p, truth.q_wxyz))
    marks = ([SPARSE_TRUTH_MARK] if truth.sparse else []) + ([UNKNOWN_Z_MARK] if unknown_z else [])
    if marks:
        path.write_text("\n".join(marks) + "\n" + path.read_text(encoding="utf-8"), encoding="utf-8")
    return path


def read_truth_tum(path: str | Path):
    """Inverse of ``write_truth_tum``: a ``metrics.Truth`` (sparse and NaN z restored)."""
    import numpy as np

    from datasets.recording import read_tum
    from tools.evaluation.metrics import Truth

    text = Path(path).read_text(encoding="utf-8")
    traj = read_tum(path, name="groundtruth")
    p = np.array(traj.p_m, dtype=float)
    if UNKNOWN_Z_MARK in text:
        p[:, 2] = np.nan
    lines = text.splitlines()
    name = "groundtruth"
    for line in lines:
        if line.startswith("# ") and not line.startswith("# refrec:") and not line.startswith("# t_s"):
            name = line[2:].split(":")[0].strip() or name
            break
    return Truth(name, traj.t_ns, p, traj.q_wxyz, sparse=SPARSE_TRUTH_MARK in text)


def write_evaluation(out_dir: str | Path, evaluation, trajectories: Mapping[str, Any], room: Any = None,
                     cell_m: float = 0.25) -> dict[str, Path]:
    """Write the report folder: metrics.json, the PNGs, report.html and tum/ (NAME.tum, groundtruth.tum).

    ``evaluation`` is a ``metrics.RunEvaluation``.  Returns {what: path}.
    """
    from datasets.errors import ConfigError
    from datasets.recording import write_tum
    from tools.evaluation.metrics import EvaluationError
    from tools.evaluation.plots import safe_stem, write_plots

    stems = [safe_stem(name) for name in trajectories]
    if Path(TRUTH_TUM).stem in stems or len(set(stems)) != len(stems):
        raise EvaluationError(f"estimator names {sorted(trajectories)} clash with each other or with "
                              f"tum/{TRUTH_TUM} once made file-name safe")
    if not 0.0 < cell_m < float("inf"):
        raise ConfigError(f"heat-map cell size must be > 0 m, got {cell_m}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    metrics_path = out / "metrics.json"
    metrics_path.write_text(json.dumps(evaluation.metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written["metrics"] = metrics_path
    tum_dir = out / "tum"
    written["tum/groundtruth"] = write_truth_tum(tum_dir / TRUTH_TUM, evaluation.truth)
    for name in sorted(trajectories):
        written[f"tum/{name}"] = write_tum(tum_dir / f"{safe_stem(name)}.tum", trajectories[name])
    # the plots draw what was scored: an aligned estimator where it was moved (tum/ keeps the run's own)
    drawn = {name: evaluation.aligned.get(name, traj) for name, traj in trajectories.items()}
    plots = write_plots(out, evaluation.truth, drawn, evaluation.errors, room, cell_m)
    written.update({f"plot/{k}": v for k, v in plots.items()})
    written["report"] = write_report(evaluation.metrics, plots, out, skipped=evaluation.skipped)
    return written
