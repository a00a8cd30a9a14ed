"""Every ``python -m`` entry point reports a known error as one line and exit code 2, like
``refrec`` (datasets.errors.run_main): never a traceback."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from datasets.errors import ConfigError, RecordingError, run_main

ROOT = Path(__file__).resolve().parents[1]


def test_run_main_turns_known_errors_into_one_line_and_exit_codes(capsys):
    assert run_main(lambda: None, "prog") == 0
    assert run_main(lambda: 3, "prog") == 3

    def bad_input():
        raise RecordingError(Path("walk/mav0/imu0/data.csv"), "timestamp goes backwards", 12)

    assert run_main(bad_input, "python -m tools.x") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m tools.x: error: walk/mav0/imu0/data.csv") and "12" in err
    assert "timestamp goes backwards" in err and len(err.splitlines()) == 1

    def interrupted():
        raise KeyboardInterrupt

    assert run_main(interrupted, "prog") == 130
    assert capsys.readouterr().err.strip() == "prog: interrupted"
    with pytest.raises(ValueError):  # a bug is not a known error: its traceback stays
        run_main(lambda: int("x"), "prog")
    assert run_main(lambda: (_ for _ in ()).throw(ConfigError("bad key")), "p") == 2


@pytest.mark.parametrize("argv", [
    ["tools.experiments.static6dof", "--methods", "joint_calibrated_gravity_spread5x3_n200_common_mode",
     "--json", "OUT", "--calib-recording", "MISSING"],
    ["tools.real_vlp_eval", "MISSING"],
])
def test_module_entry_point_with_a_missing_input_prints_one_line(tmp_path, argv):
    argv = [str(tmp_path / "out.json") if a == "OUT" else str(tmp_path / "nothing") if a == "MISSING" else a for a in argv]
    run = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr
    assert lines[0].startswith(f"python -m {argv[0]}: error: ") and "nothing" in lines[0]
