"""The Indoor Location Competition importer on small files written here in the source format."""
from __future__ import annotations

import math

import numpy as np
import pytest

from datasets.errors import RecordingError
from datasets.importers.indoor_competition import (
    BMI160_ACCEL_NOISE,
    BMI160_GYRO_NOISE,
    import_indoor_competition,
    read_indoor_competition,
)
from datasets.recording import read_recording
from conformance import check_recording_folder

HEADER = (
    "#\tstartTime:1574559495255\n"
    "#\tSiteID:abc\tSiteName:test\tFloorId:f\tFloorName:F1\n"
    "#\ttype:1\tname:BMI160 Accelerometer\tvendor:BOSCH\n"
)


def trace_text(n: int = 40, gyro_shift_ms: int = 0) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    t0 = 1574559495401
    lines = [HEADER.rstrip("\n"), f"{t0 - 140}\tTYPE_WAYPOINT\t81.317215\t93.31349"]
    t_ms = t0 + 20 * np.arange(n)
    acc = np.column_stack([0.1 * np.sin(0.3 * np.arange(n)), 0.2 + 0.0 * t_ms, 9.8 + 0.5 * np.cos(0.7 * np.arange(n))])
    gyr = np.column_stack([0.01 * np.arange(n), -0.02 * np.arange(n), 0.5 + 0.0 * t_ms])  # linear: exact interpolation
    for k in range(n):
        lines.append(f"{t_ms[k]}\tTYPE_ACCELEROMETER\t{acc[k, 0]:.7f}\t{acc[k, 1]:.7f}\t{acc[k, 2]:.7f}\t2")
        lines.append(f"{t_ms[k] + gyro_shift_ms}\tTYPE_GYROSCOPE\t{gyr[k, 0]:.7f}\t{gyr[k, 1]:.7f}\t{gyr[k, 2]:.7f}\t3")
        lines.append(f"{t_ms[k]}\tTYPE_MAGNETIC_FIELD\t29.7\t6.4\t-30.0\t3")
        lines.append(f"{t_ms[k]}\tTYPE_ROTATION_VECTOR\t0.06\t0.08\t0.57\t3")
        if k == 10:
            lines.append(f"{t_ms[k]}\tTYPE_WIFI\tssid\t1e:74:9c:a7:b2:e4\t-54\t5805\t{t_ms[k]}")
    lines.append(f"{t_ms[-1] - 5}\tTYPE_WAYPOINT\t75.371765\t94.800575")
    lines.append("#\tendTime:1574559526762")
    return "\n".join(lines) + "\n", t_ms, acc, gyr


def test_import_round_trip(tmp_path):
    text, t_ms, acc, gyr = trace_text()
    src = tmp_path / "trace.txt"
    src.write_text(text)
    out = import_indoor_competition(src, tmp_path / "rec", with_orientation=True)
    assert check_recording_folder(out) == []
    rec = read_recording(out)
    assert rec.warnings == ()
    np.testing.assert_array_equal(rec.imu.t_ns, t_ms.astype(np.int64) * 1_000_000)  # source clock, ms -> ns
    np.testing.assert_allclose(rec.imu.accel_m_s2, acc, atol=1e-7)
    np.testing.assert_allclose(rec.imu.gyro_rad_s, gyr, atol=1e-7)
    assert rec.imu_model.rate_hz == pytest.approx(50.0)
    assert rec.imu_model.gyroscope_noise_density == pytest.approx(math.radians(0.007))
    assert rec.imu_model.accelerometer_noise_density == pytest.approx(1.765e-3, rel=1e-3)
    assert "ASSUMED" in (out / "mav0" / "imu0" / "sensor.yaml").read_text()
    wp = rec.waypoints
    np.testing.assert_array_equal(wp.t_ns, np.array([1574559495261, t_ms[-1] - 5]) * 1_000_000)
    np.testing.assert_allclose(wp.p_m[:, :2], [[81.317215, 93.31349], [75.371765, 94.800575]])
    assert np.isnan(wp.p_m[:, 2]).all()
    lines = (out / "mav0" / "orientation0" / "data.csv").read_text().splitlines()
    assert lines[0] == "#timestamp [ns],q_w,q_x,q_y,q_z"
    q = np.array([float(v) for v in lines[1].split(",")[1:]])
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-8)
    assert q[1:] == pytest.approx([0.06, 0.08, 0.57])


def test_gyro_is_resampled_onto_accelerometer_times(tmp_path):
    text, t_ms, acc, gyr = trace_text(gyro_shift_ms=7)
    src = tmp_path / "trace.txt"
    src.write_text(text)
    trace = read_indoor_competition(src)
    # Accelerometer samples before the first gyro sample are dropped (no extrapolation).
    np.testing.assert_array_equal(trace.imu.t_ns, t_ms[1:] * 1_000_000)
    # The gyro here is linear in the sample index, so interpolation is exact: value at t - 7 ms.
    expected = gyr[1:] - (7.0 / 20.0) * np.array([0.01, -0.02, 0.0])
    np.testing.assert_allclose(trace.imu.gyro_rad_s, expected, atol=1e-7)
    assert BMI160_GYRO_NOISE > 0 and BMI160_ACCEL_NOISE > 0


@pytest.mark.parametrize(
    "bad_line, problem",
    [
        ("1574559495500\tTYPE_ACCELEROMETER\t0.1\tx\t9.8\t2", "not a number"),
        ("1574559495500\tTYPE_GYROSCOPE\t0.1\t0.2", "has 2 values, needs 3"),
        ("1574559495500\tTYPE_ACCELEROMETER\t0.1\tnan\t9.8\t2", "non-finite"),
        ("15745594955.5\tTYPE_WAYPOINT\t1.0\t2.0", "not an integer"),
        ("1574559495402\tTYPE_ACCELEROMETER\t0.1\t0.2\t9.8\t2", "does not increase"),
        ("garbage", "expected"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, bad_line, problem):
    text, _, _, _ = trace_text()
    lines = text.splitlines()
    insert_at = 30  # after accelerometer rows up to t0 + 200 ms, so t0 + 1 ms goes backwards
    lines.insert(insert_at, bad_line)
    src = tmp_path / "bad.txt"
    src.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError) as info:
        import_indoor_competition(src, tmp_path / "rec")
    err = info.value
    assert err.path == src
    assert err.line == insert_at + 1
    assert problem in err.problem
    assert str(err).startswith(f"{src}:{insert_at + 1}: ")
    assert not (tmp_path / "rec").exists()


def test_missing_streams_and_missing_file(tmp_path):
    src = tmp_path / "empty.txt"
    src.write_text(HEADER + "1574559495263\tTYPE_WAYPOINT\t81.3\t93.3\n")
    with pytest.raises(RecordingError, match="TYPE_ACCELEROMETER"):
        read_indoor_competition(src)
    with pytest.raises(RecordingError, match="missing file"):
        read_indoor_competition(tmp_path / "nope.txt")
