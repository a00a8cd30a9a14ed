"""Importer: a phyphox CSV export (RWTH Aachen's app, iOS and Android) to RECORDING.md.

Format followed: phyphox-android ``DataExport.java`` and ``ExperimentTimeReference.java``
(commit 07559f6, the CSV exporter with ``meta/time.csv``), the built-in experiment definitions
(``accelerometer.phyphox``, ``gyroscope.phyphox``, ``linear_accelerometer.phyphox``) and
phyphox-ios ``ExperimentSensorInput.swift`` (``kG = -9.81`` applied to CoreMotion values).  The CSV
export is a zip; this importer reads its unzipped folder (or the .zip itself, or single CSVs):

- one file per export set, ``<set name>.csv`` (``Raw Data.csv`` for the single-sensor
  experiments, ``Accelerometer.csv``/``Gyroscope.csv`` in multi-sensor ones); header of
  quoted column names, e.g. ``"Time (s)","Acceleration x (m/s^2)",...`` or
  ``"Time (s)","Gyroscope x (rad/s)",...``; numbers as ``1.234567890E-2``; separator comma
  (default), tab, or semicolon with decimal comma; shorter columns padded with ``NaN``;
- files are recognised by their columns, not their names: ``Acceleration x (m/s^2)``
  ("Acceleration with g": the accelerometer with gravity = specific force, Android's
  TYPE_ACCELEROMETER; phyphox on iOS multiplies CoreMotion's g values by -9.81, giving the same
  Android sign), ``Gyroscope x (rad/s)`` (rad/s, right-handed about the device axes on both
  platforms), ``Linear Acceleration x (m/s^2)`` (gravity removed: NOT usable as specific force,
  rejected with advice).  Device axes = ours (x right, y up the screen, z out of it);
- ``meta/time.csv``: ``"event","experiment time","system time","system time text"`` with
  rows ``"START"``/``"PAUSE"``; system time = UNIX seconds with ms resolution.  A sample at
  experiment time t maps, like phyphox's ExperimentTimeReference, through the last event with
  experiment time <= t: t_ns = system_ns(event) + (t - experiment_time(event)).  Without the
  file the clock is experiment time since START (said so).
"""
from __future__ import annotations

import io
import tempfile
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from datasets.errors import RecordingError
from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S
from datasets.importers.phone_common import (
    HeaderCsv,
    ImportReport,
    check_specific_force,
    check_within,
    extract_zip,
    make_stream,
    parse_floats,
    read_header_csv,
    resample_to_gyro,
    write_phone_recording,
)

TIME_COLUMN = "Time (s)"
KINDS = {
    "accelerometer": ("Acceleration {} (m/s^2)", "m/s^2"),
    "gyroscope": ("Gyroscope {} (rad/s)", "rad/s"),
    "linear": ("Linear Acceleration {} (m/s^2)", "m/s^2"),
}


def _kind(table: HeaderCsv) -> str | None:
    for kind, (pattern, _) in KINDS.items():
        if all(table.has(pattern.format(a)) for a in "xyz"):
            return kind
    return None


def _trim_padding(table: HeaderCsv, time_col: int) -> tuple[HeaderCsv, int]:
    """Drop the trailing rows phyphox pads with NaN time (a longer column elsewhere in the set)."""
    n = len(table.rows)
    while n and table.rows[n - 1][time_col].lower() == "nan":
        n -= 1
    if n == len(table.rows):
        return table, 0
    if n == 0:
        raise RecordingError(table.path, "every time value is NaN", int(table.lines[0]))
    trimmed = HeaderCsv(table.path, table.columns, table.rows[:n], table.lines[:n], table.delimiter, table.header_line)
    return trimmed, len(table.rows) - n


def read_phyphox_set(path: Path, notes: list[str]) -> tuple[str | None, HeaderCsv, np.ndarray, np.ndarray]:
    """(kind, table, experiment time s, xyz) of one export-set CSV; kind None = not an IMU set."""
    table = read_header_csv(path)
    kind = _kind(table)
    if kind is None or kind == "linear":
        return kind, table, np.empty(0), np.empty((0, 3))
    time_col = table.index(TIME_COLUMN)
    table, padded = _trim_padding(table, time_col)
    if padded:
        notes.append(f"{path.name}: dropped {padded} trailing rows padded with NaN time by phyphox")
    comma = table.delimiter != ","
    t_s = parse_floats(table, time_col, decimal_comma=comma)
    pattern = KINDS[kind][0]
    xyz = np.column_stack([parse_floats(table, table.index(pattern.format(a)), decimal_comma=comma) for a in "xyz"])
    if kind == "gyroscope":
        check_within(path, xyz, table.lines, MAX_GYRO_RAD_S, "angular rate", "rad/s")
    else:
        check_within(path, xyz, table.lines, MAX_ACCEL_M_S2, "acceleration", "m/s^2")
    return kind, table, t_s, xyz


def _decimal(path: Path, cell: str, line: int, what: str, comma: bool) -> Decimal:
    try:
        value = Decimal(cell.replace(",", ".") if comma else cell)
    except InvalidOperation:
        raise RecordingError(path, f"{what} {cell!r} is not a number", line) from None
    if not value.is_finite():
        raise RecordingError(path, f"{what} {cell!r} is not finite", line)
    return value


def read_time_reference(path: Path) -> list[tuple[str, float, int, int]]:
    """meta/time.csv as (event, experiment time s, system time ns, line)."""
    table = read_header_csv(path)
    e_col, x_col, s_col = table.index("event"), table.index("experiment time"), table.index("system time")
    comma = table.delimiter != ","
    out = []
    for row, line in zip(table.rows, table.lines):
        event = row[e_col].strip().upper()
        if event not in ("START", "PAUSE"):
            raise RecordingError(path, f"unknown event {row[e_col]!r} (expected START or PAUSE)", int(line))
        exp_s = float(_decimal(path, row[x_col], int(line), "experiment time", comma))
        sys_ns = int(_decimal(path, row[s_col], int(line), "system time", comma) * 1_000_000_000)
        if out and (exp_s < out[-1][1] or sys_ns < out[-1][2]):
            raise RecordingError(path, "time goes backwards", int(line))
        out.append((event, exp_s, sys_ns, int(line)))
    if out[0][0] != "START":
        raise RecordingError(path, "the first event is not START", out[0][3])
    return out


def experiment_to_system_ns(t_s: np.ndarray, events: list[tuple[str, float, int, int]], *,
                            path: Path | None = None, lines: np.ndarray | None = None) -> np.ndarray:
    """phyphox ExperimentTimeReference: the last event with experiment time <= t is the reference.
    A time whose clock time does not fit in int64 nanoseconds is a RecordingError (``path`` and
    ``lines``, the rows' file lines, name it)."""
    exp = np.array([e[1] for e in events])
    sys_ns = np.array([e[2] for e in events], dtype=np.int64)
    # searchsorted(side="right") - 1 = the last event whose experiment time is <= t (a START that
    # follows a PAUSE at the same experiment time wins, as in getReferenceIndexFromExperimentTime).
    i = np.clip(np.searchsorted(exp, t_s, side="right") - 1, 0, len(events) - 1)
    with np.errstate(over="ignore", invalid="ignore"):
        offset_ns = (np.asarray(t_s, dtype=float) - exp[i]) * 1e9
        _check_ns_range(offset_ns + sys_ns[i].astype(float), t_s, path, lines)
    return sys_ns[i] + np.round(offset_ns).astype(np.int64)


def _check_ns_range(approx_ns: np.ndarray, t_s: np.ndarray, path: Path | None, lines: np.ndarray | None) -> None:
    with np.errstate(over="ignore", invalid="ignore"):
        bad = np.flatnonzero(~(np.abs(approx_ns) < 9.2e18))  # (int64 ends at 9.22e18 ns)
    if len(bad):
        k = int(bad[0])
        raise RecordingError(path, f"time {float(t_s[k])!r} s does not fit in 64-bit nanoseconds on the clock",
                             None if lines is None else int(lines[k]))


def _csv_files(inputs: list[Path], workdir: Path) -> tuple[list[Path], Path | None]:
    files: list[Path] = []
    time_csv: Path | None = None
    for item in inputs:
        if item.is_file() and item.suffix.lower() == ".zip":
            item = extract_zip(item, workdir / f"{len(files)}_{item.stem}")
        if item.is_dir():
            files += sorted(p for p in item.glob("*.csv") if p.is_file())
            if (item / "meta" / "time.csv").is_file():
                time_csv = item / "meta" / "time.csv"
        elif item.is_file():
            files.append(item)
            if (item.parent / "meta" / "time.csv").is_file():
                time_csv = item.parent / "meta" / "time.csv"
        else:
            raise RecordingError(item, "no such file or folder")
    return files, time_csv


def import_phyphox(inputs: str | Path | list[str | Path], out_dir: str | Path) -> ImportReport:
    """Convert a phyphox CSV export (folder, .zip or CSV files); see the module docstring."""
    paths = [Path(p) for p in (inputs if isinstance(inputs, (list, tuple)) else [inputs])]
    notes: list[str] = ["source: phyphox CSV export " + ", ".join(p.name for p in paths)]
    with tempfile.TemporaryDirectory(prefix="phyphox_") as tmp:
        files, time_csv = _csv_files(paths, Path(tmp))
        found: dict[str, tuple[Path, np.ndarray, np.ndarray, np.ndarray]] = {}
        linear = None
        for path in files:
            kind, table, t_s, xyz = read_phyphox_set(path, notes)
            shown = path.name
            if kind is None:
                notes.append(f"{shown}: not an accelerometer or gyroscope set (columns {', '.join(table.columns)}); ignored")
                continue
            if kind == "linear":
                linear = path
                continue
            if kind in found:
                raise RecordingError(path, f"a second {kind} set (the first is {found[kind][0].name})")
            found[kind] = (path, t_s, xyz, table.lines)
        if "accelerometer" not in found:
            if linear is not None:
                raise RecordingError(linear, "'Linear Acceleration' excludes gravity, so it is not the specific force "
                                             "an IMU measures: record with 'Acceleration (with g)' instead")
            raise RecordingError(paths[0], "no accelerometer set (columns 'Acceleration x (m/s^2)', ...) found")
        if "gyroscope" not in found:
            raise RecordingError(paths[0], "no gyroscope set (columns 'Gyroscope x (rad/s)', ...) found")
        if linear is not None:
            notes.append(f"{linear.name}: 'Linear Acceleration' (gravity removed) ignored; the accelerometer with g is used")
        events = read_time_reference(time_csv) if time_csv is not None else None
        streams = {}
        for kind, (path, t_s, xyz, lines) in found.items():
            if events is not None:
                t_ns = experiment_to_system_ns(t_s, events, path=path, lines=lines)
            else:
                with np.errstate(over="ignore"):
                    _check_ns_range(t_s * 1e9, t_s, path, lines)
                t_ns = np.round(t_s * 1e9).astype(np.int64)
            streams[kind] = make_stream(path, t_ns, xyz, lines, notes, kind)
    if events is not None:
        starts = sum(1 for e in events if e[0] == "START")
        notes.append(f"clock: UNIX time from meta/time.csv (ms resolution), {starts} START and "
                     f"{len(events) - starts} PAUSE events; t_ns = START system time + (Time (s) - its experiment time)")
    else:
        notes.append("clock: experiment time since START (no meta/time.csv), not wall-clock time")
    notes.append("accelerometer 'Acceleration x/y/z (m/s^2)' taken as specific force in the Android convention "
                 "(phyphox writes it so on iOS too: CoreMotion g x -9.81, i.e. g taken as 9.81 there)")
    notes.append("gyroscope 'Gyroscope x/y/z (rad/s)' used as is (device axes = body axes)")
    accel = streams["accelerometer"]
    check_specific_force(accel.path, accel.xyz)
    imu = resample_to_gyro(streams["gyroscope"], accel, notes)
    return write_phone_recording(out_dir, "phyphox", imu, notes, imu_path=streams["gyroscope"].path)


def phyphox_csv_text(columns: list[str], rows: np.ndarray, separator: str = ",", decimal_comma: bool = False) -> str:
    """Text in phyphox's CSV export format (quoted header, ``0.000000000E0`` numbers, NaN padding).

    A writer for tests and for users who want to hand-make a file the importer accepts.
    """
    out = io.StringIO()
    out.write(separator.join(f'"{c}"' for c in columns) + "\n")
    for row in np.atleast_2d(rows):
        cells = []
        for v in row:
            if not np.isfinite(v):
                cells.append("NaN")
                continue
            mantissa, exponent = f"{v:.9E}".split("E")
            text = f"{mantissa}E{int(exponent)}"
            cells.append(text.replace(".", ",") if decimal_comma else text)
        out.write(separator.join(cells) + "\n")
    return out.getvalue()

