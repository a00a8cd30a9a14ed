"""Bad input: one error line naming the file and the line, exit status 2, never a traceback, a
silent guess or a NaN (RECORDING.md "Reading rules").  One test per class of corruption that
session 12's mutation harness (out/s12/badinput/harness.py) found mishandled; each asserts the
exact file, line and words, or, where the input is valid, the exact values read."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datasets.errors import RecordingError
from datasets.records import Trajectory
from datasets.recording import read_recording, read_tum, write_tum
from test_datasets_recording import H, W, make_recording
from tools.cli import main


@pytest.fixture()
def rec_dir(tmp_path: Path) -> Path:
    return make_recording(tmp_path / "walk")


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").split("\n")


def _write(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines), encoding="utf-8")


def _cli_error(capfd, argv: list[str]) -> str:
    """The one stderr line of a refused command (exit status 2, nothing else on either stream,
    C-level libpng output included: capfd captures the file descriptors)."""
    assert main(argv) == 2
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"refrec {argv[0]}: error: ")
    assert "Traceback" not in err and "nan" not in out.lower()
    return lines[0]


# ------------------------------------------------------------------------- the recording folder


def test_byte_order_mark_is_not_part_of_the_header(rec_dir: Path) -> None:
    """A UTF-8 BOM (spreadsheet exports) before the '#' header: the same values, no complaint
    (it was "missing '#' header line before the first row" on line 1)."""
    before = read_recording(rec_dir)
    for rel in ("mav0/imu0/data.csv", "mav0/cam0/data.csv", "mav0/vlp0/data.csv", "room.yaml"):
        p = rec_dir / rel
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    after = read_recording(rec_dir, check_frames=True)
    assert after.warnings == ()
    np.testing.assert_array_equal(after.imu.t_ns, before.imu.t_ns)
    np.testing.assert_array_equal(after.imu.accel_m_s2, before.imu.accel_m_s2)
    assert after.frames.filenames == before.frames.filenames and len(after.frames) == 5
    np.testing.assert_array_equal(after.vlp.sigma_m, before.vlp.sigma_m)
    assert [led.frequency_hz for led in after.room.leds] == [101, 106, 113]


def test_timestamp_beyond_int64_is_an_error_line(rec_dir: Path, capfd) -> None:
    """A timestamp that overflows int64 (a corrupted digit run) was an OverflowError traceback."""
    for rel, row in (("mav0/imu0/data.csv", 7), ("mav0/cam0/data.csv", 3)):
        p = rec_dir / rel
        saved = p.read_bytes()
        lines = _lines(p)
        cells = lines[row - 1].split(",")
        cells[0] = "9" * 20
        lines[row - 1] = ",".join(cells)
        _write(p, lines)
        msg = _cli_error(capfd, ["info", str(rec_dir)])
        assert f"{p}:{row}: timestamp '{'9' * 20}' does not fit in 64 bits" in msg
        p.write_bytes(saved)


@pytest.mark.parametrize("column, value, words", [(1, "1e200", "angular rate 1e+200 rad/s is beyond any IMU"),
                                                  (6, "-3e5", "specific force 3e+05 m/s^2 is beyond any IMU")])
def test_imu_values_no_sensor_gives_are_an_error_line(rec_dir: Path, capfd, column, value, words) -> None:
    """A finite but impossible IMU value (a corrupt cell): a gyro of 1e200 rad/s crashed the
    AHRS with "math domain error"; an accelerometer of 1e300 was replayed without a word."""
    p = rec_dir / "mav0/imu0/data.csv"
    lines = _lines(p)
    cells = lines[5].split(",")
    cells[column] = value
    lines[5] = ",".join(cells)
    _write(p, lines)
    assert f"{p}:6: {words}" in _cli_error(capfd, ["info", str(rec_dir)])
    assert f"{p}:6: {words}" in _cli_error(capfd, ["replay", str(rec_dir), "--estimators", "pdr"])


def test_header_only_streams_are_refused(rec_dir: Path, capfd) -> None:
    """imu0 or cam0 with a header and no rows was read as a walk without samples / frames."""
    imu = rec_dir / "mav0/imu0/data.csv"
    saved = imu.read_text()
    imu.write_text(saved.split("\n")[0] + "\n")
    assert f"{imu}:1: no samples (imu0 needs at least one row)" in _cli_error(capfd, ["info", str(rec_dir)])
    imu.write_text(saved)
    cam = rec_dir / "mav0/cam0/data.csv"
    cam.write_text(cam.read_text().split("\n")[0] + "\n\n")
    assert f"{cam}:2: no frames listed" in _cli_error(capfd, ["info", str(rec_dir)])


def test_frame_list_that_is_not_utf8_is_an_error_line(rec_dir: Path, capfd) -> None:
    """cam0/data.csv was read with Path.read_text: a Latin-1 byte was a UnicodeDecodeError."""
    cam = rec_dir / "mav0/cam0/data.csv"
    data = cam.read_bytes()
    cam.write_bytes(data.replace(b"\n", b" \xb5\n", 1))
    msg = _cli_error(capfd, ["info", str(rec_dir)])
    assert msg.endswith(f"{cam}: not UTF-8 text (invalid start byte)")


def test_corrupt_or_truncated_png_is_one_line_without_libpng_chatter(rec_dir: Path, capfd) -> None:
    """A flipped byte / a cut file: libpng printed its own "libpng error: ..." line on stderr
    beside the reader's message; now the chunk structure is checked first."""
    frame = sorted((rec_dir / "mav0/cam0/data").iterdir())[1]
    good = frame.read_bytes()
    bad = bytearray(good)
    bad[len(bad) // 2] ^= 0xFF  # inside the IDAT chunk
    frame.write_bytes(bytes(bad))
    msg = _cli_error(capfd, ["info", str(rec_dir)])
    assert msg.endswith(f"{frame}: cannot decode the image (corrupt PNG file: CRC mismatch in the 'IDAT' chunk at byte 33)")
    frame.write_bytes(good[:1000])
    msg = _cli_error(capfd, ["info", str(rec_dir)])
    assert msg.endswith(f"{frame}: cannot decode the image (truncated PNG file: 1000 bytes, "
                        f"the 'IDAT' chunk at byte 33 needs {len(good) - 12})")
    frame.write_bytes(good)
    assert main(["info", str(rec_dir)]) == 0


def test_wrong_size_frame_on_the_partial_decode_path(rec_dir: Path) -> None:
    """Replay decodes only the POI rows (``load(i, rows=...)``): a frame shorter than
    sensor.yaml's height was "ValueError: rows must lie in 0..17", a traceback."""
    import cv2

    frame = sorted((rec_dir / "mav0/cam0/data").iterdir())[3]
    cv2.imwrite(str(frame), np.zeros((H // 2, W), np.uint8))
    rec = read_recording(rec_dir)
    with pytest.raises(RecordingError) as info:
        rec.frames.loader(3, rows=np.array([2, H - 3]))
    assert str(info.value) == f"{frame}: frame is {W}x{H // 2} but cam0/sensor.yaml says {W}x{H}"
    assert rec.frames.loader(2, rows=np.array([2, H - 3])).shape == (H, W)


def test_bit_depth_mismatch_names_the_frame_it_disagrees_with(rec_dir: Path) -> None:
    """When the first frame is the odd one, the message now says which frame set the depth."""
    import cv2

    first = sorted((rec_dir / "mav0/cam0/data").iterdir())[0]
    cv2.imwrite(str(first), np.zeros((H, W), np.uint16))
    with pytest.raises(RecordingError) as info:
        read_recording(rec_dir, check_frames=True)
    assert info.value.problem == f"8-bit frame among 16-bit frames (the first frame read, {first.name}, is 16-bit)"
    assert info.value.path.name == "1020000000.png"


def test_led_heights_outside_the_room(rec_dir: Path, capfd) -> None:
    """An LED at or under the floor was read without a word (the VLP divides by its height)."""
    room = rec_dir / "room.yaml"
    text = room.read_text()
    room.write_text(text.replace("[1.0, 3.0, 2.6]", "[1.0, 3.0, -2.6]"))
    msg = _cli_error(capfd, ["info", str(rec_dir)])
    assert msg.endswith(f"{room}:6: 'leds[1].position_m': LED height z = -2.6 m is not above the floor (z = 0)")
    room.write_text(text.replace("[1.0, 3.0, 2.6]", "[1.0, 3.0, 0.0]"))
    assert "LED height z = 0 m is not above the floor" in _cli_error(capfd, ["info", str(rec_dir)])
    room.write_text(text.replace("[1.0, 3.0, 2.6]", "[1.0, 3.0, 26.0]"))  # a typo for 2.6: read, with a warning
    rec = read_recording(rec_dir)
    assert rec.warnings == (f"{room}:6: 'leds[1].position_m': LED height z = 26 m is above ceiling_height_m = 2.6 m",)
    assert rec.room.leds[1].position_m[2] == 26.0


def test_yaml_syntax_error_names_where_the_open_bracket_is(rec_dir: Path) -> None:
    cam = rec_dir / "mav0/cam0/sensor.yaml"
    cam.write_text(cam.read_text().replace(f"resolution: [{W}, {H}]", f"resolution: [{W}, {H}"))
    with pytest.raises(RecordingError) as info:
        read_recording(rec_dir)
    assert info.value.line == 5  # where the parser noticed (the next line) ...
    assert "flow sequence that starts on line 4" in info.value.problem  # ... and where the '[' is


def test_negative_clock_round_trips_through_tum(tmp_path: Path) -> None:
    """RECORDING.md timestamps are int64 ns on one clock, so a clock may be negative; the TUM
    writer printed divmod's floor (-19.000054045 s came out as "-20.999945955") and the TUM
    reader refused the minus sign."""
    t = np.array([-19_000_054_045, -5, 0, 7], dtype=np.int64)
    traj = Trajectory("pdr", t, np.arange(12.0).reshape(4, 3), None)
    path = write_tum(tmp_path / "pdr.tum", traj)
    rows = [line.split()[0] for line in path.read_text().splitlines() if not line.startswith("#")]
    assert rows == ["-19.000054045", "-0.000000005", "0.000000000", "0.000000007"]
    back = read_tum(path)
    np.testing.assert_array_equal(back.t_ns, t)
    np.testing.assert_array_equal(back.p_m, traj.p_m)
    # and such a recording reads as it is (no error, the same gaps)
    rec_dir = make_recording(tmp_path / "walk")
    before = read_recording(rec_dir)
    shift = -30_000_000_000
    for rel in ("mav0/imu0/data.csv", "mav0/cam0/data.csv", "mav0/state_groundtruth_estimate0/data.csv"):
        p = rec_dir / rel
        lines = _lines(p)
        for i, line in enumerate(lines):
            if line and not line.startswith("#"):
                cells = line.split(",")
                lines[i] = ",".join([str(int(cells[0]) + shift)] + cells[1:])
        _write(p, lines)
    after = read_recording(rec_dir)
    np.testing.assert_array_equal(after.imu.t_ns, before.imu.t_ns + shift)
    np.testing.assert_array_equal(after.frames.t_ns, before.frames.t_ns + shift)
    assert [(g.stream, g.missing) for g in after.gaps] == [("imu0", 3)]
    assert after.duration_s == before.duration_s


def test_tum_written_by_evo_is_read_to_the_nanosecond(tmp_path: Path) -> None:
    """evo's writer (np.savetxt, '%.18e') puts the time in scientific notation; the reader took
    the first 9 digits after the point as ns and dropped the exponent, so 1.40363658e+09 s read
    as 1.40363658 s (silently), or rows 50 ms apart as "timestamp does not increase".  Now any
    decimal time reads exactly, to the nearest ns; one beyond int64 ns is an error line."""
    zero = "0.000000000000000000e+00"
    row = lambda t: " ".join([t] + [zero] * 6 + ["1.000000000000000000e+00"])  # noqa: E731
    path = tmp_path / "est.tum"
    path.write_text(row("1.403636580013555527e+09") + "\n" + row("1.403636580063555479e+09") + "\n")
    traj = read_tum(path)
    np.testing.assert_array_equal(traj.t_ns, [1_403_636_580_013_555_527, 1_403_636_580_063_555_479])
    np.testing.assert_array_equal(traj.q_wxyz, [[1.0, 0.0, 0.0, 0.0]] * 2)
    path.write_text("# x\n" + row("12.0000000015") + "\n" + row("1e999999999") + "\n")
    with pytest.raises(RecordingError) as info:
        read_tum(path)
    assert str(info.value) == f"{path}:3: timestamp 1e999999999 s does not fit in 64-bit nanoseconds"
    path.write_text(row("12.0000000015") + "\n")
    assert read_tum(path).t_ns.tolist() == [12_000_000_002]  # (half to even)


# ------------------------------------------------------------------------- importers


def _ob_files(folder: Path) -> tuple[Path, Path, Path]:
    """A tiny OB_GINS_VLP run in the dataset's layout (whitespace tables, Unix seconds)."""
    folder.mkdir(parents=True)
    rss = "\t".join(["10.0"] * 5 + ["0.100"] * 5)
    vlp = folder / "VLP_x.txt"
    gt = folder / "ground_truth_x.txt"
    vlp.write_text("".join(f"{1670059052 + k}\t1.6{k}\t0.89\t0.31\t{rss}\n" for k in range(3)))
    gt.write_text("".join(f"{1670059052 + k}\t1.6{k}\t0.88\t0.31\t{rss}\n" for k in range(3)))
    imu = folder / "x_imu.txt"
    imu.write_text("".join(f"1670059051.{5000 * k + 388301:06d}\t-0.000878\t-0.000200\t-0.048918\t-0.000103\t"
                           f"-0.001747\t0.000039\n" for k in range(120)))
    return vlp, imu, gt


def _ob_argv(vlp: Path, imu: Path, gt: Path, out: Path) -> list[str]:
    return ["import", "ob-gins-vlp", "--vlp", str(vlp), "--imu", str(imu), "--gt", str(gt),
            "--body-angles", "0.1781", "-0.9389", "180", "--out", str(out)]


def test_ob_gins_rows_of_another_width_and_negative_times(tmp_path: Path, capfd) -> None:
    """A cut last line that keeps t x y z, or an extra column, was imported without a word;
    a negative Unix time too; a BOM was "bad timestamp '\\ufeff...'"."""
    vlp, imu, gt = _ob_files(tmp_path / "src")
    text = vlp.read_text().splitlines()
    vlp.write_text("\n".join(text[:2] + ["\t".join(text[2].split("\t")[:7])]))  # truncated mid-row
    assert f"{vlp}:3: 7 columns, the rows before have 14" in _cli_error(capfd, _ob_argv(vlp, imu, gt, tmp_path / "o1"))
    imu_text = imu.read_text().splitlines()
    vlp.write_text("\n".join(text) + "\n")
    imu.write_text("\n".join(imu_text[:40] + [imu_text[40] + "\t0.5"] + imu_text[41:]) + "\n")
    assert f"{imu}:41: 8 columns, the rows before have 7" in _cli_error(capfd, _ob_argv(vlp, imu, gt, tmp_path / "o2"))
    imu.write_text("\n".join(imu_text) + "\n")
    gt.write_text("-" + gt.read_text())
    assert f"{gt}:1: negative timestamp '-1670059052'" in _cli_error(capfd, _ob_argv(vlp, imu, gt, tmp_path / "o3"))
    gt.write_text(gt.read_text()[1:])
    for p in (vlp, imu, gt):
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    assert main(_ob_argv(vlp, imu, gt, tmp_path / "o4")) == 0
    rec = read_recording(tmp_path / "o4")
    assert len(rec.imu) == 120 and len(rec.vlp) == 3 and int(rec.vlp.t_ns[0]) == 1_670_059_052_000_000_000
    assert int(rec.imu.t_ns[0]) == 1_670_059_051_388_301_000


def _indoor_file(path: Path) -> Path:
    rows = ["#\tstartTime:1574559495255"]
    for k in range(60):
        t = 1574559495401 + 20 * k
        rows.append(f"{t}\tTYPE_ACCELEROMETER\t-0.85\t1.82\t9.82\t2")
        rows.append(f"{t}\tTYPE_GYROSCOPE\t-0.39\t-0.07\t0.09\t3")
        if k % 20 == 0:
            rows.append(f"{t}\tTYPE_WAYPOINT\t{81.3 + k}\t93.3")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_indoor_competition_rows_of_another_width_and_negative_times(tmp_path: Path, capfd) -> None:
    src = _indoor_file(tmp_path / "trace.txt")
    rows = src.read_text().splitlines()
    bad = list(rows)
    bad[11] = bad[11] + "\t0.1"  # line 12: a gyroscope row with a value too many
    src.write_text("\n".join(bad) + "\n")
    msg = _cli_error(capfd, ["import", "indoor-competition", str(src), "--out", str(tmp_path / "o1")])
    assert rows[11].split("\t")[1] == "TYPE_GYROSCOPE"
    assert f"{src}:12: TYPE_GYROSCOPE row has 5 values, its first row (line 3) has 4" in msg
    bad = list(rows)
    bad[1] = "-" + bad[1]
    src.write_text("\n".join(bad) + "\n")
    msg = _cli_error(capfd, ["import", "indoor-competition", str(src), "--out", str(tmp_path / "o2")])
    assert f"{src}:2: timestamp '-1574559495401' is not an integer number of milliseconds (Unix time, >= 0)" in msg
    bad = list(rows)
    bad[1] = "9" * 17 + bad[1][13:]  # * 1e6 ns overflows int64 (it wrapped silently in numpy)
    src.write_text("\n".join(bad) + "\n")
    msg = _cli_error(capfd, ["import", "indoor-competition", str(src), "--out", str(tmp_path / "o3")])
    assert f"{src}:2: timestamp '{'9' * 17}' ms does not fit in 64-bit nanoseconds" in msg
    src.write_bytes(b"\xef\xbb\xbf" + "\n".join(rows).encode() + b"\n")
    assert main(["import", "indoor-competition", str(src), "--out", str(tmp_path / "o4")]) == 0
    rec = read_recording(tmp_path / "o4")
    assert len(rec.imu) == 60 and len(rec.waypoints) == 3 and int(rec.imu.t_ns[0]) == 1_574_559_495_401_000_000


def test_phone_timestamps_beyond_int64(tmp_path: Path, capfd) -> None:
    """Sensor Logger's integer ns column: OverflowError traceback; phyphox's float seconds:
    numpy overflow warnings and a wrapped timestamp."""
    from test_import_phone_phyphox import export, motion
    from test_import_phone_sensor_logger import android_export

    folder = android_export(tmp_path / "sl")
    gyro = folder / "Gyroscope.csv"
    lines = _lines(gyro)
    lines[5] = "9" * 20 + lines[5][lines[5].index(","):]
    _write(gyro, lines)
    msg = _cli_error(capfd, ["import", "sensor-logger", str(folder), "--out", str(tmp_path / "o1")])
    assert f"{gyro}:6: '{'9' * 20}' in column 'time' does not fit in 64 bits (int64 nanoseconds)" in msg

    t = np.arange(300) * 0.01
    acc, gyr = motion(t, t + 0.002, rate_z=0.2)
    gyr[-1, 0] = 1e300
    folder = export(tmp_path / "ph", acc, gyr)
    msg = _cli_error(capfd, ["import", "phyphox", str(folder), "--out", str(tmp_path / "o2")])
    assert msg.endswith(f"{folder / 'Gyroscope.csv'}:301: time 1e+300 s does not fit in 64-bit nanoseconds on the clock")


def test_damaged_video_is_one_line_without_demuxer_chatter(tmp_path: Path, capfd) -> None:
    """A cut AVI: OpenCV's demuxer printed "Unexpected element. Expected: LIST. Got: ..." (with
    binary bytes) on stderr beside the importer's error line."""
    from test_import_phone_video import FRAME_NS, N_FRAMES, T0, inputs, write_frames_csv, write_imu_csv, write_video

    video = write_video(tmp_path / "walk.avi")
    frames = write_frames_csv(tmp_path / "frames.csv", list(range(N_FRAMES)), [T0 + i * FRAME_NS for i in range(N_FRAMES)])
    imu = write_imu_csv(tmp_path / "imu.csv")
    paths = inputs(tmp_path)
    argv = ["import", "video", str(video), "--imu", str(imu), "--frames", str(frames), "--camera",
            str(paths["camera_yaml"]), "--room", str(paths["room_yaml"]), "--out", str(tmp_path / "o1")]
    whole = video.read_bytes()
    video.write_bytes(whole[:3000])
    msg = _cli_error(capfd, argv)
    assert msg.endswith(f"{video}: OpenCV cannot open this video (unknown container or codec, or a damaged file)")
    video.write_bytes(whole)
    assert main(argv) == 0
    assert len(read_recording(tmp_path / "o1").frames) == N_FRAMES


# ------------------------------------------------------------------------- replay --config


def test_replay_config_values_of_the_wrong_kind(rec_dir: Path, tmp_path: Path, capfd) -> None:
    """JSON NaN / Infinity (Python's json reads them) and true / 2.5 for an integer hop passed
    the configuration's range checks (inf > 0, True >= 1); a BOM was "not JSON"."""
    cfg = tmp_path / "cfg.json"
    argv = ["replay", str(rec_dir), "--estimators", "pdr", "--no-progress", "--config", str(cfg)]
    cases = {
        '{"pdr_filter": {\n  "fix_sigma_floor_m": Infinity}}':
            f"{cfg}:2: not JSON (Infinity is not a JSON number; numbers must be finite)",
        '{"pdr_filter": {"fix_sigma_floor_m": NaN}}': f"{cfg}:1: not JSON (NaN is not a JSON number",
        '{"vlp": {"hop": true}}': f"{cfg}:1: 'vlp.hop': a value of the wrong type or shape (expected an integer, got true)",
        '{"vlp": {"hop": 2.5}}': f"{cfg}:1: 'vlp.hop': a value of the wrong type or shape (expected an integer, got 2.5)",
        '{"vlp": {"linearize": 1}}': f"{cfg}:1: 'vlp.linearize': a value of the wrong type or shape (expected true or false, got 1)",
    }
    for text, want in cases.items():
        cfg.write_text(text, encoding="utf-8")
        assert want in _cli_error(capfd, argv), text
    from tools.cmd_replay import apply_config_file
    from tools.pipeline import ReplayConfig

    cfg.write_bytes(b'\xef\xbb\xbf{"vlp": {"hop": 4}, "pdr_filter": {"fix_sigma_floor_m": 0.25}}')
    config = apply_config_file(ReplayConfig.preset("handheld"), str(cfg))
    assert config.vlp.hop == 4 and config.pdr_filter.fix_sigma_floor_m == 0.25


def test_fixes_and_waypoints_far_outside_the_imu_span_are_a_warning(rec_dir: Path, capfd) -> None:
    """A fix stamped 10^6 s after the IMU's last sample (another clock) was read without a word;
    it is valid data, so a warning naming its line, in `refrec info` and on the replay's stderr."""
    rec = read_recording(rec_dir)
    assert rec.warnings == ()
    p = rec_dir / "mav0/vlp0/data.csv"
    lines = _lines(p)
    cells = lines[3].split(",")  # the third fix, file line 4
    cells[0] = str(int(cells[0]) + 10**15)
    lines[3] = ",".join(cells)
    _write(p, lines)
    w = read_recording(rec_dir).warnings
    assert len(w) == 1 and w[0].startswith(f"{p}:4: 1 of 3 fixes lie more than 1 s outside the IMU's span")
    assert main(["info", str(rec_dir)]) == 0
    assert f"warning: {p}:4: 1 of 3 fixes" in capfd.readouterr().out
    wp = rec_dir / "mav0/waypoints0/data.csv"
    lines = _lines(wp)
    cells = lines[1].split(",")  # the first waypoint, 1.5 s before the IMU starts
    cells[0] = str(int(cells[0]) - 1_500_000_000)
    lines[1] = ",".join(cells)
    _write(wp, lines)
    w = read_recording(rec_dir).warnings
    assert any(x.startswith(f"{wp}:2: 1 of 2 waypoints") and "1.500 s before the first IMU sample" in x for x in w)


def test_value_types_are_checked_where_every_configuration_is_built() -> None:
    """The type check sits in ``ReplayConfig.from_dict`` (``dataclass_from_dict``), so `refrec
    sweep` grid points and logged configurations get it too, not only `--config` files."""
    from datasets.errors import ConfigError
    from tools.cmd_replay import merge_config
    from tools.pipeline import ReplayConfig

    base = ReplayConfig().to_dict()
    with pytest.raises(ConfigError, match=r"'pdr_filter\.fix_sigma_floor_m': a value of the wrong type or shape "
                                          r"\(expected a number, got \"0.2\"\)"):
        ReplayConfig.from_dict(merge_config(base, {"pdr_filter": {"fix_sigma_floor_m": "0.2"}}))
    assert ReplayConfig.from_dict(base) == ReplayConfig()  # the logged shape round-trips
