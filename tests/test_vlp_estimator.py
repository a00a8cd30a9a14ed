"""vlp.estimator: the streaming pipeline end to end on rendered frames (Lambertian LEDs)."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.frames import rotation_error_deg
from datasets.records import CameraFrames, ImuData, ImuModel, Recording
from test_vlp_calibration import random_poses, stop_and_go_recording
from vlp.calibration import calibrate_recording, calibrated_room
from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator, run_vlp, window_times_ns
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames


def static_frames(cam, p, R, n=60, seed=0, room=None, **kw):
    return render_frames(room or paper_room(), cam, p, R, n, np.random.default_rng(seed), **kw)


def test_results_carry_the_window_centre_and_follow_the_hop():
    cam = paper_camera((160, 90), exposure_s=0.004, line_time_s=5e-5)
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t, frames = static_frames(cam, p, R, n=66, bit_depth=16)
    t = t + np.arange(len(t)) * 37  # stamps need not be exactly periodic
    cfg = VlpConfig(ranging="nominal", model="lambertian", poi_size_px=8, hop=5)
    est = VlpEstimator(paper_room(), cam, cfg)
    out = [(i, est.push(int(t[i]), frames[i])) for i in range(len(t))]
    got = [(i, r) for i, r in out if r is not None]
    assert [i for i, _ in got] == [49, 54, 59, 64]
    mean_row = float(np.mean(est.pixels_px[:, 1]))
    for i, r in got:
        first, last = int(t[i - 49]), int(t[i])
        centre = (first + last) // 2 + 2_000_000 + int(round(mean_row * 5e-5 * 1e9))
        assert r.t_ns == centre
        assert r.arrival_t_ns == last + 4_000_000 + int(round(90 * 5e-5 * 1e9))
        assert r.measurement.t_ns == r.t_ns and r.measurement.arrival_t_ns == r.arrival_t_ns
    assert window_times_ns(0, 980_000_000, paper_camera(exposure_s=None), 0.0) == (490_000_000, 980_000_000)


@pytest.mark.parametrize("method", ["paper", "joint"])
def test_pipeline_recovers_a_static_pose_from_rendered_frames(method):
    """Frames rendered with cos^m(phi) cos(psi) / D^2 LEDs, exposure integral and a rolling
    shutter; the estimator with that model recovers the paper's static pose."""
    cam = paper_camera((320, 180), exposure_s=0.002, line_time_s=2e-5, distortion=(0.04, -0.01, 0, 0))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0, 5.0, -3.0)
    t, frames = static_frames(cam, p, R, n=50, bit_depth=16)
    est = VlpEstimator(paper_room(), cam, VlpConfig(ranging="nominal", model="lambertian", poi_size_px=8,
                                                    method=method))
    res = [est.push(int(ti), f) for ti, f in zip(t, frames)][-1]
    assert res is not None and res.accepted
    assert np.linalg.norm(res.p_m - p) < 5e-3
    assert rotation_error_deg(R, res.R_world_from_body) < 0.3
    np.testing.assert_allclose(np.degrees(res.ypr_rad), [45.0, 5.0, -3.0], atol=0.3)
    assert res.amplitudes.shape == res.residuals.shape == res.ranges_m.shape == (9, 4)
    assert np.all(res.poi_valid)
    m = res.measurement
    assert m.cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(m.cov) > 0)


def test_room_calibrated_with_one_camera_serves_another():
    """Calibrate on a stop-and-go walk filmed at 160x90, 8-bit, 2 ms; estimate with a 320x180,
    16-bit, sRGB, 1 ms camera: the fixtures' parameters carry over (issue 3, item 4)."""
    room = paper_room(power=(1.0, 0.8, 1.25, 0.9), lambertian_m=(1.0, 1.6, 1.2, 2.2))
    rng = np.random.default_rng(33)
    cam_a = paper_camera((160, 90), exposure_s=0.002)
    walk = stop_and_go_recording(room, cam_a, random_poses(rng, 6), 50, rng, bit_depth=8, full_scale=0.6,
                                 noise_std=0.3)
    cal = calibrate_recording(walk, VlpConfig(poi_size_px=8), hop=50)
    calibrated = calibrated_room(room, cal)

    cam_b = paper_camera((320, 180), exposure_s=0.001, tone_curve="srgb")
    p, R = pose_from_ypr_deg([2.2, 1.6, 1.2], -30.0, 4.0, 6.0)
    t, frames = static_frames(cam_b, p, R, n=55, room=room, bit_depth=16, albedo_texture=0.3, shading=0.3)
    cf = CameraFrames(t, tuple(f"{x}.png" for x in t), None, loader=lambda i: frames[i], bit_depth=16)
    imu = ImuData(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    rec = Recording(None, ImuModel(200.0, 1e-4, 1e-5, 1e-3, 1e-4), imu, room, cam_b, cf)
    traj, results = run_vlp(rec, calibrated, VlpConfig(ranging="calibrated", model="lambertian",
                                                       poi_size_px=8, hop=5))
    assert len(results) == 2 and len(traj) == 2
    last = results[-1]
    assert np.linalg.norm(last.p_m - p) < 0.02
    assert rotation_error_deg(R, last.R_world_from_body) < 1.0
    np.testing.assert_allclose(traj.p_m[-1], last.p_m)
    assert traj.t_ns[-1] == last.t_ns
    with pytest.raises(ConfigError):
        VlpEstimator(room, cam_b, VlpConfig(ranging="calibrated"))  # uncalibrated room
