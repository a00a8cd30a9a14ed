"""Shadow-aware gating (vlp.shadow): the body model, the detectors, placement, reasons.

The truth of which (POI, LED) pairs are blocked comes from the simulator: the noise-free
per-source gains of ``datasets.sim.World.source_gains_dn`` with and without the walker's body
(its occlusion module), so a pair is blocked when the body removes more than half of that LED's
light at the POI and clear when it removes less than 3 %.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.frames import matrix_from_euler_ypr
from datasets.sim import World, load_scenario
from datasets.sim.engine import camera_model
from datasets.sim.occlusion import Cylinder, segment_hits_cylinder
from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import nominal_lambertian_model
from vlp.shadow import (BodyModel, DropTracker, ShadowConfig, body_center_xy, combine_reasons, confirm_predicted,
                        heading_from_R, place_pois, precision_recall, predict_blocked, ratio_outliers,
                        residual_outliers, segments_blocked, unit_gain_log_model)


def test_segments_blocked_agrees_with_the_simulator_and_hand_geometry():
    rng = np.random.default_rng(3)
    F = np.column_stack([rng.uniform(-1, 5, (400, 2)), np.zeros(400)])
    leds = np.array([[1.0, 0.5, 2.6], [3.2, 3.0, 2.6]])
    c = np.array([2.0, 1.5])
    ours = segments_blocked(F, leds, c, 0.2, 1.8)
    cyl = Cylinder(c, 0.2, 1.8)
    sim = np.column_stack([segment_hits_cylinder(F, L, cyl) for L in leds])
    assert np.array_equal(ours, sim) and 20 < ours.sum() < 400
    # hand case: LED at (2, 0, 2.6), body at (1, 0): the floor point (0, 0, 0) sees the LED
    # through z = 1.3 m at x = 1 (blocked); (-3, 0) crosses x = 1 at z = 2.08 m (over the head)
    got = segments_blocked(np.array([[0.0, 0, 0], [-3.0, 0, 0], [0.0, 0.5, 0]]), np.array([[2.0, 0, 2.6]]),
                           np.array([1.0, 0.0]), 0.2, 1.8)
    assert got[:, 0].tolist() == [True, False, False]


def test_body_sits_behind_the_phone_opposite_its_heading():
    for heading in (0.0, 0.7, np.pi, -2.0):
        R = matrix_from_euler_ypr(heading - np.pi / 2, np.radians(28.0), 0.0)  # walker convention
        assert heading_from_R(R) == pytest.approx(np.arctan2(np.sin(heading), np.cos(heading)), abs=1e-12)
        c = body_center_xy(np.array([1.0, 2.0, 1.15]), R, BodyModel())
        np.testing.assert_allclose(c, [1.0 - 0.35 * np.cos(heading), 2.0 - 0.35 * np.sin(heading)], atol=1e-12)


@pytest.fixture(scope="module")
def noise_free_world():
    sc = load_scenario("paper-walk")
    sc = replace(sc, camera=replace(sc.camera, noise=False))
    return World(sc), camera_model(sc)


@pytest.fixture(scope="module", params=["grid:5", "spread:5x3"])
def shadow_set(request, noise_free_world):
    """Truth and noisy amplitudes for 30 hand-held poses in the paper room (walls on), on the
    5 x 5 candidate grid and on the tracker's 15 POIs spread over the image
    (``tools.pipeline.tracker_vlp_config``)."""
    world, cam = noise_free_world
    lay = layout_from_config(request.param, 32, cam.resolution)
    uv = undistort_pixels(cam, lay.patch_centers_px)
    rng = np.random.default_rng(0)
    T = cam.exposure_s

    def amps(R, p, h, body):
        g = world.source_gains_dn(R, p, heading_rad=h, body=body)
        out = np.full((len(lay), 4), np.nan)
        for i in range(len(lay)):
            (v0, v1), (u0, u1) = lay.rows[i], lay.cols[i]
            for tile, per in zip(world.tiles, g):
                if tile.c0 <= u0 and u1 <= tile.c0 + tile.w and tile.r0 <= v0 and v1 <= tile.r0 + tile.h:
                    out[i] = [per[k][v0 - tile.r0:v1 - tile.r0, u0 - tile.c0:u1 - tile.c0].mean() * T / 2 for k in range(4)]
                    break
        return out

    cases = []
    for _ in range(30):
        h = rng.choice([0.0, np.pi, np.pi / 2, -np.pi / 2]) + rng.normal(0, 0.05)
        p = np.array([rng.uniform(0.5, 3.5), rng.uniform(0.4, 3.6), 1.15])
        R = matrix_from_euler_ypr(h - np.pi / 2, np.radians(28 + rng.normal(0, 3)), rng.normal(0, 0.05))
        on, off = amps(R, p, h, True), amps(R, p, h, False)
        ok = np.all(np.isfinite(on), axis=1) & np.all(off > 0, axis=1)
        ratio = np.where(ok[:, None], on / np.where(off > 0, off, 1.0), np.nan)
        truth_blocked, truth_clear = ratio < 0.5, ratio > 0.97
        a = on * (1 + 0.03 * rng.standard_normal(on.shape)) + 0.02 * rng.standard_normal(on.shape)  # 3 % + floor
        s = 0.03 * np.abs(a) + 0.02
        # the filter's predicted pose: 5 cm and 3 deg of heading off
        pp = p + np.r_[rng.normal(0, 0.05, 2), 0.0]
        Rp = matrix_from_euler_ypr(h - np.pi / 2 + rng.normal(0, np.radians(3)), np.radians(28), 0.0)
        cases.append((np.where(ok[:, None], a, np.nan), s, truth_blocked, truth_clear, pp, Rp))
    return world.room, cam, uv, cases


def _score(room, cam, uv, cases, use_predict, use_detect):
    model = nominal_lambertian_model(room)
    tp = fp = fn = 0
    for a, s, tb, tc, pp, Rp in cases:
        F = floor_points_from_pose(cam, pp, Rp, uv)[0]
        lp = unit_gain_log_model(model, F)
        flagged = np.zeros(a.shape, bool)
        if use_predict:
            flagged |= confirm_predicted(predict_blocked(pp, Rp, F, room.led_positions_m), a, s, lp)
        if use_detect:
            flagged |= ratio_outliers(a, s, lp) | residual_outliers(a, s, lp)
        tp += np.sum(flagged & tb)
        fp += np.sum(flagged & tc)
        fn += np.sum(~flagged & tb)
    return precision_recall_counts(tp, fp, fn), tp


def precision_recall_counts(tp, fp, fn):
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1)


def test_gating_precision_recall_on_known_body_shadows(shadow_set):
    room, cam, uv, cases = shadow_set
    (p_all, r_all), tp = _score(room, cam, uv, cases, True, True)
    assert tp >= 100  # the set has enough shadowed pairs to mean something
    assert p_all >= 0.9 and r_all >= 0.9, (p_all, r_all)
    # detection alone (an occluder the body model does not know: other people, obstacles)
    (p_det, r_det), _ = _score(room, cam, uv, cases, False, True)
    assert p_det >= 0.9 and r_det >= 0.9, (p_det, r_det)
    # prediction alone, confirmed by the amplitudes, from the 5 cm / 3 deg-off pose
    (p_pred, r_pred), _ = _score(room, cam, uv, cases, True, False)
    assert p_pred >= 0.9 and r_pred >= 0.85, (p_pred, r_pred)


def test_ratio_flags_only_the_shadowed_led_not_a_darker_floor():
    rng = np.random.default_rng(5)
    lp = rng.normal(-1.0, 0.5, (6, 4))  # unit-gain model at the predicted floor points
    gain = rng.uniform(-1, 1, (6, 1))  # floor albedo / texture: all LEDs of a POI alike
    a = np.exp(lp + gain) * (1 + 0.02 * rng.standard_normal((6, 4)))
    s = 0.02 * a
    assert not ratio_outliers(a, s, lp).any() and not residual_outliers(a, s, lp).any()
    a2 = a.copy()
    a2[2, 1] *= 0.3  # shadow: LED 1 at POI 2 loses 70 %
    a2[4] *= 0.1  # black floor patch: every LED at POI 4 scaled alike
    expect = np.zeros((6, 4), bool)
    expect[2, 1] = True
    assert np.array_equal(ratio_outliers(a2, s, lp), expect)
    assert np.array_equal(residual_outliers(a2, s, lp), expect)
    # without a pose: the POIs' LED profiles against each other (POIs close on the floor)
    lp_same = np.tile(lp[:1], (6, 1))
    a3 = np.exp(lp_same + gain) * (1 + 0.02 * rng.standard_normal((6, 4)))
    a3[2, 1] *= 0.3
    assert np.array_equal(ratio_outliers(a3, 0.02 * a3, None), expect)


def test_drop_tracker_flags_sudden_falls_of_one_pair_only():
    cfg = ShadowConfig(drop_lag=3)
    tr = DropTracker(2, 4, cfg)
    base = np.array([[10.0, 8.0, 6.0, 4.0], [5.0, 5.0, 5.0, 5.0]])
    s = 0.01 * base
    for _ in range(3):
        assert not tr.update(base, s).any()
    assert not tr.update(base * 0.4, s).any()  # the whole POI darker: floor, not shadow
    shadow = base * 0.4
    shadow[0, 2] *= 0.25  # one pair falls by a further factor 4 (log 1.39 > 0.7)
    got = tr.update(shadow, s)
    assert got.tolist() == [[False, False, True, False], [False] * 4]
    assert tr.update(shadow, s)[0, 2]  # stays flagged: its history was not updated with it


def test_place_pois_avoids_shadowed_candidates_and_spreads():
    lay = layout_from_config("grid:5", 32, (640, 360))
    frac = np.zeros((25, 4))
    frac[:10, 2] = 1.0  # the first two rows shadowed for LED 2
    sel = place_pois(lay.centers_px, frac, 9)
    assert len(sel) == 9 and np.all(sel >= 10)  # 15 clear candidates: only those
    c = lay.centers_px[sel]
    clear = lay.centers_px[10:]
    # spread: the picks span the clear candidates' full width and height
    assert np.ptp(c[:, 0]) == pytest.approx(np.ptp(clear[:, 0])) and np.ptp(c[:, 1]) == pytest.approx(np.ptp(clear[:, 1]))
    frac[:, 2] = 1.0
    frac[:, 3] = 1.0  # every candidate has only 2 clear LEDs: still 9 POIs
    assert len(place_pois(lay.centers_px, frac, 9)) == 9


def test_reasons_first_wins_and_counts():
    a = np.zeros((2, 3), bool)
    a[0, 0] = True
    b = np.zeros((2, 3), bool)
    b[0, 0] = b[1, 2] = True
    gated, reason = combine_reasons([("predicted_shadow", a), ("ratio", b), ("drop", None)], (2, 3))
    assert gated.sum() == 2 and reason[0, 0] == "predicted_shadow" and reason[1, 2] == "ratio"
    assert precision_recall(gated, b, ~b) == (1.0, 1.0)
    with pytest.raises(Exception):
        combine_reasons([("bogus", a)], (2, 3))


def test_window_prediction_needs_min_window_samples_instants():
    """``ShadowConfig.min_window_samples``: a window whose instants the predictor covers fewer
    times than this gets no body-model prediction (``GateLog.predicted_fraction`` None)."""
    from vlp.config import VlpConfig
    from vlp.gated import GatedVlpEstimator, GatingConfig

    with pytest.raises(Exception):
        ShadowConfig(min_window_samples=6)
    from datasets.records import Led, Room

    room = Room(2.6, np.array([[-0.5, -0.5], [4.5, 4.5]]),
                tuple(Led(i, np.array([x, y, 2.6]), f, power=1.0, lambertian_m=1.0) for i, (x, y, f) in
                      enumerate([(1.0, 0.5, 101.0), (1.0, 3.0, 106.0), (3.2, 0.5, 113.0), (3.2, 3.0, 120.0)])))
    cam = camera_model(load_scenario("paper-walk"))
    R = matrix_from_euler_ypr(0.0, np.radians(28.0), 0.0)
    t_ns = (np.arange(50) * 1e9 / cam.rate_hz).astype(np.int64)
    rng = np.random.default_rng(0)
    x = 100.0 + rng.standard_normal((50, 15))
    got = {}
    for k in (2, 3):  # the predictor knows the first k of the window's 5 instants
        limit = int(np.linspace(t_ns[0], t_ns[-1], 5)[k - 1])
        pred = lambda t, limit=limit: (np.array([2.0, 1.0, 1.15]), R) if t <= limit else None  # noqa: E731
        gating = GatingConfig(candidate_layout="spread:5x3", n_select=15, materials=False,
                              shadow=ShadowConfig(min_window_samples=3))
        est = GatedVlpEstimator(room, cam, VlpConfig(poi_layout="spread:5x3", ranging="nominal", model="lambertian"),
                                gating, predictor=pred)
        for i in range(50):
            est.push_intensities(int(t_ns[i]), x[i])
        got[k] = est.last_log.predicted_fraction
    assert got[2] is None
    assert got[3] is not None and got[3].shape == (15, 4)
    # the fraction is over the predicted instants only (0, 1/3, 2/3 or 1)
    np.testing.assert_allclose(np.round(got[3] * 3), got[3] * 3, atol=1e-12)
