"""vlp.joint: the pose fitted directly to the POI x LED amplitudes."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.frames import matrix_from_euler_ypr, rotation_error_deg
from vlp.joint import fit_joint, floor_points_from_pose, mirror_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, model_amplitude
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]


def amplitudes_at(model, cam, p, R, uv, gain):
    pts, hits = floor_points_from_pose(cam, p, R, uv)
    assert np.all(hits)
    d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
    return model_amplitude(model, d, gain)


MODELS = {
    "sech": LedModel("sech", np.array([1.0, 0.8, 1.3, 0.9]), np.array([0.5, 0.7, 0.6, 0.9]), np.full(4, 2.6), LED_XY),
    "lambertian": LedModel("lambertian", np.array([1.0, 0.7, 1.2, 0.9]), np.array([1.0, 2.0, 1.5, 3.0]),
                           np.full(4, 2.6), LED_XY),
}


@pytest.mark.parametrize("kind", ["sech", "lambertian"])
def test_joint_recovers_pose_without_noise_from_a_poor_start(kind):
    model = MODELS[kind]
    cam = paper_camera((640, 360), distortion=(0.05, -0.02, 0.0, 0.0))
    p, R = pose_from_ypr_deg([1.4, 1.1, 1.15], 45.0, 6.0, -4.0)
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    gain = np.random.default_rng(4).uniform(0.5, 2.0, size=9)
    a = amplitudes_at(model, cam, p, R, uv, gain)
    start = (p + np.array([0.25, -0.2, 0.1]), R @ matrix_from_euler_ypr(*np.radians([12.0, -5.0, 4.0])))
    fit = fit_joint(model, a, 1e-4 * a, cam, uv, [start])
    assert fit is not None and fit.success
    assert np.linalg.norm(fit.p_m - p) < 1e-3  # "within a few mm": in fact sub-mm
    assert rotation_error_deg(R, fit.R_world_from_body) < 0.05
    np.testing.assert_allclose(np.exp(fit.log_gain) / gain, np.mean(np.exp(fit.log_gain) / gain), rtol=1e-4)
    assert np.nanmax(np.abs(fit.residuals)) < 1e-2
    cov = fit.cov
    np.testing.assert_allclose(cov, cov.T, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_joint_escapes_the_mirror_start_and_fits_the_spread_calibration_free():
    """Started at the mirror (tilt negated) of the truth, the extra starts find the truth; with
    free_shape the common spread of equal LEDs is recovered too."""
    true = LedModel("sech", np.ones(4), np.full(4, 0.55), np.full(4, 2.6), LED_XY)
    cam = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0, 12.0, 8.0)
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    a = amplitudes_at(true, cam, p, R, uv, np.linspace(0.7, 1.4, 9))
    fit = fit_joint(true.with_shape(0.7), a, 1e-4 * a, cam, uv, [mirror_pose(p, R)], free_shape=True,
                    shape_init=0.7)
    assert fit.starts_tried == 4
    assert np.linalg.norm(fit.p_m - p) < 2e-3
    assert rotation_error_deg(R, fit.R_world_from_body) < 0.1
    assert fit.shape_fit == pytest.approx(0.55, rel=1e-3)


def test_a_calibration_free_joint_fit_keeps_its_spread_a_model():
    """Amplitudes no spread explains (every LED equally strong at every POI: the best sech spread
    is 0, infinitely flat; and random orders of strength): the free spread of the
    calibration-free fit stays within SHAPE_RANGE of its start instead of running to exp() = 0
    or inf (which is no LedModel: a replay of an uncalibrated room stopped on that, session 8),
    and a fit that can recover the true spread still does."""
    from vlp.joint import SHAPE_RANGE

    cam = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0, 12.0, 8.0)
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    rng = np.random.default_rng(7)
    model = LedModel("sech", np.ones(4), np.full(4, 0.55), np.full(4, 2.6), LED_XY)
    flat = np.outer(np.linspace(0.5, 1.5, 9), np.ones(4))
    fit = fit_joint(model, flat, 0.01 * flat, cam, uv, [(p, R)], free_shape=True, shape_init=0.55)
    assert fit is not None and fit.shape_fit == pytest.approx(0.55 / SHAPE_RANGE, rel=1e-6)  # at the bound
    for trial in range(4):
        a = rng.uniform(0.01, 1.0, size=(9, 4))
        fit = fit_joint(model, a, 0.01 * a, cam, uv, [(p, R)], free_shape=True, shape_init=0.55)
        assert fit is not None
        assert 0.55 / SHAPE_RANGE * (1 - 1e-9) <= fit.shape_fit <= 0.55 * SHAPE_RANGE * (1 + 1e-9)
    true = model.with_shape(3.0)  # within the range: recovered as before
    a = amplitudes_at(true, cam, p, R, uv, np.linspace(0.7, 1.4, 9))
    fit = fit_joint(model.with_shape(0.55), a, 1e-4 * a, cam, uv, [(p, R)], free_shape=True, shape_init=0.55)
    assert fit.shape_fit == pytest.approx(3.0, rel=1e-3)
