"""vlp.calibration: per-LED parameters from known poses, written into room.yaml."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.records import CameraFrames, GroundTruth, ImuData, ImuModel, Recording
from vlp.config import VlpConfig
from vlp.calibration import (LedCalibration, calibrate_from_amplitudes, calibrate_recording,
                             calibrated_room, write_calibrated_room)
from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, model_amplitude, models_from_calibration
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames
from datasets.frames import xyzw_to_wxyz
from scipy.spatial.transform import Rotation

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]


def random_poses(rng, n):
    return [pose_from_ypr_deg([rng.uniform(0.5, 3.5), rng.uniform(0.5, 3.5), rng.uniform(0.9, 1.4)],
                              rng.uniform(-180, 180), rng.uniform(-15, 15), rng.uniform(-15, 15)) for _ in range(n)]


def model_data(model, cam, poses, uv, rng):
    out = []
    for p, R in poses:
        pts, _ = floor_points_from_pose(cam, p, R, uv)
        d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
        out.append(model_amplitude(model, d, rng.uniform(0.3, 3.0, size=len(uv))))
    return np.array(out)


@pytest.mark.parametrize("kind", ["sech", "lambertian"])
def test_calibration_recovers_per_led_parameters_from_noiseless_data(kind):
    rng = np.random.default_rng(8)
    cam = paper_camera((320, 180))
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 8, cam.resolution).patch_centers_px)
    if kind == "sech":
        true = LedModel("sech", np.array([2.0, 1.6, 2.6, 1.8]), np.array([0.5, 0.7, 0.6, 0.9]),
                        np.full(4, 2.6), LED_XY)
    else:
        true = LedModel("lambertian", np.array([2.0, 1.4, 2.4, 1.8]), np.array([1.0, 2.5, 1.5, 4.0]),
                        np.full(4, 2.6), LED_XY)
    poses = random_poses(rng, 25)
    a = model_data(true, cam, poses, uv, rng)
    cal = calibrate_from_amplitudes(a, 1e-6 * a, poses, cam, uv, ROOM)
    scale = cal.sech_c_rel if kind == "sech" else cal.lambertian_power_rel
    shape = cal.sech_sigma_per_m if kind == "sech" else cal.lambertian_m
    np.testing.assert_allclose(scale, true.scale / true.scale[0], rtol=1e-6)  # relative to LED 0
    np.testing.assert_allclose(shape, true.shape, rtol=1e-6)
    assert cal.preferred_model == kind
    assert cal.samples == 25 * 9


def test_calibrated_room_round_trips_through_room_yaml(tmp_path):
    cal = LedCalibration(np.array([1.0, 0.8, 1.2, 0.9]), np.array([0.5, 0.6, 0.7, 0.8]),
                         np.array([1.0, 0.7, 1.1, 0.95]), np.array([1.0, 1.5, 2.0, 2.5]), 1.3, 1.1, 99)
    room = calibrated_room(ROOM, cal)
    models = models_from_calibration(room)
    np.testing.assert_allclose(models["sech"].scale, cal.sech_c_rel)
    np.testing.assert_allclose(models["lambertian"].shape, cal.lambertian_m)
    assert models_from_calibration(ROOM) is None
    recording = pytest.importorskip("datasets.recording", reason="the lead's room.yaml writer")
    path = write_calibrated_room(tmp_path / "room.yaml", ROOM, cal)
    back = models_from_calibration(recording.read_room_yaml(path))
    np.testing.assert_allclose(back["sech"].shape, cal.sech_sigma_per_m, rtol=1e-12)
    np.testing.assert_allclose(back["lambertian"].scale, cal.lambertian_power_rel, rtol=1e-12)
    assert recording.read_room_yaml(path).leds[2].calibration["preferred_model"] == "lambertian"  # rms 1.1 < 1.3


def stop_and_go_recording(room, cam, poses, frames_per_pose, rng, **render):
    """Frames of a walk that stands still at each pose (in-memory Recording, GT per frame)."""
    t_all, fr_all, gt_p, gt_q = [], [], [], []
    t0 = 1_000_000_000
    for p, R in poses:
        t, fr = render_frames(room, cam, p, R, frames_per_pose, rng, t0_ns=t0, **render)
        t0 = int(t[-1]) + 20_000_000
        t_all.append(t)
        fr_all.append(fr)
        gt_p += [p] * len(t)
        gt_q += [xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())] * len(t)
    t = np.concatenate(t_all)
    frames = np.concatenate(fr_all)
    gt = GroundTruth(t, np.array(gt_p), np.array(gt_q), np.zeros((len(t), 3)), np.zeros((len(t), 3)),
                     np.zeros((len(t), 3)))
    imu = ImuData(t, np.zeros((len(t), 3)), np.tile([0, 0, 9.81], (len(t), 1)))
    cf = CameraFrames(t, tuple(f"{x}.png" for x in t), None, loader=lambda i: frames[i],
                      bit_depth=8 * frames.dtype.itemsize)
    return Recording(None, ImuModel(200.0, 1e-4, 1e-5, 1e-3, 1e-4), imu, room, cam, cf, gt)


def test_calibrate_recording_on_rendered_frames_recovers_lambertian_fixtures():
    """A stop-and-go walk rendered with generalised-Lambertian LEDs of unequal power and order:
    calibrate_recording finds them (relative power, m) and prefers the Lambertian model."""
    room = paper_room(power=(1.0, 0.8, 1.25, 0.9), lambertian_m=(1.0, 1.6, 1.2, 2.2))
    rng = np.random.default_rng(21)
    cam = paper_camera((160, 90), exposure_s=0.002)
    rec = stop_and_go_recording(room, cam, random_poses(rng, 6), 50, rng, bit_depth=16, albedo_texture=0.2)
    cal = calibrate_recording(rec, VlpConfig(poi_size_px=8), hop=50)
    # 6 stops x 9 POIs, less the 3 whose floor points lie outside the room's floor bounds (a ray
    # past the walls would see a wall: vlp.calibration.calibration_samples drops them)
    assert cal.samples == 6 * 9 - 3
    np.testing.assert_allclose(cal.lambertian_power_rel, np.array([1.0, 0.8, 1.25, 0.9]), rtol=0.03)
    np.testing.assert_allclose(cal.lambertian_m, [1.0, 1.6, 1.2, 2.2], atol=0.1)
    assert cal.preferred_model == "lambertian"
