"""Comparison table across runs: fused vs VLP-only vs PDR-only (issue 6, ``refrec compare``).

Input: {run label: metrics.json document}.  One row per (run, estimator); estimators in the
order fused, vlp, pdr, then the others alphabetically.  Columns: horizontal p50 and p90 [m],
yaw p90 [deg] (None / "-" where the estimator or truth has no attitude), coverage, count.
"""
from __future__ import annotations

from typing import Any, Mapping

from tools.evaluation.metrics import estimator_order

COLUMNS = ("run", "estimator", "horizontal_p50_m", "horizontal_p90_m", "yaw_p90_deg", "coverage", "count")
_HEADERS = ("run", "estimator", "horiz p50 [m]", "horiz p90 [m]", "yaw p90 [deg]", "coverage", "count")


def compare_runs(runs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """{"columns": COLUMNS, "rows": [{column: value}, ...]} in run order, then estimator order."""
    rows = []
    for label, metrics in runs.items():
        estimators = metrics["estimators"]
        for name in estimator_order(estimators):
            e = estimators[name]
            yaw = e.get("attitude_deg", {}).get("yaw", {}).get("p90")
            rows.append({
                "run": str(label),
                "estimator": name,
                "horizontal_p50_m": float(e["position_m"]["horizontal"]["p50"]),
                "horizontal_p90_m": float(e["position_m"]["horizontal"]["p90"]),
                "yaw_p90_deg": None if yaw is None else float(yaw),
                "coverage": float(e["coverage"]),
                "count": int(e["count"]),
            })
    return {"columns": list(COLUMNS), "rows": rows}


def _cell(column: str, value: Any) -> str:
    if value is None:
        return "-"
    if column in ("horizontal_p50_m", "horizontal_p90_m"):
        return f"{value:.3f}"
    if column == "yaw_p90_deg":
        return f"{value:.2f}"
    if column == "coverage":
        return f"{value:.3f}"
    return str(value)


def format_table(table: Mapping[str, Any]) -> str:
    """Plain-text table, text columns left-aligned and numbers right-aligned."""
    cells = [list(_HEADERS)] + [[_cell(c, row[c]) for c in COLUMNS] for row in table["rows"]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(COLUMNS))]
    lines = []
    for k, row in enumerate(cells):
        parts = [row[i].ljust(widths[i]) if i < 2 else row[i].rjust(widths[i]) for i in range(len(COLUMNS))]
        lines.append("  ".join(parts).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"
