"""Property tests of bad input to the importers (`refrec import ...`, in process through
``tools.cli.main``): a small slice of each source -- the real files of ../shared/data
(ob-gins-vlp run A, an Indoor Location Competition trace), the synthetic Sensor Logger, phyphox
and video exports of test_import_phone_*.py -- with one file corrupted at a time, the way
test_bad_input_fuzz.py corrupts the recording readers' files: a line cut, a cell replaced by
garbage / NaN / inf / a huge number, a repeated or out-of-order stamp, a cell too few / too many,
Unicode whitespace round a cell or a line separator inside one, a blank or comment line, under a
BOM, CRLF line ends, no final newline; or the file emptied, or cut to its header.

The outcome must be the one an independent reading of each format's rules gives (the
``*_oracle`` functions, written from the importers' docstrings and the formats' pages, not from
their code): either exit 0 and a recording that ``read_recording`` reads back with exactly the
oracle's timestamps and values, all finite; or exit 2 with ONE stderr line naming the source
file and the oracle's line (where the problem sits on one) -- and no ``--out`` folder left
behind.  Never another exception, never a numpy RuntimeWarning (more lines on stderr).

The examples that failed before session 15's fixes are kept as explicit regression tests at
the end (test_regression_*, on small files written here: they run without ../shared); all 16
fail on the code before them.  The five property tests skip the two real sources when
../shared/data is absent.
"""
from __future__ import annotations

import contextlib
import csv
import io
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from datasets.recording import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S, MAX_IMU_RATE_HZ, MAX_POSITION_M, read_recording
from tools.cli import main

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                           HealthCheck.too_slow])
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
OB_DIR = DATA / "ob-gins-vlp" / "1203"
INDOOR_FILE = DATA / "indoor-location-competition-20" / "site1" / "F1" / "path_data_files" / "5dd9e7abc5b77e0006b1732d.txt"
OB_ANGLES = ("0.1781", "-0.9389", "180")  # run A (../shared/data/README.md)
INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1

GARBAGE_CELLS = ["", " ", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e999", "abc", "0x10", "1e",
                 "--1", "1.2.3", "1e300", "-1e300", "1e200", "1e308", "1e-320", "-0.0", "0", "1e5", "-2e4", "5e3",
                 "9" * 20, "-" + "9" * 20, "9" * 30, str(INT64_MAX), str(INT64_MIN), "#", "# 5", "+7", "\t8\t",
                 "1\x852", "3\u20284", '"1', '"2"', "1;2", "1_0", "\ufeff1", "1e10"]
cells = st.one_of(st.sampled_from(GARBAGE_CELLS),
                  st.text(alphabet="0123456789.eE+-_ naifNIx#", max_size=7),
                  st.floats(allow_nan=False, allow_infinity=False).map(repr))
UNICODE_SPACES = ["\x0b", "\x0c", "\x1c", "\x85", "\u2028", "\u2029", "\u3000", " "]
picks = st.integers(0, 999)  # (a place in a file: pick * n // 1000 of n places)
HUGE_CELLS = ["1e5", "-2e4", "1e10", "1e200", "-1e300", "1e308", "9" * 30]  # (finite, beyond any IMU or room)
KINDS = ["truncate", "garbage", "garbage", "huge", "huge", "repeat timestamp", "swap rows", "cell too few", "cell too many",
         "timestamp", "unicode space", "separator in a cell", "blank or comment line", "none", "empty file",
         "header only"]


# ------------------------------------------------------------------------------ the CLI


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def check_import(argv: list[str], out: Path, want) -> object | None:
    """Run `refrec import ... --out OUT` against the oracle's verdict: ("bad", path, line) or
    ("ok", ...); the recording read back when it is ok."""
    shutil.rmtree(out, ignore_errors=True)
    rc, stdout, err = run_cli(argv + ["--out", str(out)])
    assert "Traceback" not in err and "Warning" not in err, err
    if want[0] == "bad":
        _, path, line = want
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, f"want an error at {path}:{line}, got rc {rc}: {err or stdout}"
        where = f"{path}:{line}: " if line is not None else f"{path}: "
        assert lines[0].startswith(f"refrec import: error: {where}"), f"{lines[0]} (want {where})"
        assert not out.exists(), f"{out} left behind after the error"
        return None
    assert rc == 0, f"refused a valid input: {err}"
    assert err == "" and f"wrote {out}" in stdout
    rec = read_recording(out)
    assert np.isfinite(rec.imu.gyro_rad_s).all() and np.isfinite(rec.imu.accel_m_s2).all()
    assert np.isfinite(rec.imu_model.rate_hz) and rec.imu_model.rate_hz > 0
    return rec


def fresh(folder: Path) -> Path:
    """``folder`` empty (hypothesis runs every example of a test in the same ``tmp_path``)."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    return folder


# ------------------------------------------------------------------------------ corruptions


def corrupt(lines: list[str], rows: list[int], header: int | None, sep: str, kind: str, row_pick: int, col_pick: int,
            cut_pick: int, garbage: str, comment: str = "# a note") -> list[str]:
    """``lines`` (no line ends) with one corruption at a data row of ``rows`` (or the header
    line index ``header``); ``sep`` the cell separator used to edit cells."""
    lines = list(lines)
    i = rows[row_pick * len(rows) // 1000]
    cells = lines[i].split(sep)
    col = col_pick * len(cells) // 1000
    if kind == "truncate":
        lines[i] = lines[i][:1 + cut_pick * (len(lines[i]) - 1) // 1000]
    elif kind == "garbage":
        cells[col] = garbage
        lines[i] = sep.join(cells)
    elif kind == "huge":
        cells[max(col, 1)] = HUGE_CELLS[cut_pick % len(HUGE_CELLS)]
        lines[i] = sep.join(cells)
    elif kind == "timestamp":  # (a stamp near its neighbours, far off, or beyond the range)
        t = cells[0]
        options = [t[:-1], t + "0", t[:-1] + "9", "0", str(INT64_MAX), "-" + t, t[:3], t + "." + "5" * 10, "1" + t]
        cells[0] = options[cut_pick % len(options)]
        lines[i] = sep.join(cells)
    elif kind == "unicode space":
        n = len(UNICODE_SPACES)
        cells[col] = UNICODE_SPACES[cut_pick % n] + cells[col] + UNICODE_SPACES[row_pick % n]
        lines[i] = sep.join(cells)
    elif kind == "separator in a cell":  # (NEL, LINE SEPARATOR, form feed: never a line end)
        s = ["\x85", "\u2028", "\u2029", "\x0c", "\x1e"][cut_pick % 5]
        cells[col] = cells[col][:1] + s + cells[col][1:]
        lines[i] = sep.join(cells)
    elif kind == "repeat timestamp":
        k = rows.index(i)
        j = rows[k - 1] if k else rows[1]
        lines[i] = sep.join([lines[j].split(sep)[0]] + cells[1:])
    elif kind == "swap rows":
        k = min(rows.index(i), len(rows) - 2)
        a, b = rows[k], rows[k + 1]
        lines[a], lines[b] = lines[b], lines[a]
    elif kind == "cell too few":
        lines[i] = sep.join(cells[:col] + cells[col + 1:])
    elif kind == "cell too many":
        lines[i] = sep.join(cells[:col] + ["0.5"] + cells[col:])
    elif kind == "blank or comment line":
        lines.insert(i + (col_pick % 2), comment if cut_pick % 2 else "   ")
    elif kind == "empty file":
        return []
    elif kind == "header only":
        return lines[:header + 1] if header is not None else ["# t_unix_s values"]
    return lines


def dress(lines: list[str], bom: bool, crlf: bool, no_final_newline: bool) -> bytes:
    text = "\n".join(lines) + ("" if no_final_newline or not lines else "\n")
    if crlf:
        text = text.replace("\n", "\r\n")
    return (b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8")


def undress(data: bytes) -> list[str]:
    """The lines a text reader sees: UTF-8, a leading BOM dropped, CRLF / CR / LF line ends
    (universal newlines), and nothing else ends a line."""
    text = data.decode("utf-8").removeprefix("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def _float(cell: str) -> float | None:
    """A finite number, or None (Python's float syntax: the formats say 'a number')."""
    try:
        v = float(cell)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _max_abs(values) -> float:
    return max(abs(v) for v in values)


class Bad(Exception):
    def __init__(self, path, line=None):
        self.want = ("bad", path, line)


# ------------------------------------------------------------------------------ ob-gins-vlp

TIME_RE = re.compile(r"\+?[0-9]+(\.[0-9]{0,9})?")


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def ob_table(path: Path, lines: list[str], min_cols: int):
    """The module docstring's whitespace table: '#' and blank lines skipped, every row as wide
    as the first (>= min_cols), a non-negative decimal Unix time (<= 9 decimals, int64 ns),
    finite numbers, strictly increasing time."""
    t, rows, numbers, width = [], [], [], None
    for number, line in enumerate(lines, start=1):
        c = line.split()
        if not c or c[0].startswith("#"):
            continue
        if len(c) < min_cols or (width is not None and len(c) != width):
            raise Bad(path, number)
        width = width or len(c)
        if not TIME_RE.fullmatch(c[0]) or not c[0].isascii():
            raise Bad(path, number)
        whole, _, frac = c[0].removeprefix("+").partition(".")
        ns = int(whole) * 10**9 + int(frac.ljust(9, "0") or "0")
        values = [_float(x) for x in c[1:min_cols]]
        if ns > INT64_MAX or None in values or (t and ns <= t[-1]):
            raise Bad(path, number)
        t.append(ns)
        rows.append(values)
        numbers.append(number)
    if not t:
        raise Bad(path, None)
    return t, np.array(rows), numbers


def ob_oracle(paths: dict[str, Path], texts: dict[str, list[str]]):
    """("ok", t_imu, gyro, accel, t_vlp, p_vlp, t_gt, p_gt) or ("bad", path, line): IMU first,
    then VLP, then ground truth (each file's first problem)."""
    try:
        t, v, numbers = ob_table(paths["imu"], texts["imu"], 7)
        if len(t) < 2:
            raise Bad(paths["imu"], None)
        dt = np.diff(np.array(t, dtype=object)).astype(float) * 1e-9
        dt = np.concatenate([[np.median(dt)], dt])
        roll, pitch, yaw = (math.radians(float(a)) for a in OB_ANGLES)
        # README: IMU forward-right-down -> cart by (roll, pitch, yaw) Z-Y-X; cart FRD -> body (right, forward, up)
        R = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]) @ _rot("z", yaw) @ _rot("y", pitch) @ _rot("x", roll)
        with np.errstate(over="ignore"):
            accel = (v[:, 0:3] / dt[:, None]) @ R.T
            gyro = (np.radians(v[:, 3:6]) / dt[:, None]) @ R.T
        for values, bound in ((gyro, MAX_GYRO_RAD_S), (accel, MAX_ACCEL_M_S2)):  # (what the reader accepts)
            bad = np.flatnonzero(~(np.max(np.abs(values), axis=1) <= bound))
            if bad.size:
                raise Bad(paths["imu"], numbers[bad[0]])
        out = [t, gyro, accel]
        for name in ("vlp", "gt"):
            tt, vv, nn = ob_table(paths[name], texts[name], 4)
            far = np.flatnonzero(np.max(np.abs(vv[:, 0:3]), axis=1) > MAX_POSITION_M)
            if far.size:
                raise Bad(paths[name], nn[far[0]])
            out += [tt, vv[:, [1, 0, 2]]]  # (north, east, up) -> room (east, north, up)
    except Bad as bad:
        return bad.want
    return ("ok", *out)


@pytest.fixture(scope="module")
def ob_slice() -> dict[str, list[str]]:
    """400 IMU lines of run A (2 s, 5 s in) and the first 10 fix and ground-truth lines."""
    if not OB_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {OB_DIR} is missing")
    imu = (OB_DIR / "20221203_171732_imu.txt").read_text().split("\n")[1000:1400]
    vlp = (OB_DIR / "VLP_2022123_171728.txt").read_text().split("\n")[:10]
    gt = (OB_DIR / "ground_truth_2022123_171728.txt").read_text().split("\n")[:10]
    return {"imu": imu, "vlp": vlp, "gt": gt}


def run_ob(tmp: Path, texts_bytes: dict[str, bytes]):
    paths = {name: tmp / f"{name}.txt" for name in ("imu", "vlp", "gt")}
    for name, data in texts_bytes.items():
        paths[name].write_bytes(data)
    want = ob_oracle(paths, {name: undress(data) for name, data in texts_bytes.items()})
    argv = ["import", "ob-gins-vlp", "--vlp", str(paths["vlp"]), "--imu", str(paths["imu"]), "--gt", str(paths["gt"]),
            "--body-angles", *OB_ANGLES]
    rec = check_import(argv, tmp / "out", want)
    if rec is not None:
        _, t, gyro, accel, t_vlp, p_vlp, t_gt, p_gt = want
        assert rec.imu.t_ns.tolist() == t
        np.testing.assert_allclose(rec.imu.gyro_rad_s, gyro, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rec.imu.accel_m_s2, accel, rtol=1e-12, atol=1e-12)
        assert rec.vlp.t_ns.tolist() == t_vlp and rec.waypoints.t_ns.tolist() == t_gt
        np.testing.assert_array_equal(rec.vlp.p_m, p_vlp)
        np.testing.assert_array_equal(rec.waypoints.p_m, p_gt)
        assert np.isnan(rec.vlp.sigma_m).all()  # (the source gives no sigma: left empty, not guessed)
    return want


@settings(max_examples=300, **SETTINGS)
@given(name=st.sampled_from(["imu", "imu", "vlp", "gt"]), kind=st.sampled_from(KINDS), row_pick=picks,
       col_pick=picks, cut_pick=picks, garbage=cells, bom=st.booleans(), crlf=st.booleans(),
       no_final_newline=st.booleans())
def test_corrupted_ob_gins_vlp_imports_exactly_or_names_the_line(ob_slice, tmp_path, name, kind, row_pick, col_pick,
                                                                cut_pick, garbage, bom, crlf, no_final_newline):
    lines = ob_slice[name]
    bad = corrupt(lines, list(range(len(lines))), None, "\t", kind, row_pick, col_pick, cut_pick, garbage)
    data = {n: dress(ob_slice[n], False, False, False) for n in ob_slice}
    data[name] = dress(bad, bom, crlf, no_final_newline)
    tmp = fresh(tmp_path / "ob")
    want = run_ob(tmp, data)
    if kind in ("repeat timestamp", "swap rows", "cell too few", "cell too many", "empty file"):
        assert want[0] == "bad"  # (the oracle agrees that these always break a rule)
    if kind in ("blank or comment line", "none", "unicode space"):
        assert want[0] == "ok"  # (and that these never do: Unicode whitespace separates cells)
    event(f"ob {kind}: {want[0]}")


# ------------------------------------------------------------------------------ indoor competition

IC_N = {"TYPE_ACCELEROMETER": 3, "TYPE_GYROSCOPE": 3, "TYPE_WAYPOINT": 2, "TYPE_ROTATION_VECTOR": 3}
IC_BOUND = {"TYPE_ACCELEROMETER": MAX_ACCEL_M_S2, "TYPE_GYROSCOPE": MAX_GYRO_RAD_S, "TYPE_WAYPOINT": MAX_POSITION_M,
            "TYPE_ROTATION_VECTOR": 1.0 + 1e-6}


def ic_oracle(path: Path, lines: list[str]):
    """The module docstring's rules: '#' lines (header) and blank lines skipped, 't_ms TAB TYPE
    TAB values'; rows of the four kept kinds as wide as their kind's first row, with enough
    values, a non-negative integer ms time (int64 ns), finite values within what the recording
    reader accepts (a rotation vector: a unit quaternion's x, y, z, norm <= 1), increasing per
    kind; other kinds skipped; >= 2 accelerometer and gyroscope rows that overlap."""
    t = {k: [] for k in IC_N}
    v = {k: [] for k in IC_N}
    width = {}
    try:
        for number, line in enumerate(lines, start=1):
            if not line.strip() or line.startswith("#"):
                continue
            c = line.split("\t")
            if len(c) < 2:
                raise Bad(path, number)
            kind = c[1].strip()
            if kind not in IC_N:
                continue
            n = IC_N[kind]
            if len(c) < 2 + n or len(c) != width.setdefault(kind, len(c)):
                raise Bad(path, number)
            ts = c[0].strip()
            if not (ts.isascii() and ts.isdigit()) or int(ts) * 10**6 > INT64_MAX:
                raise Bad(path, number)
            row = [_float(x) for x in c[2:2 + n]]
            if None in row or _max_abs(row) > IC_BOUND[kind] or (kind == "TYPE_ROTATION_VECTOR" and
                                                                 math.hypot(*row) > IC_BOUND[kind]):
                raise Bad(path, number)
            if t[kind] and int(ts) <= t[kind][-1]:
                raise Bad(path, number)
            t[kind].append(int(ts))
            v[kind].append(row)
        acc, gyr = "TYPE_ACCELEROMETER", "TYPE_GYROSCOPE"
        if len(t[acc]) < 2 or len(t[gyr]) < 2:
            raise Bad(path, None)
        keep = [k for k, x in enumerate(t[acc]) if t[gyr][0] <= x <= t[gyr][-1]]
        if len(keep) < 2:
            raise Bad(path, None)
    except Bad as bad:
        return bad.want
    t_ns = [t[acc][k] * 10**6 for k in keep]
    g = np.array(v[gyr])
    gyro = np.column_stack([np.interp(np.array(t_ns, float), np.array(t[gyr], float) * 1e6, g[:, i]) for i in range(3)])
    return ("ok", t_ns, gyro, np.array(v[acc])[keep], [x * 10**6 for x in t["TYPE_WAYPOINT"]],
            np.array(v["TYPE_WAYPOINT"]).reshape(-1, 2))


@pytest.fixture(scope="module")
def ic_slice() -> tuple[list[str], list[int]]:
    """The header and the first 390 rows of a real trace (7.9 s in: one waypoint), and its next
    waypoint row; the rows of the four kept kinds, where the corruptions go (and a few others)."""
    if not INDOOR_FILE.is_file():
        pytest.skip(f"../shared/data not present: {INDOOR_FILE} is missing")
    lines = INDOOR_FILE.read_text(encoding="utf-8").split("\n")
    lines = lines[:400] + [lines[2059]]
    assert "\tTYPE_WAYPOINT\t" in lines[-1]
    rows = [i for i, line in enumerate(lines) if not line.startswith("#") and (
        line.split("\t")[1] in IC_N or i % 10 == 0)]
    return lines, rows


def run_ic(tmp: Path, data: bytes):
    path = tmp / "trace.txt"
    path.write_bytes(data)
    want = ic_oracle(path, undress(data))
    rec = check_import(["import", "indoor-competition", str(path)], tmp / "out", want)
    if rec is not None:
        _, t_ns, gyro, accel, t_wp, p_wp = want
        assert rec.imu.t_ns.tolist() == t_ns
        np.testing.assert_array_equal(rec.imu.accel_m_s2, accel)
        np.testing.assert_allclose(rec.imu.gyro_rad_s, gyro, rtol=1e-12, atol=1e-12)
        if t_wp:
            assert rec.waypoints.t_ns.tolist() == t_wp
            np.testing.assert_array_equal(rec.waypoints.p_m[:, :2], p_wp)
            assert np.isnan(rec.waypoints.p_m[:, 2]).all()
        else:
            assert rec.waypoints is None
    return want


@settings(max_examples=300, **SETTINGS)
@given(kind=st.sampled_from(KINDS), row_pick=picks, col_pick=picks, cut_pick=picks, garbage=cells, bom=st.booleans(),
       crlf=st.booleans(), no_final_newline=st.booleans())
def test_corrupted_indoor_trace_imports_exactly_or_names_the_line(ic_slice, tmp_path, kind, row_pick, col_pick,
                                                                 cut_pick, garbage, bom, crlf, no_final_newline):
    lines, rows = ic_slice
    bad = corrupt(lines, rows, 9, "\t", kind, row_pick, col_pick, cut_pick, garbage)
    tmp = fresh(tmp_path / "ic")
    want = run_ic(tmp, dress(bad, bom, crlf, no_final_newline))
    if kind in ("blank or comment line", "none"):
        assert want[0] == "ok"
    if kind in ("empty file", "header only"):
        assert want[0] == "bad"
    event(f"ic {kind}: {want[0]}")


# ------------------------------------------------------------------------------ phone formats


def header_csv(path: Path, lines: list[str], comment: str | None = None):
    """phone_common's CSV: the first non-blank line names the columns (separator: the most
    frequent of , ; TAB outside quotes), later non-blank lines (not ``comment`` lines) are rows
    of exactly as many cells (CSV quoting), cells trimmed.  (columns, rows, line numbers)."""
    first = next((k for k, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise Bad(path, 1)
    head = lines[first].strip()
    if comment and head.startswith(comment):
        head = head[len(comment):]
    counts, quoted = {",": 0, ";": 0, "\t": 0}, False
    for ch in head:
        quoted = (not quoted) if ch == '"' else quoted
        if not quoted and ch in counts:
            counts[ch] += 1
    sep = max(counts, key=counts.get) if max(counts.values()) else ","
    columns = [c.strip() for c in next(csv.reader([head], delimiter=sep))]
    rows, numbers = [], []
    for number in range(first + 2, len(lines) + 1):
        line = lines[number - 1]
        if not line.strip() or (comment and line.lstrip().startswith(comment)):
            continue
        cells = [c.strip() for c in next(csv.reader([line], delimiter=sep))]
        if len(cells) != len(columns):
            raise Bad(path, number)
        rows.append(cells)
        numbers.append(number)
    if not rows:
        raise Bad(path, first + 1)
    return [c.lower() for c in columns], rows, numbers, first + 1


def _col(path, columns, header_line, *names):
    for k, c in enumerate(columns):
        if c in names:
            return k
    raise Bad(path, header_line)


def int_column(path, rows, numbers, k):
    out = []
    for row, number in zip(rows, numbers):
        try:
            t = int(row[k])
        except ValueError:
            raise Bad(path, number) from None
        if not INT64_MIN <= t <= INT64_MAX:
            raise Bad(path, number)
        out.append(t)
    return out


def float_column(path, rows, numbers, k):
    out = []
    for row, number in zip(rows, numbers):
        x = _float(row[k])
        if x is None:
            raise Bad(path, number)
        out.append(x)
    return np.array(out)


def within(path, values, numbers, bound):
    bad = np.flatnonzero(np.max(np.abs(values), axis=1) > bound)
    if bad.size:
        raise Bad(path, numbers[bad[0]])


def stream(path, t, values, numbers):
    """Times must not go backwards; a repeated time with the same values is dropped (a
    duplicated sample), with other values it is an error."""
    keep = [0]
    for k in range(1, len(t)):
        if t[k] < t[k - 1] or (t[k] == t[k - 1] and not np.array_equal(values[k], values[k - 1])):
            raise Bad(path, numbers[k])
        if t[k] != t[k - 1]:
            keep.append(k)
    return [t[k] for k in keep], values[keep]


def resample(accel_path, t_g, g, t_a, a):
    """resample_to_gyro's rules: the gyro's times inside the accelerometer's span, not inside an
    accelerometer hole longer than 3 median periods; the accelerometer interpolated there."""
    steps = [y - x for x, y in zip(t_a, t_a[1:])]
    limit = 3.0 * float(np.median(np.array(steps, dtype=float))) if steps else math.inf
    keep = []
    for k, x in enumerate(t_g):
        if not t_a[0] <= x <= t_a[-1]:
            continue
        if any(s > limit and t_a[h] < x < t_a[h + 1] for h, s in enumerate(steps)):
            continue
        keep.append(k)
    if len(keep) < 2:
        raise Bad(accel_path, None)
    t = [t_g[k] for k in keep]
    rel = np.array([x - t_a[0] for x in t], dtype=float)
    src = np.array([x - t_a[0] for x in t_a], dtype=float)
    return t, g[keep], np.column_stack([np.interp(rel, src, a[:, i]) for i in range(3)])


def gravity_like(path, a):
    with np.errstate(over="ignore"):
        if not 7.0 <= float(np.median(np.linalg.norm(a, axis=1))) <= 13.0:
            raise Bad(path, None)


def check_phone(rec, want) -> None:
    _, t, gyro, accel = want
    assert rec.imu.t_ns.tolist() == t
    np.testing.assert_array_equal(rec.imu.gyro_rad_s, gyro)
    np.testing.assert_allclose(rec.imu.accel_m_s2, accel, rtol=1e-12, atol=1e-9)


# -- Sensor Logger


def sl_sensor(path: Path, lines: list[str], bound: float):
    columns, rows, numbers, head = header_csv(path, lines)
    kt, kx, ky, kz = (_col(path, columns, head, name) for name in ("time", "x", "y", "z"))
    t = int_column(path, rows, numbers, kt)
    xyz = np.column_stack([float_column(path, rows, numbers, k) for k in (kx, ky, kz)])
    within(path, xyz, numbers, bound)
    return stream(path, t, xyz, numbers)


def sl_oracle(folder: Path, texts: dict[str, list[str]]):
    """Sensor Logger (sensor_logger.py's docstring): Metadata.csv, then TotalAcceleration.csv
    (specific force, gravity-like), then Gyroscope.csv; resampled onto the gyro's times."""
    try:
        columns, rows, numbers, head = header_csv(folder / "Metadata.csv", texts["Metadata.csv"])
        platform = rows[0][columns.index("platform")].lower() if "platform" in columns else None
        if platform not in (None, "android", "ios"):
            raise Bad(folder / "Metadata.csv", numbers[0])
        if platform != "android":  # (not said, or iOS without its standardisation setting: must be given)
            raise Bad(folder, None)
        t_a, a = sl_sensor(folder / "TotalAcceleration.csv", texts["TotalAcceleration.csv"], MAX_ACCEL_M_S2)
        gravity_like(folder / "TotalAcceleration.csv", a)
        t_g, g = sl_sensor(folder / "Gyroscope.csv", texts["Gyroscope.csv"], MAX_GYRO_RAD_S)
        return ("ok", *resample(folder / "TotalAcceleration.csv", t_g, g, t_a, a))
    except Bad as bad:
        return bad.want


SL_FILES = ("Gyroscope.csv", "TotalAcceleration.csv", "Metadata.csv")


@pytest.fixture(scope="module")
def sl_export(tmp_path_factory) -> dict[str, list[str]]:
    from test_import_phone_sensor_logger import android_export

    folder = android_export(tmp_path_factory.mktemp("sl") / "export")
    return {name: (folder / name).read_text().split("\n")[:-1] for name in SL_FILES}


def run_sl(tmp: Path, data: dict[str, bytes]):
    folder = tmp / "export"
    folder.mkdir()
    for name, raw in data.items():
        (folder / name).write_bytes(raw)
    want = sl_oracle(folder, {name: undress(raw) for name, raw in data.items()})
    rec = check_import(["import", "sensor-logger", str(folder)], tmp / "out", want)
    if rec is not None:
        check_phone(rec, want)
    return want


@settings(max_examples=300, **SETTINGS)
@given(name=st.sampled_from(["Gyroscope.csv", "Gyroscope.csv", "TotalAcceleration.csv", "TotalAcceleration.csv",
                             "Metadata.csv"]),
       kind=st.sampled_from(KINDS), row_pick=picks, col_pick=picks, cut_pick=picks, garbage=cells,
       bom=st.booleans(), crlf=st.booleans(), no_final_newline=st.booleans())
def test_corrupted_sensor_logger_export_imports_exactly_or_names_the_line(sl_export, tmp_path, name, kind, row_pick,
                                                                         col_pick, cut_pick, garbage, bom, crlf,
                                                                         no_final_newline):
    lines = sl_export[name]
    kind = kind if name != "Metadata.csv" or kind not in ("repeat timestamp", "swap rows") else "garbage"
    bad = corrupt(lines, list(range(1, len(lines))), 0, ",", kind, row_pick, col_pick, cut_pick, garbage)
    data = {n: dress(sl_export[n], False, False, False) for n in SL_FILES}
    data[name] = dress(bad, bom, crlf, no_final_newline)
    tmp = fresh(tmp_path / "sl")
    want = run_sl(tmp, data)
    event(f"sl {name} {kind}: {want[0]}")


# -- phyphox


def ph_set(path: Path, lines: list[str], pattern: str, bound: float):
    columns, rows, numbers, head = header_csv(path, lines)
    kt = _col(path, columns, head, "time (s)")
    n = len(rows)
    while n and rows[n - 1][kt].lower() == "nan":  # (phyphox pads a shorter set with NaN times)
        n -= 1
    if n == 0:
        raise Bad(path, numbers[0])
    rows, numbers = rows[:n], numbers[:n]
    t_s = float_column(path, rows, numbers, kt)
    xyz = np.column_stack([float_column(path, rows, numbers, _col(path, columns, head, pattern.format(a).lower()))
                           for a in "xyz"])
    within(path, xyz, numbers, bound)
    return t_s, xyz, numbers


def ph_oracle(folder: Path, texts: dict[str, list[str]], start_ns: int):
    """phyphox (phyphox.py's docstring): Accelerometer.csv then Gyroscope.csv parsed, then each
    mapped to the clock (START at experiment time 0: t_ns = START + round(t * 1e9), int64) and
    checked in time order; the accelerometer gravity-like; resampled onto the gyro's times.
    A set whose header lacks its x, y, z columns is not that sensor's: 'no ... set found'."""
    sets = {"Accelerometer.csv": ("acceleration {} (m/s^2)", MAX_ACCEL_M_S2),
            "Gyroscope.csv": ("gyroscope {} (rad/s)", MAX_GYRO_RAD_S)}
    try:
        parsed = {}
        for name, (pattern, bound) in sets.items():
            path = folder / name
            columns, *_ = header_csv(path, texts[name])
            if not all(pattern.format(a) in columns for a in "xyz"):
                continue
            parsed[name] = ph_set(path, texts[name], pattern, bound)
        for name in sets:
            if name not in parsed:
                raise Bad(folder, None)
        out = {}
        for name, (t_s, xyz, numbers) in parsed.items():
            path = folder / name
            approx = start_ns + t_s * 1e9
            far = np.flatnonzero(~(np.abs(approx) < 9.2e18))
            if far.size:
                raise Bad(path, numbers[far[0]])
            t = [start_ns + int(np.round(x * 1e9)) for x in t_s]
            out[name] = stream(path, t, xyz, numbers)
        t_a, a = out["Accelerometer.csv"]
        gravity_like(folder / "Accelerometer.csv", a)
        return ("ok", *resample(folder / "Accelerometer.csv", *out["Gyroscope.csv"], t_a, a))
    except Bad as bad:
        return bad.want


@pytest.fixture(scope="module")
def ph_export(tmp_path_factory):
    from test_import_phone_phyphox import START_NS, export, motion

    t = np.arange(200) * 0.01 + 0.004
    acc, gyr = motion(t, np.arange(400) * 0.005 + 0.0013, rate_z=0.7, rate_x=0.3)
    folder = export(tmp_path_factory.mktemp("ph") / "export", acc, gyr)
    texts = {name: (folder / name).read_text().split("\n")[:-1] for name in ("Accelerometer.csv", "Gyroscope.csv")}
    return folder, texts, START_NS


@settings(max_examples=200, **SETTINGS)
@given(name=st.sampled_from(["Accelerometer.csv", "Gyroscope.csv"]), kind=st.sampled_from(KINDS), row_pick=picks,
       col_pick=picks, cut_pick=picks, garbage=cells, bom=st.booleans(), crlf=st.booleans(),
       no_final_newline=st.booleans())
def test_corrupted_phyphox_export_imports_exactly_or_names_the_line(ph_export, tmp_path, name, kind, row_pick,
                                                                   col_pick, cut_pick, garbage, bom, crlf,
                                                                   no_final_newline):
    source, texts, start_ns = ph_export
    lines = texts[name]
    bad = corrupt(lines, list(range(1, len(lines))), 0, ",", kind, row_pick, col_pick, cut_pick, garbage)
    tmp = tmp_path / "ph"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source, tmp / "export")
    folder = tmp / "export"
    (folder / name).write_bytes(dress(bad, bom, crlf, no_final_newline))
    want = ph_oracle(folder, {n: undress((folder / n).read_bytes()) for n in texts}, start_ns)
    rec = check_import(["import", "phyphox", str(folder)], tmp / "out", want)
    if rec is not None:
        check_phone(rec, want)
    event(f"ph {name} {kind}: {want[0]}")


# -- video


def video_oracle(tmp: Path, imu_lines: list[str], frame_lines: list[str], n_video: int):
    """video.py's docstring: the IMU CSV ('#' lines skipped, columns by name, integer ns,
    finite rad/s and m/s^2 within the reader's bounds, time order, >= 2 samples, gravity-like),
    then the frames CSV (frame_index >= 0 and increasing, timestamp_ns increasing; an index the
    video lacks is an error on its line).  ("ok", t, gyro, accel, frame times)."""
    imu, frames = tmp / "imu.csv", tmp / "frames.csv"
    try:
        columns, rows, numbers, head = header_csv(imu, imu_lines, "#")
        kt = _col(imu, columns, head, "timestamp_ns", "timestamp [ns]")
        t = int_column(imu, rows, numbers, kt)
        v = np.column_stack([float_column(imu, rows, numbers, _col(imu, columns, head, c))
                             for c in ("gx", "gy", "gz", "ax", "ay", "az")])
        within(imu, v[:, 0:3], numbers, MAX_GYRO_RAD_S)
        within(imu, v[:, 3:6], numbers, MAX_ACCEL_M_S2)
        t, v = stream(imu, t, v, numbers)
        if len(t) < 2:
            raise Bad(imu, None)
        gravity_like(imu, v[:, 3:6])
        columns, rows, numbers, head = header_csv(frames, frame_lines, "#")
        ki, kt = _col(frames, columns, head, "frame_index"), _col(frames, columns, head, "timestamp_ns", "timestamp [ns]")
        idx, tf = int_column(frames, rows, numbers, ki), int_column(frames, rows, numbers, kt)
        for k in range(len(idx)):
            if idx[k] < 0 or (k and (idx[k] <= idx[k - 1] or tf[k] <= tf[k - 1])):
                raise Bad(frames, numbers[k])
        beyond = [k for k in range(len(idx)) if idx[k] >= n_video]
        if beyond:
            raise Bad(frames, numbers[beyond[0]])
        return ("ok", t, v[:, 0:3], v[:, 3:6], tf)
    except Bad as bad:
        return bad.want


@pytest.fixture(scope="module")
def video_inputs(tmp_path_factory):
    from test_import_phone_video import FRAME_NS, T0, inputs, write_frames_csv, write_imu_csv, write_video

    tmp = tmp_path_factory.mktemp("video")
    write_video(tmp / "walk.avi")
    write_frames_csv(tmp / "frames.csv", range(8), [T0 + i * FRAME_NS for i in range(8)])
    write_imu_csv(tmp / "imu.csv", n=120)
    inputs(tmp)
    return tmp


@settings(max_examples=150, **SETTINGS)
@given(name=st.sampled_from(["imu.csv", "imu.csv", "frames.csv"]), kind=st.sampled_from(KINDS), row_pick=picks,
       col_pick=picks, cut_pick=picks, garbage=cells, bom=st.booleans(), crlf=st.booleans(),
       no_final_newline=st.booleans())
def test_corrupted_video_inputs_import_exactly_or_name_the_line(video_inputs, tmp_path, name, kind, row_pick, col_pick,
                                                               cut_pick, garbage, bom, crlf, no_final_newline):
    tmp = tmp_path / "vi"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(video_inputs, tmp)
    lines = (tmp / name).read_text().split("\n")[:-1]
    bad = corrupt(lines, list(range(1, len(lines))), 0, ",", kind, row_pick, col_pick, cut_pick, garbage)
    (tmp / name).write_bytes(dress(bad, bom, crlf, no_final_newline))
    want = video_oracle(tmp, undress((tmp / "imu.csv").read_bytes()), undress((tmp / "frames.csv").read_bytes()), 8)
    argv = ["import", "video", str(tmp / "walk.avi"), "--imu", str(tmp / "imu.csv"), "--frames", str(tmp / "frames.csv"),
            "--camera", str(tmp / "camera.yaml"), "--room", str(tmp / "room.yaml")]
    rec = check_import(argv, tmp / "out", want)
    if rec is not None:
        _, t, gyro, accel, tf = want
        assert rec.imu.t_ns.tolist() == t and rec.frames.t_ns.tolist() == tf
        np.testing.assert_array_equal(rec.imu.gyro_rad_s, gyro)
        np.testing.assert_array_equal(rec.imu.accel_m_s2, accel)
    event(f"video {name} {kind}: {want[0]}")


# ------------------------------------------------------------------------------ regressions
# The examples that failed the properties above before this session's fixes (each was exit 0
# with a recording the reader then refused, a RuntimeWarning traceback, or a wrong message).
# They write small files in each format here, so they run without ../shared.


def _ob_files(tmp: Path, imu_rows: list[str], vlp_rows: list[str] | None = None) -> list[str]:
    fix = ["1670059052\t1.639\t0.893\t0.310", "1670059053\t1.641\t0.883\t0.310"]
    (tmp / "imu.txt").write_text("\n".join(imu_rows) + "\n")
    (tmp / "vlp.txt").write_text("\n".join(vlp_rows or fix) + "\n")
    (tmp / "gt.txt").write_text("\n".join(fix) + "\n")
    return ["import", "ob-gins-vlp", "--vlp", str(tmp / "vlp.txt"), "--imu", str(tmp / "imu.txt"), "--gt",
            str(tmp / "gt.txt"), "--body-angles", *OB_ANGLES, "--out", str(tmp / "out")]


def _ob_imu(n: int = 6) -> list[str]:
    return [f"1670059052.{388301 + 5000 * k}\t-0.000878\t-0.000200\t-0.048918\t-0.000103\t-0.001747\t0.000039"
            for k in range(n)]


@pytest.mark.parametrize("line, column, value, words", [
    (3, 1, "1e300", "specific force 2e+302 m/s^2 is beyond any IMU (at most 10000 m/s^2 per axis)"),
    (3, 4, "1e308", "angular rate inf rad/s is beyond any IMU (at most 1000 rad/s per axis)"),
    (2, 0, "1670059052.388302", "specific force 4.89e+04 m/s^2 is beyond any IMU (at most 10000 m/s^2 per axis)")])
def test_regression_ob_gins_rate_beyond_any_imu_is_an_error_line(tmp_path, line, column, value, words):
    """A velocity increment of 1e300 m/s (or an angle increment of 1e308 deg: 'overflow in
    divide', a RuntimeWarning, then inf) was divided by the step and written: exit 0, and
    `read_recording` refused the recording's own imu0 line ("specific force 2e+302 m/s^2 is
    beyond any IMU").  So was a step of 1 us (line 2's stamp 1 us after line 1's): 4.9e4 m/s^2.
    Now the source line is named and nothing is written."""
    rows = _ob_imu()
    cells = rows[line - 1].split("\t")
    cells[column] = value
    rows[line - 1] = "\t".join(cells)
    argv = _ob_files(tmp_path, rows)
    rc, out, err = run_cli(argv)
    assert (rc, err) == (2, f"refrec import: error: {tmp_path / 'imu.txt'}:{line}: {words}\n")
    assert not (tmp_path / "out").exists()


def test_regression_ob_gins_fix_beyond_any_room_is_an_error_line(tmp_path):
    """A fix at 1e300 m was written to vlp0, which the reader refused."""
    argv = _ob_files(tmp_path, _ob_imu(), ["1670059052\t1.639\t0.893\t0.310", "1670059053\t1e300\t0.883\t0.310"])
    rc, out, err = run_cli(argv)
    assert (rc, err) == (2, f"refrec import: error: {tmp_path / 'vlp.txt'}:2: position 1e+300 m is beyond any room "
                            "(at most 1e+09 m per axis)\n")
    argv = _ob_files(tmp_path, _ob_imu(), ["1670059052\t1.639\t0.893\t0.310", "1670059053\t1e9\t0.883\t0.310"])
    assert run_cli(argv)[0] == 0 and read_recording(tmp_path / "out").vlp.p_m[1, 1] == 1e9  # (the bound is read)


def _indoor(tmp: Path, edit: tuple[str, int, str] | None = None, acc_step_ms: int = 20) -> Path:
    rows = ["#\tstartTime:1574559529168"]
    for k in range(6):
        t = 1574559529200 + k * acc_step_ms
        rows += [f"{t}\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t3", f"{t}\tTYPE_GYROSCOPE\t0.01\t0.02\t0.03\t3",
                 f"{t}\tTYPE_ROTATION_VECTOR\t0.1\t0.2\t0.3\t3"]
    rows.append("1574559529210\tTYPE_WAYPOINT\t75.19962\t91.212906")
    if edit is not None:
        kind, column, value = edit
        k = next(i for i, r in enumerate(rows) if f"\t{kind}\t" in r)
        cells = rows[k].split("\t")
        cells[column] = value
        rows[k] = "\t".join(cells)
    (tmp / "trace.txt").write_text("\n".join(rows) + "\n")
    return tmp / "trace.txt"


@pytest.mark.parametrize("edit, line, words", [  # (the bounds' words are csvio.check_within's since session 16)
    (("TYPE_ACCELEROMETER", 3, "1e300"), 2, "TYPE_ACCELEROMETER specific force 1e+300 m/s^2 is beyond any IMU "
                                            "(at most 10000 m/s^2 per axis)"),
    (("TYPE_GYROSCOPE", 2, "-2e3"), 3, "TYPE_GYROSCOPE angular rate 2e+03 rad/s is beyond any IMU "
                                       "(at most 1000 rad/s per axis)"),
    (("TYPE_WAYPOINT", 2, "1e300"), 20, "TYPE_WAYPOINT position 1e+300 m is beyond any room "
                                        "(at most 1e+09 m per axis)"),
    (("TYPE_ROTATION_VECTOR", 3, "1e200"), 4, "TYPE_ROTATION_VECTOR row ['0.1', '1e200', '0.3'] has a norm of "
                                              "1e+200: not the x, y, z of a unit quaternion (at most 1)"),
    (("TYPE_ROTATION_VECTOR", 3, "1"), 4, "TYPE_ROTATION_VECTOR row ['0.1', '1', '0.3'] has a norm of 1.04881: "
                                          "not the x, y, z of a unit quaternion (at most 1)")])
def test_regression_indoor_values_beyond_what_the_reader_takes_are_an_error_line(tmp_path, edit, line, words):
    """An accelerometer, gyroscope or waypoint value of 1e300 was written: exit 0, and the
    reader refused the recording.  A rotation vector component of 1e200 raised "overflow
    encountered in square" (a RuntimeWarning) computing w; one of 1 (norm 1.05) became w = 0, a
    silent guess (the rotation vector is only written with ``with_orientation``)."""
    path = _indoor(tmp_path, edit)
    rc, out, err = run_cli(["import", "indoor-competition", str(path), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {path}:{line}: {words}\n")
    assert not (tmp_path / "out").exists()


def test_indoor_bound_keeps_the_file_order_of_the_problems(tmp_path):
    """The bound check moved onto ``csvio.check_within`` (session 16) but still runs row by row:
    a value beyond the bound on line 2 is named before a timestamp that goes backwards on line
    5, and that one before a value beyond the bound on line 8 (a check over the whole table
    after reading would have named line 5 first in the first case)."""
    path = _indoor(tmp_path, ("TYPE_ACCELEROMETER", 3, "2e4"))
    lines = path.read_text().split("\n")
    lines[4] = lines[4].replace("1574559529220", "1574559529190")  # (line 5: the 2nd accelerometer row, backwards)
    path.write_text("\n".join(lines))
    rc, out, err = run_cli(["import", "indoor-competition", str(path), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {path}:2: TYPE_ACCELEROMETER specific force 2e+04 m/s^2 is "
                            "beyond any IMU (at most 10000 m/s^2 per axis)\n")
    lines[1] = lines[1].replace("\t2e4\t", "\t0.2\t")
    lines[7] = lines[7].replace("\t0.1\t", "\t1e4\t", 1).replace("\t0.2\t", "\t-1.5e4\t", 1)  # (line 8)
    path.write_text("\n".join(lines))
    rc, out, err = run_cli(["import", "indoor-competition", str(path), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {path}:5: TYPE_ACCELEROMETER timestamp 1574559529190 ms does "
                            "not increase (previous 1574559529200 ms)\n")
    lines[4] = lines[4].replace("1574559529190", "1574559529220")
    path.write_text("\n".join(lines))
    rc, out, err = run_cli(["import", "indoor-competition", str(path), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {path}:8: TYPE_ACCELEROMETER specific force 1.5e+04 m/s^2 is "
                            "beyond any IMU (at most 10000 m/s^2 per axis)\n")
    assert not (tmp_path / "out").exists()


def test_regression_indoor_rate_that_rounds_to_zero_is_refused(tmp_path):
    """Accelerometer rows 40 minutes apart: rate_hz round(1e9 / 2.4e12, 3) = 0.0 was written to
    imu0/sensor.yaml, which the reader refused ('rate_hz': must be > 0)."""
    path = _indoor(tmp_path, acc_step_ms=2_400_000)
    rc, out, err = run_cli(["import", "indoor-competition", str(path), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {path}: median TYPE_ACCELEROMETER step of 2400 s: not an IMU "
                            "stream (its rate is 0 to the 3 decimals of sensor.yaml)\n")
    rc, out, err = run_cli(["import", "indoor-competition", str(_indoor(tmp_path, acc_step_ms=1_000_000)), "--out",
                            str(tmp_path / "out2")])
    assert rc == 0 and read_recording(tmp_path / "out2").imu_model.rate_hz == 0.001  # (1000 s: kept)


def _sl(tmp: Path, edit=None) -> Path:
    from test_import_phone_sensor_logger import android_export

    folder = android_export(tmp / "export")
    if edit is not None:
        name, row, column, value = edit
        lines = (folder / name).read_text().split("\n")
        cells = lines[row].split(",")
        cells[column] = value
        lines[row] = ",".join(cells)
        (folder / name).write_text("\n".join(lines))
    return folder


@pytest.mark.parametrize("edit, words", [
    (("Gyroscope.csv", 20, 4, "1e300"), "Gyroscope.csv:21: angular rate 1e+300 rad/s is beyond any IMU (at most "
                                        "1000 rad/s per axis)"),
    (("TotalAcceleration.csv", 20, 4, "1e200"), "TotalAcceleration.csv:21: acceleration 1e+200 m/s^2 is beyond any "
                                                "IMU (at most 10000 m/s^2 per axis)")])
def test_regression_sensor_logger_values_beyond_any_imu_are_an_error_line(tmp_path, edit, words):
    """A gyro value of 1e300 rad/s was written (exit 0, the reader refused the recording); an
    acceleration of 1e200 overflowed the gravity check's norm (a RuntimeWarning traceback)."""
    folder = _sl(tmp_path, edit)
    rc, out, err = run_cli(["import", "sensor-logger", str(folder), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {folder}/{words}\n")
    assert not (tmp_path / "out").exists()


def test_regression_sensor_logger_step_beyond_int64_is_not_called_backwards(tmp_path):
    """A first gyro stamp of -2**63 ns: np.diff wrapped round in int64 and the import said
    "timestamp goes backwards (1700000000120956789 ns after -9223372036854775808 ns)" of a stamp
    that goes forwards.  Now it imports (the sample lies before the accelerometer: dropped, and
    said so), and the step is not wrapped in the rate either."""
    folder = _sl(tmp_path, ("Gyroscope.csv", 1, 0, str(INT64_MIN)))
    rc, out, err = run_cli(["import", "sensor-logger", str(folder), "--out", str(tmp_path / "out")])
    assert rc == 0 and "dropped 2 gyroscope samples before the accelerometer starts" in out, err
    rec = read_recording(tmp_path / "out")
    assert len(rec.imu) == 398 and rec.imu_model.rate_hz == 200.0


def test_regression_interpolation_across_more_than_int64_keeps_the_instants(tmp_path):
    """Accelerometer stamps from -2**63 + 1 ns and, after a hole, from 2**62 ns (a step beyond
    int64): the import said "timestamp goes backwards" (make_stream's np.diff wrapped round),
    and past that the offsets from the first stamp wrapped round negative too (2**62 - t0 ->
    -4.6e18: phone_common.interpolate_stream would have interpolated at wrong instants).  Gyro
    samples inside the hole are dropped (no bridging); those after it get the accelerometer's
    line between its samples."""
    from test_import_phone_sensor_logger import write_metadata, write_sensor

    folder = tmp_path / "export"
    folder.mkdir()
    t_acc = np.array([INT64_MIN + 1 + k * 10_000_000 for k in range(3)] + [2**62 + k * 10_000_000 for k in range(50)],
                     dtype=np.int64)
    ramp = np.r_[np.zeros(3), np.arange(50) * 0.01]  # (x grows 0.01 m/s^2 per 10 ms after the hole)
    write_sensor(folder / "TotalAcceleration.csv", t_acc, np.column_stack([ramp, np.zeros(53), np.full(53, 9.81)]))
    t_gyr = np.array([2**62 + 5_000_000 + k * 10_000_000 for k in range(40)], dtype=np.int64)
    write_sensor(folder / "Gyroscope.csv", t_gyr, np.tile([0.1, 0.0, 0.0], (40, 1)))
    write_metadata(folder, "android")
    rc, out, err = run_cli(["import", "sensor-logger", str(folder), "--out", str(tmp_path / "out")])
    assert rc == 0, err
    rec = read_recording(tmp_path / "out")
    assert rec.imu.t_ns.tolist() == t_gyr.tolist()
    np.testing.assert_allclose(rec.imu.accel_m_s2[:, 0], 0.005 + np.arange(40) * 0.01, rtol=0, atol=2e-6)


def video_argv(vi: Path, out: Path) -> list[str]:
    """`refrec import video` on the fixture's files copied to ``vi``."""
    return ["import", "video", str(vi / "walk.avi"), "--imu", str(vi / "imu.csv"), "--frames", str(vi / "frames.csv"),
            "--camera", str(vi / "camera.yaml"), "--room", str(vi / "room.yaml"), "--out", str(out)]


def imu_rows(step_ns: int, n: int) -> str:
    """A video importer's imu.csv of ``n`` rows ``step_ns`` apart (a phone at rest)."""
    t0 = 1_765_666_800_000_000_000
    return "timestamp_ns,gx,gy,gz,ax,ay,az\n" + "".join(f"{t0 + k * step_ns},0,0,0.1,0,0,9.81\n" for k in range(n))


def video_import_with_imu(tmp_path: Path, video_inputs: Path, imu_text: str, name: str, out: str):
    """(the inputs' copy, exit status, stderr) of `refrec import video` with imu.csv = ``imu_text``."""
    vi = tmp_path / name
    shutil.copytree(video_inputs, vi)
    (vi / "imu.csv").write_text(imu_text)
    rc, _, err = run_cli(video_argv(vi, tmp_path / out))
    return vi, rc, err


def test_regression_phyphox_and_video_values_beyond_any_imu_are_an_error_line(tmp_path, ph_export, video_inputs):
    """An acceleration of 1e5 m/s^2 in a phyphox set, a gyro value of 1e5 rad/s in the video
    importer's IMU CSV: written, exit 0, and the reader refused the recording."""
    source, texts, _ = ph_export
    folder = tmp_path / "ph"
    shutil.copytree(source, folder)
    lines = texts["Accelerometer.csv"][:]
    cells = lines[1].split(",")
    cells[2] = "1E5"
    lines[1] = ",".join(cells)
    (folder / "Accelerometer.csv").write_text("\n".join(lines) + "\n")
    rc, out, err = run_cli(["import", "phyphox", str(folder), "--out", str(tmp_path / "out")])
    assert (rc, err) == (2, f"refrec import: error: {folder / 'Accelerometer.csv'}:2: acceleration 1e+05 m/s^2 is "
                            "beyond any IMU (at most 10000 m/s^2 per axis)\n")
    text = (video_inputs / "imu.csv").read_text().split("\n")
    text[3] = text[3].replace(",0.0,0.0,0.25,", ",1e5,0.0,0.25,")
    vi, rc, err = video_import_with_imu(tmp_path, video_inputs, "\n".join(text), "vi", "out")
    assert (rc, err) == (2, f"refrec import: error: {vi / 'imu.csv'}:4: angular rate 1e+05 rad/s is beyond any IMU "
                            "(at most 1000 rad/s per axis)\n")
    assert not (tmp_path / "out").exists()


def test_regression_video_imu_rate_that_rounds_to_zero_is_refused(tmp_path, video_inputs):
    """Three IMU rows 1e16 ns (116 days) apart: rate_hz 0.0 was written, and the reader refused it."""
    vi, rc, err = video_import_with_imu(tmp_path, video_inputs, imu_rows(10**16, 3), "vi", "out")
    assert (rc, err) == (2, f"refrec import: error: {vi / 'imu.csv'}: median IMU sample step of 1e+07 s (a rate of "
                            "1e-07 Hz, 0 to the 3 decimals of sensor.yaml): not an IMU stream\n")
    assert not (tmp_path / "out").exists()


def test_regression_video_imu_rate_beyond_any_imu_is_refused(tmp_path, video_inputs):
    """IMU rows 1 us apart: rate_hz 1e6 was written to imu0/sensor.yaml; the reader now refuses a
    rate above MAX_IMU_RATE_HZ (session 16), so the importer refuses it first, naming the source.
    10 us steps (100 kHz, the bound) import and read back."""
    for step_ns, ok in ((1_000, False), (10_000, True)):
        vi, rc, err = video_import_with_imu(tmp_path, video_inputs, imu_rows(step_ns, 50), f"vi{step_ns}",
                                            f"out{step_ns}")
        if ok:
            assert rc == 0, err
            assert read_recording(tmp_path / f"out{step_ns}").imu_model.rate_hz == MAX_IMU_RATE_HZ
        else:
            assert (rc, err) == (2, f"refrec import: error: {vi / 'imu.csv'}: median IMU sample step of 1000 ns (a "
                                    "rate of 1e+06 Hz, beyond any IMU: at most 100000 Hz): not an IMU stream\n")
            assert not (tmp_path / f"out{step_ns}").exists()


def test_ob_gins_rss_columns_are_not_read(tmp_path):
    """The importer's docstring (session 16): the rss_* and rss_std_* columns of the fix and
    ground-truth files are not read, so garbage there imports the same recording as the real
    values; a row without them among rows with them is still refused (a cut line)."""
    rss = "\t".join(["37.138", "10.702", "13.891", "1.820", "2.835"] + ["0.100"] * 5)
    junk = "\t".join(["abc", "nan", "1e999", "-inf", "--1"] + ["x"] * 5)
    fixes = ["1670059052\t1.639\t0.893\t0.310", "1670059053\t1.641\t0.883\t0.310"]
    recs = []
    for cells in (rss, junk):
        tmp = tmp_path / str(len(recs))
        tmp.mkdir()
        argv = _ob_files(tmp, _ob_imu(), [f"{row}\t{cells}" for row in fixes])
        (tmp / "gt.txt").write_text("".join(f"{row}\t{cells}\n" for row in fixes))
        rc, out, err = run_cli(argv)
        assert rc == 0, err
        recs.append(read_recording(tmp / "out"))
    for rec in recs:
        np.testing.assert_array_equal(rec.vlp.p_m, [[0.893, 1.639, 0.310], [0.883, 1.641, 0.310]])
        np.testing.assert_array_equal(rec.waypoints.p_m, rec.vlp.p_m)
    tmp = tmp_path / "cut"
    tmp.mkdir()
    argv = _ob_files(tmp, _ob_imu(), [f"{fixes[0]}\t{rss}", fixes[1]])
    rc, out, err = run_cli(argv)
    assert (rc, err) == (2, f"refrec import: error: {tmp / 'vlp.txt'}:2: 4 columns, the rows before have 14\n")


@pytest.mark.parametrize("importer", ["ob-gins-vlp", "indoor-competition"])
@pytest.mark.parametrize("start", ["absent", "empty", "full"])
def test_a_failure_while_writing_leaves_the_out_folder_as_it_was(tmp_path, monkeypatch, importer, start):
    """A write that fails half-way (a full disk: OSError after the IMU is written) left a partial
    recording from these two importers (the phone importers already rolled back).  Now
    (``datasets.recording.removed_on_error``) an absent --out stays absent and an empty one empty;
    a folder with files in it is never touched (the writer refuses it before writing)."""
    import datasets.recording as recording

    if importer == "ob-gins-vlp":
        argv = _ob_files(tmp_path, _ob_imu())
    else:
        argv = ["import", "indoor-competition", str(_indoor(tmp_path)), "--out", str(tmp_path / "out")]
    out = tmp_path / "out"
    if start != "absent":
        out.mkdir()
    if start == "full":
        (out / "mine.txt").write_text("keep me\n")
    real = recording.write_table

    def write_table(path, *args, **kwargs):
        real(path, *args, **kwargs)
        if "imu0" in str(path):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(recording, "write_table", write_table)
    rc, stdout, err = run_cli(argv)
    want = (f"{out}: output folder exists and is not empty (refusing to overwrite a recording)" if start == "full"
            else "No space left on device")  # (an OSError: one line too, datasets.errors.run_main)
    assert rc == 2 and err == f"refrec import: error: {want}\n"
    if start == "absent":
        assert not out.exists()
    elif start == "empty":
        assert out.is_dir() and not any(out.iterdir())
    else:
        assert sorted(p.name for p in out.iterdir()) == ["mine.txt"] and (out / "mine.txt").read_text() == "keep me\n"
    monkeypatch.setattr(recording, "write_table", real)
    if start != "full":
        assert run_cli(argv)[0] == 0 and read_recording(out).imu is not None
