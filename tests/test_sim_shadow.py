"""Occlusion: the walker's body removes exactly the LEDs whose rays it blocks."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.frames import matrix_from_euler_ypr
from datasets.sim import World, load_scenario, true_amplitudes
from datasets.sim.occlusion import Box, Cylinder, segment_hits_box, segment_hits_cylinder, visibility


def test_segment_tests_against_hand_geometry():
    cyl = Cylinder(np.array([1.0, 0.0]), 0.2, 1.8)
    led = np.array([2.0, 0.0, 2.6])
    pts = np.array([[0.0, 0.0, 0.0],   # ray through the cylinder at z = 1.3 < 1.8: blocked
                    [0.0, 0.5, 0.0],   # passes 0.25 m beside the axis... (distance at x=1: 0.25)
                    [-3.0, 0.0, 0.0],  # crosses x = 1 at z = 2.08 > 1.8: over the head
                    [1.1, 0.0, 0.0]])  # inside the cylinder's footprint: blocked
    assert segment_hits_cylinder(pts, led, cyl).tolist() == [True, False, False, True]
    assert visibility(pts, led, (cyl,)).tolist() == [0.0, 1.0, 1.0, 0.0]
    box = Box(np.array([0.4, -0.5, 0.0]), np.array([0.6, 0.5, 0.75]))
    hits = segment_hits_box(np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.55, 0.0, 0.0]]), np.array([2.0, 0.0, 2.6]), box)
    assert hits.tolist() == [True, False, True]  # z at x = 0.5 is 0.65 < 0.75


def test_body_shadow_removes_exactly_the_blocked_led():
    """Walking toward -x on lane y = 0.5 with LED 2 (3.2, 0.5) behind: the POI at the image
    centre lies in LED 2's shadow; LEDs 0, 1, 3 are untouched."""
    sc = load_scenario("paper-walk")
    sc = replace(sc, room=replace(sc.room, wall_albedo=None), camera=replace(sc.camera, noise=False))
    world = World(sc)
    heading = np.pi
    R = matrix_from_euler_ypr(heading - np.pi / 2, np.radians(28.0), 0.0)
    p = np.array([2.2, 0.5, 1.15])
    poi = (320 - 16, 180 - 16, 32, 32)
    on = true_amplitudes(world, R, p, poi, heading_rad=heading, body=True)
    off = true_amplitudes(world, R, p, poi, heading_rad=heading, body=False)
    assert off.min() > 1.0  # every LED lights the POI without the body
    assert on[2] == pytest.approx(0.0, abs=1e-9 * off[2])
    np.testing.assert_allclose(on[[0, 1, 3]], off[[0, 1, 3]], rtol=1e-6)
    # with the walls on, LED 2 still reaches the shadow by the wall bounce only
    world_w = World(load_scenario("paper-walk"))
    on_w = true_amplitudes(world_w, R, p, poi, heading_rad=heading, body=True)
    off_w = true_amplitudes(world_w, R, p, poi, heading_rad=heading, body=False)
    assert 0.0 < on_w[2] < 0.35 * off_w[2]
    np.testing.assert_allclose(on_w[[0, 1, 3]], off_w[[0, 1, 3]], rtol=1e-6)


def test_glossy_hot_spot_sits_at_the_mirror_point_and_moves_with_the_camera():
    """Over glossy wood the specular gain of LED 1 peaks where the camera sees the LED's mirror
    image: P = C + C_z / (C_z + L_z) (L_xy - C_xy), for two camera positions."""
    sc = load_scenario("materials-walk")
    world = World(replace(sc, room=replace(sc.room, wall_albedo=None), camera=replace(sc.camera, noise=False)))
    spots = [_hot_spot(world, cam_xy) for cam_xy in ((0.7, 2.6), (0.4, 2.4))]
    assert np.linalg.norm(spots[0] - spots[1]) > 0.15  # it moved with the camera


def _hot_spot(world: World, cam_xy) -> np.ndarray:
    led = world.sources[1].position_m
    p = np.array([cam_xy[0], cam_xy[1], 1.15])
    R = np.eye(3)  # flat, screen up: the rear camera looks straight down
    tile = world.tiles[0]
    gains = world.tile_gains(tile, R, p, ())
    v, u = np.unravel_index(np.argmax(gains.gs[1]), gains.gs[1].shape)
    R_wc, p_c = world.camera_pose(R, p)
    ray = R_wc @ np.array([*tile.rays_full[v, u].astype(float), 1.0])
    hit = p_c + (-p_c[2] / ray[2]) * ray
    mirror = p_c[:2] + p_c[2] / (p_c[2] + led[2]) * (led[:2] - p_c[:2])
    assert np.linalg.norm(hit[:2] - mirror) < 0.03
    # the hot spot outshines the diffuse light there: glossy wood's "extremely strong" places
    assert gains.gs[1][v, u] * gains.ks[v, u] > 3 * gains.gd[1][v, u] * gains.albedo[v, u]
    return hit[:2]
