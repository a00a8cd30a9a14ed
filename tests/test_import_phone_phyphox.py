"""phyphox importer on small exports written here in the app's CSV export layout.

The layout (phyphox-android DataExport.java): ``<set>.csv`` with quoted column names and
``0.000000000E0`` numbers, ``meta/time.csv`` with START/PAUSE events and UNIX system times.
"""
from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conformance import check_recording_folder
from datasets.errors import RecordingError
from datasets.importers.phyphox import experiment_to_system_ns, import_phyphox, phyphox_csv_text
from datasets.recording import read_recording
from tools.cmd_import_phone import add_phone_formats, run_phone

G = 9.80665
ACC_COLS = ["Time (s)", "Acceleration x (m/s^2)", "Acceleration y (m/s^2)", "Acceleration z (m/s^2)",
            "Absolute acceleration (m/s^2)"]
GYR_COLS = ["Time (s)", "Gyroscope x (rad/s)", "Gyroscope y (rad/s)", "Gyroscope z (rad/s)", "Absolute (rad/s)"]
LIN_COLS = ["Time (s)", "Linear Acceleration x (m/s^2)", "Linear Acceleration y (m/s^2)", "Linear Acceleration z (m/s^2)"]
START_S = "1765666800.123"  # UNIX seconds, ms resolution, as phyphox writes it
START_NS = 1_765_666_800_123_000_000


def time_csv(events: list[tuple[str, float, str]], sep: str = ",", comma: bool = False) -> str:
    head = sep.join(['"event"', '"experiment time"', '"system time"', '"system time text"'])
    num = (lambda text: text.replace(".", ",")) if comma else (lambda text: text)
    rows = [sep.join([f'"{e}"', num(f"{x:.9E}"), num(s), '"2026-12-13 23:00:00.123 UTC+00:00"']) for e, x, s in events]
    return "\n".join([head] + rows) + "\n"


def motion(t_acc: np.ndarray, t_gyr: np.ndarray, rate_z: float = 0.0, rate_x: float = 0.0):
    """Flat screen up, pitching about x at rate_x and turning about z at rate_z (rad/s)."""
    theta = rate_x * t_acc
    acc = np.column_stack([np.zeros_like(t_acc), G * np.sin(theta), G * np.cos(theta)])
    acc = np.column_stack([acc, np.linalg.norm(acc, axis=1)])
    gyr = np.tile([rate_x, 0.0, rate_z, np.hypot(rate_x, rate_z)], (len(t_gyr), 1))
    return np.column_stack([t_acc, acc]), np.column_stack([t_gyr, gyr])


def export(folder: Path, acc_rows, gyr_rows, events=None, sep=",", comma=False, names=("Accelerometer", "Gyroscope")):
    (folder / "meta").mkdir(parents=True)
    (folder / f"{names[0]}.csv").write_text(phyphox_csv_text(ACC_COLS, acc_rows, sep, comma))
    (folder / f"{names[1]}.csv").write_text(phyphox_csv_text(GYR_COLS, gyr_rows, sep, comma))
    (folder / "meta" / "device.csv").write_text('"property","value"\n"deviceModel","test"\n')
    if events is not False:
        (folder / "meta" / "time.csv").write_text(time_csv(events or [("START", 0.0, START_S)], sep, comma))
    return folder


def test_rest_rotation_and_epoch_clock(tmp_path):
    t_acc = np.arange(0, 2.0, 0.01) + 0.004
    t_gyr = np.arange(0, 2.0, 0.005) + 0.0013
    acc, gyr = motion(t_acc, t_gyr, rate_z=0.7, rate_x=0.3)
    out = tmp_path / "rec"
    report = import_phyphox(export(tmp_path / "exp", acc, gyr), out)
    imu = read_recording(out).imu
    assert check_recording_folder(out) == []
    # Clock: START system time + experiment time, in ns (the ms-resolution start kept exactly).
    inside = t_gyr[(t_gyr >= t_acc[0]) & (t_gyr <= t_acc[-1])]
    np.testing.assert_array_equal(imu.t_ns, START_NS + np.round(inside * 1e9).astype(np.int64))
    # Axes: gyro z = the turn about the screen normal (+, counter-clockwise seen from above); the
    # accelerometer's pitch atan2(ay, az) = integrated gyro x.  At t=0 flat: (0, 0, +g).
    np.testing.assert_allclose(imu.gyro_rad_s, np.tile([0.3, 0.0, 0.7], (len(imu), 1)), rtol=1e-9)
    theta = np.arctan2(imu.accel_m_s2[:, 1], imu.accel_m_s2[:, 2])
    np.testing.assert_allclose(theta, 0.3 * (imu.t_ns - START_NS) / 1e9, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(imu.accel_m_s2, axis=1), G, rtol=1e-6)
    text = " ".join(report.assumptions)
    assert "meta/time.csv" in text and "Android convention" in text and "ASSUMED" in text
    assert "device.csv" not in text  # meta files are not mistaken for sets


def test_rest_screen_up_is_plus_g_on_z(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t)
    import_phyphox(export(tmp_path / "exp", acc, gyr), tmp_path / "rec")
    imu = read_recording(tmp_path / "rec").imu
    np.testing.assert_allclose(imu.accel_m_s2, np.tile([0.0, 0.0, G], (len(t), 1)), rtol=1e-9)


def test_pause_resume_maps_through_the_last_event(tmp_path):
    """START 0 s, PAUSE at 1.0 s, START again (same experiment time) 130.333 s later in system time."""
    events = [("START", 0.0, START_S), ("PAUSE", 1.0, "1765666801.123"), ("START", 1.0, "1765666931.456")]
    t = np.round(np.arange(0, 2.0, 0.01), 6)
    acc, gyr = motion(t, t)
    import_phyphox(export(tmp_path / "exp", acc, gyr, events=events), tmp_path / "rec")
    rec = read_recording(tmp_path / "rec")
    offset_ns = np.round(t * 1e9).astype(np.int64)
    expected = np.where(t < 1.0, START_NS + offset_ns, 1_765_666_931_456_000_000 + offset_ns - 1_000_000_000)
    np.testing.assert_array_equal(rec.imu.t_ns, expected)
    assert len(rec.gaps) == 1 and rec.gaps[0].start_ns == START_NS + 990_000_000  # the pause is a gap, kept
    direct = experiment_to_system_ns(np.array([0.5, 1.0, 1.5]), [(e, x, int(round(float(s) * 1000)) * 1_000_000, 0)
                                                                 for e, x, s in events])
    np.testing.assert_array_equal(direct, [START_NS + 500_000_000, 1_765_666_931_456_000_000,
                                           1_765_666_931_956_000_000])


def test_semicolon_decimal_comma_zip_and_raw_data_names(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t, rate_z=-0.2)
    folder = export(tmp_path / "exp", acc, gyr, sep=";", comma=True)
    assert "9,806650000E0" in (folder / "Accelerometer.csv").read_text()
    assert "1765666800,123" in (folder / "meta" / "time.csv").read_text()
    archive = tmp_path / "export.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for p in folder.rglob("*.csv"):
            z.write(p, p.relative_to(folder).as_posix())
    import_phyphox(archive, tmp_path / "rec")
    imu = read_recording(tmp_path / "rec").imu
    np.testing.assert_allclose(imu.accel_m_s2[:, 2], G, rtol=1e-9)
    np.testing.assert_allclose(imu.gyro_rad_s[:, 2], -0.2, rtol=1e-9)
    assert imu.t_ns[0] == START_NS
    # Two single-sensor exports ("Raw Data.csv" each) given as files, without meta/time.csv.
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "Raw Data.csv").write_text(phyphox_csv_text(ACC_COLS[:4], acc[:, :4]))
    (b / "Raw Data.csv").write_text(phyphox_csv_text(GYR_COLS[:4], gyr[:, :4]))
    report = import_phyphox([a / "Raw Data.csv", b / "Raw Data.csv"], tmp_path / "rec2")
    assert read_recording(tmp_path / "rec2").imu.t_ns[1] == 10_000_000
    assert any("experiment time since START" in x for x in report.assumptions)


def test_nan_padding_dropped_but_nan_values_rejected(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t)
    padded = np.vstack([acc, np.full((3, 5), np.nan)])
    report = import_phyphox(export(tmp_path / "exp", padded, gyr), tmp_path / "rec")
    assert report.n_imu == len(t)
    assert any("dropped 3 trailing rows padded with NaN" in x for x in report.assumptions)
    bad = acc.copy()
    bad[10, 2] = np.nan
    with pytest.raises(RecordingError, match=r"Accelerometer.csv:12: non-finite number 'NaN' in column 'Acceleration y"):
        import_phyphox(export(tmp_path / "exp2", bad, gyr), tmp_path / "rec2")
    assert not (tmp_path / "rec2").exists()


def test_linear_acceleration_only_is_refused(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    _, gyr = motion(t, t)
    folder = tmp_path / "exp"
    folder.mkdir()
    (folder / "Linear Acceleration.csv").write_text(phyphox_csv_text(LIN_COLS, np.column_stack([t, np.zeros((len(t), 3))])))
    (folder / "Gyroscope.csv").write_text(phyphox_csv_text(GYR_COLS, gyr))
    with pytest.raises(RecordingError, match="'Linear Acceleration' excludes gravity"):
        import_phyphox(folder, tmp_path / "rec")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda ls: ls[:5] + [ls[5].replace("E", "x", 1)] + ls[6:], r"Gyroscope.csv:6: .* in column 'Time \(s\)' is not a number"),
        (lambda ls: ls[:5] + [ls[3]] + ls[6:], r"Gyroscope.csv:6: timestamp goes backwards"),
        (lambda ls: [ls[0].replace('"Gyroscope x (rad/s)"', '"Gyro x"')] + ls[1:], r"no gyroscope set"),
        (lambda ls: [ls[0]], r"Gyroscope.csv:1: no data rows after the header"),
        (lambda ls: ls[:4] + [",".join(ls[4].split(",")[:3])] + ls[5:], r"Gyroscope.csv:5: missing column 'Gyroscope z \(rad/s\)'"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, edit, message):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t)
    folder = export(tmp_path / "exp", acc, gyr)
    path = folder / "Gyroscope.csv"
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    with pytest.raises(RecordingError, match=message):
        import_phyphox(folder, tmp_path / "rec")


def test_bad_time_csv(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t)
    folder = export(tmp_path / "exp", acc, gyr, events=[("START", 0.0, "17656668O0.123")])
    with pytest.raises(RecordingError, match=r"time.csv:2: system time '17656668O0.123' is not a number"):
        import_phyphox(folder, tmp_path / "rec")


def test_cli_phyphox(tmp_path, capsys):
    t = np.arange(0, 1.0, 0.01)
    acc, gyr = motion(t, t)
    folder = export(tmp_path / "exp", acc, gyr)
    parser = argparse.ArgumentParser()
    add_phone_formats(parser.add_subparsers(dest="format"))
    assert run_phone(parser.parse_args(["phyphox", str(folder), "--out", str(tmp_path / "rec")])) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and "(phyphox)" in printed and "assumed:" in printed
    head = (tmp_path / "rec/mav0/imu0/sensor.yaml").read_text().splitlines()[0]
    assert head == "# imported from phyphox; assumptions:"
