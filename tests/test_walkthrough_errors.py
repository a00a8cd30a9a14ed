"""A new user's first mistakes (session 15's walkthrough of the docs): each one clear line.

A folder that is not a recording, JSON text given where a file is expected (`--grid '{...}'`,
`--config '{...}'`), a replay that writes nothing, a camera source that does not exist, a camera
that never delivers a frame.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from test_datasets_recording import make_recording

from datasets.errors import ConfigError, RecordingError
from datasets.recording import read_recording
from tools.cli import main


def _one_error_line(captured, command: str) -> str:
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith(f"refrec {command}: error: "), err[0]
    assert "Traceback" not in captured.err
    return err[0]


def test_a_folder_without_mav0_is_not_a_recording(tmp_path: Path, capsys) -> None:
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "README.md").write_text("not a recording\n")
    with pytest.raises(RecordingError) as info:
        read_recording(tmp_path / "notes")
    assert info.value.path == tmp_path / "notes" and info.value.line is None
    assert info.value.problem == "not a recording folder (no mav0/ folder in it)"
    assert main(["replay", str(tmp_path / "notes"), "--tum-dir", str(tmp_path / "d")]) == 2
    line = _one_error_line(capsys.readouterr(), "replay")
    assert line == f"refrec replay: error: {tmp_path / 'notes'}: not a recording folder (no mav0/ folder in it)"
    assert not (tmp_path / "d").exists()


def test_a_file_or_a_missing_log_in_place_of_a_recording(tmp_path: Path, capsys) -> None:
    (tmp_path / "start.json").write_text("{}\n")
    cases = {"start.json": "not a recording folder (a file)", "run.mcap": "no such MCAP file",
             "walk": "not a recording folder (no such directory)"}
    for name, problem in cases.items():
        assert main(["replay", str(tmp_path / name), "--tum-dir", str(tmp_path / "d")]) == 2
        assert _one_error_line(capsys.readouterr(), "replay") == f"refrec replay: error: {tmp_path / name}: {problem}"


def test_json_text_in_place_of_a_file_is_read_as_json(tmp_path: Path, capsys) -> None:
    """`--config '{...}'` and `--grid '{...}'` (the form the help texts show): the text itself is the
    JSON object when no file has that name; its errors name the text and the line."""
    from tools.cmd_replay import read_json_object

    text = '{"pdr.length.pendulum_k": [0.9, 0.95]}'
    (tmp_path / "grid.json").write_text(text)
    lines: dict = {}
    assert read_json_object(text, "grid", "of lists", lines) == read_json_object(
        str(tmp_path / "grid.json"), "grid", "of lists") == {"pdr.length.pendulum_k": [0.9, 0.95]}
    with pytest.raises(ConfigError) as info:
        read_json_object('{"a": [1, 2}', "grid", "of lists")
    assert str(info.value) == '{"a": [1, 2}:1: not JSON (Expecting \',\' delimiter at column 12)'
    with pytest.raises(ConfigError) as info:
        read_json_object(str(tmp_path / "nope.json"), "grid", "of lists")
    assert str(info.value) == f"{tmp_path / 'nope.json'}: cannot read the grid (No such file or directory)"
    root = make_recording(tmp_path / "walk")
    override = '{"pdr_filter": {"max_tilt_error_rad": null}}'
    (tmp_path / "over.json").write_text(override)
    for name, config in (("inline", override), ("file", str(tmp_path / "over.json"))):
        assert main(["replay", str(root), "--estimators", "pdr", "--no-progress", "--config", config,
                     "--tum-dir", str(tmp_path / name)]) == 0
    assert (tmp_path / "inline" / "pdr.tum").read_bytes() == (tmp_path / "file" / "pdr.tum").read_bytes()
    capsys.readouterr()
    assert main(["replay", str(root), "--estimators", "pdr", "--config", '{"pdr_filter": {"nope": 1}}',
                 "--tum-dir", str(tmp_path / "bad")]) == 2
    line = _one_error_line(capsys.readouterr(), "replay")
    assert line.startswith('refrec replay: error: {"pdr_filter": {"nope": 1}}:1: ') and "nope" in line[40:]


def test_a_replay_without_outputs_warns_first(tmp_path: Path, capsys) -> None:
    root = make_recording(tmp_path / "walk")
    assert main(["replay", str(root), "--estimators", "pdr", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines()[-1] == (
        "warning: no --tum-dir, --out or --rrd: the estimates are counted, not written")
    assert "pdr: " in captured.out and "->" not in captured.out
    assert main(["replay", str(root), "--estimators", "pdr", "--no-progress", "--tum-dir", str(tmp_path / "d")]) == 0
    captured = capsys.readouterr()
    assert "counted, not written" not in captured.err
    assert (tmp_path / "d" / "pdr.tum").is_file()


def test_live_with_a_missing_camera_file_is_one_line(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "nope.mp4"
    assert main(["live", "--camera", str(missing), "--imu", "udp://127.0.0.1:0", "--room", "room.yaml",
                 "--camera-model", "sensor.yaml", "--duration", "1"]) == 2
    line = _one_error_line(capsys.readouterr(), "live")
    assert line == f"refrec live: error: --camera {missing}: neither a device index, a URL nor a video file"


def _report(camera: dict | None, rejected: dict) -> SimpleNamespace:
    return SimpleNamespace(
        duration_s=4.0, latency={},
        imu={"processed": 10, "late": 0, "late_threshold_ms": 50.0, "queue_dropped": 0},
        frames={"processed": 0, "queue_dropped": 0, "missing_upstream": 0},
        tracker={"motion": "handheld", "fixes": 0, "filter_inits": 0, "imu_gaps": 0, "frame_gaps": 0},
        extra={"imu_stream": {"rejected_total": sum(rejected.values()), "rejected": rejected},
               "camera": camera, "estimates": 0})


def test_live_summary_names_a_camera_that_sent_nothing() -> None:
    from tools.cmd_live import summary

    text = summary(_report({"source": "http://10.0.0.9:8080/video", "frames": 0, "reconnects": 7}, {}))
    lines = text.splitlines()
    assert lines[1] == "  imu: 10 samples, 0 rejected, 0 late (> 50 ms), 0 dropped by the queue"
    assert ("  camera http://10.0.0.9:8080/video: no frame received (7 re-open attempt(s)): is the URL right "
            "and the camera streaming?") in lines
    text = summary(_report({"source": "0", "frames": 12, "reconnects": 0}, {"bad_json": 2, "late": 0}))
    assert "camera" not in text
    assert text.splitlines()[1] == "  imu: 10 samples, 2 rejected {'bad_json': 2}, 0 late (> 50 ms), 0 dropped by the queue"
    assert "camera" not in summary(_report(None, {}))  # --sim / --recording without a camera section


def test_an_empty_estimator_list_is_refused_not_the_defaults(tmp_path: Path, capsys) -> None:
    """`--estimators ""` (an unset shell variable) ran the three default estimators without a word."""
    root = make_recording(tmp_path / "walk")
    assert main(["replay", str(root), "--estimators", "", "--tum-dir", str(tmp_path / "d")]) == 2
    line = _one_error_line(capsys.readouterr(), "replay")
    assert "unknown estimator(s) (none given); choose from fused, vlp, pdr, smoothed" in line
    assert not (tmp_path / "d").exists()


def test_import_sensor_logger_takes_the_live_flag_name_too() -> None:
    """`refrec live` spells it --phone-platform; the importer's --platform takes that name as well."""
    import argparse

    from tools import cmd_import

    parser = argparse.ArgumentParser(prog="refrec import")
    cmd_import.add_arguments(parser)
    a = parser.parse_args(["sensor-logger", "x.zip", "--out", "o", "--phone-platform", "ios"])
    b = parser.parse_args(["sensor-logger", "x.zip", "--out", "o", "--platform", "ios"])
    assert a.platform == b.platform == "ios"


def test_a_system_error_is_one_line_not_a_traceback(capsys) -> None:
    """An OSError (a full disk, a permission denied, a file gone) ended every command in a
    traceback; ``datasets.errors.run_main`` now prints it as the command's one error line."""
    from datasets.errors import run_main

    def denied():
        raise PermissionError(13, "Permission denied", "/data/out/mav0")

    def full():
        raise OSError(28, "No space left on device")

    assert run_main(denied, "refrec import") == 2 and run_main(full, "refrec replay") == 2
    assert capsys.readouterr().err.splitlines() == ["refrec import: error: /data/out/mav0: Permission denied",
                                                    "refrec replay: error: No space left on device"]
