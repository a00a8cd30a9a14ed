"""End to end on a short seeded walk: frames -> VLP with and without the shadow gate.

The first lane of ``paper-walk`` (y = 0.5 m, walked toward -x with LED 2 at (3.2, 0.5) behind
the walker: the paper's Section 5.4 failure), frames rendered in memory from 2.0 s to 4.0 s of
the walk (seed 3).  Both estimators get the same frames and the same ranging model (nominal
Lambertian with the simulator's fixture parameters, a stand-in for a calibrated room); the gated
one gets the true pose 5 cm and 2 deg off as its "filter prediction".  The simulator's occlusion
(true pose, true heading) says which pairs are blocked.  Two receivers on the same frames: the
paper's 3 x 3 grid (``VlpConfig``) and the tracker's 15 spread POIs with its gate
(``tools.pipeline.tracker_vlp_config``, ``vlp.gated.tracker_gating``).
"""
from __future__ import annotations


import numpy as np
import pytest
from walkworld import seeded_walk_world

from datasets.frames import matrix_from_euler_ypr
from datasets.sim.occlusion import body_cylinder, visibility
from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator
from vlp.gated import GatedVlpEstimator, GatingConfig
from vlp.joint import floor_points_from_pose


@pytest.fixture(scope="module")
def walk_frames():
    ww = seeded_walk_world(3)
    path, world, cam, room, rng_cam = ww.path, ww.world, ww.cam, ww.room, ww.rng_cam
    t = 2.0 + np.arange(100) / cam.rate_hz
    mid = cam.exposure_s / 2 + cam.line_time_s * cam.resolution[1] / 2
    p_all, R_all = path.pose(t + mid)
    head = path.heading(t + mid)
    frames = [(1_000_000_000 + int(round(t[n] * 1e9)),
               world.render(float(t[n]), R_all[n], p_all[n], heading_rad=float(head[n]), rng=rng_cam))
              for n in range(len(t))]

    def truth(t_ns):
        s = (t_ns - 1_000_000_000) / 1e9 + mid
        p, R = path.pose(np.array([s]))
        return p[0], R[0], float(path.heading(np.array([s]))[0])

    return frames, truth, cam, room


def _walk_run(walk_frames, cfg, gating):
    frames, truth, cam, room = walk_frames

    def predictor(t_ns):
        p, R, h = truth(t_ns)
        return p + np.array([0.05, 0.0, 0.0]), matrix_from_euler_ypr(h - np.pi / 2 + np.radians(2.0), np.radians(28.0), 0.0)

    base = VlpEstimator(room, cam, cfg)
    gated = GatedVlpEstimator(room, cam, cfg, gating, predictor=predictor)
    rows = []
    for t_ns, img in frames:
        rb, rg = base.push(t_ns, img), gated.push(t_ns, img)
        if rb is None:
            continue
        p, R, h = truth(rb.t_ns)
        cyl = body_cylinder(p, h)
        out = {}
        for name, est, r, idx in (("base", base, rb, np.arange(len(base.pixels_px))),
                                  ("gated", gated, rg, gated.last_log.poi_index)):
            F = floor_points_from_pose(cam, p, R, est.pixels_undist_px[idx])[0]
            blocked = np.column_stack([visibility(F, L, (cyl,)) < 0.5 for L in room.led_positions_m])
            used = r.amplitudes > 0
            if name == "gated":
                used &= ~gated.last_log.gated
            err = np.linalg.norm(r.floor.xy_m - F[:, :2], axis=1)
            out[name] = (float(np.median(err)), int(np.sum(blocked)), int(np.sum(blocked & used)),
                         float(np.median(err[np.any(blocked, axis=1)])) if np.any(blocked) else np.nan)
        rows.append(out)
    return rows


@pytest.fixture(scope="module")
def walk_run(walk_frames):
    return _walk_run(walk_frames, VlpConfig(hop=10, ranging="nominal", model="lambertian"), GatingConfig(materials=False))


def test_gate_keeps_shadowed_pairs_out_and_floor_points_improve(walk_run):
    rows = walk_run
    assert len(rows) == 6
    n_blocked_base = sum(r["base"][1] for r in rows)
    assert n_blocked_base >= 15  # the lane is in LED 2's body shadow for most POIs
    # ungated, every blocked pair enters the floor fit; gated, at most 10 % of them
    assert sum(r["base"][2] for r in rows) == n_blocked_base
    n_blocked_gated = sum(r["gated"][1] for r in rows)
    assert sum(r["gated"][2] for r in rows) <= 0.1 * max(n_blocked_gated, 1)
    fb = np.median([r["base"][0] for r in rows])
    fg = np.median([r["gated"][0] for r in rows])
    assert fg <= 0.85 * fb, (fg, fb)  # measured: 0.45 m gated vs 0.60 m ungated


def test_tracker_gate_on_the_same_walk(walk_frames):
    """The tracker's receiver and gate: most pairs blocked at the window centre stay out of the
    floor fit (measured: 2 of 44 kept with ``tracker_gating``'s 9 instants and
    ``predict_fraction`` 0.4; 8 of 44 with session 4's 5 instants and 0.6) and the floor points
    of the shadowed POIs improve (median 0.54 m gated vs 0.69 m ungated; all POIs 0.58 vs 0.64 m:
    the walking window, ~1 m of floor per POI, dominates the rest of the error)."""
    from dataclasses import replace

    from tools.pipeline import tracker_vlp_config
    from vlp.gated import tracker_gating

    cfg = replace(tracker_vlp_config(), hop=10, ranging="nominal")
    rows = _walk_run(walk_frames, cfg, replace(tracker_gating(), materials=False))
    assert len(rows) == 6
    n_blocked = sum(r["base"][1] for r in rows)
    assert n_blocked >= 30 and sum(r["base"][2] for r in rows) == n_blocked
    assert sum(r["gated"][2] for r in rows) <= 0.25 * n_blocked
    sb = np.median([r["base"][3] for r in rows])
    sg = np.median([r["gated"][3] for r in rows])
    assert sg <= 0.85 * sb, (sg, sb)
    assert np.median([r["gated"][0] for r in rows]) <= np.median([r["base"][0] for r in rows])


def _gate_scores(walk_frames, gating, predictor):
    """(tp, fp, fn) of the gate's pairs against the simulator's body shadow per window: truly
    blocked at >= 3 of 5 instants of the window (true pose and walking heading), truly clear at
    none (``tools.experiments.shadow_walk.gate_truth_scores``' truth)."""
    from dataclasses import replace

    from tools.pipeline import tracker_vlp_config

    frames, truth, cam, room = walk_frames
    est = GatedVlpEstimator(room, cam, replace(tracker_vlp_config(), hop=10, ranging="nominal"), gating, predictor=predictor)
    half = int(0.5e9 * 50 / cam.rate_hz)
    tp = fp = fn = 0
    for t_ns, img in frames:
        if est.push(t_ns, img) is None:
            continue
        log = est.last_log
        blocked = np.zeros(log.gated.shape)
        for ts in np.linspace(log.t_ns - half, log.t_ns + half, 5):
            p, R, h = truth(ts)
            F = floor_points_from_pose(cam, p, R, est.pixels_undist_px[log.poi_index])[0]
            blocked += np.column_stack([visibility(F, L, (body_cylinder(p, h),)) < 0.5 for L in room.led_positions_m])
        tb, tc = blocked >= 3, blocked == 0
        tp += int(np.sum(log.gated & tb))
        fp += int(np.sum(log.gated & tc))
        fn += int(np.sum(~log.gated & tb))
    return tp, fp, fn


def test_walking_gate_precision_recall_with_a_filter_like_pose_error(walk_frames):
    """The tracker gate on the shadowed lane with the prediction 0.3 m ahead along the walk (the
    walking filter's typical error, median 0.33 m on shadow-walk): precision / recall >= 0.9
    against the true blocked pairs (measured 41 / 0 / 2 tp / fp / fn: 1.00 / 0.95).  Session 4's
    thresholds (5 instants, >= 3 of them, no margin) missed the shadow's temporal edges: recall
    0.86 (37 / 0 / 6); on shadow-walk seeds 0-3 in the loop 0.841 against 0.915 now."""
    from dataclasses import replace

    from vlp.gated import tracker_gating
    from vlp.shadow import BodyModel, ShadowConfig

    truth = walk_frames[1]

    def predictor(t_ns):
        p, R, h = truth(t_ns)
        return p + np.array([-0.3, 0.0, 0.0]), matrix_from_euler_ypr(h - np.pi / 2, np.radians(28.0), 0.0)

    tp, fp, fn = _gate_scores(walk_frames, replace(tracker_gating(), materials=False), predictor)
    assert tp + fn >= 40  # the lane is in LED 2's body shadow
    assert tp / (tp + fp) >= 0.9 and tp / (tp + fn) >= 0.9, (tp, fp, fn)
    s4 = ShadowConfig(body=BodyModel(margin_m=0.0), predict_fraction=0.6, min_window_samples=3,
                      contradict_log=0.1, contradict_snr=20.0)
    tp4, fp4, fn4 = _gate_scores(walk_frames, replace(tracker_gating(), materials=False, shadow=s4), predictor)
    assert tp4 / (tp4 + fn4) < 0.9 and tp4 < tp, (tp4, fp4, fn4)


def test_shadow_refit_improves_the_floor_points_on_the_same_walk(walk_frames):
    """``GatingConfig.shadow_refit``: the POIs a predicted shadow edge crosses inside the window
    are refitted with the predicted visibility in the tone model (``vlp.shadow.refit_shadow_edges``)
    instead of a constant level, whose step leaks into every LED bin.  Same frames, receiver and
    prediction (5 cm / 2 deg off) as ``test_tracker_gate_on_the_same_walk``: median floor-point
    error over the windows 0.338 m against 0.397 m without the refit (shadowed POIs 0.343 vs
    0.392 m; ungated 0.443 / 0.545 m), measured on this tree.  The refit runs after the gate's
    decisions, so the gated pairs are the same."""
    from dataclasses import replace

    from tools.pipeline import tracker_vlp_config
    from vlp.gated import tracker_gating

    cfg = replace(tracker_vlp_config(), hop=10, ranging="nominal")
    gate = replace(tracker_gating(), materials=False)
    off = _walk_run(walk_frames, cfg, replace(gate, shadow_refit=False))
    on = _walk_run(walk_frames, cfg, replace(gate, shadow_refit=True))
    assert len(on) == len(off) == 6
    m_off = np.median([r["gated"][0] for r in off])
    m_on = np.median([r["gated"][0] for r in on])
    assert m_on <= 0.9 * m_off, (m_on, m_off)  # 0.85
    s_off = np.median([r["gated"][3] for r in off])
    s_on = np.median([r["gated"][3] for r in on])
    assert s_on <= 0.92 * s_off, (s_on, s_off)  # 0.875
    # the gate's decisions do not depend on the refit (same predicted pairs, same POIs)
    assert sum(r["gated"][2] for r in on) == sum(r["gated"][2] for r in off)
