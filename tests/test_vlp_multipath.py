"""vlp.multipath (learnt log-amplitude correction over the floor), its use in the floor-point and
joint fits, the motion-aware / detrended calibration, model-error inflation and the gravity prior."""
from __future__ import annotations

import numpy as np
import pytest

from datasets import recording
from datasets.frames import so3_exp
from datasets.errors import ConfigError
from vlp.calibration import (CalibrationSamples, LedCalibration, calibrated_room, detrended_amplitudes,
                             fit_models, write_calibrated_room)
from vlp.config import VlpConfig
from vlp.estimator import batch_amplitudes
from vlp.floorpoint import solve_floor_points
from vlp.joint import fit_joint, floor_points_from_pose
from vlp.multipath import (FloorCorrection, MultipathFitConfig, empty_correction, fit_floor_correction)
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, inflate_sigma, log_model, log_model_xy, models_from_calibration
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]
TRUE_LAW = LedModel("lambertian", np.array([1.0, 0.8, 1.2, 0.9]), np.array([0.8, 1.0, 1.2, 0.9]),
                    np.full(4, 2.6), LED_XY)


def true_field(xy: np.ndarray) -> np.ndarray:
    """A smooth per-LED multipath-like field (…, 4): grows toward the walls far from each LED."""
    x, y = xy[..., 0], xy[..., 1]
    out = [0.05 * np.cos(0.6 * x + k) * np.sin(0.5 * y + 0.3 * k) + 0.02 * k * (x / 4.0) for k in range(4)]
    return np.stack(out, axis=-1)


def spline_of(field, bounds, step=0.5) -> FloorCorrection:
    """Least-squares spline of ``field`` on a dense floor grid (the representable truth)."""
    g = empty_correction(bounds, 4, step)
    xs = np.linspace(bounds[0][0], bounds[1][0], 60)
    X, Y = np.meshgrid(xs, xs)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    Phi = g.design(xy)
    coef = np.linalg.lstsq(Phi, field(xy), rcond=None)[0]  # (nb, K)
    return FloorCorrection(g.origin_xy_m, g.step_m, coef.T.reshape(4, *g.shape))


def test_bspline_basis_is_a_partition_of_unity_and_gradient_matches_finite_differences():
    g = empty_correction(ROOM.floor_bounds_m, 4, 0.5)
    rng = np.random.default_rng(3)
    xy = rng.uniform(ROOM.floor_bounds_m[0], ROOM.floor_bounds_m[1], (50, 2))
    np.testing.assert_allclose(g.design(xy).sum(axis=1), 1.0, atol=1e-12)
    c = FloorCorrection(g.origin_xy_m, g.step_m, rng.normal(0, 0.1, (4, *g.shape)))
    # a constant coefficient grid is that constant everywhere
    const = FloorCorrection(g.origin_xy_m, g.step_m, np.full((4, *g.shape), 0.3))
    np.testing.assert_allclose(const.log_factor(xy), 0.3, atol=1e-12)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (c.log_factor(xy + e) - c.log_factor(xy - e)) / (2 * h)
        np.testing.assert_allclose(c.gradient(xy)[..., j], fd, atol=1e-7)
    # design rows reproduce log_factor
    np.testing.assert_allclose(g.design(xy) @ c.log_coef.reshape(4, -1).T, c.log_factor(xy), atol=1e-12)
    # outside the grid: the border value, zero gradient
    far = np.array([[50.0, 2.0]])
    np.testing.assert_allclose(c.log_factor(far), c.log_factor(np.array([[g.origin_xy_m[0] + (g.shape[1] - 2) * 0.5, 2.0]])))
    assert np.all(c.gradient(far)[..., 0] == 0.0)


def _samples(n, rng, field, noise=0.0):
    """Static (window, POI) samples at random floor points with random gains."""
    xy = rng.uniform([0.0, 0.0], [4.2, 3.5], (n, 2))
    d = np.linalg.norm(xy[:, None] - LED_XY[None], axis=-1)
    logg = rng.uniform(-1.0, 1.0, n)
    la = log_model(TRUE_LAW, d) + field(xy) + logg[:, None] + noise * rng.normal(size=(n, 4))
    a = np.exp(la) * 100.0
    return CalibrationSamples(a, np.full_like(a, 1e-3) if noise == 0 else noise * a, xy[:, None], d[:, None],
                              np.zeros(n))


def test_fit_floor_correction_recovers_a_representable_field_up_to_the_gain():
    rng = np.random.default_rng(5)
    truth = spline_of(true_field, ROOM.floor_bounds_m, step=1.0)
    s = _samples(800, rng, truth.log_factor)
    grid = empty_correction(ROOM.floor_bounds_m, 4, 1.0)
    e = np.log(s.amplitude) - log_model(TRUE_LAW, s.path_d_m[:, 0])
    w = np.full(e.shape, 1e3)
    corr, info = fit_floor_correction(e, w, grid.design(s.path_xy_m[:, 0])[:, None, :].repeat(4, 1), grid,
                                      MultipathFitConfig(lambdas=(1e-6,), ridge=1e-6))
    xy = rng.uniform([0.3, 0.3], [3.9, 3.2], (400, 2))
    diff = corr.log_factor(xy) - truth.log_factor(xy)
    diff -= diff.mean(axis=1, keepdims=True)  # a field common to all LEDs is the POI gain's
    diff -= diff.mean(axis=0)  # per-LED constant: the LED's scale
    assert np.max(np.abs(diff)) < 2e-3
    assert info["rms_after"] < 0.05 * info["rms_before"]


def test_calibration_with_correction_gives_exact_floor_points_where_the_law_alone_is_biased():
    rng = np.random.default_rng(11)
    truth = spline_of(true_field, ROOM.floor_bounds_m, step=1.0)
    s = _samples(300, rng, truth.log_factor)
    cal = fit_models(s, ROOM, multipath=MultipathFitConfig(step_m=1.0, lambdas=(1e-4,), ridge=1e-4), rounds=2)
    plain = fit_models(s, ROOM, multipath=None, rounds=1)
    models = models_from_calibration(calibrated_room(ROOM, cal))
    plain_model = models_from_calibration(calibrated_room(ROOM, plain))["lambertian"]
    assert models["lambertian"].correction is not None and plain_model.correction is None
    # noise-free amplitudes at new floor points
    xy = rng.uniform([0.5, 0.5], [3.7, 3.0], (20, 2))
    d = np.linalg.norm(xy[:, None] - LED_XY[None], axis=-1)
    a = np.exp(log_model(TRUE_LAW, d) + truth.log_factor(xy)) * rng.uniform(50, 200, (20, 1))
    sig = 1e-3 * a
    fit = solve_floor_points(models["lambertian"], a, sig, ROOM.floor_bounds_m)
    fit0 = solve_floor_points(plain_model, a, sig, ROOM.floor_bounds_m)
    err = np.linalg.norm(fit.xy_m - xy, axis=1)
    err0 = np.linalg.norm(fit0.xy_m - xy, axis=1)
    assert np.max(err) < 0.02  # the corrected model places the points (coefficients rounded to 1e-5)
    assert np.median(err0) > 5 * np.median(err)  # the law alone cannot absorb the field


def test_room_yaml_round_trip_keeps_the_correction_and_old_rooms_read_without_it(tmp_path):
    rng = np.random.default_rng(2)
    g = empty_correction(ROOM.floor_bounds_m, 4, 0.5)
    corr = FloorCorrection(g.origin_xy_m, g.step_m, np.round(rng.normal(0, 0.05, (4, *g.shape)), 5))
    cal = LedCalibration(np.array([1.0, 0.8, 1.2, 0.9]), np.array([0.5, 0.6, 0.7, 0.8]),
                         np.array([1.0, 0.7, 1.1, 0.9]), np.array([1.0, 1.5, 2.0, 2.5]), 1.3, 1.1, 99,
                         corr, corr, 0.04, 0.03)
    path = write_calibrated_room(tmp_path / "room.yaml", ROOM, cal)
    back = models_from_calibration(recording.read_room_yaml(path))
    lam = back["lambertian"]
    np.testing.assert_allclose(lam.correction.log_coef, corr.log_coef, atol=1e-12)
    np.testing.assert_allclose(lam.correction.origin_xy_m, corr.origin_xy_m)
    assert lam.log_sigma_model == pytest.approx(0.03) and back["sech"].log_sigma_model == pytest.approx(0.04)
    # a room written without the new keys (session 1 format) still reads, with no correction
    old = LedCalibration(cal.sech_c_rel, cal.sech_sigma_per_m, cal.lambertian_power_rel, cal.lambertian_m,
                         1.3, 1.1, 99)
    back_old = models_from_calibration(recording.read_room_yaml(write_calibrated_room(tmp_path / "old.yaml", ROOM, old)))
    assert back_old["lambertian"].correction is None and back_old["lambertian"].log_sigma_model == 0.0
    # a half-written correction is refused with one clear line
    bad = calibrated_room(ROOM, cal)
    leds = list(bad.leds)
    entry = dict(leds[1].calibration)
    del entry["lambertian_multipath_log_coef"]
    from dataclasses import replace
    leds[1] = replace(leds[1], calibration=entry)
    with pytest.raises(ConfigError, match="some LEDs carry lambertian_multipath_log_coef"):
        models_from_calibration(replace(bad, leds=tuple(leds)))


def test_log_model_xy_adds_the_correction_and_inflate_sigma_adds_the_model_error():
    g = empty_correction(ROOM.floor_bounds_m, 4, 0.5)
    corr = FloorCorrection(g.origin_xy_m, g.step_m, np.full((4, *g.shape), 0.25))
    from dataclasses import replace
    m = replace(TRUE_LAW, correction=corr, log_sigma_model=0.05)
    xy = np.array([[1.0, 2.0], [3.0, 0.5]])
    d = np.linalg.norm(xy[:, None] - LED_XY[None], axis=-1)
    np.testing.assert_allclose(log_model_xy(m, xy, d), log_model(TRUE_LAW, d) + 0.25, atol=1e-12)
    a, s = np.array([[10.0, 2.0]]), np.array([[0.3, 0.4]])
    np.testing.assert_allclose(inflate_sigma(m, a, s), np.sqrt(s**2 + (0.05 * a) ** 2))
    np.testing.assert_array_equal(inflate_sigma(TRUE_LAW, a, s), s)


def test_detrended_amplitudes_remove_a_drifting_dc_level_and_equal_the_dft_without_one():
    cam = paper_camera((320, 180))
    t_ns = (np.arange(200) * 20_000_000).astype(np.int64)
    t = t_ns * 1e-9
    x = 50.0 + sum(a * np.cos(2 * np.pi * f * t + p) for a, f, p in
                   zip([5.0, 3.0, 2.0, 1.0], ROOM.led_frequencies_hz, [0.1, 1.0, 2.0, 3.0]))
    x = np.column_stack([x, 0.5 * x])
    cfg = VlpConfig(timing_correction=False)
    a_ref, s_ref, e_ref = batch_amplitudes(x, t_ns, ROOM, cam, cfg, 25)
    a0, _, e0 = detrended_amplitudes(x, t_ns, ROOM, cam, cfg, 25, degree=0)
    np.testing.assert_allclose(a0, a_ref, atol=1e-9)
    np.testing.assert_array_equal(e0, e_ref)
    ramp = x + np.linspace(0.0, 30.0, 200)[:, None]  # the POI walks onto brighter floor
    a_plain, _, _ = batch_amplitudes(ramp, t_ns, ROOM, cam, cfg, 25)
    a_det, _, _ = detrended_amplitudes(ramp, t_ns, ROOM, cam, cfg, 25, degree=2)
    assert np.max(np.abs(a_plain[..., 0] - a_ref[..., 0])) > 0.5  # LED 0: 1 cycle per window
    np.testing.assert_allclose(a_det, a_ref, atol=1e-6)  # a linear ramp lies in the trend columns


def test_gravity_prior_recovers_the_tilt_and_bounds_its_covariance():
    cam = paper_camera((320, 180))
    uv = undistort_pixels(cam, layout_from_config("spread:4x3", 8, cam.resolution).patch_centers_px)
    p, R = pose_from_ypr_deg([1.6, 1.4, 1.2], 30.0, 12.0, -8.0)
    pts, _ = floor_points_from_pose(cam, p, R, uv)
    d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
    rng = np.random.default_rng(4)
    a = np.exp(log_model(TRUE_LAW, d)) * 100.0
    a_noisy = a * (1.0 + 0.05 * rng.normal(size=a.shape))
    sig = 0.05 * a
    start = pose_from_ypr_deg([1.8, 1.2, 1.1], 40.0, 0.0, 0.0)
    up_sigma = 0.005
    up = so3_exp(np.array([0.002, -0.003, 0.0])).T @ R[2]  # 0.2 deg off the true up
    free = fit_joint(TRUE_LAW, a_noisy, sig, cam, uv, [start], n_starts=2)
    prior = fit_joint(TRUE_LAW, a_noisy, sig, cam, uv, [start], up_in_body=up, up_sigma_rad=up_sigma, n_starts=1)
    tilt = lambda fit: np.degrees(np.arccos(np.clip(fit.R_world_from_body[2] @ R[2], -1, 1)))  # noqa: E731
    assert tilt(prior) < 0.5
    # the prior's information bounds the attitude covariance about the two tilt axes
    U = np.linalg.svd(np.eye(3) - np.outer(R[2], R[2]))[0][:, :2]
    tilt_var = np.linalg.eigvalsh(U.T @ prior.cov[3:, 3:] @ U)
    assert np.max(tilt_var) <= up_sigma**2 * 1.0001
    assert np.trace(prior.cov[:3, :3]) < np.trace(free.cov[:3, :3])
    # noise-free amplitudes, exact up: the pose itself within a millimetre
    exact = fit_joint(TRUE_LAW, a, 1e-4 * a, cam, uv, [start], up_in_body=R[2], up_sigma_rad=up_sigma, n_starts=1)
    assert np.linalg.norm(exact.p_m - p) < 1e-3


def test_motion_aware_fit_recovers_the_law_from_path_mean_amplitudes():
    """A walking window's amplitude is the mean light along its floor path: fitting that model
    recovers the law exactly, fitting the window-centre distance does not."""
    rng = np.random.default_rng(9)
    n, T = 300, 5
    start = rng.uniform([0.3, 0.3], [3.9, 3.2], (n, 2))
    step = rng.normal(0, 1, (n, 2))
    step *= (0.8 / np.linalg.norm(step, axis=1))[:, None]  # 0.8 m of floor per window
    path = start[:, None] + np.linspace(-0.5, 0.5, T)[None, :, None] * step[:, None]
    d = np.linalg.norm(path[..., None, :] - LED_XY[None, None], axis=-1)  # (n, T, K)
    a = np.exp(log_model(TRUE_LAW, d)).mean(axis=1) * rng.uniform(50, 200, (n, 1))
    s = CalibrationSamples(a, 1e-4 * a, path, d, np.full(n, 0.8))
    cal = fit_models(s, ROOM, multipath=None, rounds=1)
    np.testing.assert_allclose(cal.lambertian_power_rel, TRUE_LAW.scale / TRUE_LAW.scale[0], rtol=1e-5)
    np.testing.assert_allclose(cal.lambertian_m, TRUE_LAW.shape, rtol=1e-5)
    centre = CalibrationSamples(a, 1e-4 * a, path[:, T // 2: T // 2 + 1], d[:, T // 2: T // 2 + 1], np.zeros(n))
    biased = fit_models(centre, ROOM, multipath=None, rounds=1)
    assert np.max(np.abs(biased.lambertian_m / TRUE_LAW.shape - 1.0)) > 1e-3
    assert biased.lambertian_rms > 100 * cal.lambertian_rms


def test_resolve_led_model_applies_the_correction_and_model_error_only_when_configured():
    from vlp.estimator import resolve_led_model

    g = empty_correction(ROOM.floor_bounds_m, 4, 1.0)
    corr = FloorCorrection(g.origin_xy_m, g.step_m, np.full((4, *g.shape), 0.1))
    cal = LedCalibration(np.ones(4), np.full(4, 0.5), np.ones(4), np.ones(4), 1.0, 1.0, 10, corr, corr, 0.05, 0.06)
    room = calibrated_room(ROOM, cal)
    default, cf = resolve_led_model(room, VlpConfig(ranging="calibrated", model="lambertian"))
    assert not cf and default.correction is None and default.log_sigma_model == pytest.approx(0.06)
    on, _ = resolve_led_model(room, VlpConfig(ranging="calibrated", model="lambertian", multipath_correction=True,
                                              model_error=False))
    np.testing.assert_allclose(on.correction.log_coef, 0.1)
    assert on.log_sigma_model == 0.0
