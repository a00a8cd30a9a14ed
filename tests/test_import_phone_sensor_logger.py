"""Sensor Logger importer on small exports written here in the app's exact CSV layout.

The layout: one CSV per sensor with header ``time,seconds_elapsed,z,y,x`` (ns epoch time),
Metadata.csv, Camera/<epoch ms>.jpg (awesome-sensor-logger UNITS.md / COORDINATES.md).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from conformance import check_recording_folder
from datasets.errors import RecordingError
from datasets.importers.sensor_logger import import_sensor_logger
from datasets.records import CameraModel, Led, Room
from datasets.recording import camera_yaml_text, read_recording, write_room_yaml
from tools.cmd_import_phone import add_phone_formats, run_phone

G = 9.80665
T0 = 1_700_000_000_123_456_789  # ns epoch, beyond float64's exact integers
W, H = 48, 32


def write_sensor(path: Path, t_ns: np.ndarray, xyz: np.ndarray) -> None:
    """Sensor Logger column order: time, seconds_elapsed, z, y, x."""
    lines = ["time,seconds_elapsed,z,y,x"]
    for t, (x, y, z) in zip(t_ns, xyz):
        lines.append(f"{int(t)},{(int(t) - T0) / 1e9!r},{float(z)!r},{float(y)!r},{float(x)!r}")
    path.write_text("\n".join(lines) + "\n")


def write_metadata(folder: Path, platform: str, extra: dict[str, str] | None = None) -> None:
    cols = {"version": "3", "device name": "test phone", "recording time": "2026-12-13_23-00-00", "platform": platform}
    cols.update(extra or {})
    (folder / "Metadata.csv").write_text(",".join(cols) + "\n" + ",".join(cols.values()) + "\n")


def tilt_motion(n_acc=200, n_gyr=400, rate_x=0.4):
    """Phone flat, screen up, then pitching about its x axis at rate_x rad/s (head rising).

    Android specific force in the body: R^T (0, 0, g) with R = Rx(theta): (0, g sin, g cos).
    Accelerometer 100 Hz, gyroscope 200 Hz offset by 2.5 ms.
    """
    t_acc = T0 + np.arange(n_acc, dtype=np.int64) * 10_000_000
    t_gyr = T0 - 7_500_000 + np.arange(n_gyr, dtype=np.int64) * 5_000_000
    theta = rate_x * (t_acc - T0) / 1e9
    f_body = np.column_stack([np.zeros(n_acc), G * np.sin(theta), G * np.cos(theta)])
    gyro = np.tile([rate_x, 0.0, 0.0], (n_gyr, 1))
    return t_acc, f_body, t_gyr, gyro


def android_export(folder: Path, with_total=True) -> Path:
    folder.mkdir(parents=True)
    t_acc, f_body, t_gyr, gyro = tilt_motion()
    if with_total:
        write_sensor(folder / "TotalAcceleration.csv", t_acc, f_body)
    write_sensor(folder / "Accelerometer.csv", t_acc, np.zeros_like(f_body))  # user acceleration: none
    # Android gravity (+z flat) at its own 200 Hz clock, sharing the accelerometer's instants.
    t_grav = T0 - 5_000_000 + np.arange(403, dtype=np.int64) * 5_000_000
    theta = 0.4 * (t_grav - T0) / 1e9
    write_sensor(folder / "Gravity.csv", t_grav, np.column_stack([0 * theta, G * np.sin(theta), G * np.cos(theta)]))
    write_sensor(folder / "Gyroscope.csv", t_gyr, gyro)
    write_metadata(folder, "android")
    return folder


def ios_export(folder: Path, standardised: bool, metadata=True, uncalibrated=False) -> Path:
    """iOS: only Accelerometer (user) + Gravity, negated unless standardised."""
    folder.mkdir(parents=True)
    t_acc, f_body, t_gyr, gyro = tilt_motion()
    sign = 1.0 if standardised else -1.0
    write_sensor(folder / "Accelerometer.csv", t_acc, np.zeros_like(f_body))
    write_sensor(folder / "Gravity.csv", t_acc, sign * f_body)
    write_sensor(folder / "Gyroscope.csv", t_gyr, gyro)
    if uncalibrated:  # in g when standardisation is off, m/s^2 when on
        write_sensor(folder / "AccelerometerUncalibrated.csv", t_acc, sign * f_body / (1.0 if standardised else G))
    if metadata:
        write_metadata(folder, "iOS")
    return folder


def check_tilt(out: Path) -> None:
    rec = read_recording(out)
    imu = rec.imu
    # The gyro's timestamps inside the accelerometer's span: t_gyr[k] for k = 2 .. 399 - 2.
    t_gyr = T0 - 7_500_000 + np.arange(400, dtype=np.int64) * 5_000_000
    inside = (t_gyr >= T0) & (t_gyr <= T0 + 199 * 10_000_000)
    np.testing.assert_array_equal(imu.t_ns, t_gyr[inside])  # exact ns, not through float
    # The accelerometer's pitch atan2(ay, az) follows the integrated gyro x (both +: head rising).
    theta_acc = np.arctan2(imu.accel_m_s2[:, 1], imu.accel_m_s2[:, 2])
    theta_gyro = 0.4 * (imu.t_ns - T0) / 1e9
    # Linear interpolation of sin/cos between 10 ms samples: error <= (0.004 rad)^2 / 8.
    np.testing.assert_allclose(theta_acc, theta_gyro, atol=3e-6)
    np.testing.assert_allclose(imu.gyro_rad_s, np.tile([0.4, 0.0, 0.0], (len(imu), 1)), atol=0)
    np.testing.assert_allclose(np.linalg.norm(imu.accel_m_s2, axis=1), G, rtol=1e-5)
    # The first common sample, T0 + 2.5 ms, is the linear interpolation (chord) of the 0 and 10 ms samples.
    f0, f1 = np.array([0.0, 0.0, G]), np.array([0.0, G * np.sin(0.004), G * np.cos(0.004)])
    np.testing.assert_allclose(imu.accel_m_s2[0], 0.75 * f0 + 0.25 * f1, rtol=0, atol=1e-12)
    assert check_recording_folder(out) == []


def test_android_total_acceleration_rest_and_tilt(tmp_path):
    out = tmp_path / "rec"
    report = import_sensor_logger(android_export(tmp_path / "export"), out)
    check_tilt(out)
    assert report.n_imu == 398 and report.n_frames == 0
    assert report.imu_rate_hz == pytest.approx(200.0)
    text = " ".join(report.assumptions)
    assert "TotalAcceleration.csv" in text and "ASSUMED" in text and "dropped 2 gyroscope samples before" in text
    head = (out / "mav0/imu0/sensor.yaml").read_text().splitlines()
    assert head[0] == "# imported from sensor-logger; assumptions:"
    assert any("BMI160" in line and line.startswith("# ") for line in head)


def test_zipped_export(tmp_path):
    import zipfile

    folder = android_export(tmp_path / "Recording 2026-12-13")
    archive = tmp_path / "export.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for p in folder.iterdir():
            z.write(p, f"{folder.name}/{p.name}")
    report = import_sensor_logger(archive, tmp_path / "rec")
    check_tilt(tmp_path / "rec")
    assert "export.zip" in report.assumptions[0]


def test_android_without_total_uses_user_plus_gravity(tmp_path):
    out = tmp_path / "rec"
    report = import_sensor_logger(android_export(tmp_path / "export", with_total=False), out)
    check_tilt(out)
    assert any("+ Gravity.csv (gravity linearly interpolated onto the accelerometer's timestamps)" in a
               for a in report.assumptions)


@pytest.mark.parametrize("standardised", [False, True])
def test_ios_sign_with_metadata_flag_and_uncalibrated(tmp_path, standardised):
    # Told by the flag.
    out = tmp_path / "flag"
    import_sensor_logger(ios_export(tmp_path / "a", standardised), out, standardised=standardised)
    check_tilt(out)
    # Told by Metadata.csv.
    folder = ios_export(tmp_path / "b", standardised, metadata=False)
    write_metadata(folder, "iOS", {"standardisation": "true" if standardised else "false"})
    import_sensor_logger(folder, tmp_path / "meta")
    check_tilt(tmp_path / "meta")
    # Told by the units of AccelerometerUncalibrated.csv; a contradicting flag is an error.
    folder = ios_export(tmp_path / "c", standardised, uncalibrated=True)
    report = import_sensor_logger(folder, tmp_path / "uncal")
    check_tilt(tmp_path / "uncal")
    assert any("AccelerometerUncalibrated" in a for a in report.assumptions)
    with pytest.raises(RecordingError, match="Standardise Units & Frames"):
        import_sensor_logger(folder, tmp_path / "conflict", standardised=not standardised)
    assert not (tmp_path / "conflict").exists()


def test_ios_rest_screen_up_gives_plus_g_on_z(tmp_path):
    """iOS non-standardised, flat on a table: Gravity.csv reads -z; ours must read +9.81 on z."""
    folder = tmp_path / "export"
    folder.mkdir()
    t = T0 + np.arange(50, dtype=np.int64) * 10_000_000
    write_sensor(folder / "Accelerometer.csv", t, np.zeros((50, 3)))
    write_sensor(folder / "Gravity.csv", t, np.tile([0.0, 0.0, -G], (50, 1)))
    write_sensor(folder / "Gyroscope.csv", t, np.tile([0.0, 0.0, 0.3], (50, 1)))  # turning left, screen up
    write_metadata(folder, "iOS")
    import_sensor_logger(folder, tmp_path / "rec", standardised=False)
    imu = read_recording(tmp_path / "rec").imu
    np.testing.assert_allclose(imu.accel_m_s2, np.tile([0.0, 0.0, G], (50, 1)), atol=1e-12)
    np.testing.assert_allclose(imu.gyro_rad_s, np.tile([0.0, 0.0, 0.3], (50, 1)), atol=0)  # yaw rate +z (CCW from above)


def test_ios_without_any_hint_refuses_to_guess(tmp_path):
    folder = ios_export(tmp_path / "export", False)
    with pytest.raises(RecordingError, match="--standardised-frames"):
        import_sensor_logger(folder, tmp_path / "rec")
    (folder / "Metadata.csv").unlink()
    with pytest.raises(RecordingError, match="--platform"):
        import_sensor_logger(folder, tmp_path / "rec")
    with pytest.raises(RecordingError, match="platform is android but --platform says ios"):
        import_sensor_logger(android_export(tmp_path / "and"), tmp_path / "rec", platform="ios")


def test_user_acceleration_without_gravity_is_rejected(tmp_path):
    folder = android_export(tmp_path / "export", with_total=False)
    (folder / "Gravity.csv").unlink()
    with pytest.raises(RecordingError, match="Gravity.csv: missing file: Accelerometer.csv excludes gravity"):
        import_sensor_logger(folder, tmp_path / "rec")


def _bad(lines: list[str], i: int, text: str) -> list[str]:
    return lines[:i] + [text] + lines[i + 1:]


def _cell(line: str, column: int, text: str) -> str:
    cells = line.split(",")
    cells[column] = text
    return ",".join(cells)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda ls: _bad(ls, 3, _cell(ls[3], 4, "abc")), r"Gyroscope.csv:4: 'abc' in column 'x' is not a number"),
        (lambda ls: _bad(ls, 5, ls[2]), r"Gyroscope.csv:6: timestamp goes backwards"),
        (lambda ls: ["time,seconds_elapsed,z,y"] + [",".join(x.split(",")[:4]) for x in ls[1:]], r"Gyroscope.csv:1: missing column 'x'"),
        (lambda ls: [], r"Gyroscope.csv:1: empty file"),
        (lambda ls: _bad(ls, 7, ",".join(ls[7].split(",")[:4])), r"Gyroscope.csv:8: missing column 'x' \(4 of 5 values\)"),
        (lambda ls: _bad(ls, 2, _cell(ls[2], 2, "nan")), r"Gyroscope.csv:3: non-finite number 'nan' in column 'z'"),
        (lambda ls: _bad(ls, 4, "1.5e18" + ls[4][ls[4].index(","):]), r"Gyroscope.csv:5: '1.5e18' in column 'time' is not an integer"),
        (lambda ls: _bad(ls, 4, _cell(ls[3], 3, "0.1")), r"Gyroscope.csv:5: timestamp .* repeats the previous row's with other values"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, edit, message):
    folder = android_export(tmp_path / "export")
    path = folder / "Gyroscope.csv"
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    with pytest.raises(RecordingError, match=message):
        import_sensor_logger(folder, tmp_path / "rec")
    assert not (tmp_path / "rec").exists()


def test_exact_duplicate_rows_are_dropped_and_said(tmp_path):
    folder = android_export(tmp_path / "export")
    path = folder / "Gyroscope.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:10] + [lines[9]] + lines[10:]) + "\n")
    report = import_sensor_logger(folder, tmp_path / "rec")
    assert report.n_imu == 398
    assert any("dropped 1 rows that repeat the previous row exactly" in a for a in report.assumptions)


def camera_files(tmp_path: Path) -> tuple[Path, Path]:
    cam = CameraModel(30.0, (W, H), np.array([40.0, 40.0, 23.5, 15.5]), np.zeros(4), np.diag([1.0, -1.0, -1.0, 1.0]))
    cam_yaml = tmp_path / "camera.yaml"
    cam_yaml.write_text(camera_yaml_text(cam))
    room = Room(2.6, np.array([[0.0, 0.0], [4.0, 4.0]]), (Led(0, np.array([1.0, 1.0, 2.6]), 101.0),))
    return cam_yaml, write_room_yaml(tmp_path / "room.yaml", room)


def test_camera_images_with_ms_file_names(tmp_path):
    folder = android_export(tmp_path / "export")
    (folder / "Camera").mkdir()
    ms = [(T0 // 1_000_000) + 100 + 33 * k for k in range(4)]
    for k, m in enumerate(ms):
        image = np.zeros((H, W, 3), np.uint8)
        image[:, :, 1] = 40 * k + 20  # green channel only: gray = 0.587 * G
        assert cv2.imwrite(str(folder / "Camera" / f"{m}.jpg"), image)
    with pytest.raises(RecordingError, match="--camera"):
        import_sensor_logger(folder, tmp_path / "nocam")
    assert not (tmp_path / "nocam").exists()
    cam_yaml, room_yaml = camera_files(tmp_path)
    out = tmp_path / "rec"
    report = import_sensor_logger(folder, out, camera_yaml=cam_yaml, room_yaml=room_yaml)
    rec = read_recording(out, check_frames=True)
    np.testing.assert_array_equal(rec.frames.t_ns, np.array(ms, dtype=np.int64) * 1_000_000)
    for k in range(4):
        frame = rec.frames.load(k)
        assert frame.dtype == np.uint8 and frame.shape == (H, W)
        assert abs(float(frame.mean()) - 0.587 * (40 * k + 20)) < 2.5
    assert report.n_frames == 4 and check_recording_folder(out) == []
    assert any("ms resolution" in a for a in report.assumptions)
    assert not any("but --camera says rate_hz" in a for a in report.assumptions)  # 30.3 Hz vs 30: within 10 %
    # IMU-only on request.
    report = import_sensor_logger(folder, tmp_path / "imu_only", with_frames=False)
    assert report.n_frames == 0 and not (tmp_path / "imu_only/mav0/cam0").exists()


def test_cli_sensor_logger(tmp_path, capsys):
    folder = ios_export(tmp_path / "export", False, metadata=False)
    parser = argparse.ArgumentParser()
    add_phone_formats(parser.add_subparsers(dest="format"))
    args = parser.parse_args(["sensor-logger", str(folder), "--out", str(tmp_path / "rec"), "--platform", "ios",
                              "--standardised-frames", "no"])
    assert run_phone(args) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and "assumed:" in printed and "negated (iOS sign)" in printed
    check_tilt(tmp_path / "rec")
    assert parser.parse_args(["sensor-logger", "f", "--out", "o", "--standardised-frames"]).standardised_frames is True


def test_camera_video_from_file_name_or_frame_times(tmp_path):
    folder = android_export(tmp_path / "export")
    (folder / "Camera").mkdir()
    start_ms = T0 // 1_000_000 + 50
    writer = cv2.VideoWriter(str(folder / "Camera" / f"{start_ms}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    for k in range(5):
        writer.write(np.full((H, W, 3), 30 + 40 * k, np.uint8))
    writer.release()
    cam_yaml, room_yaml = camera_files(tmp_path)
    report = import_sensor_logger(folder, tmp_path / "rec", camera_yaml=cam_yaml, room_yaml=room_yaml)
    rec = read_recording(tmp_path / "rec", check_frames=True)
    np.testing.assert_array_equal(rec.frames.t_ns, start_ms * 1_000_000 + np.arange(5, dtype=np.int64) * 40_000_000)
    assert abs(float(rec.frames.load(4).mean()) - 190) < 3.0
    assert any("really starts some 100s of ms later" in a for a in report.assumptions)
    times = tmp_path / "times.csv"  # as exported from the MP4's timed metadata
    times.write_text("frame_index,timestamp_ns\n" + "".join(f"{k},{T0 + 700_000_000 + k * 40_000_017}\n" for k in range(5)))
    import_sensor_logger(folder, tmp_path / "rec2", camera_yaml=cam_yaml, room_yaml=room_yaml, frame_times=times)
    np.testing.assert_array_equal(read_recording(tmp_path / "rec2").frames.t_ns,
                                  T0 + 700_000_000 + np.arange(5, dtype=np.int64) * 40_000_017)
