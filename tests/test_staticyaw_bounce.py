"""The one-bounce wall term (vlp.multipath bounce_*), its calibration (vlp.calibration with
BounceFitConfig), its room.yaml keys, and fit_joint's reduced chi-square covariance scaling."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate

from datasets import recording
from datasets.errors import ConfigError
from vlp.calibration import CalibrationSamples, LedCalibration, fit_models, write_calibrated_room
from vlp.joint import fit_joint, floor_points_from_pose
from vlp.multipath import BounceFitConfig, BounceMap, bounce_correction, bounce_map, bounce_ratio, wall_patches
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, log_model, models_from_calibration
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

# the paper room with its walls 0.5 m beyond the LED square (as in the simulated paper room)
ROOM = replace(paper_room(), floor_bounds_m=np.array([[-0.5, -0.5], [4.5, 4.5]]))
LEDS = ROOM.led_positions_m
BOUNDS = np.asarray(ROOM.floor_bounds_m, float)
H_WALL = float(ROOM.ceiling_height_m)


def _ratio_by_quadrature(led, m, xy):
    """Unit-albedo bounce over direct at one floor point, each wall integrated by scipy's dblquad
    (adaptive; written out here independently of the module's midpoint sum)."""
    (x0, y0), (x1, y1) = BOUNDS
    F = np.array([xy[0], xy[1], 0.0])
    walls = [((x0, y0), (x1, y0), (0.0, 1.0)), ((x1, y0), (x1, y1), (-1.0, 0.0)),
             ((x1, y1), (x0, y1), (0.0, -1.0)), ((x0, y1), (x0, y0), (1.0, 0.0))]
    total = 0.0
    for p0, p1, n in walls:
        p0, p1, n = np.array(p0), np.array(p1), np.array([n[0], n[1], 0.0])
        length = np.linalg.norm(p1 - p0)

        def integrand(z, u):
            W = np.array([*(p0 + (p1 - p0) * u / length), z])
            v = led - W
            D = np.linalg.norm(v)
            E = (m + 1) / (2 * np.pi) * (v[2] / D) ** m * max(v @ n, 0.0) / D / D ** 2
            r = F - W
            rr = np.linalg.norm(r)
            return E / np.pi * max(r @ n, 0.0) / rr * (W[2] / rr) / rr ** 2

        total += integrate.dblquad(integrand, 0.0, length, 0.0, H_WALL, epsabs=1e-7, epsrel=1e-5)[0]
    h = led[2]
    direct = (m + 1) / (2 * np.pi) * h ** (m + 1) / ((xy[0] - led[0]) ** 2 + (xy[1] - led[1]) ** 2 + h * h) ** ((m + 3) / 2)
    return total / direct


def test_wall_patches_tile_the_four_walls_with_inward_normals():
    W, n, area = wall_patches(BOUNDS, H_WALL, 0.25)
    perimeter = 2 * np.sum(BOUNDS[1] - BOUNDS[0])
    assert np.sum(area) == pytest.approx(perimeter * H_WALL, rel=1e-12)
    centre = np.append(BOUNDS.mean(axis=0), 0.0)
    assert np.all(np.einsum("qi,qi->q", centre - W, n) > 0)  # every normal points into the room
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


def test_bounce_ratio_matches_adaptive_quadrature_and_converges_with_the_patch_size():
    led, m = LEDS[0], 0.9
    for xy in ([3.5, 3.2],):
        ref = _ratio_by_quadrature(led, m, np.array(xy))
        fine = bounce_ratio(led[None], [m], BOUNDS, H_WALL, np.array(xy), patch_m=0.05)[0]
        coarse = bounce_ratio(led[None], [m], BOUNDS, H_WALL, np.array(xy), patch_m=0.25)[0]
        assert 0.05 < ref < 1.5
        assert abs(fine / ref - 1) < 2e-3  # midpoint rule, second order in the patch size
        assert abs(fine / ref - 1) < abs(coarse / ref - 1)


def test_bounce_ratio_symmetry_and_order_dependence():
    """A LED at the centre of the square room: R is the same at the four rotated points; a larger
    order m sends less light sideways, so less reaches the walls: R falls with m."""
    centre = BOUNDS.mean(axis=0)
    led = np.array([[*centre, 2.6]])
    pts = centre + np.array([[1.2, 0.4], [-0.4, 1.2], [-1.2, -0.4], [0.4, -1.2]])
    r = bounce_ratio(led, [1.0], BOUNDS, H_WALL, pts, patch_m=0.1)[:, 0]
    np.testing.assert_allclose(r, r[0], rtol=1e-10)
    r_m = [bounce_ratio(led, [m], BOUNDS, H_WALL, pts[:1], patch_m=0.1)[0, 0] for m in (0.5, 1.0, 2.0)]
    assert r_m[0] > r_m[1] > r_m[2] > 0


def test_bounce_map_is_exact_on_its_grid_and_linear_between():
    ratio = np.stack([np.add.outer(0.1 * np.arange(5.0), 0.02 * np.arange(7.0)) + k for k in range(2)])
    bm = BounceMap(np.array([-1.0, 2.0]), 0.5, ratio)  # R_k = k + 0.1 i + 0.02 j on grid (i, j)
    ii, jj = np.meshgrid(np.arange(5), np.arange(7), indexing="ij")
    xy = np.stack([-1.0 + 0.5 * jj, 2.0 + 0.5 * ii], -1)
    np.testing.assert_allclose(bm(xy), np.moveaxis(ratio, 0, -1), atol=1e-12)
    q = np.array([[-0.6, 2.3], [1.7, 3.9]])
    want = np.stack([0.1 * (q[:, 1] - 2.0) / 0.5 + 0.02 * (q[:, 0] + 1.0) / 0.5 + k for k in range(2)], -1)
    np.testing.assert_allclose(bm(q), want, atol=1e-12)


def test_bounce_correction_reproduces_log_one_plus_rho_r_inside_the_room():
    m = np.array([0.7, 0.9, 1.0, 1.2])
    bm = bounce_map(LEDS, m, BOUNDS, H_WALL, step_m=0.1, patch_m=0.25)
    corr = bounce_correction(bm, 0.4, BOUNDS, spline_step_m=0.25)
    q = np.random.default_rng(0).uniform([0.4, 0.4], [3.8, 3.1], (200, 2))
    exact = np.log1p(0.4 * bounce_ratio(LEDS, m, BOUNDS, H_WALL, q, patch_m=0.25))
    assert np.max(np.abs(corr.log_factor(q) - exact)) < 1e-3
    assert np.sqrt(np.mean((corr.log_factor(q) - exact) ** 2)) < 2e-4
    assert 0.05 < np.mean(exact) < 0.25  # a wall of albedo 0.4 adds 5-25 % in the open floor


def test_bounce_config_is_validated():
    with pytest.raises(ConfigError, match="patch_m"):
        BounceFitConfig(patch_m=0.0)
    with pytest.raises(ConfigError, match="albedo_max"):
        BounceFitConfig(albedo_max=1.0)


def test_fit_models_recovers_the_law_and_the_wall_albedo_from_noiseless_samples(tmp_path):
    """Static samples of log A = log g + Lambertian law + log(1 + rho R_k), R from the module's
    own quadrature: the bounce fit returns P, m and rho; the room file keeps them."""
    cfg = BounceFitConfig(patch_m=0.25, map_step_m=0.125, spline_step_m=0.25)
    rng = np.random.default_rng(5)
    xy = rng.uniform(BOUNDS[0] + 0.2, BOUNDS[1] - 0.2, (200, 2))
    law = LedModel("lambertian", np.array([1.0, 0.9, 0.8, 1.05]), np.array([0.75, 0.9, 1.0, 1.2]), LEDS[:, 2], LEDS[:, :2])
    d = np.linalg.norm(xy[:, None] - LEDS[None, :, :2], axis=-1)
    bm = bounce_map(LEDS, law.shape, BOUNDS, H_WALL, cfg.map_step_m, cfg.patch_m)
    logA = log_model(law, d) + np.log1p(0.4 * bm(xy)) + np.log(rng.uniform(0.5, 2.0, (200, 1)))
    a = np.exp(logA)
    samples = CalibrationSamples(a, 1e-3 * a, xy[:, None], d[:, None], np.zeros(200), np.arange(200))
    cal = fit_models(samples, ROOM, multipath=cfg, rounds=2)
    np.testing.assert_allclose(cal.lambertian_power_rel, law.scale, rtol=2e-3)
    np.testing.assert_allclose(cal.lambertian_m, law.shape, atol=3e-3)
    assert cal.info["bounce"]["wall_albedo"] == pytest.approx(0.4, abs=3e-3)
    assert cal.lambertian_rms < cal.sech_rms
    back = models_from_calibration(recording.read_room_yaml(write_calibrated_room(tmp_path / "room.yaml", ROOM, cal)))
    lam = back["lambertian"]
    inner = np.all((xy > 0.4) & (xy < 3.6), axis=1)  # the spline is coarser than the map near a wall
    np.testing.assert_allclose(lam.correction.log_factor(xy[inner]), np.log1p(0.4 * bm(xy[inner])), atol=2e-3)
    entry = recording.read_room_yaml(tmp_path / "room.yaml").leds[2].calibration
    assert entry["multipath_model"] == "bounce" and entry["multipath_wall_albedo"] == pytest.approx(0.4, abs=3e-3)
    # an older room file (no bounce keys) still reads
    old = LedCalibration(cal.sech_c_rel, cal.sech_sigma_per_m, cal.lambertian_power_rel, cal.lambertian_m, 1.0, 1.0, 9)
    assert models_from_calibration(recording.read_room_yaml(
        write_calibrated_room(tmp_path / "old.yaml", ROOM, old)))["lambertian"].correction is None


def test_scale_cov_by_chi2_multiplies_the_covariance_by_the_reduced_chi_square():
    """Noise 2x the stated sigma: chi2 / dof ~ 4 and the scaled covariance is exactly that times
    the plain one, the estimate unchanged."""
    LED_XY = LEDS[:, :2]
    model = LedModel("lambertian", np.array([1.0, 0.8, 1.1, 0.9]), np.array([0.8, 1.0, 1.2, 0.9]), np.full(4, 2.6), LED_XY)
    cam = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.5, 1.2, 1.15], 30.0, 5.0, -3.0)
    uv = undistort_pixels(cam, layout_from_config("spread:8x5", 16, cam.resolution).patch_centers_px)
    pts, hits = floor_points_from_pose(cam, p, R, uv)
    assert np.all(hits)
    d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
    rng = np.random.default_rng(11)
    a0 = np.exp(log_model(model, d)) * rng.uniform(0.5, 2.0, (len(uv), 1))
    sig = 0.01 * a0
    chis = []
    for _ in range(3):
        a = a0 * np.exp(rng.normal(0.0, 0.02, a0.shape))
        plain = fit_joint(model, a, sig, cam, uv, [(p, R)], loss="linear", n_starts=1)
        scaled = fit_joint(model, a, sig, cam, uv, [(p, R)], loss="linear", n_starts=1, scale_cov_by_chi2=True)
        np.testing.assert_allclose(scaled.p_m, plain.p_m, atol=1e-12)
        np.testing.assert_allclose(scaled.cov, plain.cov * max(1.0, plain.chi2_reduced), rtol=1e-9)
        dof = a.size - len(uv) - 6
        assert plain.chi2_reduced == pytest.approx(np.nansum(plain.residuals ** 2) / dof, rel=1e-9)
        chis.append(plain.chi2_reduced)
    assert 3.0 < np.mean(chis) < 5.0  # E = 4 (sd of one ~ 4 sqrt(2 / 114) ~ 0.5)
