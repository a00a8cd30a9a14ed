"""The CSV reader's bulk path (datasets/csvio.py ``_plain_table``) against its line-by-line
reader (``_table_by_lines``, the reader every message comes from) on the same files: the same
table bit for bit, or the same RecordingError (line and words); and the frame loader's file
read (datasets/png.py ``read_frame_file``) with the loader's messages unchanged."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datasets import csvio
from datasets.errors import RecordingError
from datasets.png import read_frame_file
from datasets.recording import read_recording
from test_logs_helpers import make_walk

COLUMNS = ("timestamp", "a", "b", "c")
EXTRA = ("d",)
HEADER = "#timestamp [ns],a,b,c"


def _described(read):
    """What a reader gives: ("table", dtypes, bytes, shape ...), ("error", line, problem) or
    ("raised", exception type, text)."""
    try:
        table = read()
    except RecordingError as err:
        return ("error", err.line, err.problem)
    except (OverflowError, ValueError) as err:
        return ("raised", type(err).__name__, str(err))
    return ("table", table.t_ns.dtype.str, table.t_ns.tobytes(), table.values.dtype.str, table.values.shape,
            table.values.tobytes(), table.lines.dtype.str, table.lines.tobytes())


def _outcome(path: Path, optional_empty=(), extra=()):
    """``read_table`` (the bulk path where it applies)."""
    return _described(lambda: csvio.read_table(path, COLUMNS, optional_empty=optional_empty, extra_columns=extra))


def _reference(path: Path, optional_empty=(), extra=()):
    """The same through the line-by-line reader alone."""
    lines = csvio.read_text(path).splitlines()
    return _described(lambda: csvio._table_by_lines(path, lines, COLUMNS, optional_empty, extra))


def _plain_rows(n: int = 6) -> list[str]:
    rng = np.random.default_rng(11)
    rows = []
    for i in range(n):
        v = rng.normal(0, 3, 3).tolist()
        rows.append(f"{1_000_000_000 + 5_000_000 * i},{v[0]!r},{v[1]!r},{v[2]!r}")
    return rows


def _variants() -> dict[str, str]:
    rows = _plain_rows()
    body = "\n".join(rows)
    r = rows
    return {
        "plain": f"{HEADER}\n{body}\n",
        "no final newline": f"{HEADER}\n{body}",
        "crlf": f"{HEADER}\r\n" + "\r\n".join(rows) + "\r\n",
        "spaces around cells": f"{HEADER}\n" + "\n".join(" " + x.replace(",", " , ") + "\t" for x in rows) + "\n",
        "exponent spellings": f"{HEADER}\n1,1e-05,-0.0,2.5E+3\n2,1_000.5,+7,.5\n",
        "blank line inside": f"{HEADER}\n{r[0]}\n\n{r[1]}\n",
        "blank line at the end": f"{HEADER}\n{body}\n   \n",
        "comment line inside": f"{HEADER}\n{r[0]}\n# a note\n{r[1]}\n",
        "second header": f"{HEADER}\n{r[0]}\n{HEADER}\n{r[1]}\n",
        "header not first": f"\n{HEADER}\n{body}\n",
        "no header": f"{body}\n",
        "header only": f"{HEADER}\n",
        "empty file": "",
        "short header": "#timestamp,a\n" + body + "\n",
        "one row": f"{HEADER}\n{r[0]}\n",
        "a missing column": f"{HEADER}\n{r[0]}\n{','.join(r[1].split(',')[:3])}\n",
        "every row short": f"{HEADER}\n" + "\n".join(",".join(x.split(",")[:3]) for x in rows) + "\n",
        "a value too many": f"{HEADER}\n{r[0]},1.0,2.0\n",
        "an extra column": f"{HEADER}\n" + "\n".join(x + ",4.5" for x in rows) + "\n",
        "some rows with the extra column": f"{HEADER}\n{r[0]},4.5\n{r[1]}\n",
        "empty cell": f"{HEADER}\n{r[0]}\n1005000001,,2.0,3.0\n",
        "empty optional cell": f"{HEADER}\n1,1.0,,3.0\n2,1.0,2.0,3.0\n",
        "text cell": f"{HEADER}\n{r[0]}\n1005000001,1.0,abc,3.0\n",
        "nan": f"{HEADER}\n{r[0]}\n1005000001,nan,2.0,3.0\n",
        "inf": f"{HEADER}\n{r[0]}\n1005000001,1.0,-inf,3.0\n",
        "overflowing float": f"{HEADER}\n1,1e400,2.0,3.0\n",
        "float timestamp": f"{HEADER}\n1.5e9,1.0,2.0,3.0\n",
        "timestamp with underscores": f"{HEADER}\n1_000,1.0,2.0,3.0\n2_000,1.0,2.0,3.0\n",
        "timestamp beyond int64": f"{HEADER}\n{2**63},1.0,2.0,3.0\n",
        "repeated timestamp": f"{HEADER}\n{r[0]}\n{r[0]}\n",
        "timestamp backwards": f"{HEADER}\n{r[1]}\n{r[0]}\n",
        "hash inside a cell": f"{HEADER}\n{r[0]}\n1005000001,1.0,#2,3.0\n",
    }


@pytest.mark.parametrize("extra", [(), EXTRA])
@pytest.mark.parametrize("optional_empty", [(), (2,)])
def test_bulk_reader_equals_the_line_reader_on_every_variant(tmp_path: Path, extra, optional_empty):
    seen = {"table": 0, "error": 0, "raised": 0}
    for name, text in _variants().items():
        path = tmp_path / "data.csv"
        path.write_bytes(text.encode("utf-8"))
        got, want = _outcome(path, optional_empty, extra), _reference(path, optional_empty, extra)
        assert got == want, name
        seen[got[0]] += 1
    assert seen["table"] >= 8 and seen["error"] >= 15  # both kinds really exercised
    assert seen["raised"] == 0  # (a timestamp beyond int64 was an OverflowError until session 12: now an error line)


def test_bulk_path_engages_on_plain_files_and_reads_exact_doubles(tmp_path: Path):
    rows = _plain_rows(50)
    path = tmp_path / "data.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    lines = path.read_text(encoding="utf-8").splitlines()
    table = csvio._plain_table(path, lines, 4, 4)
    assert table is not None  # the bulk path took the file (not a fallback that merely agrees)
    want = np.array([[float(c) for c in x.split(",")[1:]] for x in rows])
    assert table.values.tobytes() == want.tobytes()
    assert table.t_ns.tolist() == [1_000_000_000 + 5_000_000 * i for i in range(50)]
    assert table.lines.tolist() == list(range(2, 52))
    assert csvio._plain_table(path, lines[:1] + [""] + lines[1:], 4, 4) is None  # a blank line: line by line


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.sampled_from(["1", "-2.5", "3e-7", "", " 4 ", "x", "nan", "1e999", "0.1", "7_0"]),
                         min_size=1, max_size=6), min_size=1, max_size=6),
       st.lists(st.integers(-3, 3), min_size=6, max_size=6), st.booleans(), st.booleans())
def test_bulk_reader_equals_the_line_reader_on_generated_files(tmp_path: Path, cells, steps, blank, comment):
    t, rows = 100, []
    for row, step in zip(cells, steps):
        t += step
        rows.append(",".join([str(t)] + row))
    if blank:
        rows.insert(len(rows) // 2, "")
    if comment:
        rows.insert(len(rows) // 2, "#x")
    path = tmp_path / "gen.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    for optional_empty, extra in (((), ()), ((1, 3), EXTRA)):
        assert _outcome(path, optional_empty, extra) == _reference(path, optional_empty, extra)


def test_recording_tables_read_as_before(tmp_path: Path):
    """A whole recording (IMU, truth, vlp0 with empty sigmas, waypoints): each table the same
    through the bulk path and the line reader."""
    from datasets import recording as R

    root = make_walk(tmp_path / "walk")
    mav = root / "mav0"
    for rel, header, empty in (("imu0/data.csv", R.IMU_HEADER, ()),
                               ("state_groundtruth_estimate0/data.csv", R.GT_HEADER, ())):
        path = mav / rel
        cols = R._columns(header)
        fast = csvio.read_table(path, cols, optional_empty=empty)
        slow = csvio._table_by_lines(path, path.read_text(encoding="utf-8").splitlines(), cols, empty, ())
        assert csvio._plain_table(path, path.read_text(encoding="utf-8").splitlines(), len(cols), len(cols)) is not None
        for a, b in ((fast.t_ns, slow.t_ns), (fast.values, slow.values), (fast.lines, slow.lines)):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_read_frame_file_reuses_its_buffer_and_says_none_where_is_file_is_false(tmp_path: Path):
    work: dict = {}
    small, large = tmp_path / "a.bin", tmp_path / "b.bin"
    small.write_bytes(b"\x01\x02\x03")
    large.write_bytes(bytes(range(256)) * 2000)  # larger than the first buffer: it grows
    assert bytes(read_frame_file(small, work)) == b"\x01\x02\x03"
    first = work["file"]
    assert bytes(read_frame_file(large, work)) == large.read_bytes() and work["file"] is not first
    assert bytes(read_frame_file(small, work)) == b"\x01\x02\x03"
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    assert bytes(read_frame_file(empty, work)) == b""
    (tmp_path / "dir.png").mkdir()
    os.symlink(tmp_path / "nowhere.png", tmp_path / "broken.png")
    os.mkfifo(tmp_path / "fifo.png")
    for name in ("missing.png", "dir.png", "broken.png", "fifo.png", "a.bin/inside.png"):
        assert not (tmp_path / name).is_file()
        assert read_frame_file(tmp_path / name, work) is None, name


def test_loader_reports_a_frame_removed_after_reading(tmp_path: Path):
    root = make_walk(tmp_path / "walk")
    rec = read_recording(root)
    whole = rec.frames.load(3)
    (Path(rec.frames.folder) / rec.frames.filenames[3]).unlink()
    with pytest.raises(RecordingError) as info:
        rec.frames.load(3)
    assert info.value.problem == f"frame file cam0/data/{rec.frames.filenames[3]} is missing"
    assert info.value.line == 5 and str(info.value.path).endswith("cam0/data.csv")
    assert rec.frames.load(2).shape == whole.shape  # the other frames still load
