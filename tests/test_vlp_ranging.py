"""vlp.ranging and vlp.floorpoint: eq. (5, 7, 8, 9) on noiseless and noisy model data."""
from __future__ import annotations

import numpy as np
import pytest

from vlp.floorpoint import fit_calibration_free, solve_floor_points
from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import (LedModel, dlog_dd_over_d, dlog_dshape, log_model, model_amplitude,
                         range_from_amplitude)
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]
BOUNDS = ROOM.floor_bounds_m


def sech_model(c=(1.0, 0.8, 1.3, 0.9), sigma=(0.5, 0.7, 0.6, 0.9)):
    return LedModel("sech", np.array(c, float), np.array(sigma, float), np.full(4, 2.6), LED_XY)


def lamb_model(p=(1.0, 0.7, 1.2, 0.9), m=(1.0, 2.0, 1.5, 3.0)):
    return LedModel("lambertian", np.array(p, float), np.array(m, float), np.full(4, 2.6), LED_XY)


def distances(xy):
    return np.linalg.norm(np.asarray(xy)[:, None, :] - LED_XY[None], axis=-1)


def test_sech_closed_form_values():
    m = sech_model()
    # eq. (8): A = C' / (e^{pi sigma d / 2} + e^{-pi sigma d / 2}); at d = 0, C'/2
    np.testing.assert_allclose(model_amplitude(m, np.zeros(4)), m.scale / 2, rtol=1e-14)
    d = np.array([0.3, 1.0, 2.0, 3.5])
    x = np.pi * m.shape * d / 2
    np.testing.assert_allclose(model_amplitude(m, d), m.scale / (np.exp(x) + np.exp(-x)), rtol=1e-13)
    # Lambertian: P (m+1)/(2 pi) h^(m+1) / D^(m+3)
    L = lamb_model()
    D = np.sqrt(d**2 + 2.6**2)
    np.testing.assert_allclose(model_amplitude(L, d), L.scale * (L.shape + 1) / (2 * np.pi)
                               * 2.6 ** (L.shape + 1) / D ** (L.shape + 3), rtol=1e-13)


@pytest.mark.parametrize("model", [sech_model(), lamb_model()], ids=["sech", "lambertian"])
def test_ranging_inverts_the_model_exactly(model):
    """eq. (7) on noiseless eq. (5) amplitudes, at a POI gain of 3.7, returns d to 1e-10."""
    d = np.linspace(0.0, 4.0, 41)[:, None] * np.ones(4)
    a = model_amplitude(model, d, 3.7 * np.ones(len(d)))
    np.testing.assert_allclose(range_from_amplitude(model, a, 3.7 * np.ones(len(d))), d, atol=1e-7, rtol=0)
    inner = d[1:]  # away from d = 0, where eq. (7)'s arccosh has infinite slope
    np.testing.assert_allclose(range_from_amplitude(model, a[1:], 3.7), inner, rtol=1e-10)
    assert np.all(range_from_amplitude(model, np.full(4, -1.0)) == np.inf)


@pytest.mark.parametrize("model", [sech_model(), lamb_model()], ids=["sech", "lambertian"])
def test_model_derivatives_match_finite_differences(model):
    d = np.array([0.0, 1e-8, 0.4, 2.5])[:, None] * np.ones(4)  # (4 distances, 4 LEDs)
    h = 1e-6
    fd = (log_model(model, d + h) - log_model(model, np.abs(d - h))) / (2 * h)
    analytic = dlog_dd_over_d(model, d) * d
    np.testing.assert_allclose(analytic[2:], fd[2:], rtol=1e-6)
    assert np.all(np.isfinite(dlog_dd_over_d(model, d)))
    for k in range(4):
        s = model.shape.copy()
        sp, sm = s.copy(), s.copy()
        sp[k] += h
        sm[k] -= h
        fd_s = (log_model(model.with_shape(sp), d[2:]) - log_model(model.with_shape(sm), d[2:]))[:, k] / (2 * h)
        np.testing.assert_allclose(dlog_dshape(model, d[2:])[:, k], fd_s, rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize("model", [sech_model(), lamb_model()], ids=["sech", "lambertian"])
def test_trilateration_recovers_known_points_with_free_gains(model):
    """eq. (9) with per-POI gains: known floor points back to 1e-8 m from noiseless amplitudes."""
    rng = np.random.default_rng(11)
    xy = rng.uniform([0.2, 0.2], [3.8, 3.8], size=(30, 2))
    gain = rng.uniform(0.2, 5.0, size=30)
    a = model_amplitude(model, distances(xy), gain)
    fit = solve_floor_points(model, a, 1e-6 * a, BOUNDS, iterations=30)
    assert np.all(fit.valid)
    np.testing.assert_allclose(fit.xy_m, xy, atol=1e-8)
    np.testing.assert_allclose(np.exp(fit.log_gain), gain, rtol=1e-7)
    np.testing.assert_allclose(fit.ranges_m, distances(xy), atol=1e-6)
    assert np.nanmax(np.abs(fit.residuals)) < 1e-5


def test_floor_point_covariance_matches_monte_carlo():
    """Noisy amplitudes (std s per amplitude): the (x, y) covariance predicts the spread."""
    rng = np.random.default_rng(5)
    model = sech_model()
    xy0 = np.array([1.6, 1.2])
    a0 = model_amplitude(model, distances(xy0[None]))[0] * 2.0
    s = 0.01 * a0.max()
    trials = 1500
    a = a0 + s * rng.standard_normal((trials, 4))
    fit = solve_floor_points(model, a, np.full(a.shape, s), BOUNDS, iterations=30)
    assert np.all(fit.valid)
    err = fit.xy_m - xy0
    emp = np.cov(err.T)
    pred = np.mean(fit.cov_xy, axis=0)
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(pred)), rtol=0.12)
    assert np.all(np.linalg.eigvalsh(pred) > 0)
    assert np.abs(np.mean(err, axis=0)).max() < 3 * np.sqrt(np.diag(emp)).max() / np.sqrt(trials) + 2e-3


@pytest.mark.parametrize("kind,shape", [("sech", 0.55), ("lambertian", 1.8)])
def test_calibration_free_fit_recovers_spread_at_an_identifiable_pose(kind, shape):
    """eq. (8): equal C', one spread, nine POIs of the paper's static pose (tilted, so their
    distances to the LEDs differ): sigma (or m), every floor point and gain recovered exactly."""
    cam = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0, 10.0, -5.0)
    uv = undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    pts, hits = floor_points_from_pose(cam, p, R, uv)
    assert np.all(hits)
    true = LedModel(kind, np.ones(4), np.full(4, shape), np.full(4, 2.6), LED_XY)
    gain = np.random.default_rng(2).uniform(0.5, 2.0, size=9)
    a = model_amplitude(true, distances(pts[:, :2]), gain)
    init = 0.6 if kind == "sech" else 1.0
    fit = fit_calibration_free(true.with_shape(init), a, 1e-6 * a, BOUNDS, shape_init=init)
    assert fit.shape_fit == pytest.approx(shape, rel=1e-6)
    np.testing.assert_allclose(fit.xy_m, pts[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.exp(fit.log_gain) / gain, 1.0, rtol=1e-5)


def test_calibration_free_fit_keeps_a_lambertian_order_a_model():
    """Amplitudes no Lambertian order explains (each LED about equally strong at every POI: the
    best order is 0 and below, flatter than any law): MINPACK ran log m to -inf, exp() to 0, and
    ``LedModel.with_shape`` raised ConfigError ("needs positive scale and shape") out of an
    uncalibrated replay (office-walk seed 3, session 16).  log m now stops CF_LOG_SHAPE_SPAN below
    its start; the floor points are those of m = 0 (to 1e-6 m).  An order near 0 that the data do
    support (a uniform emitter) is still recovered exactly: the span is not a tight bound."""
    from vlp.floorpoint import CF_LOG_SHAPE_SPAN

    led_xy = np.array([[x, y] for y in (1.5, 4.5) for x in (1.0, 3.0, 5.0, 7.0)])  # office-walk's 8 LEDs
    bounds = np.array([[0.0, 0.0], [8.0, 6.0]])
    model = LedModel("lambertian", np.ones(8), np.ones(8), np.full(8, 2.8), led_xy)
    rng = np.random.default_rng(9)  # (seeds 9, 102, 174, ... of this draw raised before the bound)
    led = rng.uniform(0.005, 0.1, size=8)
    a = led[None, :] * rng.uniform(0.7, 1.4, size=(15, 8)) * rng.uniform(0.5, 2, size=(15, 1))
    sigma = a * rng.uniform(0.02, 0.5, size=a.shape)
    fit = fit_calibration_free(model, a, sigma, bounds, shape_init=1.0)
    assert fit.shape_fit == pytest.approx(np.exp(-CF_LOG_SHAPE_SPAN), rel=1e-9)  # at the bound
    assert np.all(fit.valid) and np.all(np.isfinite(fit.xy_m)) and np.all(np.isfinite(fit.cost))
    flat = LedModel("lambertian", np.ones(8), np.full(8, 1e-12), np.full(8, 2.8), led_xy)  # m = 0 in effect
    at_zero = solve_floor_points(flat, a, sigma, bounds, xy_init=fit.xy_m)
    np.testing.assert_allclose(at_zero.xy_m, fit.xy_m, atol=1e-6)  # the bound's floor points are m = 0's

    pts = rng.uniform([0.5, 0.5], [7.5, 5.5], size=(15, 2))
    gain = rng.uniform(0.5, 2.0, size=15)
    d = np.linalg.norm(pts[:, None] - led_xy, axis=-1)
    for m_true in (1e-3, 1e-6):  # a real uniform-ish emitter: recovered, not clipped at a factor of 20
        true = LedModel("lambertian", np.ones(8), np.full(8, m_true), np.full(8, 2.8), led_xy)
        a = model_amplitude(true, d, gain)
        fit = fit_calibration_free(model, a, 1e-3 * a, bounds, shape_init=1.0)
        assert fit.shape_fit == pytest.approx(m_true, rel=1e-3)
        np.testing.assert_allclose(fit.xy_m, pts, atol=1e-9)
