"""Recording folder reader/writer: round trips and every reading rule of RECORDING.md."""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from datasets.errors import RecordingError
from datasets.records import (
    CameraModel,
    FloorZone,
    GroundTruth,
    ImuData,
    ImuModel,
    Led,
    Room,
    Trajectory,
    VlpFixes,
    Waypoints,
)
from datasets.recording import RecordingWriter, read_recording, read_tum, write_tum

W, H = 64, 36


def make_recording(root: Path, rng_seed: int = 3) -> Path:
    rng = np.random.default_rng(rng_seed)
    room = Room(
        ceiling_height_m=2.6,
        floor_bounds_m=np.array([[0.0, 0.0], [4.0, 4.0]]),
        leds=tuple(
            Led(i, np.array(p, dtype=float), f)
            for i, (p, f) in enumerate([((1.0, 0.5, 2.6), 101), ((1.0, 3.0, 2.6), 106), ((3.2, 0.5, 2.6), 113)])
        ),
        floor_default="white_mat",
        zones=(FloorZone("glossy_wood", np.array([[2.0, 0.0], [4.0, 0.0], [4.0, 2.0], [2.0, 2.0]])),),
    )
    cam = CameraModel(50.0, (W, H), np.array([50.0, 50.0, 31.5, 17.5]), np.array([0.01, -0.002, 0.0, 0.0]),
                      np.diag([1.0, -1.0, -1.0, 1.0]), 0.002, 2.0e-5, "srgb")
    imu_model = ImuModel(200.0, 1.2e-4, 2.0e-5, 1.6e-3, 3.0e-4)
    n = 40
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    t = np.delete(t, [20, 21, 22])  # an IMU hole: data, not an error
    imu = ImuData(t, rng.normal(0, 0.01, (len(t), 3)), rng.normal([0, 0, 9.81], 0.02, (len(t), 3)))
    gt = GroundTruth(t, rng.normal(0, 1, (len(t), 3)), np.tile([1.0, 0, 0, 0], (len(t), 1)),
                     np.zeros((len(t), 3)), np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    writer = RecordingWriter(root, room=room, camera=cam, imu_model=imu_model, camera_comment="test frames")
    for i in range(5):
        writer.add_frame(1_000_000_000 + i * 20_000_000, rng.integers(0, 255, (H, W), dtype=np.uint8))
    vlp = VlpFixes(t[:3], np.ones((3, 3)), np.array([[0.1, 0.1, np.nan]] * 3))
    wp = Waypoints(t[:2], np.array([[1.0, 2.0, np.nan], [2.0, 3.0, 0.0]]))
    return writer.finish(imu, gt, vlp, wp)


@pytest.fixture()
def rec_dir(tmp_path: Path) -> Path:
    return make_recording(tmp_path / "walk")


def test_round_trip_keeps_every_value(rec_dir: Path) -> None:
    rec = read_recording(rec_dir, check_frames=True)
    assert rec.warnings == ()
    assert len(rec.imu) == 37 and len(rec.frames) == 5 and rec.frames.bit_depth == 8
    assert rec.camera.tone_curve == "srgb" and rec.camera.line_time_s == 2.0e-5
    np.testing.assert_array_equal(rec.camera.distortion, [0.01, -0.002, 0.0, 0.0])
    assert [led.frequency_hz for led in rec.room.leds] == [101, 106, 113]
    assert rec.room.material_at(np.array([[3.0, 1.0], [1.0, 3.0]])).tolist() == ["glossy_wood", "white_mat"]
    assert np.isnan(rec.vlp.sigma_m[:, 2]).all() and rec.vlp.sigma_m[0, 0] == 0.1
    assert np.isnan(rec.waypoints.p_m[0, 2]) and rec.waypoints.p_m[1, 2] == 0.0
    # exact float round trip of the IMU samples
    again = make_recording(rec_dir.parent / "again")
    rec2 = read_recording(again)
    np.testing.assert_array_equal(rec.imu.gyro_rad_s, rec2.imu.gyro_rad_s)
    # the hole of 3 samples is reported as a gap
    assert [(g.stream, g.missing) for g in rec.gaps] == [("imu0", 3)]


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    def digest(root: Path) -> str:
        h = hashlib.sha256()
        for p in sorted(root.rglob("*")):
            if p.is_file():
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
        return h.hexdigest()

    assert digest(make_recording(tmp_path / "a")) == digest(make_recording(tmp_path / "b"))
    assert digest(make_recording(tmp_path / "c", rng_seed=4)) != digest(make_recording(tmp_path / "a2"))


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (old, text[:400])
    path.write_text(text.replace(old, new, 1))


def _expect(root: Path, file_end: str, line: int | None, words: str, check_frames: bool = False) -> None:
    with pytest.raises(RecordingError) as info:
        read_recording(root, check_frames=check_frames)
    err = info.value
    assert str(err.path).endswith(file_end), str(err)
    assert err.line == line, str(err)
    assert words in err.problem, str(err)
    assert str(err).count("\n") == 0


def test_missing_file(rec_dir: Path) -> None:
    (rec_dir / "mav0/imu0/data.csv").unlink()
    _expect(rec_dir, "imu0/data.csv", None, "missing file")


def test_missing_room_with_camera(rec_dir: Path) -> None:
    (rec_dir / "room.yaml").unlink()
    _expect(rec_dir, "room.yaml", None, "required when mav0/cam0 exists")


def test_missing_column(rec_dir: Path) -> None:
    p = rec_dir / "mav0/imu0/data.csv"
    lines = p.read_text().splitlines()
    lines[4] = ",".join(lines[4].split(",")[:5])
    p.write_text("\n".join(lines) + "\n")
    _expect(rec_dir, "imu0/data.csv", 5, "missing column 'a_RS_S_y [m s^-2]'")


def test_missing_required_key(rec_dir: Path) -> None:
    p = rec_dir / "mav0/cam0/sensor.yaml"
    p.write_text("\n".join(line for line in p.read_text().splitlines() if not line.startswith("intrinsics")) + "\n")
    _expect(rec_dir, "cam0/sensor.yaml", 2, "missing required key 'intrinsics'")


def test_non_finite_number(rec_dir: Path) -> None:
    p = rec_dir / "mav0/imu0/data.csv"
    lines = p.read_text().splitlines()
    cells = lines[3].split(",")
    cells[2] = "nan"
    lines[3] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    _expect(rec_dir, "imu0/data.csv", 4, "non-finite number 'nan' in column 'w_RS_S_y [rad s^-1]'")


def test_non_finite_yaml(rec_dir: Path) -> None:
    _edit(rec_dir / "room.yaml", "ceiling_height_m: 2.6", "ceiling_height_m: .inf")
    _expect(rec_dir, "room.yaml", 2, "non-finite")


def test_timestamps_backwards(rec_dir: Path) -> None:
    p = rec_dir / "mav0/state_groundtruth_estimate0/data.csv"
    lines = p.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    p.write_text("\n".join(lines) + "\n")
    _expect(rec_dir, "state_groundtruth_estimate0/data.csv", 4, "timestamp goes backwards")


def test_frame_size_disagrees(rec_dir: Path) -> None:
    name = sorted((rec_dir / "mav0/cam0/data").iterdir())[2]
    cv2.imwrite(str(name), np.zeros((H, W + 1), np.uint8))
    _expect(rec_dir, name.name, None, f"frame is {W + 1}x{H} but cam0/sensor.yaml says {W}x{H}", check_frames=True)


def test_frame_bit_depth_disagrees(rec_dir: Path) -> None:
    name = sorted((rec_dir / "mav0/cam0/data").iterdir())[3]
    cv2.imwrite(str(name), np.zeros((H, W), np.uint16))
    _expect(rec_dir, name.name, None, "16-bit frame among 8-bit frames", check_frames=True)


def test_filename_leaving_data_folder(rec_dir: Path) -> None:
    p = rec_dir / "mav0/cam0/data.csv"
    lines = p.read_text().splitlines()
    t = lines[2].split(",")[0]
    lines[2] = f"{t},../../room.yaml"
    p.write_text("\n".join(lines) + "\n")
    _expect(rec_dir, "cam0/data.csv", 3, "leaves cam0/data/")


def test_missing_frame_file(rec_dir: Path) -> None:
    sorted((rec_dir / "mav0/cam0/data").iterdir())[1].unlink()
    _expect(rec_dir, "cam0/data.csv", 3, "is missing")


def test_frame_size_checked_against_resolution_key(rec_dir: Path) -> None:
    _edit(rec_dir / "mav0/cam0/sensor.yaml", f"resolution: [{W}, {H}]", f"resolution: [{W}, {H}, 3]")
    _expect(rec_dir, "cam0/sensor.yaml", 4, "expected 2 numbers, got 3")


def test_bad_tone_curve_and_exposure(rec_dir: Path) -> None:
    _edit(rec_dir / "mav0/cam0/sensor.yaml", "tone_curve: srgb", "tone_curve: gamma:x")
    _expect(rec_dir, "cam0/sensor.yaml", 12, "expected linear, srgb or gamma:<g>")


def test_unknown_key_is_a_warning(rec_dir: Path) -> None:
    p = rec_dir / "room.yaml"
    p.write_text(p.read_text() + "ceiling_heigth_m: 2.7\n")
    rec = read_recording(rec_dir)
    assert len(rec.warnings) == 1 and "unknown key 'ceiling_heigth_m'" in rec.warnings[0]
    assert rec.warnings[0].startswith(str(p) + ":")


def test_yaml12_float_without_dot_is_a_number(rec_dir: Path) -> None:
    _edit(rec_dir / "mav0/imu0/sensor.yaml", "gyroscope_random_walk: 2.0e-05", "gyroscope_random_walk: 2e-5")
    assert read_recording(rec_dir).imu_model.gyroscope_random_walk == 2e-5


def test_yaml_syntax_error_names_line(rec_dir: Path) -> None:
    _edit(rec_dir / "room.yaml", "leds:", "leds: [")
    with pytest.raises(RecordingError) as info:
        read_recording(rec_dir)
    assert "YAML syntax" in str(info.value) and info.value.line is not None


def test_duplicate_frequency_rejected(rec_dir: Path) -> None:
    _edit(rec_dir / "room.yaml", "frequency_hz: 106", "frequency_hz: 101")
    _expect(rec_dir, "room.yaml", 6, "used by two LEDs")


def test_tum_round_trip_and_position_only(tmp_path: Path) -> None:
    t = np.array([1_000_000_001, 1_500_000_000, 12_000_000_000], dtype=np.int64)
    q = np.array([[1.0, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [0, 0, 0, 1.0]])
    traj = Trajectory("fused", t, np.arange(9.0).reshape(3, 3) / 7, q)
    back = read_tum(write_tum(tmp_path / "f.tum", traj))
    np.testing.assert_array_equal(back.t_ns, t)
    np.testing.assert_array_equal(back.p_m, traj.p_m)
    np.testing.assert_array_equal(back.q_wxyz, q)
    text = (tmp_path / "f.tum").read_text().splitlines()
    assert text[2].split()[0] == "1.000000001" and text[2].split()[4:] == ["0.0", "0.0", "0.0", "1.0"]
    po = read_tum(write_tum(tmp_path / "p.tum", Trajectory("vlp0", t, traj.p_m)))
    assert po.q_wxyz is None
    assert "position-only" in (tmp_path / "p.tum").read_text().splitlines()[0]


def test_our_headers_are_the_documents_headers() -> None:
    from conformance import HEADERS, SHARED_DOC, headers_from_doc

    if not SHARED_DOC.is_file():
        pytest.skip("../shared/docs/RECORDING.md not present: cannot compare headers with the contract")
    doc = headers_from_doc()
    assert set(doc) == set(HEADERS)
    for rel, header in doc.items():
        assert HEADERS[rel] == header, rel


def test_written_recording_conforms(rec_dir: Path) -> None:
    from conformance import check_recording_folder

    assert check_recording_folder(rec_dir) == []
