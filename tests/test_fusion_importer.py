"""ob-gins-vlp importer on small files written in the test."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from datasets.errors import RecordingError
from datasets.importers.ob_gins_vlp import (
    R_body_from_imu,
    import_ob_gins_vlp,
    load_ob_gins_vlp,
)

ANGLES = (0.1781, -0.9389, 180.0)


def _write(tmp_path: Path, imu_rows=None, vlp_rows=None, gt_rows=None):
    imu_rows = imu_rows or [
        "1670059047.388301\t-0.000878\t-0.000200\t-0.048918\t-0.000103\t-0.001747\t0.000039",
        "1670059047.393301\t-0.000892\t-0.000175\t-0.048995\t-0.000643\t0.000685\t0.001082",
        "1670059047.398300\t0.001000\t0.002000\t-0.049000\t0.005000\t-0.010000\t0.020000",
    ]
    vlp_rows = vlp_rows or [
        "1670059052\t1.639\t0.893\t0.310\t37.138\t10.702\t13.891\t1.820\t2.835\t0.1\t0.1\t0.1\t0.1\t0.1",
        "1670059053\t1.641\t0.883\t0.310\t37.275\t10.674\t13.902\t1.879\t2.909\t0.1\t0.1\t0.1\t0.1\t0.1",
    ]
    gt_rows = gt_rows or [
        "1670059052\t1.600\t0.800\t0.310\t37.924\t9.631\t12.950\t1.267\t2.217\t0.05\t0.05\t0.05\t0.05\t0.05",
        "1670059053\t1.600\t0.810\t0.310\t37.924\t9.631\t12.950\t1.267\t2.217\t0.05\t0.05\t0.05\t0.05\t0.05",
    ]
    paths = []
    for name, rows in (("vlp.txt", vlp_rows), ("imu.txt", imu_rows), ("gt.txt", gt_rows)):
        p = tmp_path / name
        p.write_text("\n".join(rows) + "\n", encoding="utf-8")
        paths.append(p)
    return paths


def test_conversions_clock_axes_and_units(tmp_path):
    vlp, imu, gt = _write(tmp_path)
    rec = load_ob_gins_vlp(vlp, imu, gt, ANGLES)
    # source clock kept exactly: decimal seconds -> ns without float round-off
    assert rec.imu.t_ns.tolist() == [1670059047388301000, 1670059047393301000,
                                     1670059047398300000]
    assert rec.vlp.t_ns.tolist() == [1670059052000000000, 1670059053000000000]
    # room axes: (north, east, up) -> (east, north, up)
    np.testing.assert_allclose(rec.vlp.p_m[0], [0.893, 1.639, 0.310])
    np.testing.assert_allclose(rec.waypoints.p_m[1], [0.810, 1.600, 0.310])
    assert np.all(np.isnan(rec.vlp.sigma_m))
    # increments -> rates over the interval ending at t; the first uses the median interval
    R = R_body_from_imu(ANGLES)
    dv2 = np.array([0.001, 0.002, -0.049])
    dth2 = np.radians([0.005, -0.010, 0.020])
    np.testing.assert_allclose(rec.imu.accel_m_s2[2], R @ dv2 / 0.004999, rtol=1e-12)
    np.testing.assert_allclose(rec.imu.gyro_rad_s[2], R @ dth2 / 0.004999, rtol=1e-12)
    median_dt = np.median([0.005, 0.004999])
    np.testing.assert_allclose(rec.imu.accel_m_s2[0],
                               R @ np.array([-0.000878, -0.0002, -0.048918]) / median_dt,
                               rtol=1e-12)
    # at rest the specific force points up the body z axis (FRD z down -> body z up), level
    f = rec.imu.accel_m_s2[0]
    assert f[2] == pytest.approx(9.78, abs=0.01)
    assert math.hypot(f[0], f[1]) < 0.03  # raw x reads 0.18 m/s^2 before the pitch rotation
    # yaw 180 deg: IMU forward is the cart's backward; cart forward is body +y
    np.testing.assert_allclose(R @ np.array([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0], atol=0.02)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_writes_a_recording_folder_that_reads_back(tmp_path):
    from datasets.recording import read_recording

    vlp, imu, gt = _write(tmp_path)
    out = import_ob_gins_vlp(vlp, imu, gt, ANGLES, tmp_path / "rec")
    rec = read_recording(out)
    mem = load_ob_gins_vlp(vlp, imu, gt, ANGLES)
    assert rec.imu.t_ns.tolist() == mem.imu.t_ns.tolist()
    np.testing.assert_allclose(rec.imu.accel_m_s2, mem.imu.accel_m_s2, rtol=1e-9)
    np.testing.assert_allclose(rec.vlp.p_m, mem.vlp.p_m, rtol=1e-12)
    np.testing.assert_allclose(rec.waypoints.p_m, mem.waypoints.p_m, rtol=1e-12)
    assert rec.imu_model.gyroscope_noise_density == pytest.approx(2.0e-4)
    assert (out / "mav0" / "vlp0" / "data.csv").is_file()
    from conformance import check_recording_folder

    assert check_recording_folder(out) == []


@pytest.mark.parametrize("which,rows,problem,line", [
    ("imu", ["1670059047.388301 0.1 0.2 -0.04 0.0 0.0",
             "1670059047.393301 0.1 0.2 -0.04 0.0 0.0 0.0"], "columns", 1),
    ("imu", ["1670059047.388301 0.1 0.2 -0.04 0.0 0.0 0.0",
             "1670059047.393301 0.1 x -0.04 0.0 0.0 0.0"], "not a number", 2),
    ("imu", ["1670059047.388301 0.1 0.2 -0.04 0.0 0.0 0.0",
             "1670059047.383301 0.1 0.2 -0.04 0.0 0.0 0.0"], "does not increase", 2),
    ("vlp", ["1670059052 1.6 0.8 0.31", "167005905a 1.6 0.8 0.31"], "bad timestamp", 2),
    ("gt", ["1670059052 1.6 nan 0.31"], "non-finite", 1),
])
def test_bad_input_names_file_line_and_problem(tmp_path, which, rows, problem, line):
    kwargs = {"imu": dict(imu_rows=rows), "vlp": dict(vlp_rows=rows), "gt": dict(gt_rows=rows)}
    vlp, imu, gt = _write(tmp_path, **kwargs[which])
    with pytest.raises(RecordingError) as err:
        load_ob_gins_vlp(vlp, imu, gt, ANGLES)
    assert err.value.line == line
    assert problem in str(err.value)
    assert err.value.path.name == {"imu": "imu.txt", "vlp": "vlp.txt", "gt": "gt.txt"}[which]


def test_missing_file_is_a_recording_error(tmp_path):
    vlp, imu, gt = _write(tmp_path)
    with pytest.raises(RecordingError, match="missing IMU file"):
        load_ob_gins_vlp(vlp, tmp_path / "nope.txt", gt, ANGLES)
