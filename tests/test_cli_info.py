"""`refrec info`: the summary of a whole recording, or one error line and exit status 2."""
from __future__ import annotations

from pathlib import Path

from test_datasets_recording import make_recording

from tools.cli import main


def test_info_prints_summary(tmp_path: Path, capsys) -> None:
    root = make_recording(tmp_path / "walk")
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "imu0: 37 samples at 200.00 Hz" in out
    assert "cam0: 5 frames at 50.00 Hz" in out and "64x36, 8-bit" in out
    assert "LED 2: 113 Hz at (3.2, 0.5, 2.6)" in out
    assert "imu0: 3 missing between" in out


def test_info_bad_recording_is_one_line_and_status_2(tmp_path: Path, capsys) -> None:
    root = make_recording(tmp_path / "walk")
    p = root / "mav0/imu0/data.csv"
    lines = p.read_text().splitlines()
    lines[5] = lines[5].replace(",", ",x", 1)
    p.write_text("\n".join(lines) + "\n")
    assert main(["info", str(root)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("refrec info: error: ") and "data.csv:6:" in err[0]
    assert "is not a number" in err[0]
