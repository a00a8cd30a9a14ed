"""Simulator physics against closed forms: floor irradiance falloff, the exposure integral."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from datasets.frames import matrix_from_euler_ypr
from datasets.sim import World, load_scenario
from datasets.sim.leds import (LightSource, aliased_bin, exposure_integral, floor_irradiance,
                               floor_irradiance_closed_form, lambertian_irradiance, sinc_attenuation)


@pytest.mark.parametrize("m", [0.7, 1.0, 1.3])
def test_floor_irradiance_falloff_matches_closed_form(m):
    h, P = 2.6, 5.0
    led = np.array([1.0, 0.5, h])
    d = np.linspace(0.0, 3.5, 15)
    pts = np.column_stack([led[0] + d, np.full_like(d, led[1]), np.zeros_like(d)])
    general = lambertian_irradiance(led, P, m, pts)
    fast = floor_irradiance(led, P, m, pts[:, 0], pts[:, 1])
    closed = floor_irradiance_closed_form(h, d, P, m)
    np.testing.assert_allclose(general, closed, rtol=1e-12)
    np.testing.assert_allclose(fast, closed, rtol=1e-12)
    # the law itself: E(0) = P (m+1) / (2 pi h^2) and E(d)/E(0) = (h^2 / (h^2 + d^2))^((m+3)/2)
    assert closed[0] == pytest.approx(P * (m + 1) / (2 * np.pi * h**2), rel=1e-12)
    np.testing.assert_allclose(closed / closed[0], (h**2 / (h**2 + d**2)) ** ((m + 3) / 2), rtol=1e-12)
    # a tilted receiver: cos(psi) follows the surface normal, not the floor's
    n = np.array([np.sin(0.3), 0.0, np.cos(0.3)])
    p = np.array([2.0, 0.5, 0.0])
    v = led - p
    D = np.linalg.norm(v)
    expect = P * (m + 1) / (2 * np.pi) * (v[2] / D) ** m * (v @ n / D) / D**2
    assert lambertian_irradiance(led, P, m, p, n) == pytest.approx(expect, rel=1e-12)


def test_renderer_diffuse_gain_equals_lambertian_over_pi():
    """The renderer's per-pixel diffuse gain is E / pi at the pixel's floor point (no walls)."""
    sc = load_scenario("paper-ranging")
    sc = replace(sc, room=replace(sc.room, wall_albedo=None), camera=replace(sc.camera, noise=False))
    world = World(sc)
    src = world.sources[0]
    R = matrix_from_euler_ypr(np.radians(30.0), np.radians(20.0), np.radians(-5.0))
    p = np.array([2.0, 1.5, 1.2])
    tile = world.tiles[0]
    gains = world.tile_gains(tile, R, p, ())
    R_wc, p_c = world.camera_pose(R, p)
    rng = np.random.default_rng(0)
    vv = rng.integers(0, tile.h, 200)
    uu = rng.integers(0, tile.w, 200)
    ray = np.column_stack([tile.rays_full[vv, uu].astype(float), np.ones(200)]) @ R_wc.T
    s = -p_c[2] / ray[:, 2]
    F = p_c + s[:, None] * ray
    expect = floor_irradiance(src.position_m, src.power_w, src.lambertian_m, F[:, 0], F[:, 1]) / np.pi
    got = gains.gd[0][vv, uu]
    np.testing.assert_allclose(got, expect, rtol=2e-3)  # bilinear from the 8-px coarse grid


@pytest.mark.parametrize("f_hz", [101.0, 113.0, 120.0])
@pytest.mark.parametrize("T", [1e-3, 2e-3, 1 / 60])
def test_exposure_integral_matches_quad(f_hz, T):
    rng = np.random.default_rng(int(f_hz) + int(1 / T))
    src = LightSource(np.zeros(3), f_hz, 1.0, 1.0, phase_rad=float(rng.uniform(0, 6.28)), alpha=1.0)
    lamp = LightSource(np.zeros(3), 60.0, 1.0, 1.0, phase_rad=0.4, waveform="rectified", flicker_depth=0.8)
    for t0 in rng.uniform(0.0, 1.0, 5):
        num, _ = quad(lambda t: np.sin(2 * np.pi * f_hz * t + src.phase_rad) + 1.0, t0, t0 + T, epsabs=1e-14, epsrel=1e-12)
        assert exposure_integral(src, np.array(t0), T) == pytest.approx(num, rel=1e-10, abs=1e-15)
        b = lambda t: 0.2 + 0.8 * (np.pi / 2) * abs(np.sin(2 * np.pi * 60.0 * t + 0.4))
        num, _ = quad(b, t0, t0 + T, limit=200, epsabs=1e-14, epsrel=1e-12)
        assert exposure_integral(lamp, np.array(t0), T) == pytest.approx(num, rel=1e-9, abs=1e-15)


def test_exposure_sinc_factor():
    """The AC part of the integral swings with amplitude T |sinc(pi f T)| (eq. 4)."""
    f = 120.0
    t0 = np.linspace(0.0, 1.0 / f, 20001)
    amps = {}
    for T in (1e-3, 2e-3, 1 / 300, 1 / 150):
        src = LightSource(np.zeros(3), f, 1.0, 1.0, alpha=0.0)
        ac = exposure_integral(src, t0, T)
        amps[T] = 0.5 * (ac.max() - ac.min())
        assert amps[T] == pytest.approx(T * abs(np.sinc(f * T)), rel=1e-6)
        assert amps[T] / T == pytest.approx(sinc_attenuation(f, T), rel=1e-6)
    # ratio between exposures is the ratio of T sinc(pi f T): 1/500 s vs 1/150 s
    expect = (2e-3 * np.sin(np.pi * f * 2e-3) / (np.pi * f * 2e-3)) / ((1 / 150) * abs(np.sin(np.pi * f / 150) / (np.pi * f / 150)))
    assert amps[2e-3] / amps[1 / 150] == pytest.approx(expect, rel=1e-6)
    # at T = 1/f the AC part vanishes: the exposure integrates a whole period
    src = LightSource(np.zeros(3), f, 1.0, 1.0, alpha=0.0)
    assert np.max(np.abs(exposure_integral(src, t0, 1.0 / f))) < 1e-15


def test_aliased_bins_of_the_paper():
    assert [aliased_bin(f, 50.0, 50) for f in (101, 106, 113, 120)] == [1, 6, 13, 20]
    assert aliased_bin(100.0, 50.0, 50) == 0  # 50 Hz mains fluorescent: DC
    assert aliased_bin(120.0, 50.0, 50) == 20  # 60 Hz mains fluorescent: LED 3's bin


def _camera_only_world(**cam):
    sc = load_scenario("paper-ranging")
    return World(replace(sc, room=replace(sc.room, wall_albedo=None), camera=replace(sc.camera, **cam)))


def test_vignetting_and_imperfect_lens_shading_correction():
    """cos^4 natural vignetting times the ISP's 1/cos^4 leaves exactly the residual polynomial."""
    world = _camera_only_world(prnu_rel=0.0, lens_shading_residual=(0.06, -0.02))
    cam, tile = world.cam, world.tiles[0]
    vv, uu = np.mgrid[0:tile.h, 0:tile.w]
    cx, cy = cam.intrinsics_vec[2:]
    r = np.hypot(uu - cx, vv - cy) / (0.5 * np.hypot(*cam.resolution))
    total = tile.static_e_gain.astype(float) * tile.dn_gain
    expect = cam.electrons_per_radiance_s * cam.gain_dn_per_e * (1 + 0.06 * r**2 - 0.02 * r**4)
    np.testing.assert_allclose(total, expect, rtol=1e-5)
    # before correction the corner is darker by cos^4(theta) of its ray
    xn, yn = tile.rays_full[0, 0].astype(float)
    assert tile.static_e_gain[0, 0] / tile.static_e_gain.max() == pytest.approx(1 / (1 + xn**2 + yn**2) ** 2, rel=1e-3)
    # the camera equation constant: (pi/4) / N^2 * A_px * QE * lambda / (h c)
    k = np.pi / 4 / 1.8**2 * (1.22e-6) ** 2 * 0.6 * 550e-9 / (6.62607015e-34 * 2.99792458e8)
    assert cam.electrons_per_radiance_s == pytest.approx(k, rel=1e-12)


def test_photon_transfer_shot_and_read_noise():
    """DN variance = g^2 (e + read^2) + 1/12 (quantisation), the photon-transfer curve."""
    from datasets.sim.camera import sensor_readout

    world = _camera_only_world(prnu_rel=0.0, windows_px=((320, 180),), window_half_px=16)
    cam, tile = world.cam, world.tiles[0]
    assert (tile.h, tile.w) == (32, 32)
    rng = np.random.default_rng(3)
    g = tile.dn_gain.astype(float)
    for level in (20.0, 60.0, 150.0):  # far enough from 0 that clipping at 0 is negligible
        e = np.full((tile.h, tile.w), level, np.float32)
        draws = np.stack([sensor_readout(e.copy(), tile, cam, rng, world._normals, None)
                          for _ in range(400)]).astype(float)
        var = draws.var(axis=0).mean()
        expect = (g**2 * (level + cam.read_noise_e**2)).mean() + 1 / 12
        assert var == pytest.approx(expect, rel=0.06)
        assert draws.mean() == pytest.approx((g * level).mean(), rel=0.01)
    # full well clips; the tone curves are monotone maps onto 0..255
    e = np.full((tile.h, tile.w), 1e6, np.float32)
    assert sensor_readout(e, tile, cam, None, world._normals, None).min() == 255
    from datasets.sim.camera import tone_curve_lut
    for name in ("srgb", "gamma:2.2"):
        lut = tone_curve_lut(name)
        assert lut[0] <= 5 and lut[-1] == 255 and np.all(np.diff(lut.astype(int)) >= 0)
    x = 0.2  # sRGB of 20 % linear: 1.055 * 0.2^(1/2.4) - 0.055 = 0.4845
    assert tone_curve_lut("srgb")[int(x * 255 * 16)] == round(255 * (1.055 * x ** (1 / 2.4) - 0.055))


def test_wall_bounce_single_patch_and_movable_wall_trend():
    from datasets.sim.multipath import Wall, bounce_irradiance

    src = LightSource(np.array([1.0, 0.5, 2.6]), 101.0, 3.5, 1.0)
    # one 0.2 m x 0.2 m patch (patch_m larger than the wall): hand-evaluated form factor
    wall = Wall(np.array([2.0, 0.4]), np.array([2.0, 0.6]), 0.2, 0.8)
    F = np.array([[1.5, 0.5, 0.0]])
    W = np.array([2.0, 0.5, 0.1])
    n = np.array([-1.0, 0.0, 0.0])  # the face toward the LED
    E_w = lambertian_irradiance(src.position_m, 3.5, 1.0, W, n)
    r = F[0] - W
    d = np.linalg.norm(r)
    expect = 0.8 * E_w / np.pi * 0.04 * (r @ n / d) * (W[2] / d) / d**2
    assert bounce_irradiance(src, (wall,), F, patch_m=1.0)[0] == pytest.approx(expect, rel=1e-12)
    # a source behind the wall plane (other side than the point) contributes nothing
    back = LightSource(np.array([2.5, 0.5, 2.6]), 101.0, 3.5, 1.0)
    assert bounce_irradiance(back, (wall,), F, patch_m=1.0)[0] == 0.0
    # Section 5.2.4 / Fig. 10: a white wall closer to the measurement point adds more light
    direct = floor_irradiance(src.position_m, 3.5, 1.0, np.array(1.5), np.array(0.5))
    totals = []
    for dist in (0.5, 1.0, 1.5, 2.0):
        mw = Wall(np.array([1.5 + dist, -1.0]), np.array([1.5 + dist, 2.0]), 2.0, 0.85)
        totals.append(direct + bounce_irradiance(src, (mw,), F)[0])
    totals = np.array(totals) / totals[0]
    assert np.all(np.diff(totals) < 0) and totals[-1] < 0.97
