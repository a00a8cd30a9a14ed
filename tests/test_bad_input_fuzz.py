"""Property tests of bad input (RECORDING.md "Reading rules"): a small valid recording
(``make_recording``, the fixture of test_datasets_recording.py; and a copy without cam0, whose
vlp0 fixes the filters then use) with one file corrupted at a time, read by ``read_recording``
and, on a fifth of the examples, by `refrec info` and `refrec replay --estimators pdr` (plus
fused without cam0) in process.  Each outcome must be the one an independent reading of the
rules gives (``expected_table``, written from the page):

- a CSV of mav0 (imu0, cam0, vlp0, waypoints0, state_groundtruth_estimate0) with a line or the
  header cut, a cell replaced by garbage / NaN / inf / empty / any int64 timestamp, a repeated
  or out-of-order timestamp, a cell too few / too many, Unicode whitespace round a cell, a
  blank or comment line, under a BOM, CRLF line ends, trailing blank lines or no final newline
  (which the format allows): either exactly the values of the file, all finite (NaN only in
  the columns that may be empty) with every gap reported, or one ``RecordingError`` naming the
  file and exactly the first bad line;
- sensor.yaml / room.yaml with a key removed, duplicated or misspelt, a value of the wrong type,
  or a negative or zero where a positive number is required: the error names the file, the
  key's line and the key; a removed optional key or an unknown key (a warning naming it) reads.

Never another exception, never a numpy RuntimeWarning (more lines on stderr), never a NaN read
or written.  The examples that failed before session 15's fixes are kept as explicit
regression tests at the end (test_regression_*); all 17 tests fail on the code before them.

test_bad_input.py holds one hand-written test per corruption class of session 12; this file
draws the corruptions (hypothesis, derandomized: the same examples on every run)."""
from __future__ import annotations

import contextlib
import io
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from datasets.errors import RecordingError
from datasets.recording import (MAX_ACCEL_M_S2, MAX_CAMERA_RATE_HZ, MAX_GYRO_RAD_S, MAX_IMU_RATE_HZ,
                                MAX_POSITION_M, MAX_VELOCITY_M_S, read_recording)
from test_datasets_recording import make_recording
from tools.cli import main

# A numpy RuntimeWarning (overflow, invalid value) is a failure: on the command line it is more
# lines on stderr beside the one error line.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                           HealthCheck.too_slow])

# file -> (number of columns, columns that may be empty)
CSVS = {
    "mav0/imu0/data.csv": (7, ()),
    "mav0/cam0/data.csv": (2, ()),
    "mav0/state_groundtruth_estimate0/data.csv": (17, ()),
    "mav0/vlp0/data.csv": (7, (4, 5, 6)),
    "mav0/waypoints0/data.csv": (4, (3,)),
}
INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1

GARBAGE_CELLS = ["", " ", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e999", "abc", "0x10", "1e",
                 "--1", "1.2.3", "1e300", "-1e300", "1e-320", "-0.0", "0", "9" * 20, "-" + "9" * 20, str(INT64_MAX),
                 str(INT64_MIN), "1,2", "#", "# 5", "1\x852", "3\u20284", "5\x0c", "\x85", "\u2029", "1 2", "+7",
                 "\t8\t", "\ufeff1"]
cells = st.one_of(st.sampled_from(GARBAGE_CELLS),
                  st.text(alphabet="0123456789.eE+-_ naifNIx#\x85\u2028\x0c\t", max_size=7),
                  st.floats(allow_nan=False, allow_infinity=False).map(repr),  # (valid, unless out of range)
                  st.integers(INT64_MIN - 10, INT64_MAX + 10).map(str))
UNICODE_SPACES = ["\x0b", "\x0c", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029", "\u3000", " "]
picks = st.integers(0, 999)  # (a place in a file: pick * n // 1000 of n places)


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """The fixture recording, with the optional LED keys (power, lambertian_m, phase_rad) added
    to LED 0 so that their checks are drawn too."""
    root = make_recording(tmp_path_factory.mktemp("fuzz") / "walk")
    room = root / "room.yaml"
    text = room.read_text()
    old = "{id: 0, position_m: [1.0, 0.5, 2.6], frequency_hz: 101}"
    assert old in text
    room.write_text(text.replace(old, "{id: 0, position_m: [1.0, 0.5, 2.6], frequency_hz: 101, power: 1.5, "
                                      "lambertian_m: 1.0, phase_rad: -0.3}"))
    rec = read_recording(root, check_frames=True)
    assert rec.warnings == () and rec.room.leds[0].power == 1.5 and rec.room.leds[0].phase_rad == -0.3
    return root


@pytest.fixture(scope="module")
def imu_only(base: Path) -> Path:
    """The same walk without cam0 (and room.yaml, optional then): the replay's filters use the
    vlp0 fixes of such a walk, so their values reach the estimators."""
    root = base.parent.parent / "imu_only"
    shutil.copytree(base, root)
    shutil.rmtree(root / "mav0/cam0")
    (root / "room.yaml").unlink()
    assert read_recording(root).frames is None
    return root


@contextlib.contextmanager
def mutated(root: Path, rel: str, data: bytes):
    """``root/rel`` holds ``data`` inside the block, its own bytes again afterwards."""
    path = root / rel
    saved = path.read_bytes()
    path.write_bytes(data)
    try:
        yield path
    finally:
        path.write_bytes(saved)


@contextlib.contextmanager
def one_cell(root: Path, rel: str, row: int, column: int, value: str):
    """``mutated`` with the CSV cell (``row``, ``column``) of ``root/rel`` set to ``value``;
    yields (path, put): ``put(v)`` rewrites that cell to ``v`` inside the block."""
    lines = (root / rel).read_text().split("\n")
    cells = lines[row].split(",")

    def text(v: str) -> str:
        cells[column] = v
        lines[row] = ",".join(cells)
        return "\n".join(lines)

    with mutated(root, rel, text(value).encode()) as path:
        yield path, lambda v: path.write_text(text(v))


# ------------------------------------------------------------------------------ the CSV oracle


def _bare(name: str) -> bool:
    return not (not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("~")
                or os.path.isabs(name))


def expected_table(text: str, rel: str, root: Path):
    """What RECORDING.md's rules say of a CSV text: ("bad", line of the first problem) or
    ("ok", timestamps, rows).  Written from the page, not from the reader: one '#' header first,
    blank and later '#' lines skipped, exactly the columns of the header, an int64 timestamp
    that increases strictly, finite numbers (empty only where the page allows), then the
    stream's own checks (a frame file in cam0/data/, a unit quaternion, sigma > 0, IMU values
    within the bounds of any sensor)."""
    n_cols, may_be_empty = CSVS[rel]
    text = text.removeprefix("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    assert lines[0].startswith("#")
    if len(lines[0].strip().lstrip("#").split(",")) < n_cols:  # (the header names every column)
        return ("bad", 1)
    t_all, rows, numbers = [], [], []
    for number, line in enumerate(lines[1:], start=2):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if len(cells) != n_cols:
            return ("bad", number)
        try:
            t = int(cells[0])
        except ValueError:
            return ("bad", number)
        if not INT64_MIN <= t <= INT64_MAX or (t_all and t <= t_all[-1]):
            return ("bad", number)
        if rel.endswith("cam0/data.csv"):
            if not _bare(cells[1]):
                return ("bad", number)
            row = cells[1]
        else:
            row = []
            for col, cell in enumerate(cells[1:], start=1):
                if cell == "" and col in may_be_empty:
                    row.append(math.nan)
                    continue
                try:
                    value = float(cell)
                except ValueError:
                    return ("bad", number)
                if not math.isfinite(value):
                    return ("bad", number)
                row.append(value)
        t_all.append(t)
        rows.append(row)
        numbers.append(number)
    if not rows:
        return ("bad", None)
    # the stream's checks, after the table (the reader's order: the whole table, then these)
    if rel.endswith("cam0/data.csv"):
        for name, number in zip(rows, numbers):
            if not (root / "mav0/cam0/data" / name).is_file():
                return ("bad", number)
        return ("ok", t_all, rows)
    values = np.array(rows, dtype=float)
    if rel.endswith("imu0/data.csv"):
        for cols, bound in ((slice(0, 3), MAX_GYRO_RAD_S), (slice(3, 6), MAX_ACCEL_M_S2)):
            bad = np.flatnonzero(np.max(np.abs(values[:, cols]), axis=1) > bound)
            if bad.size:
                return ("bad", numbers[bad[0]])
    def beyond(cols: slice) -> np.ndarray:  # (rows with a coordinate beyond any room: MAX_POSITION_M)
        return np.flatnonzero(np.any(np.nan_to_num(np.abs(values[:, cols]), nan=0.0) > MAX_POSITION_M, axis=1))

    if rel.endswith(("state_groundtruth_estimate0/data.csv", "waypoints0/data.csv")) and beyond(slice(0, 3)).size:
        return ("bad", numbers[beyond(slice(0, 3))[0]])
    if rel.endswith("state_groundtruth_estimate0/data.csv"):
        with np.errstate(over="ignore"):
            bad = np.flatnonzero(np.abs(np.linalg.norm(values[:, 3:7], axis=1) - 1.0) > 1e-3)
        if bad.size:
            return ("bad", numbers[bad[0]])
        for cols, bound in ((slice(7, 10), MAX_VELOCITY_M_S), (slice(10, 13), MAX_GYRO_RAD_S),
                            (slice(13, 16), MAX_ACCEL_M_S2)):  # (velocity, then the gyro and accel biases)
            bad = np.flatnonzero(np.max(np.abs(values[:, cols]), axis=1) > bound)
            if bad.size:
                return ("bad", numbers[bad[0]])
    if rel.endswith("vlp0/data.csv"):
        bad = np.flatnonzero(np.any(np.nan_to_num(values[:, 3:6], nan=1.0) <= 0, axis=1))
        if bad.size:
            return ("bad", numbers[bad[0]])
        for cols in (slice(0, 3), slice(3, 6)):  # (positions, then sigmas)
            if beyond(cols).size:
                return ("bad", numbers[beyond(cols)[0]])
    return ("ok", t_all, values)


def read_back(rec, rel: str):
    """The stream of ``rel`` in a read recording, in the oracle's shape."""
    if rel.endswith("imu0/data.csv"):
        return rec.imu.t_ns, np.hstack([rec.imu.gyro_rad_s, rec.imu.accel_m_s2])
    if rel.endswith("cam0/data.csv"):
        return rec.frames.t_ns, list(rec.frames.filenames)
    if rel.endswith("state_groundtruth_estimate0/data.csv"):
        g = rec.groundtruth
        return g.t_ns, np.hstack([g.p_m, g.q_wxyz, g.v_m_s, g.bias_gyro_rad_s, g.bias_accel_m_s2])
    if rel.endswith("vlp0/data.csv"):
        return rec.vlp.t_ns, np.hstack([rec.vlp.p_m, rec.vlp.sigma_m])
    return rec.waypoints.t_ns, rec.waypoints.p_m


def check_read(root: Path, path: Path, want) -> RecordingError | None:
    """``read_recording`` against the oracle's verdict ``want``; the error when there is one."""
    rel = str(path.relative_to(root))
    try:
        rec = read_recording(root)
    except RecordingError as err:
        assert want[0] == "bad", f"refused a valid file: {err}"
        assert err.path == path and err.line == want[1], f"{err} (the first problem is on line {want[1]})"
        assert "\n" not in str(err) and str(err).startswith(f"{path}:")
        return err
    assert want[0] == "ok", f"read a file whose line {want[1]} breaks the rules"
    t_ns, values = read_back(rec, rel)
    assert t_ns.dtype == np.int64 and t_ns.tolist() == want[1]
    if rel.endswith("cam0/data.csv"):
        assert values == want[2]
        return None
    expected = np.array(want[2])
    if rel.endswith("state_groundtruth_estimate0/data.csv"):
        expected[:, 3:7] /= np.linalg.norm(expected[:, 3:7], axis=1, keepdims=True)  # (the reader normalizes)
    np.testing.assert_array_equal(values, expected)  # (NaN only where the oracle has one: an empty optional cell)
    _, may_be_empty = CSVS[rel]
    finite_cols = [c - 1 for c in range(1, CSVS[rel][0]) if c not in may_be_empty]
    assert np.isfinite(values[:, finite_cols]).all()
    for stream in (rec.imu.gyro_rad_s, rec.imu.accel_m_s2):
        assert np.isfinite(stream).all()
    if rel.endswith(("imu0/data.csv", "cam0/data.csv")):  # gaps are data: every one reported, exactly
        stream, rate = ("imu0", rec.imu_model.rate_hz) if "imu0" in rel else ("cam0", rec.camera.rate_hz)
        t, period = want[1], 1e9 / rate
        gaps = [(stream, a, b, round((b - a) / period) - 1) for a, b in zip(t, t[1:]) if b - a > 1.5 * period]
        assert [(g.stream, g.start_ns, g.end_ns, g.missing) for g in rec.gaps if g.stream == stream] == gaps
    return None


# ------------------------------------------------------------------------------ the CLI


NON_FINITE = re.compile(r"(?<![\w.])[-+]?(nan|inf|infinity)(?![\w])", re.IGNORECASE)


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def check_cli(root: Path, error: RecordingError | None, tum_dir: Path) -> None:
    """`refrec info` and `refrec replay --estimators pdr` (and fused on a walk without a camera,
    where it runs on the vlp0 fixes in a few ms): exit 0 without a non-finite number on stdout
    or in the TUM files, or exit 2 with the reader's error as the one stderr line."""
    shutil.rmtree(tum_dir, ignore_errors=True)
    estimators = ["pdr"] if (root / "mav0/cam0").exists() else ["pdr", "fused"]
    replay = ["replay", str(root), "--estimators", ",".join(estimators), "--no-progress", "--tum-dir", str(tum_dir)]
    for argv in (["info", str(root)], replay):
        rc, out, err = run_cli(argv)
        assert "Traceback" not in err and "Warning" not in err, err
        if error is None and argv[0] == "replay" and rc == 2:  # (a valid file the VLP cannot use: a frame rate,
            lines = err.strip().splitlines()  # exposure or line time that hides LEDs; one line naming both files)
            assert len(lines) == 1 and "np." not in lines[0], err
            assert lines[0].startswith(f"refrec replay: error: {root / 'mav0/cam0/sensor.yaml'}:"), err
            assert f" in {root / 'room.yaml'}" in lines[0], err
            return
        if error is None:
            assert rc == 0, err
            assert not NON_FINITE.search(out.replace(str(root), "")), out
        else:
            assert rc == 2 and err.strip().splitlines() == [f"refrec {argv[0]}: error: {error}"], err
            assert "error" not in out
    if error is None:
        for name in estimators:
            tum = (tum_dir / f"{name}.tum").read_text()
            rows = [line.split() for line in tum.splitlines() if not line.startswith("#")]
            assert rows and all(len(r) == 8 for r in rows)
            assert np.isfinite(np.array(rows, dtype=float)).all(), tum


# ------------------------------------------------------------------------------ CSV corruptions


def corrupt_csv(text: str, kind: str, row_pick: int, col_pick: int, cut_pick: int, garbage: str,
                timestamp: int = 0) -> str:
    lines = text.split("\n")  # (line 1 the header, the last one empty: the writer ends with a newline)
    rows = list(range(1, len(lines) - 1))
    i = rows[row_pick * len(rows) // 1000]
    cells = lines[i].split(",")
    col = col_pick * len(cells) // 1000
    if kind == "truncate":
        lines[i] = lines[i][:1 + cut_pick * (len(lines[i]) - 1) // 1000]  # (at least one character stays)
    elif kind == "garbage":
        cells[col] = garbage
        lines[i] = ",".join(cells)
    elif kind == "timestamp":  # (an integer drawn over the whole int64 range and just beyond)
        cells[0] = str(timestamp)
        lines[i] = ",".join(cells)
    elif kind == "unicode space":  # (Unicode whitespace around a cell reads like a space; not a line end)
        n = len(UNICODE_SPACES)
        cells[col] = UNICODE_SPACES[cut_pick % n] + cells[col] + UNICODE_SPACES[row_pick % n]
        lines[i] = ",".join(cells)
    elif kind == "repeat timestamp":
        i = rows[1 + row_pick * (len(rows) - 1) // 1000]
        lines[i] = ",".join([lines[i - 1].split(",")[0]] + lines[i].split(",")[1:])
    elif kind == "swap rows":
        i = rows[row_pick * (len(rows) - 1) // 1000]
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
    elif kind == "header cut":  # (the '#' stays)
        lines[0] = lines[0][:1 + cut_pick * (len(lines[0]) - 1) // 1000]
    elif kind == "blank or comment line":  # (both allowed anywhere after the header)
        lines.insert(i + (col_pick % 2), "# a note" if cut_pick % 2 else "   ")
    elif kind == "cell too few":
        lines[i] = ",".join(cells[:col] + cells[col + 1:])
    elif kind == "cell too many":
        lines[i] = ",".join(cells[:col] + ["0.5"] + cells[col:])
    return "\n".join(lines)


def dress(text: str, bom: bool, crlf: bool, blank_tail: bool, no_final_newline: bool) -> bytes:
    """The variants RECORDING.md's reader accepts as the same file."""
    if no_final_newline:
        text = text.rstrip("\n")
    if blank_tail:
        text += "\n\n   \n\t\n"
    if crlf:
        text = text.replace("\n", "\r\n")
    return (b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8")


@settings(max_examples=500, **SETTINGS)
@given(rel=st.sampled_from(sorted(CSVS)),
       kind=st.sampled_from(["truncate", "garbage", "garbage", "repeat timestamp", "swap rows", "cell too few",
                             "cell too many", "timestamp", "unicode space", "header cut",
                             "blank or comment line", "none"]),
       row_pick=picks, col_pick=picks, cut_pick=picks,
       garbage=cells, timestamp=st.integers(INT64_MIN - 1, INT64_MAX + 1), bom=st.booleans(), crlf=st.booleans(),
       blank_tail=st.booleans(),
       no_final_newline=st.booleans(), cli=st.integers(0, 4), without_camera=st.booleans())
def test_corrupted_csv_reads_exactly_or_names_the_first_bad_line(base: Path, imu_only: Path, rel, kind, row_pick,
                                                                 col_pick, cut_pick, garbage, timestamp, bom, crlf,
                                                                 blank_tail, no_final_newline, cli, without_camera):
    root = imu_only if without_camera and "cam0" not in rel else base
    text = (root / rel).read_text(encoding="utf-8")
    bad = corrupt_csv(text, kind, row_pick, col_pick, cut_pick, garbage, timestamp)
    want = expected_table(bad, rel, root)
    if kind in ("repeat timestamp", "swap rows", "cell too few", "cell too many"):
        assert want[0] == "bad"  # (the oracle agrees that these always break a rule)
    if kind in ("unicode space", "blank or comment line", "none"):
        assert want[0] == "ok"  # (and that these never do)
    event(f"csv {kind}: {want[0]}")
    with mutated(root, rel, dress(bad, bom, crlf, blank_tail, no_final_newline)) as path:
        error = check_read(root, path, want)
        if cli == 0:  # the CLI on a fifth of the examples (the same reader; about 30 ms each)
            check_cli(root, error, base.parent / "tum")


# ------------------------------------------------------------------------------ YAML corruptions

# (file, key, category, required): categories "pos" number > 0, "nonneg" number >= 0, "num" any
# number, "int" any integer, "four" the integer 4, "vec" list of numbers, "choice" one of fixed
# words, "free" any text (a warning when unknown), "map" a mapping.  Keys inside flow mappings are found on their line.
YAML_KEYS = [
    ("mav0/imu0/sensor.yaml", "sensor_type", "choice", True),
    ("mav0/imu0/sensor.yaml", "rate_hz", "pos", True),
    ("mav0/imu0/sensor.yaml", "gyroscope_noise_density", "nonneg", True),
    ("mav0/imu0/sensor.yaml", "gyroscope_random_walk", "nonneg", True),
    ("mav0/imu0/sensor.yaml", "accelerometer_noise_density", "nonneg", True),
    ("mav0/imu0/sensor.yaml", "accelerometer_random_walk", "nonneg", True),
    ("mav0/imu0/sensor.yaml", "T_BS", "map", True),
    ("mav0/imu0/sensor.yaml", "rows", "four", True),
    ("mav0/imu0/sensor.yaml", "data", "vec", True),
    ("mav0/cam0/sensor.yaml", "sensor_type", "choice", True),
    ("mav0/cam0/sensor.yaml", "rate_hz", "pos", True),
    ("mav0/cam0/sensor.yaml", "resolution", "vec", True),
    ("mav0/cam0/sensor.yaml", "camera_model", "choice", True),
    ("mav0/cam0/sensor.yaml", "intrinsics", "vec", True),
    ("mav0/cam0/sensor.yaml", "distortion_model", "choice", True),
    ("mav0/cam0/sensor.yaml", "distortion_coefficients", "vec", True),
    ("mav0/cam0/sensor.yaml", "T_BS", "map", True),
    ("mav0/cam0/sensor.yaml", "cols", "four", True),
    ("mav0/cam0/sensor.yaml", "exposure_s", "pos", False),
    ("mav0/cam0/sensor.yaml", "line_time_s", "nonneg", False),
    ("mav0/cam0/sensor.yaml", "tone_curve", "choice", False),
    ("room.yaml", "frame", "choice", False),
    ("room.yaml", "ceiling_height_m", "pos", True),
    ("room.yaml", "floor_bounds_m", "vec", True),
    ("room.yaml", "id", "int", True),
    ("room.yaml", "position_m", "vec", True),
    ("room.yaml", "frequency_hz", "pos", True),
    ("room.yaml", "power", "pos", False),
    ("room.yaml", "lambertian_m", "nonneg", False),
    ("room.yaml", "phase_rad", "num", False),
    ("room.yaml", "default", "free", False),
    ("room.yaml", "material", "free", True),
    ("room.yaml", "polygon_m", "vec", True),
]
# Values of the wrong type for every category (none of them a valid number, list or word here).
WRONG_TYPE = ["abc", "[1, 2, 3, 4, 5, 6]", "{a: 1}", "true", "2.5", "-7", "2020-13-45", "2021-02-03",
              "1" + "0" * 400, "-1" + "0" * 400, ".nan", ".inf", "-.inf", "1e999", "{[1]: 2}", "''", "[]",
              "[1, .nan, 3]", "[1, 1" + "0" * 400 + "]"]
VALID_KEY = {"exposure_s": set()}  # (2.5 s is longer than the frame period)
VALID_FOR = {"pos": {"2.5"}, "nonneg": {"2.5"}, "num": {"2.5", "-7"}, "free": {"abc", "''"},
             "int": {"-7", "1" + "0" * 400, "-1" + "0" * 400}}  # (any integer is an id: see the report)


def value_span(line: str, key: str, occurrence: int) -> tuple[int, int, int] | None:
    """(start of the key, start of the value, end of the value) of ``key: value`` on ``line``
    (block or flow style; the value ends at a ',' or '}' outside brackets, or at a comment)."""
    starts = [m.start() for m in re.finditer(rf"(?<![\w])({re.escape(key)}): ", line)]
    if len(starts) <= occurrence:
        return None
    k = starts[occurrence]
    v = k + len(key) + 2
    depth, j = 0, v
    while j < len(line):
        c = line[j]
        if c in "[{":
            depth += 1
        elif c in "]}":
            if depth == 0:
                break
            depth -= 1
        elif depth == 0 and (c == "," or (c == "#" and line[j - 1] == " ")):
            break
        j += 1
    return k, v, len(line[:j].rstrip()) if j < len(line) else len(line.rstrip())


def yaml_places(root: Path, rel: str, key: str) -> list[tuple[int, int, int, int]]:
    """(line index, key start, value start, value end) of every ``key:`` in the file."""
    out = []
    for i, line in enumerate((root / rel).read_text().split("\n")):
        if line.lstrip().startswith("#"):
            continue
        n = 0
        while (span := value_span(line, key, n)) is not None:
            out.append((i, *span))
            n += 1
    return out


def remove_key(line: str, k: int, end: int) -> str:
    """``line`` without the item ``key: value`` that starts at k and ends at end."""
    before, after = line[:k], line[end:]
    if before.strip() == "":  # a block key: an empty line keeps the other lines' numbers
        return ""
    if before.rstrip().endswith("{"):  # the first item of a flow mapping: "{key: value, " goes
        return before + after.lstrip().removeprefix(",").lstrip()
    return before.rstrip().removesuffix(",") + after  # (", key: value" inside a flow mapping)


def negatives(category: str, key: str, value: str) -> list[tuple[str, bool]]:
    """(replacement, must fail) for the range checks of ``key``."""
    if key == "rate_hz":  # (> 0, and at most MAX_IMU_RATE_HZ / MAX_CAMERA_RATE_HZ: beyond both here)
        return [("-2.5", True), ("0", True), ("-0.0", True), ("1e300", True), ("100001", True)]
    if category == "pos":
        return [("-2.5", True), ("0", True), ("-0.0", True)]
    if category == "nonneg":
        return [("-2.5", True), ("0", False), ("1e-300", False)]
    if key == "intrinsics":
        return [("[-50.0, 50.0, 31.5, 17.5]", True), ("[50.0, 0, 31.5, 17.5]", True)]
    if key == "position_m":
        return [("[1.0, 0.5, -2.6]", True), ("[1.0, 0.5, 0]", True), ("[-1.0, -0.5, 2.6]", False)]
    if key == "resolution":
        return [("[-64, 36]", True), ("[64, 0]", True), ("[64.5, 36]", True)]
    if key == "floor_bounds_m":
        return [("[[4.0, 0.0], [0.0, 4.0]]", True), ("[[-4.0, -4.0], [4.0, 4.0]]", False)]
    if category == "num":
        return [("-2.5", False)]
    return []


@settings(max_examples=500, **SETTINGS)
@given(spec=st.sampled_from(YAML_KEYS),
       kind=st.sampled_from(["remove", "wrong type", "wrong type", "range", "duplicate", "unknown key"]),
       pick=picks, wrong=st.sampled_from(WRONG_TYPE), crlf=st.booleans(), bom=st.booleans(),
       cli=st.integers(0, 4))
def test_corrupted_yaml_names_the_key_and_its_line(base: Path, spec, kind, pick, wrong, crlf, bom, cli):
    rel, key, category, required = spec
    places = yaml_places(base, rel, key)
    assert places, (rel, key)
    i, k, v, end = places[pick * len(places) // 1000]
    lines = (base / rel).read_text().split("\n")
    line = lines[i]
    if kind == "remove":
        lines[i] = remove_key(line, k, end)
        must_fail = required
        where = None  # (a missing key: the line of the mapping that lacks it)
    elif kind == "wrong type":
        lines[i] = line[:v] + wrong + line[end:]
        must_fail = wrong not in VALID_KEY.get(key, VALID_FOR.get(category, set()))
        where = i + 1
    elif kind == "duplicate":  # (the same key twice in one mapping: an error on the second)
        if line[:k].strip() == "":
            lines.insert(i + 1, line)
            where = i + 2
        else:
            lines[i] = line[:end] + ", " + line[k:end] + line[end:]
            where = i + 1
        must_fail = True
    elif kind == "unknown key":  # (a typo or a newer writer's key: read, with a warning naming it)
        if line[:k].strip() == "":
            lines.insert(i + 1, line[:k] + "zz_" + line[k:])
            where = i + 2
        else:
            lines[i] = line[:end] + ", zz_" + line[k:end] + line[end:]
            where = i + 1
        must_fail = False
    else:
        options = negatives(category, key, line[v:end])
        assume(options)  # (no range rule for this key: another draw)
        replacement, must_fail = options[pick * len(options) // 1000]
        lines[i] = line[:v] + replacement + line[end:]
        where = i + 1
    text = "\n".join(lines)
    data = (b"\xef\xbb\xbf" if bom else b"") + (text.replace("\n", "\r\n") if crlf else text).encode("utf-8")
    with mutated(base, rel, data) as path:
        try:
            rec = read_recording(base)
        except RecordingError as err:
            assert must_fail, f"refused a valid value: {err} ({lines[i]!r})"
            assert err.path == path and "\n" not in str(err), str(err)
            if where is not None:
                assert err.line == where, f"{err} (the value is on line {where}: {lines[i]!r})"
                if kind == "duplicate":
                    assert err.problem == f"duplicate key '{key}'", str(err)
                elif not wrong.startswith(("{[", "2020-13")) or kind == "range":  # (those are YAML's own errors)
                    assert re.search(rf"(?<![\w]){key}(?![\w])", err.problem), str(err)  # (the key, or 'key.inner')
            else:
                assert "missing required key '" in err.problem and f"{key}'" in err.problem, str(err)
                assert err.line is not None and 1 <= err.line <= len(lines)
            error = err
            event(f"yaml {kind}: error")
        else:
            assert not must_fail, f"read {lines[i]!r} without a word"
            event(f"yaml {kind}: read")
            if category == "free" and kind == "wrong type":  # (an unknown material: read, with a warning on its line)
                assert any(w.startswith(f"{path}:{where}: material ") for w in rec.warnings), rec.warnings
            if kind == "unknown key":
                assert [w for w in rec.warnings if f"zz_{key}" in w] == [
                    w for w in rec.warnings if w.startswith(f"{path}:{where}: unknown key '") and w.endswith(
                        f"zz_{key}' (ignored)")] != [], rec.warnings
            error = None
            _assert_finite_models(rec)
        if cli == 0:
            check_cli(base, error, base.parent / "tum")


def _assert_finite_models(rec) -> None:
    """Every number read from the three YAML files is finite."""
    m = rec.imu_model
    assert np.isfinite([m.rate_hz, m.gyroscope_noise_density, m.gyroscope_random_walk, m.accelerometer_noise_density,
                        m.accelerometer_random_walk]).all() and np.isfinite(m.T_body_from_imu).all()
    c = rec.camera
    assert np.isfinite([c.rate_hz, c.line_time_s, c.exposure_s if c.exposure_s is not None else 0.0]).all()
    assert np.isfinite(c.intrinsics).all() and np.isfinite(c.distortion).all()
    assert np.isfinite(c.T_body_from_camera).all()
    r = rec.room
    assert np.isfinite(r.ceiling_height_m) and np.isfinite(r.floor_bounds_m).all()
    for led in r.leds:
        assert np.isfinite(led.position_m).all() and np.isfinite(led.frequency_hz)
        assert all(x is None or np.isfinite(x) for x in (led.power, led.lambertian_m, led.phase_rad))
    for zone in r.zones:
        assert np.isfinite(zone.polygon_m).all()


# ------------------------------------------------------------------------------ regressions
# The examples that failed the properties above before session 15's fixes (each was a
# traceback, a wrong line or an unreported gap).


def test_regression_impossible_yaml_date_is_an_error_line(base: Path) -> None:
    """`rate_hz: 2020-13-45` resolves as a YAML 1.1 date: datetime's "ValueError: month must be
    in 1..12" escaped as a traceback (yamlio.load_yaml)."""
    rel = "mav0/imu0/sensor.yaml"
    text = (base / rel).read_text()
    with mutated(base, rel, text.replace("rate_hz: 200", "rate_hz: 2020-13-45").encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert str(info.value) == f"{path}:2: '2020-13-45' is not a valid date (month must be in 1..12)"
        check_cli(base, info.value, base.parent / "tum")
    with mutated(base, rel, text.replace("rate_hz: 200", "rate_hz: 2021-02-03").encode()) as path:  # a real date
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert str(info.value) == f"{path}:2: 'rate_hz': expected a number, got datetime.date(2021, 2, 3)"


def test_regression_integer_beyond_the_float_range_is_an_error_line(base: Path) -> None:
    """An integer of 401 digits in a number or a list of numbers: float() raised OverflowError
    (Fields.number, as_vector), a traceback."""
    huge = "1" + "0" * 400
    cases = [("mav0/imu0/sensor.yaml", "rate_hz: 200", f"rate_hz: {huge}", 2, "'rate_hz'"),
             ("room.yaml", "[1.0, 0.5, 2.6]", f"[1.0, 0.5, {huge}]", 5, "'leds[0].position_m'"),
             ("mav0/cam0/sensor.yaml", "[50.0, 50.0, 31.5, 17.5]", f"[-{huge}, 50.0, 31.5, 17.5]", 6, "'intrinsics'")]
    for rel, old, new, line, name in cases:
        text = (base / rel).read_text()
        assert old in text
        with mutated(base, rel, text.replace(old, new).encode()) as path:
            with pytest.raises(RecordingError) as info:
                read_recording(base)
            assert str(info.value) == f"{path}:{line}: {name}: number beyond the floating-point range"


def test_regression_list_as_a_yaml_key_is_an_error_line(base: Path) -> None:
    """`power: {[1]: 2}`: a flow sequence as a mapping key was "TypeError: unhashable type: 'list'"."""
    rel = "room.yaml"
    text = (base / rel).read_text()
    with mutated(base, rel, text.replace("power: 1.5", "power: {[1]: 2}").encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert str(info.value) == f"{path}:5: a list or mapping cannot be a key"


@pytest.mark.parametrize("separator", ["\x85", "\u2028", "\x0c", "\x1e"])
def test_regression_unicode_line_separator_in_a_cell_keeps_the_line_numbers(base: Path, separator: str) -> None:
    """str.splitlines also splits at NEL, LINE SEPARATOR, form feed, ...: a cell "1<NEL>2" became
    two lines, the message said "missing column" there, and every later line number was one too
    far.  Now only newlines end a line: the cell is not a number, on its own line, and a later
    problem keeps its line."""
    rel = "mav0/imu0/data.csv"
    lines = (base / rel).read_text().split("\n")
    cells = lines[3].split(",")
    cells[2] = f"1{separator}2"
    lines[3] = ",".join(cells)
    with mutated(base, rel, "\n".join(lines).encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert str(info.value) == f"{path}:4: {f'1{separator}2'!r} in column 'w_RS_S_y [rad s^-1]' is not a number"
    cells[2] = f"0.25{separator}"  # trailing Unicode whitespace: read like a trailing space ...
    lines[3] = ",".join(cells)
    later = lines[9].split(",")
    later[4] = "x"  # ... and the next problem is named on its own line, 10
    lines[9] = ",".join(later)
    with mutated(base, rel, "\n".join(lines).encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert (info.value.line, info.value.problem) == (10, "'x' in column 'a_RS_S_x [m s^-2]' is not a number")
    with mutated(base, rel, "\n".join(lines[:9] + lines[10:]).encode()):
        rec = read_recording(base)
        assert rec.imu.gyro_rad_s[2, 1] == 0.25 and len(rec.imu) == 36


def test_regression_gap_longer_than_int64_is_reported(base: Path) -> None:
    """An IMU timestamp of -2**63 ns before 1.005 s: np.diff wrapped round in int64, the step
    came out negative and the 292-year hole was not reported (recording._gaps); `refrec info`'s
    rate came from the same wrapped steps."""
    rel = "mav0/imu0/data.csv"
    lines = (base / rel).read_text().split("\n")
    lines[1] = ",".join([str(INT64_MIN)] + lines[1].split(",")[1:])
    with mutated(base, rel, "\n".join(lines).encode()):
        rec = read_recording(base)
        step = 1_005_000_000 - INT64_MIN  # 2**63 + 1.005e9 ns, beyond int64
        assert [(g.stream, g.start_ns, g.end_ns, g.missing) for g in rec.gaps] == [
            ("imu0", INT64_MIN, 1_005_000_000, round(step / 5e6) - 1), ("imu0", 1_095_000_000, 1_115_000_000, 3)]
        assert rec.gaps[0].missing == 1_844_674_407_571
        rc, out, err = run_cli(["info", str(base)])
        assert rc == 0 and "imu0: 1844674407571 missing between -9223372036854775808 and 1005000000 ns" in out


def test_regression_huge_quaternion_component_is_the_error_line_alone(base: Path) -> None:
    """q_RS_w = 1e300 in the ground truth: np.linalg.norm overflowed and numpy printed a
    RuntimeWarning (two lines on stderr) before the error line."""
    rel = "mav0/state_groundtruth_estimate0/data.csv"
    lines = (base / rel).read_text().split("\n")
    cells = lines[2].split(",")
    cells[4] = "1e300"
    lines[2] = ",".join(cells)
    with mutated(base, rel, "\n".join(lines).encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)  # (a RuntimeWarning is an error in this file: pytestmark)
        assert str(info.value) == f"{path}:3: quaternion norm inf is not 1"


@pytest.mark.parametrize("rel, column, value, words", [
    ("mav0/vlp0/data.csv", 4, "1e300", "sigma 1e+300 m is beyond any room"),
    ("mav0/vlp0/data.csv", 1, "-1e200", "position 1e+200 m is beyond any room"),
    ("mav0/waypoints0/data.csv", 1, "1e300", "position 1e+300 m is beyond any room"),
    ("mav0/state_groundtruth_estimate0/data.csv", 3, "1e300", "position 1e+300 m is beyond any room")])
def test_regression_coordinates_beyond_any_room_are_an_error_line(imu_only: Path, rel, column, value, words) -> None:
    """A vlp0 sigma of 1e300 m on a walk without a camera: `refrec replay --estimators fused`
    squared it to an infinite covariance and died on "ValueError: Found zero norm quaternions"
    (a traceback); a position of 1e200 m gave overflow RuntimeWarnings in the gate, and a
    waypoint of 1e300 m became the PDR track's start.  Now the reader says so (1e9 m at most)."""
    with one_cell(imu_only, rel, 2, column, value) as (path, put):
        with pytest.raises(RecordingError) as info:
            read_recording(imu_only)
        assert str(info.value) == f"{path}:3: {words} (at most 1e+09 m per axis)"
        check_cli(imu_only, info.value, imu_only.parent / "tum")
        put("-1e9" if column != 4 else "1e9")  # (the bound itself is read, and replayed)
        check_cli(imu_only, None, imu_only.parent / "tum")


def test_regression_frame_name_that_does_not_print_stays_on_one_line(base: Path) -> None:
    """A cam0/data.csv name "0<form feed>0": "frame file cam0/data/0\\x0c0 is missing" went out
    raw and the terminal (and any line reader) saw two lines; now the name is quoted."""
    rel = "mav0/cam0/data.csv"
    lines = (base / rel).read_text().split("\n")
    lines[1] = lines[1].split(",")[0] + ",0\x0c0"
    with mutated(base, rel, "\n".join(lines).encode()) as path:
        with pytest.raises(RecordingError) as info:
            read_recording(base)
        assert str(info.value) == f"{path}:2: frame file cam0/data/'0\\x0c0' is missing"
        check_cli(base, info.value, base.parent / "tum")


ALIAS_TAIL = ("the camera VLP cannot measure these LEDs' flicker, and every estimator uses its fixes (the PDR-only "
              "track, --estimators pdr, starts at the first one)")


def pdr_replay_with_camera_key(base: Path, old: str, new: str, key: str, value: float):
    """(cam0/sensor.yaml's path, exit status, stderr) of a PDR-only replay with ``old`` replaced
    by ``new`` in that file (a valid file: the reader takes ``key`` = ``value``), restored after."""
    rel = "mav0/cam0/sensor.yaml"
    text = (base / rel).read_text()
    with mutated(base, rel, text.replace(old, new).encode()) as path:
        assert getattr(read_recording(base).camera, key) == value
        rc, out, err = run_cli(["replay", str(base), "--estimators", "pdr", "--no-progress",
                                "--tum-dir", str(base.parent / f"tum-{key}")])
    return path, rc, err


def test_regression_alias_message_prints_plain_numbers(base: Path) -> None:
    """cam0 rate_hz 2.5 (a valid file; at 2.5 fps two LEDs alias to one DFT bin): the replay's one
    error line printed the lists as "[np.float64(101.0), ...]" (vlp/spectrum.py).  Session 16: it
    named no file; now it names the two whose values conflict, cam0/sensor.yaml's rate_hz line
    and the room file's lines of the LEDs that share a bin, and says why a PDR-only replay stops
    too (tools/cmd_replay.led_conflict_message)."""
    path, rc, err = pdr_replay_with_camera_key(base, "rate_hz: 50", "rate_hz: 2.5", "rate_hz", 2.5)
    assert rc == 2 and err.splitlines() == [
        f"refrec replay: error: {path}:3: rate_hz 2.5 conflicts with the frequency_hz of LEDs 0 and 1 in "
        f"{base / 'room.yaml'} (lines 5, 6): LED frequencies [101.0, 106.0, 113.0] Hz alias to bins "
        f"[20.0, 20.0, 10.0] closer than one bin at 2.5 fps, N = 50 (N = vlp.window_frames); {ALIAS_TAIL}"]


def test_regression_alias_with_a_room_file_names_that_file_and_its_led(base: Path, tmp_path: Path) -> None:
    """`--room` with an LED at 100 Hz, which a 50-fps camera sees at DC: the message names the
    --room file and that LED's line (its id 2, the third LED), not the recording's room.yaml."""
    room = tmp_path / "calibrated.yaml"
    room.write_text((base / "room.yaml").read_text().replace("frequency_hz: 113", "frequency_hz: 100"))
    rc, out, err = run_cli(["replay", str(base), "--room", str(room), "--estimators", "pdr", "--no-progress",
                            "--tum-dir", str(tmp_path / "tum")])
    assert rc == 2 and err.splitlines() == [
        f"refrec replay: error: {base / 'mav0/cam0/sensor.yaml'}:3: rate_hz 50 conflicts with the frequency_hz of "
        f"LED 2 in {room} (line 7): LED frequencies [100.0] Hz alias to DC/Nyquist at 50 fps, N = 50 "
        f"(N = vlp.window_frames); {ALIAS_TAIL}"]
    assert not (tmp_path / "tum").exists()


def test_regression_rolling_shutter_null_names_line_time_and_the_leds(base: Path) -> None:
    """cam0 line_time_s 2.5 (a valid file): across a 32-row POI the rolling shutter nulls the
    101-Hz and 113-Hz flicker.  `refrec replay` said "exposure 0.002 s nulls LED frequencies
    [101. 113.] Hz (sinc zero)": no file, the wrong key (the exposure is not at fault) and numpy's
    print of the list (found by session 16's tightened ``check_cli``).  Now it names line_time_s's
    line and the two LEDs' lines."""
    text = (base / "mav0/cam0/sensor.yaml").read_text()
    old = re.search(r"^line_time_s: .*$", text, flags=re.M).group(0)
    path, rc, err = pdr_replay_with_camera_key(base, old, "line_time_s: 2.5", "line_time_s", 2.5)
    assert rc == 2 and err.splitlines() == [
        f"refrec replay: error: {path}:11: line_time_s 2.5 conflicts with the frequency_hz of LEDs 0 and 2 in "
        f"{base / 'room.yaml'} (lines 5, 7): line time 2.5 s over 32-row POIs nulls LED frequencies "
        f"[101.0, 113.0] Hz (sinc zero) (POI rows = vlp.poi_size_px); {ALIAS_TAIL}"]


def test_regression_calibrate_names_the_files_of_an_led_conflict(base: Path) -> None:
    """`refrec calibrate` on the same valid file (2.5 fps: two LEDs on one bin) printed the VLP
    library's message, which names no file (session 16); it now names both as the replay does."""
    rel = "mav0/cam0/sensor.yaml"
    text = (base / rel).read_text()
    with mutated(base, rel, text.replace("rate_hz: 50", "rate_hz: 2.5").encode()) as path:
        out = base.parent / "cal-alias.yaml"
        rc, _, err = run_cli(["calibrate", str(base), "--out", str(out)])
        assert rc == 2 and err.splitlines() == [
            f"refrec calibrate: error: {path}:3: rate_hz 2.5 conflicts with the frequency_hz of LEDs 0 and 1 in "
            f"{base / 'room.yaml'} (lines 5, 6): LED frequencies [101.0, 106.0, 113.0] Hz alias to bins "
            f"[20.0, 20.0, 10.0] closer than one bin at 2.5 fps, N = 50 (N = vlp.window_frames); the LEDs' "
            "amplitudes cannot be measured, so nothing is calibrated"]
        assert not out.exists()


@pytest.mark.parametrize("rel, bound, sensor", [("mav0/imu0/sensor.yaml", MAX_IMU_RATE_HZ, "IMU"),
                                                ("mav0/cam0/sensor.yaml", MAX_CAMERA_RATE_HZ, "camera")])
def test_regression_rate_beyond_any_sensor_is_an_error_line(base: Path, rel, bound, sensor) -> None:
    """`rate_hz: 1e300` was read, and the gap check divided every step by its 1e-291 ns period:
    `refrec info` listed each IMU step as a gap of 5e297 missing samples.  Now a rate beyond
    MAX_IMU_RATE_HZ (1e5) / MAX_CAMERA_RATE_HZ (1e4) is the key's error line (this reader's
    extension of RECORDING.md); the bound itself is read."""
    text = (base / rel).read_text()
    old = re.search(r"^rate_hz: .*$", text, flags=re.M).group(0)
    line = text[:text.index(old)].count("\n") + 1
    for value, shown in (("1e300", "1e+300"), (repr(bound * (1 + 1e-12)), f"{bound * (1 + 1e-12):g}")):
        with mutated(base, rel, text.replace(old, f"rate_hz: {value}").encode()) as path:
            with pytest.raises(RecordingError) as info:
                read_recording(base)
            assert str(info.value) == (f"{path}:{line}: 'rate_hz': {shown} Hz is beyond any {sensor} "
                                       f"(at most {bound:g} Hz)")
            check_cli(base, info.value, base.parent / "tum")
    at_bound = text.replace(old, f"rate_hz: {bound:g}")
    at_bound = re.sub(r"^exposure_s:.*$\n", "", at_bound, flags=re.M)  # (2 ms is longer than 0.1 ms frames)
    with mutated(base, rel, at_bound.encode()):
        rec = read_recording(base)
        assert (rec.imu_model if sensor == "IMU" else rec.camera).rate_hz == bound
        stream, t = ("imu0", rec.imu.t_ns.tolist()) if sensor == "IMU" else ("cam0", rec.frames.t_ns.tolist())
        period = 1e9 / bound  # (every 5-ms / 20-ms step is a gap at this rate: 499 / 199 missing, the hole 1999)
        assert [(g.start_ns, g.end_ns, g.missing) for g in rec.gaps if g.stream == stream] == [
            (a, b, round((b - a) / period) - 1) for a, b in zip(t, t[1:])]


@pytest.mark.parametrize("column, bound, words", [
    (8, MAX_VELOCITY_M_S, "velocity 1e+300 m/s is beyond any vehicle (at most 100000 m/s per axis)"),
    (12, MAX_GYRO_RAD_S, "gyroscope bias 1e+300 rad/s is beyond any IMU (at most 1000 rad/s per axis)"),
    (16, MAX_ACCEL_M_S2, "accelerometer bias 1e+300 m/s^2 is beyond any IMU (at most 10000 m/s^2 per axis)")])
def test_regression_groundtruth_velocity_and_bias_beyond_bounds_are_an_error_line(imu_only: Path, column, bound,
                                                                                    words) -> None:
    """The ground truth's velocity and bias columns had no bound while its positions had
    MAX_POSITION_M: 1e300 m/s was read without a word.  Now they are bounded as the positions
    (``csvio.check_within``): MAX_VELOCITY_M_S, and the IMU's own bounds for its biases."""
    rel = "mav0/state_groundtruth_estimate0/data.csv"
    with one_cell(imu_only, rel, 4, column, "-1e300") as (path, put):
        with pytest.raises(RecordingError) as info:
            read_recording(imu_only)
        assert str(info.value) == f"{path}:5: {words}"
        check_cli(imu_only, info.value, imu_only.parent / "tum")
        put(repr(-bound))  # (the bound itself is read)
        g = read_recording(imu_only).groundtruth
        values = np.hstack([g.v_m_s, g.bias_gyro_rad_s, g.bias_accel_m_s2])
        assert values[3, column - 8] == -bound and np.count_nonzero(values) == 1


@pytest.mark.parametrize("key, default", [("exposure_s", None), ("line_time_s", 0.0), ("tone_curve", "linear")])
def test_regression_null_for_an_optional_key_reads_as_absent(base: Path, key, default) -> None:
    """RECORDING.md's optional cam0 keys given as `null` (YAML's "no value"): exposure_s read as
    absent, line_time_s and tone_curve were "expected a number / text, got None"; each now takes
    its default, as when the key is left out (datasets.yamlio.Fields)."""
    rel = "mav0/cam0/sensor.yaml"
    text = (base / rel).read_text()
    assert re.search(rf"^{key}:", text, flags=re.M)
    with mutated(base, rel, re.sub(rf"^{key}:.*$", f"{key}: null", text, flags=re.M).encode()):
        assert getattr(read_recording(base).camera, key) == default
    with mutated(base, rel, re.sub(rf"^{key}:.*$\n", "", text, flags=re.M).encode()):
        assert getattr(read_recording(base).camera, key) == default
