"""tools/experiments/common.py: the fast static renderer is the simulator's physics, and the
glue from rendered windows to a pose is exact when the model is exact."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.frames import so3_log
from datasets.sim import World, load_scenario
from datasets.sim.engine import camera_model
from tools.experiments.combinations import yaw_from_points
from tools.experiments.common import (StaticScene, clean_json, error_stats, fit_sech, pose_from_ypr_deg,
                                      window_amplitudes, with_camera, with_room)
from vlp.config import VlpConfig
from vlp.estimator import estimate_from_amplitudes
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels


@pytest.fixture(scope="module")
def static_world():
    sc = load_scenario("paper-static")
    world = World(sc, rng=np.random.default_rng(7))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    layout = layout_from_config("paper3x3", 32, sc.camera.resolution)
    return sc, world, p, R, layout


def test_static_scene_frame_is_world_render_bit_for_bit(static_world):
    _, world, p, R, layout = static_world
    scene = StaticScene(world, R, p, layout)
    for t in (0.0123, 0.5711):
        a = world.render(t, R, p, rng=np.random.default_rng(11))
        b = scene.frame(t, np.random.default_rng(11))
        assert a.max() > 100  # a lit frame, not an empty one
        assert np.array_equal(a, b)


def test_batched_noise_free_stacks_equal_world_render(static_world):
    _, world, p, R, layout = static_world
    scene = StaticScene(world, R, p, layout)
    t = np.array([0.0, 0.0217, 0.3333])
    stacks = scene.tile_batches(t, None)
    for i, ti in enumerate(t):
        img = world.render(float(ti), R, p, rng=None)
        for tile, st in zip(world.tiles, stacks):
            assert np.array_equal(img[tile.r0:tile.r0 + tile.h, tile.c0:tile.c0 + tile.w], st[i])


def test_noise_free_window_without_walls_gives_the_pose_within_a_centimetre():
    """No bounce light, no noise, the true fixture powers and orders: the joint estimator on the
    amplitudes of one rendered window recovers the pose (only texture / lens shading remain,
    absorbed by the per-POI gains)."""
    sc = load_scenario("paper-static")
    sc = with_room(with_camera(sc, frame_jitter_s=0.0, noise=False), led_intensity_noise_rel=0.0, wall_albedo=None)
    world = World(sc, rng=np.random.default_rng(1))
    cam = camera_model(sc)
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    layout = layout_from_config("paper3x3", 32, cam.resolution)
    a, _ = window_amplitudes(StaticScene(world, R, p, layout), world.room, cam, VlpConfig(), 1, np.random.default_rng(2))
    fx = world.fixtures
    room = replace(world.room, leds=tuple(replace(led, power=float(fx.power_factor[i]), lambertian_m=float(fx.lambertian_m[i]))
                                          for i, led in enumerate(world.room.leds)))
    cfg = VlpConfig(method="joint", ranging="nominal", model="lambertian")
    uv = undistort_pixels(cam, layout.patch_centers_px)
    r = estimate_from_amplitudes(a[0], np.full_like(a[0], 0.003), uv, room, cam, cfg, undistorted=True)
    assert r.accepted
    assert np.linalg.norm(r.p_m - p) < 0.01
    ang = np.degrees(np.linalg.norm(so3_log(R.T @ r.R_world_from_body)))
    assert ang < 0.5


def test_fit_sech_recovers_exact_parameters():
    d = np.linspace(0.0, 3.5, 15)
    c, sigma = 0.37, 0.61
    z = 0.5 * np.pi * sigma * d
    a = c / (np.exp(z) + np.exp(-z))
    fit = fit_sech(d, a)
    assert fit.c == pytest.approx(c, rel=1e-8)
    assert fit.sigma_per_m == pytest.approx(sigma, rel=1e-8)
    assert fit.rms_log < 1e-9


def test_yaw_from_points_is_exact_for_a_similarity():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(5, 2))
    th = np.radians(37.0)
    Rz = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    F = 1.3 * q @ Rz.T + np.array([2.0, -1.0])
    assert np.degrees(yaw_from_points(q, F)) == pytest.approx(37.0, abs=1e-9)
    assert np.degrees(yaw_from_points(q[:2], F[:2])) == pytest.approx(37.0, abs=1e-9)


def test_error_stats_and_clean_json():
    e = np.array([-0.1, 0.2, 0.3, np.nan])
    s = error_stats(e)
    assert s["n"] == 3 and s["mean_error_m"] == pytest.approx(0.4 / 3)
    assert s["p90_abs_m"] == pytest.approx(np.percentile([0.1, 0.2, 0.3], 90))
    assert clean_json({"a": np.float64(np.nan), "b": [np.int64(2), np.inf]}) == {"a": None, "b": [2, None]}


def test_wide_tiles_fall_back_to_per_frame_readout_and_stay_exact():
    """A 256 px POI (Figure 11, n = 8) renders a 256-wide tile: OpenCV cannot take it as one
    3-D stack, so the readout goes frame by frame; noise-free it still equals World.render."""
    from tools.experiments.common import centre_window_scenario, ranging_pose

    sc, layout = centre_window_scenario(load_scenario("paper-ranging"), 256)
    world = World(sc, rng=np.random.default_rng(1))
    R, p = ranging_pose(np.array([1.0, 0.5]), 1.0)
    scene = StaticScene(world, R, p, layout)
    t = np.array([0.01, 0.2])
    stack = scene.tile_batches(t, None)[0]
    tile = world.tiles[0]
    assert tile.w == 256
    for i, ti in enumerate(t):
        img = world.render(float(ti), R, p, rng=None)
        assert np.array_equal(img[tile.r0:tile.r0 + tile.h, tile.c0:tile.c0 + tile.w], stack[i])
