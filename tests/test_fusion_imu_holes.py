"""IMU holes in the offline handheld replay (``fusion.pdr_filter.run_pdr_fused``, ``fusion.pdr_holes``;
docs/live.md "IMU holes"), as the live tracker bridges them.

The walk of tests/test_live_pdr.py (lap and a half, fixes at 10 Hz with 5 % 1.5-m outliers) with
IMU rows deleted.  A hole of at most ``PdrFilterConfig.max_imu_bridge_s`` (1 s): the detector and
the AHRS are filled over it, no step has its peak inside it, a HOLE event predicts the walk over
it (the last step's length x hole / its period along its heading) and inflates the covariance by
(v_max T)^2 / 4 on x, y and (w T)^2 / 3 on dpsi; a longer hole: the next fix re-anchors.  The
offline step states stay within a few cm of the live tracker's committed ones on the same holed
samples (the walk over a hole: offline from the final steps, live from the steps known when the
hole came).  Without holes nothing changes.
"""
from __future__ import annotations

import numpy as np
import pytest

import fusion.pdr_filter as pdr_filter
from datasets.errors import ConfigError
from fusion.pdr_filter import PdrFilter, PdrFilterConfig, run_pdr_fused
from fusion.pdr_holes import (REANCHOR_NEXT, TURN_RATE_CHANGE_BOUND_RAD_S, WALK_SPEED_BOUND_M_S, HoleEvent,
                              drop_steps_in_holes, fill_holes, imu_holes, walk_over_hole)
from fusion.pdr_start import start_pdr
from test_live_imu_bridge import HOLE_08, HOLE_15, HOLES_03, far_fix_after_hole, without
from test_live_pdr import LAP_AND_A_HALF, T0, UNDELAYED, feed, walk
from tools.live.pdr_tracker import PdrLiveTracker
from tools.live.tracker import TrackerConfig

HOLE_05 = (T0 + 9_000_000_000, T0 + 9_500_000_000)  # walking (the first lane), after the first fix


@pytest.fixture(scope="module")
def lap():
    return walk("smooth", route=LAP_AND_A_HALF)


def filter_of(monkeypatch):
    """run_pdr_fused's PdrFilter, caught at its ``result`` call."""
    caught = {}
    orig = PdrFilter.result

    def result(self, *args, **kwargs):
        caught["filter"] = self
        return orig(self, *args, **kwargs)

    monkeypatch.setattr(pdr_filter.PdrFilter, "result", result)
    return caught


def fused_and_read(imu_h, fx, caught):
    """``run_pdr_fused`` and what its filter (``filter_of``) decided: (result, reason by fix
    instant, state after each fix by instant)."""
    res = run_pdr_fused(imu_h, fx)
    filt = caught["filter"]
    reason = {lg.t_ns: lg.reason for lg in res.logs}
    state = {t: filt._state(i)[0] for i, (kind, t, _) in enumerate(filt._events) if kind == "fix"}
    return res, reason, state


def test_recordings_without_holes_are_unchanged(lap):
    """No interval above max_imu_gap_s: the run is the run with holes switched off (the code of
    sessions 1-12), bit for bit, also with the replay's handheld default (stop model, split steps,
    smoother inputs, covariance analysis)."""
    from tools.replay_config import _pdr_filter_default

    imu, gt, fixes = lap
    assert np.diff(imu.t_ns).max() <= 0.1e9
    for cfg in (PdrFilterConfig(), _pdr_filter_default()):
        a = run_pdr_fused(imu, fixes, config=cfg, with_smoothed=True)
        b = run_pdr_fused(imu, fixes, config=PdrFilterConfig(**{**cfg.to_dict(), "max_imu_gap_s": 1e6,
                                                                 "max_imu_bridge_s": 0.0}), with_smoothed=True)
        np.testing.assert_array_equal(a.step_t_ns, b.step_t_ns)
        np.testing.assert_array_equal(a.step_state, b.step_state)
        for ta, tb in ((a.trajectory, b.trajectory), (a.smoothed, b.smoothed)):
            np.testing.assert_array_equal(ta.p_m, tb.p_m)
            np.testing.assert_array_equal(ta.q_wxyz, tb.q_wxyz)
            np.testing.assert_array_equal(ta.cov_p, tb.cov_p)
    # the walk of tests/test_live_pdr.py's exactness test still has its 13 steps
    imu3, _, fixes3 = walk("smooth")
    assert len(run_pdr_fused(imu3, fixes3).step_t_ns) == 13


def test_a_bridged_hole_predicts_the_walk_and_inflates_the_covariance(lap, monkeypatch):
    imu, gt, fixes = lap
    imu_h = without(imu, [HOLE_05])
    caught = filter_of(monkeypatch)
    res = run_pdr_fused(imu_h, fixes)
    filt = caught["filter"]
    holes = [(i, item) for i, (kind, _, item) in enumerate(filt._events) if kind == "hole"]
    assert len(holes) == 1
    i, hole = holes[0]
    t0 = int(imu_h.t_ns[imu_h.t_ns < HOLE_05[0]][-1])
    assert hole.t_ns == t0 and hole.hole_ns == HOLE_05[1] - t0 and not hole.reanchor
    # the walk over it: the newest step before it, its length x hole / its period, its heading
    pdr = drop_steps_in_holes(start_pdr(fill_holes(imu_h, imu_holes(imu_h.t_ns, 0.1))[0], fixes[0]),
                              [(t0, HOLE_05[1])])
    k = int(np.flatnonzero(pdr.steps.t_ns <= t0)[-1])
    period = int(pdr.steps.t_ns[k] - pdr.steps.start_t_ns[k])
    assert 0.4e9 < period < 0.8e9 and t0 - pdr.steps.t_ns[k] < period
    assert hole.length_m == pytest.approx(pdr.log.length_m[k] * hole.hole_ns / period, rel=1e-12)
    assert hole.heading_rad == pytest.approx(pdr.log.heading_rad[k], abs=1e-12)
    assert hole.length_m > 0.25  # ~0.5 s of a 0.5-m step per 0.62 s
    # its state: x + k L u(heading + dpsi), P + the step's noise at dt 0 + the inflation
    x0, P0, _, _ = filt._state(i - 1)
    x1, P1, _, _ = filt._state(i)
    psi = hole.heading_rad + x0[2]
    np.testing.assert_allclose(x1[:2] - x0[:2], x0[3] * hole.length_m * np.array([-np.sin(psi), np.cos(psi)]),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(x1[2:], x0[2:])
    T = hole.hole_ns * 1e-9
    _, P_walk = pdr_filter.predict_step(x0, P0, hole.length_m, hole.heading_rad, 0.0, filt.config)
    dP = P1 - P_walk
    assert dP[0, 0] == pytest.approx((WALK_SPEED_BOUND_M_S * T) ** 2 / 4, rel=1e-9)
    assert dP[1, 1] == pytest.approx((WALK_SPEED_BOUND_M_S * T) ** 2 / 4, rel=1e-9)
    assert dP[2, 2] == pytest.approx((TURN_RATE_CHANGE_BOUND_RAD_S * T) ** 2 / 3, rel=1e-9)
    assert (WALK_SPEED_BOUND_M_S * T) ** 2 / 4 == pytest.approx(0.40, abs=0.01)  # (2.53 x 0.5)^2 / 4
    dP[0, 0] = dP[1, 1] = dP[2, 2] = 0.0
    np.testing.assert_allclose(dP, 0.0, atol=1e-15)
    # no step inside the hole, none invented around it: the steps outside it are the no-hole run's
    ref = run_pdr_fused(imu, fixes)
    assert not np.any((res.step_t_ns > t0) & (res.step_t_ns < HOLE_05[1]))
    n_in = int(np.sum((ref.step_t_ns > t0) & (ref.step_t_ns < HOLE_05[1])))
    assert n_in >= 1 and len(res.step_t_ns) == len(ref.step_t_ns) - n_in
    far = np.abs(ref.step_t_ns - (t0 + HOLE_05[1]) // 2) > 2e9
    np.testing.assert_array_equal(np.intersect1d(res.step_t_ns, ref.step_t_ns[far]), ref.step_t_ns[far])


def test_the_filter_hole_event_without_walking():
    """``PdrFilter.hole`` with no walk (the walker stood): x unchanged, P + exactly the inflation."""
    imu, gt, fixes = walk("smooth")
    filt = PdrFilter(fixes[0], start_pdr(imu, fixes[0]).attitude)
    x0, P0 = filt.x, filt.P
    filt.hole(HoleEvent(int(fixes[0].t_ns) + 10, 800_000_000, 0.0, 0.0, TURN_RATE_CHANGE_BOUND_RAD_S))
    np.testing.assert_array_equal(filt.x, x0)
    expect = P0.copy()
    expect[0, 0] += (2.53 * 0.8) ** 2 / 4
    expect[1, 1] += (2.53 * 0.8) ** 2 / 4
    expect[2, 2] += (np.radians(70.0) * 0.8) ** 2 / 3
    np.testing.assert_allclose(filt.P, expect, rtol=1e-12, atol=0)


def test_fill_holes(lap):
    """A 0.3-s hole gets round(hole / 5 ms) - 1 samples, specific force and gyro linear between the
    samples around it; a hole longer than MAX_FILL_S (5 s) none (a paused recording is not filled
    with millions of samples), but its span is kept (its re-anchoring still comes)."""
    from fusion.pdr_holes import MAX_FILL_S

    imu, _, _ = lap
    imu_h = without(imu, [HOLES_03[0], (T0 + 12_000_000_000, T0 + 18_000_000_000)])
    holes = imu_holes(imu_h.t_ns, 0.1)
    assert len(holes) == 2 and MAX_FILL_S == 5.0
    filled, spans = fill_holes(imu_h, holes)
    (a0, a1), (b0, b1) = spans
    assert a1 - a0 == 305_000_000 and b1 - b0 == 6_005_000_000
    inside = (filled.t_ns > a0) & (filled.t_ns < a1)
    assert inside.sum() == 60 and len(filled) == len(imu_h) + 60
    np.testing.assert_array_equal(np.diff(filled.t_ns[(filled.t_ns >= a0) & (filled.t_ns <= a1)]), 5_000_000)
    i = int(holes[0])
    w = (filled.t_ns[inside] - a0) / (a1 - a0)
    np.testing.assert_allclose(filled.accel_m_s2[inside], (1 - w)[:, None] * imu_h.accel_m_s2[i]
                               + w[:, None] * imu_h.accel_m_s2[i + 1], atol=1e-12)
    np.testing.assert_allclose(filled.gyro_rad_s[inside], (1 - w)[:, None] * imu_h.gyro_rad_s[i]
                               + w[:, None] * imu_h.gyro_rad_s[i + 1], atol=1e-12)
    assert not np.any((filled.t_ns > b0) & (filled.t_ns < b1))


def test_walk_over_hole_rule():
    from tools.live.pdr_events import LiveStep
    from tools.live.pdr_events import walk_over_hole as live_walk_over_hole

    assert live_walk_over_hole is walk_over_hole  # one implementation
    steps = [LiveStep(1_000_000_000, 400_000_000, 0.6, 0.3, True), LiveStep(1_500_000_000, 1_000_000_000, 0.5, 0.7, True)]
    assert walk_over_hole(steps, 1_600_000_000, 300_000_000, 1.0) == pytest.approx((0.5 * 0.3 / 0.5, 0.7))
    assert walk_over_hole(steps, 1_200_000_000, 300_000_000, 1.0) == pytest.approx((0.6 * 0.3 / 0.6, 0.3))
    assert walk_over_hole(steps, 2_600_000_000, 300_000_000, 1.0) == (0.0, 0.0)  # stood: > 1 s since
    assert walk_over_hole(steps, 900_000_000, 300_000_000, 1.0) == (0.0, 0.0)  # no step yet


def test_a_long_hole_reanchors_at_a_fix_that_agrees_with_the_one_before(lap, monkeypatch):
    """A 1.5-s hole (> max_imu_bridge_s): no walk, no inflation; the first fix after it is held (not
    applied), the next one, agreeing with it (0.1 s apart), re-anchors the filter (position = the
    fix, the position block its covariance + floor, the heading variance at least the start's)
    whatever its NIS; inside the hole every agreeing fix re-anchors and the first one at or after
    its end ends that; no step inside the hole."""
    imu, gt, fixes = lap
    cut = (T0 + 9_000_000_000, T0 + 10_500_000_000)
    imu_h = without(imu, [cut])
    caught = filter_of(monkeypatch)
    res = run_pdr_fused(imu_h, fixes)
    filt = caught["filter"]
    kinds = [kind for kind, _, _ in filt._events]
    i = kinds.index("hole")
    hole = filt._events[i][2]
    assert hole.reanchor and hole.hole_ns > 1.0e9 and hole.end_t_ns >= cut[1]
    assert [(h.reanchor, h.long_hole_end) for k, _, h in filt._events if k == "hole"] == [(True, False), (False, True)]
    np.testing.assert_array_equal(filt._state(i)[0], filt._state(i - 1)[0])
    np.testing.assert_array_equal(filt._state(i)[1], filt._state(i - 1)[1])
    j0, j1 = [n for n in range(i + 1, len(kinds)) if kinds[n] == "fix"][:2]
    fix0, fix1 = filt._events[j0][2], filt._events[j1][2]
    assert fix0.t_ns > hole.t_ns and fix0.t_ns - hole.t_ns < 0.25e9
    x0, P0, rej0, g0 = filt._state(j0)
    assert filt._after[j0][3].reason == "gated" and rej0 == REANCHOR_NEXT and g0.held_fix is fix0 and g0.n_held == 1
    np.testing.assert_array_equal(x0, filt._state(j0 - 1)[0])
    np.testing.assert_array_equal(P0, filt._state(j0 - 1)[1])
    x, P, rej, gate = filt._state(j1)
    assert filt._after[j1][3].reason == "reanchor" and rej == REANCHOR_NEXT  # inside the hole: goes on
    assert gate.anchored_t_ns == fix1.t_ns and gate.held_fix is fix1 and gate.n_held == 0
    np.testing.assert_array_equal(x[:2], fix1.p_m[:2])
    np.testing.assert_allclose(P[:2, :2], fix1.cov[:2, :2] + np.eye(2) * filt.config.fix_sigma_floor_m ** 2, atol=1e-15)
    assert P[2, 2] >= filt.config.initial_sigma_heading_rad ** 2
    inside = [n for n in range(j1, len(kinds)) if kinds[n] == "fix" and filt._events[n][1] < hole.end_t_ns]
    assert len(inside) == 14 and all(filt._after[n][3].reason == "reanchor" for n in inside)
    jn = next(n for n in range(j1, len(kinds)) if kinds[n] == "fix" and filt._events[n][1] >= hole.end_t_ns)
    assert filt._after[jn][3].reason == "reanchor" and filt._state(jn)[2:] == (0, None)  # the re-anchoring over
    assert not np.any((res.step_t_ns > cut[0]) & (res.step_t_ns < cut[1]))
    # with the bridge raised to 2 s the same hole is bridged instead
    run_pdr_fused(imu_h, fixes, config=PdrFilterConfig(max_imu_bridge_s=2.0))
    filt2 = caught["filter"]
    holes2 = [item for kind, _, item in filt2._events if kind == "hole"]
    assert len(holes2) == 1 and not holes2[0].reanchor and holes2[0].length_m > 0.5


def test_two_fixes_agree_within_the_walk_and_their_noise():
    """``fixes_agree``: the distance beyond v_max |dt| (2.53 m/s) within the chi-square gate (0.999,
    13.8) of the two fixes' own covariances (no floor): 0.5 s apart with 5-cm fixes, up to
    1.265 + 0.263 m; ``anchors_after_long_hole``: never without a fix before, always after
    ``max_consecutive_rejections`` held; ``hold_after_long_hole`` counts the held ones."""
    from dataclasses import replace

    from fusion.pdr_holes import anchors_after_long_hole, fixes_agree, hold_after_fixes, hold_after_long_hole

    cfg = PdrFilterConfig()
    _, _, fixes = walk("smooth")
    a = fixes[0]

    def at(dx, dt_s, sigma=0.05):
        return replace(a, t_ns=a.t_ns + int(dt_s * 1e9), p_m=a.p_m + np.array([dx, 0.0, 0.0]),
                       cov=np.diag([sigma**2] * 3 + [0.02**2] * 3))

    limit = WALK_SPEED_BOUND_M_S * 0.5 + np.sqrt(13.8155 * 2 * 0.05**2)
    assert limit == pytest.approx(1.528, abs=1e-3)
    assert fixes_agree(a, at(limit - 0.005, 0.5), cfg) and not fixes_agree(a, at(limit + 0.005, 0.5), cfg)
    assert fixes_agree(at(limit - 0.005, 0.5), a, cfg)  # either order
    assert fixes_agree(a, at(-2.5, 1.0), cfg) and not fixes_agree(a, at(2.1, 0.5), cfg)  # v_max dt: 2.53 / 1.265 m
    assert fixes_agree(a, at(2.1, 0.5, sigma=0.5), cfg)  # noisy fixes: a wider gate
    assert not anchors_after_long_hole(None, 0, a, cfg)
    assert not anchors_after_long_hole(a, cfg.max_consecutive_rejections - 1, at(3.0, 0.5), cfg)
    assert anchors_after_long_hole(a, cfg.max_consecutive_rejections, at(3.0, 0.5), cfg)
    assert hold_after_long_hole(None, 0, a, cfg) == (a, 1)
    b = at(0.5, 0.5)
    assert hold_after_long_hole(a, 1, b, cfg) == (b, 0)
    c = at(9.0, 1.0)
    assert hold_after_long_hole(b, 0, c, cfg) == (c, 1)
    assert hold_after_fixes((None, 0), [a, b, c], cfg) == (c, 1)
    assert hold_after_fixes((None, 0), [a, b, c], cfg, t0_ns=c.t_ns) == (c, 1)
    assert hold_after_fixes((None, 0), [a, c], cfg) == (c, 2)


@pytest.mark.parametrize("moved", [False, True])
def test_an_outlier_first_after_a_long_hole_is_not_reanchored_onto(moved, monkeypatch):
    """Offline: after a 1.5-s hole (``HOLE_15``; fixes at 2 Hz, those inside it lost) the first fix
    is 2.1 m off.  An outlier is held, the next fix (0.5 s later, disagreeing with it) held too,
    the third, agreeing with the second, re-anchors: the output from it to 3 s after the hole
    within 0.6 m of the truth (measured 0.53 m); the old rule (the first fix re-anchors
    whatever it is, out/s13/longhole/oldrule_check.py: the committed code bit for bit) stayed
    1.6-2.4 m off there.  A real move (``MOVED``: every fix from it on) is re-anchored onto at
    the second fix (the old rule at the first): the state there within 0.1 m of the moved truth,
    the output from the third fix on within 0.65 m (measured 0.58 m)."""
    from fusion.pdr_holes import reanchor_at

    imu_h, fx, k, truth = far_fix_after_hole(moved, HOLE_15)
    caught = filter_of(monkeypatch)

    def run():
        res, reason, state = fused_and_read(imu_h, fx, caught)
        tr = res.trajectory
        window = (tr.t_ns >= fx[k + 2].t_ns) & (tr.t_ns < HOLE_15[1] + 3_000_000_000)
        err = np.linalg.norm(tr.p_m[window, :2] - truth(tr.t_ns[window]), axis=1)
        return [reason[fx[k + j].t_ns] for j in range(3)], state, err

    reasons, state, err = run()
    n = 1 if moved else 2  # the fix re-anchored at
    assert reasons == (["gated", "reanchor", "accepted"] if moved else ["gated", "gated", "reanchor"])
    np.testing.assert_array_equal(state[fx[k + n].t_ns][:2], fx[k + n].p_m[:2])
    assert np.linalg.norm(state[fx[k + n].t_ns][:2] - truth([fx[k + n].t_ns])[0]) < 0.1
    assert err.max() < (0.65 if moved else 0.6)  # measured 0.58 / 0.53 m
    monkeypatch.setattr(pdr_filter, "reanchor_after_long_hole",
                        lambda x, P, gate, f, R, cfg, sig: (*reanchor_at(x, P, f, R, cfg, sig), None))
    reasons_old, state_old, err_old = run()
    assert reasons_old[0] == "reanchor"
    if moved:
        assert np.linalg.norm(state_old[fx[k].t_ns][:2] - truth([fx[k].t_ns])[0]) < 0.1
    else:
        assert err_old.min() > 1.5  # measured 1.64-2.36 m


def test_offline_is_the_live_tracker_within_1_cm_on_holed_samples(lap):
    """The live tracker's committed step states against the offline ones on the walk with three
    0.3-s holes: the same step instants, positions within 1 cm and heading offsets within 10 mrad
    (measured 6.5e-3 m / 5.5e-3 rad; without holes 2e-11: the walk over a hole is predicted
    offline from the final steps, live from those known at the hole); the old offline replay
    (holes not seen) differs by far more (measured 0.37 m)."""
    imu, gt, fixes = lap
    imu_h = without(imu, HOLES_03)
    off = run_pdr_fused(imu_h, fixes)
    old = run_pdr_fused(imu_h, fixes, config=PdrFilterConfig(max_imu_gap_s=1e6))
    tr = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
    feed(tr, imu_h, fixes)
    assert tr.stats()["imu_bridged"] == 3 and tr.stats()["filter_inits"] == 1
    t_live, x_live = tr.committed_steps()
    assert len(t_live) >= len(off.step_t_ns) - 4
    np.testing.assert_array_equal(t_live, off.step_t_ns[:len(t_live)])
    d = np.abs(x_live - off.step_state[:len(t_live)])
    assert d[:, :2].max() < 0.01 and d[:, 2].max() < 0.01
    common, il, io = np.intersect1d(t_live, old.step_t_ns, return_indices=True)
    assert np.abs(x_live[il, :2] - old.step_state[io, :2]).max() > 0.2


@pytest.mark.parametrize("kwargs", [dict(max_imu_bridge_s=-0.1), dict(max_imu_bridge_s=6.0),
                                    dict(max_imu_bridge_s=float("nan")), dict(max_imu_bridge_s=True),
                                    dict(max_imu_gap_s=0.0), dict(max_imu_gap_s=float("nan"))])
def test_hole_config_is_validated(kwargs):
    with pytest.raises(ConfigError):
        PdrFilterConfig(**kwargs)


def test_hole_config_is_reachable_by_replay_config(tmp_path):
    from tools.cmd_replay import apply_config_file
    from tools.pipeline import ReplayConfig

    path = tmp_path / "holes.json"
    path.write_text('{"pdr_filter": {"max_imu_bridge_s": 0.5, "max_imu_gap_s": 0.05}}', encoding="utf-8")
    cfg = apply_config_file(ReplayConfig.preset("handheld"), str(path))
    assert cfg.pdr_filter.max_imu_bridge_s == 0.5 and cfg.pdr_filter.max_imu_gap_s == 0.05
    bad = tmp_path / "bad.json"
    bad.write_text('{"pdr_filter": {"max_imu_bridge_s": 9}}', encoding="utf-8")
    with pytest.raises(ConfigError, match="max_imu_bridge_s"):
        apply_config_file(ReplayConfig.preset("handheld"), str(bad))


def test_the_replay_default_filter_bridges_and_reanchors(lap, monkeypatch):
    """The handheld replay's filter (stop model, split steps, fix knots, the yaw scale state,
    the covariance analysis) with a 0.5-s and a 1.5-s hole: finite outputs, one bridged and one
    re-anchoring event, the analysed covariance grown at the bridged hole by at least the
    inflation, a re-anchoring after the long hole."""
    from tools.replay_config import _pdr_filter_default

    imu, gt, fixes = lap
    imu_h = without(imu, [HOLE_05, (T0 + 12_000_000_000, T0 + 13_500_000_000)])
    caught = filter_of(monkeypatch)
    res = run_pdr_fused(imu_h, fixes, config=_pdr_filter_default(), with_smoothed=True)
    filt = caught["filter"]
    holes = [(i, item) for i, (kind, _, item) in enumerate(filt._events) if kind == "hole"]
    assert [(h.reanchor, h.long_hole_end) for _, h in holes] == [(False, False), (True, False), (False, True)]
    for tr in (res.trajectory, res.smoothed):
        assert np.isfinite(tr.p_m).all() and np.isfinite(tr.q_wxyz).all() and np.isfinite(tr.cov_p).all()
    A = filt.analysed_covariances()
    i, hole = holes[0]
    var_p = (WALK_SPEED_BOUND_M_S * hole.hole_ns * 1e-9) ** 2 / 4
    assert var_p <= A[i + 1][0, 0] - A[i][0, 0] < var_p + 0.02
    assert sum(lg.reason == "reanchor" for lg in res.logs) >= 1
    truth = np.column_stack([np.interp(res.trajectory.t_ns, gt.t_ns, gt.p_m[:, k]) for k in range(2)])
    assert np.percentile(np.linalg.norm(res.trajectory.p_m[:, :2] - truth, axis=1), 90) < 0.7  # measured 0.54


def test_the_gate_after_a_hole_holds_a_far_fix_until_a_second_agrees():
    """``gate_after_hole`` on the start state with an 0.8-s hole's inflation (1.02 m^2 on x and
    y): a fix 2.1 m off passes the inflated gate (NIS 3.7 < 13.8) but not the one without the
    inflation (NIS 24): held (not applied, "gated", one rejection); a second fix that agrees
    with it is accepted and ends the gate, as is one near the prediction; one far elsewhere is
    held in its place.  No gate: ``apply_fix`` itself."""
    from dataclasses import replace

    from scipy.stats import chi2

    from fusion.pdr_holes import gate_after, gate_after_hole, hole_inflation, inflate
    from fusion.pdr_model import apply_fix, initial_state

    cfg = PdrFilterConfig()
    _, _, fixes = walk("smooth")
    f0 = fixes[0]
    x, P0 = initial_state(f0, cfg, cfg.initial_sigma_heading_rad)
    var_p = hole_inflation(0.8, TURN_RATE_CHANGE_BOUND_RAD_S)[0]
    assert var_p == pytest.approx(1.024, abs=1e-3)
    P = inflate(P0, var_p, 0.0)
    args = (None, cfg, float(chi2.ppf(cfg.gate_probability, 2)), float(chi2.ppf(cfg.gate_probability, 1)),
            cfg.initial_sigma_heading_rad)

    def at(dx, dy):
        return replace(f0, p_m=f0.p_m + np.array([dx, dy, 0.0]))

    gate = gate_after(None, var_p)
    assert apply_fix(x, P, 0, at(1.5, 1.5), *args)[3] == "accepted"  # the inflated gate alone
    x1, P1, rej1, dec1, nis1, g1 = gate_after_hole(x, P, 0, gate, at(1.5, 1.5), *args)
    assert (dec1, rej1) == ("gated", 1) and nis1 == pytest.approx(3.7, abs=0.1)
    np.testing.assert_array_equal(x1, x)
    np.testing.assert_array_equal(P1, P)
    np.testing.assert_allclose(g1.held_nu, [1.5, 1.5], atol=1e-12)
    assert g1.var_p == var_p
    # a second fix that agrees (0.14 m from the held one): accepted, the gate over
    x2, _, rej2, dec2, _, g2 = gate_after_hole(x1, P1, rej1, g1, at(1.6, 1.4), *args)
    assert (dec2, rej2, g2) == ("accepted", 0, None)
    np.testing.assert_array_equal(x2, apply_fix(x1, P1, rej1, at(1.6, 1.4), *args)[0])  # the ordinary update
    assert np.linalg.norm(x2[:2] - x[:2]) > 1.9  # 92 % of the 2.13-m innovation (the inflated P)
    # near the prediction: within the gate without the inflation, accepted
    assert gate_after_hole(x1, P1, rej1, g1, at(0.2, -0.1), *args)[3:6:2] == ("accepted", None)
    # far elsewhere (3 m from the held one): held instead
    x3, _, rej3, dec3, _, g3 = gate_after_hole(x1, P1, rej1, g1, at(-1.5, 1.5), *args)
    assert (dec3, rej3) == ("gated", 2)
    np.testing.assert_array_equal(x3, x)
    np.testing.assert_allclose(g3.held_nu, [-1.5, 1.5], atol=1e-12)
    # the last rejection allowed re-anchors, as a gated fix does
    assert gate_after_hole(x1, P1, cfg.max_consecutive_rejections - 1, g1, at(-1.5, 1.5), *args)[3] == "reanchor"
    # a second hole adds its variance and keeps the held fix
    assert gate_after(g1, 0.5).var_p == var_p + 0.5 and gate_after(g1, 0.5).held_nu is g1.held_nu
    # no gate (no hole since the last accepted fix): apply_fix itself
    for f in (at(1.5, 1.5), at(0.2, -0.1), at(5.0, 0.0)):
        a, b = gate_after_hole(x, P, 0, None, f, *args), apply_fix(x, P, 0, f, *args)
        assert a[2:5] == b[2:] and a[5] is None
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("moved", [False, True])
def test_a_far_fix_after_a_hole_waits_for_a_second_one(moved, monkeypatch):
    """Offline: after an 0.8-s hole (fixes at 2 Hz, those inside it lost) the first fix is 2.1 m
    off.  An outlier is held and dropped: the output is the run without that fix, bit for bit,
    within 0.6 m of the truth over the 3 s after the hole (measured 0.55 m, the walk over the
    hole's own error before the next fix); the session-12 gate (the inflated covariance alone)
    took it and stayed 1.5-1.9 m off.  A real move (every fix from it on 1.5 m back along x, 2.4
    m from the walk predicted over the hole) is taken at the second fix: the state after it
    within 0.25 m of the moved truth (measured 0.17 m; the inflated gate alone took it at the
    first, 0.16 m; with the un-inflated gate alone, no agreement, the 5th re-anchored,
    out/s13/holegate/moved_strict.py)."""
    imu_h, fx, k, truth = far_fix_after_hole(moved)
    caught = filter_of(monkeypatch)

    def run():
        res, reason, state = fused_and_read(imu_h, fx, caught)
        tr = res.trajectory
        after = (tr.t_ns >= HOLE_08[1]) & (tr.t_ns < HOLE_08[1] + 3_000_000_000)
        err = np.linalg.norm(tr.p_m[after, :2] - truth(tr.t_ns[after]), axis=1)
        return res, [reason[fx[k + j].t_ns] for j in (0, 1)], [state[fx[k + j].t_ns] for j in (0, 1)], err

    res, reasons, states, err = run()
    assert reasons == ["gated", "accepted"]
    e_second = np.linalg.norm(states[1][:2] - truth([fx[k + 1].t_ns])[0])
    if moved:
        assert e_second < 0.25
    else:
        ref = run_pdr_fused(imu_h, fx[:k] + fx[k + 1:])
        np.testing.assert_array_equal(res.trajectory.p_m, ref.trajectory.p_m)
        np.testing.assert_array_equal(res.step_state, ref.step_state)
        assert err.max() < 0.6 and e_second < 0.1  # measured 0.55 / 0.05 m
    gate = pdr_filter.gate_after_hole
    monkeypatch.setattr(pdr_filter, "gate_after_hole", lambda x, P, rej, g, *a: gate(x, P, rej, None, *a))
    _, reasons_old, states_old, err_old = run()
    assert reasons_old[0] == "accepted"
    if moved:
        assert np.linalg.norm(states_old[0][:2] - truth([fx[k].t_ns])[0]) < 0.25
    else:
        assert err_old.mean() > 1.0 and err_old.max() > 1.5  # measured 1.53 / 1.93 m
