"""CSV tables of the RECORDING.md format: read with per-line checks, write with exact headers."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets.errors import RecordingError


INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1


def read_text(path: Path, encoding: str = "utf-8-sig") -> str:
    """The text of an input file, or one RecordingError: missing file, or not UTF-8 text.

    The default ``utf-8-sig`` reads UTF-8 and drops a leading byte-order mark (spreadsheet
    tools on Windows write one; it is not part of the first line's text)."""
    if not path.is_file():
        raise RecordingError(path, "missing file")
    try:
        return path.read_text(encoding=encoding)
    except UnicodeDecodeError as err:
        raise RecordingError(path, f"not UTF-8 text ({err.reason})") from None


def text_lines(text: str) -> list[str]:
    """The lines of ``read_text``'s text, split at its newlines only.

    ``read_text`` reads with universal newlines (CRLF and CR already are "\\n"); ``str.splitlines``
    would also split at \\x0b, \\x0c, \\x1c-\\x1e, \\x85, \\u2028 and \\u2029, so a cell holding one of
    those became two lines and every later message named a line one too far."""
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def increments_ns(t_ns: np.ndarray) -> np.ndarray:
    """The steps of strictly increasing int64 timestamps, exact, as uint64 (``np.diff`` in int64
    wraps round when a step exceeds 2**63 - 1 ns, e.g. from -2**63 to 0: a 292-year gap that
    came out negative and was not reported)."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64).view(np.uint64)
    return t[1:] - t[:-1]  # (modulo 2**64: the true step, which lies in 1 .. 2**64 - 1)


def check_within(path: Path, values: np.ndarray, lines: np.ndarray, bound: float, what: str, unit: str, *,
                 empty_ok: bool = False, beyond: str | None = None) -> None:
    """One RecordingError naming the line (``lines``: one per row of ``values``) of the first row
    with a value beyond ``bound`` in size on an axis: finite, but no IMU's ("angular rate" /
    "specific force" beyond ``datasets.recording.MAX_GYRO_RAD_S`` / ``MAX_ACCEL_M_S2``) or beyond
    any room (unit "m", ``MAX_POSITION_M``); ``beyond`` names what else it is beyond ("vehicle"
    for a velocity).  The recording reader refuses such rows and the importers never write them.
    ``empty_ok``: NaN cells (empty where the format allows it) pass; otherwise a NaN or an inf (an
    overflowed division) is beyond too.  The per-axis maximum, not a norm, which would overflow
    first."""
    values = np.abs(np.asarray(values, dtype=float))
    if empty_ok:
        values = np.where(np.isnan(values), 0.0, values)
    size = np.max(values, axis=1)
    bad = np.flatnonzero(~(size <= bound))
    if bad.size:
        k = int(bad[0])
        beyond = beyond or ("room" if unit == "m" else "IMU")
        raise RecordingError(path, f"{what} {size[k]:.3g} {unit} is beyond any {beyond} (at most {bound:g} {unit} "
                                   f"per axis)", int(lines[k]))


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

    A plain file (``_plain_table``: header on line 1, then rows of one width, every cell a
    finite number, no blank or comment lines) is read in bulk, about 10x faster; anything else
    goes through the line-by-line reader below, which gives the same table for a plain file and
    names the line of the first problem otherwise.
    """
    raw_lines = text_lines(read_text(path))
    table = _plain_table(path, raw_lines, len(columns), len(columns) + len(extra_columns))
    if table is not None:
        return table
    return _table_by_lines(path, raw_lines, columns, optional_empty, extra_columns)


def _table_by_lines(path: Path, raw_lines: list[str], columns: tuple[str, ...], optional_empty: tuple[int, ...],
                    extra_columns: tuple[str, ...]) -> Table:
    """``read_table`` line by line: every rule checked in file order, the first broken one raised."""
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
        t = parse_timestamp_ns(path, cells[0], index)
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


def parse_timestamp_ns(path: Path, cell: str, line: int) -> int:
    """An integer nanosecond timestamp cell (int64), or one RecordingError naming the line."""
    try:
        t = int(cell)
    except ValueError:
        raise RecordingError(path, f"timestamp {cell!r} is not an integer number of nanoseconds", line) from None
    if not INT64_MIN <= t <= INT64_MAX:
        raise RecordingError(path, f"timestamp {cell!r} does not fit in 64 bits (int64 nanoseconds)", line)
    return t


def _plain_table(path: Path, raw_lines: list[str], n_required: int, n_allowed: int) -> Table | None:
    """``read_table`` of a plain file at once, or None (then the line-by-line reader decides).

    Plain: line 1 is the '#' header naming at least ``n_required`` columns, every later line
    holds the same number k (``n_required`` <= k <= ``n_allowed``, k >= 2) of cells, no '#'
    follows the header, every cell reads as a number (Python's ``int`` / ``float``, the
    reader's own conversions, which ignore the whitespace the reader strips), every number is
    finite and the timestamps increase strictly.  Those rules are exactly the line-by-line
    reader's for such a file (a blank line has one cell, an empty cell fails ``float``), so
    its result is the same table, bit for bit (a test compares both readers)."""
    if len(raw_lines) < 2:
        return None
    header = raw_lines[0].strip()
    if not header.startswith("#") or len(header.lstrip("#").split(",")) < n_required:
        return None
    body = raw_lines[1:]
    n = len(body)
    k = body[0].count(",") + 1
    if not (max(n_required, 2) <= k <= n_allowed):
        return None
    joined = ",".join(body)
    if "#" in joined:
        return None
    cells = joined.split(",")
    if len(cells) != n * k or any(line.count(",") != k - 1 for line in body):
        return None
    try:
        t = np.array(list(map(int, cells[0::k])), dtype=np.int64)
        numbers = np.array(list(map(float, cells)), dtype=float).reshape(n, k)
    except (ValueError, OverflowError):
        return None
    if n > 1 and not bool(np.all(t[1:] > t[:-1])):
        return None
    values = np.full((n, n_allowed - 1), np.nan)
    values[:, :k - 1] = numbers[:, 1:]
    if not bool(np.isfinite(values[:, :k - 1]).all()):
        return None
    return Table(path, t, values, np.arange(2, n + 2, dtype=np.int64))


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
