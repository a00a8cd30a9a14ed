"""CSV tables of the RECORDING.md format: read with per-line checks, write with exact headers."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets.errors import RecordingError


def read_text(path: Path, encoding: str = "utf-8") -> str:
    """The text of an input file, or one RecordingError: missing file, or not UTF-8 text."""
    if not path.is_file():
        raise RecordingError(path, "missing file")
    try:
        return path.read_text(encoding=encoding)
    except UnicodeDecodeError as err:
        raise RecordingError(path, f"not UTF-8 text ({err.reason})") from None


@dataclass(frozen=True)
class Table:
    """A numeric CSV table: int64 timestamps, float columns (NaN only where empties are allowed)."""

    path: Path
    t_ns: np.ndarray
    values: np.ndarray  # (N, n_columns - 1)
    lines: np.ndarray  # 1-based file line of each row, for later messages


def read_table(
    path: Path,
    columns: tuple[str, ...],
    *,
    optional_empty: tuple[int, ...] = (),
    extra_columns: tuple[str, ...] = (),
) -> Table:
    """Read a EuRoC-style CSV whose first column is an integer nanosecond timestamp.

    ``columns`` names the required columns (timestamp first) for messages; the header line
    (starting with '#') must name at least that many.  Cells whose index is in
    ``optional_empty`` may be empty (read as NaN).  Timestamps must increase strictly.
    """
    raw_lines = read_text(path).splitlines()
    n_required = len(columns)
    n_allowed = n_required + len(extra_columns)
    header_seen = False
    t_list: list[int] = []
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for index, line in enumerate(raw_lines, start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if not header_seen and not t_list:
                header_seen = True
                names = [c.strip() for c in stripped.lstrip("#").split(",")]
                if len(names) < n_required:
                    missing = columns[len(names)]
                    raise RecordingError(path, f"header lacks column '{missing}' ({len(names)} of {n_required} columns)", index)
            continue
        if not header_seen:
            raise RecordingError(path, "missing '#' header line before the first row", index)
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < n_required:
            raise RecordingError(path, f"missing column '{columns[len(cells)]}' ({len(cells)} of {n_required} values)", index)
        if len(cells) > n_allowed:
            raise RecordingError(path, f"{len(cells)} values, expected {n_required}", index)
        try:
            t = int(cells[0])
        except ValueError:
            raise RecordingError(path, f"timestamp {cells[0]!r} is not an integer number of nanoseconds", index) from None
        if t_list:
            if t < t_list[-1]:
                raise RecordingError(path, f"timestamp goes backwards ({t} after {t_list[-1]})", index)
            if t == t_list[-1]:
                raise RecordingError(path, f"timestamp {t} repeats the previous row's", index)
        row = []
        for col, cell in enumerate(cells[1:], start=1):
            if cell == "":
                if col in optional_empty:
                    row.append(np.nan)
                    continue
                name = columns[col] if col < n_required else extra_columns[col - n_required]
                raise RecordingError(path, f"empty value in column '{name}'", index)
            try:
                value = float(cell)
            except ValueError:
                name = columns[col] if col < n_required else extra_columns[col - n_required]
                raise RecordingError(path, f"{cell!r} in column '{name}' is not a number", index) from None
            if not np.isfinite(value):
                name = columns[col] if col < n_required else extra_columns[col - n_required]
                raise RecordingError(path, f"non-finite number {cell!r} in column '{name}'", index)
            row.append(value)
        row.extend([np.nan] * (n_allowed - 1 - len(row)))
        t_list.append(t)
        rows.append(row)
        line_numbers.append(index)
    if not header_seen:
        raise RecordingError(path, "missing '#' header line", 1)
    values = np.array(rows, dtype=float).reshape(len(rows), n_allowed - 1)
    return Table(path, np.array(t_list, dtype=np.int64), values, np.array(line_numbers, dtype=np.int64))


def format_float(value: float) -> str:
    """Shortest text that reads back to the same double; empty for NaN (unknown)."""
    if np.isnan(value):
        return ""
    return repr(float(value))


def write_table(path: Path, header: str, t_ns: np.ndarray, values: np.ndarray) -> None:
    """Write rows ``t_ns, values...`` under ``header`` (given without the leading '#')."""
    path.parent.mkdir(parents=True, exist_ok=True)
    values = np.asarray(values, dtype=float).reshape(len(t_ns), -1)
    lines = ["#" + header]
    for t, row in zip(np.asarray(t_ns, dtype=np.int64), values):
        lines.append(",".join([str(int(t))] + [format_float(v) for v in row]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
