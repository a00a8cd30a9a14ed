"""Short IMU holes bridged in live tracking (``TrackerConfig.max_imu_bridge_s``, docs/live.md "IMU holes").

Handheld (``PdrLiveTracker``): the walk of tests/test_live_pdr.py (lap and a half, fixes at 10 Hz
arriving 0.6 s late, 5 % 1.5-m outliers) with IMU rows deleted.  A hole of at most
``max_imu_bridge_s`` keeps the filter (no restart, the steps committed before it and the scale
and heading offset carried on), inflates its covariance by the documented amount
(``tools.live.pdr_state.hole_inflation``), invents no step, and the output stays near the
no-hole run's; a longer hole still resets.  Strapdown (``PipelineTracker``): a bridged hole is one
ESKF step over it, so the live filter still IS the offline ``run_fused`` on the same samples.
"""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.records import ImuData
from test_live_pdr import LAP_AND_A_HALF, T0, UNDELAYED, feed, fed_samples, rmse_xy, walk
from tools.live.pdr_events import HOLE
from tools.live.pdr_state import (TURN_RATE_BOUND_RAD_S, TURN_RATE_CHANGE_BOUND_RAD_S, WALK_SPEED_BOUND_M_S,
                                  apply_hole, hole_inflation, start_state)
from tools.live.pdr_tracker import PdrLiveTracker
from tools.live.tracker import TrackerConfig

HOLES_03 = tuple((T0 + int(s * 1e9), T0 + int((s + 0.3) * 1e9)) for s in (7.0, 12.4, 17.7))


def without(imu: ImuData, holes) -> ImuData:
    keep = np.ones(len(imu), bool)
    for a, b in holes:
        keep &= ~((imu.t_ns >= a) & (imu.t_ns < b))
    return ImuData(imu.t_ns[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep])


HOLE_08 = (T0 + 9_050_000_000, T0 + 9_850_000_000)  # walking the first lane
HOLE_15 = (T0 + 9_050_000_000, T0 + 10_550_000_000)  # the same, 1.5 s: longer than max_imu_bridge_s
FAR = np.array([1.5, 1.5, 0.0])  # the walks' outliers (tests/test_live_pdr.walk)
MOVED = np.array([-1.5, 0.0, 0.0])  # an unseen move (back along x): 2.4 m from the walk predicted over the hole


def far_fix_after_hole(moved: bool, hole=HOLE_08):
    """The lap walk with fixes at 2 Hz and an IMU hole (``HOLE_08``: 0.8 s; the fixes inside it
    lost with it); the first fix after it an outlier 1.5 m off on x and y (``FAR``), or
    (``moved``) the walker really moved: every fix from it on, and the truth, shifted by
    ``MOVED``.  Returns (holed IMU, fixes, index of that fix, truth)."""
    from dataclasses import replace

    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    fx = [f for f in fixes[::5] if not hole[0] <= f.t_ns < hole[1]]
    k = next(i for i, f in enumerate(fx) if f.t_ns >= hole[1])
    end = len(fx) if moved else k + 1
    fx[k:end] = [replace(f, p_m=f.p_m + (MOVED if moved else FAR)) for f in fx[k:end]]

    def truth(t_ns):
        t_ns = np.asarray(t_ns, np.int64)
        p = np.column_stack([np.interp(t_ns, gt.t_ns, gt.p_m[:, j]) for j in range(2)])
        return p + MOVED[:2] * (moved & (t_ns >= hole[1]))[:, None]

    return without(imu, [hole]), fx, k, truth


@pytest.fixture(scope="module")
def runs():
    """(no-hole tracker, its output, tracker with the three 0.3-s holes, its output, gt, imu)."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    ref = PdrLiveTracker(None, None, vlp=False, live=UNDELAYED)
    out_ref = feed(ref, imu, fixes)
    holed = PdrLiveTracker(None, None, vlp=False, live=UNDELAYED)
    events = []
    t_out, p_out = [], []
    imu_h = without(imu, HOLES_03)
    for _, t, est in fed_samples(holed, imu_h, fixes):  # feed() with the events drained
        events += holed.drain_events()
        if est is not None:
            assert est.name == "fused"
            t_out.append(est.t_ns)
            p_out.append(est.p_m)
    return ref, out_ref, holed, (np.array(t_out, np.int64), np.array(p_out)), events, gt, imu


def test_short_holes_are_bridged_not_reset(runs):
    ref, _, holed, (t_out, _), events, _, imu = runs
    st = holed.stats()
    assert st["imu_bridged"] == 3 and st["imu_gaps"] == 0 and st["filter_inits"] == 1 and st["tracking"]
    assert [e.payload for e in events if e.kind == "imu_bridge"] == [
        int(imu.t_ns[np.searchsorted(imu.t_ns, b)] - imu.t_ns[np.searchsorted(imu.t_ns, a) - 1]) for a, b in HOLES_03]
    assert not any(e.kind == "imu_gap" for e in events)
    # The fill: one sample per 5 ms over each 0.3 s hole (0.305 s between the samples around it).
    assert st["imu_fill_samples"] == 3 * 60
    # One fused pose per IMU sample delivered from the start on: the output goes on at the first
    # sample after each hole (a reset would publish nothing for the 0.5 s AHRS tilt + a fix).
    assert len(t_out) == np.sum(without(imu, HOLES_03).t_ns >= t_out[0])
    for a, b in HOLES_03:
        assert t_out[np.searchsorted(t_out, b)] == imu.t_ns[np.searchsorted(imu.t_ns, b)]
    # The filter state was carried over: the committed steps go back to the start (a reset
    # clears them), and the scale k and heading offset dpsi after the last hole are the no-hole
    # run's to a few per cent / degrees (a restart puts k back to 1 and dpsi to 0).
    t_h, x_h = holed.committed_steps()
    t_r, x_r = ref.committed_steps()
    assert t_h[0] == t_r[0] < HOLES_03[0][0] and len(t_h) >= len(t_r) - 3
    assert abs(x_h[-1, 3] - x_r[-1, 3]) < 0.03 and abs(x_h[-1, 3] - 1.0) > 0.03
    assert abs(np.degrees(x_h[-1, 2] - x_r[-1, 2])) < 3.0


def test_bridged_hole_inflates_the_covariance_by_the_documented_amount(runs):
    # The numbers: (v_max T)^2 / 4 on x and y, (w T)^2 / 3 on dpsi (uniform within the bounds).
    var_p, var_psi = hole_inflation(0.3, TURN_RATE_CHANGE_BOUND_RAD_S)
    assert WALK_SPEED_BOUND_M_S == 2.53 and np.degrees(TURN_RATE_CHANGE_BOUND_RAD_S) == pytest.approx(70.0)
    assert np.degrees(TURN_RATE_BOUND_RAD_S) == pytest.approx(150.0)
    assert var_p == pytest.approx(0.14402025, rel=1e-7) and var_psi == pytest.approx(0.04477876, rel=1e-6)
    # Pure: standing (no walk predicted) the state is kept and P grows by exactly that.
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    holed = runs[2]
    st0, setup = start_state(fixes[0], holed.filter_config)
    st1 = apply_hole(st0, st0.t_ns + 10, 0.3, setup, turn_bound_rad_s=TURN_RATE_CHANGE_BOUND_RAD_S)
    np.testing.assert_array_equal(st1.x, st0.x)
    grow = np.zeros_like(st0.P)
    grow[0, 0] = grow[1, 1] = var_p
    grow[2, 2] = var_psi
    np.testing.assert_allclose(st1.P - st0.P, grow, rtol=0, atol=1e-15)
    assert st1.t_ns == st0.t_ns + 10 and st1.t_step_ns == st0.t_step_ns
    # Walking: the walk over the hole moves x and y along the heading, k and dpsi stay.
    st2 = apply_hole(st0, st0.t_ns, 0.3, setup, length_m=0.4, heading_rad=0.0)
    assert st2.x[1] - st0.x[1] == pytest.approx(0.4 * st0.x[3]) and abs(st2.x[0] - st0.x[0]) < 1e-12
    np.testing.assert_array_equal(st2.x[2:], st0.x[2:])
    assert st2.P[2, 2] - st0.P[2, 2] == pytest.approx(hole_inflation(0.3, TURN_RATE_BOUND_RAD_S)[1], rel=1e-12)


def test_live_hole_event_carries_the_inflation_in_the_replay():
    """In the tracker, the HOLE event's state has dpsi's variance grown by exactly (w T)^2 / 3 over
    the state before it, and the hole's length is the interval between the samples around it."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    a, b = HOLES_03[0]
    imu_h = without(imu, [(a, b)])
    tr = PdrLiveTracker(None, None, vlp=False, live=UNDELAYED)
    seen = None
    for _ in fed_samples(tr, imu_h, fixes):
        holes = [(i, d) for i, d in enumerate(tr._cache) if d.kind == HOLE]
        if holes:
            i, done = holes[0]
            before = tr._cache[i - 1].state if i else tr._ck
            seen = (done, before)
            break
    assert seen is not None
    done, before = seen
    hole_s = done.item.hole_ns * 1e-9
    assert hole_s == pytest.approx(0.305)
    assert done.state.P[2, 2] - before.P[2, 2] == pytest.approx((TURN_RATE_CHANGE_BOUND_RAD_S * hole_s) ** 2 / 3, rel=1e-9)
    assert done.item.length_m > 0.2  # walking: ~ a step's length x 0.305 s / its period


def test_no_step_is_invented_or_doubled_across_a_hole(runs):
    ref, _, holed, _, _, _, _ = runs
    t_r, _ = ref.committed_steps()
    t_h, _ = holed.committed_steps()
    # Every committed step is one of the no-hole run's (within 20 ms: the detector's filters
    # see the fill near the hole), none has its peak inside a hole, no two closer than the
    # detector's minimum interval; the steps lost are the ones with a peak in a hole, at most
    # one more per hole.
    match = np.array([np.min(np.abs(t_r - t)) for t in t_h])
    assert match.max() <= 20_000_000
    assert len(set(np.argmin(np.abs(t_r[None, :] - t_h[:, None]), axis=1))) == len(t_h)  # none doubled
    assert not any(a < t < b for t in t_h for a, b in HOLES_03)
    assert np.diff(t_h).min() >= 280_000_000
    in_holes = sum(a <= t < b for t in t_r for a, b in HOLES_03)
    assert in_holes <= len(t_r) - len(t_h) <= in_holes + len(HOLES_03)


def test_peaks_of_the_fill_are_not_steps():
    """0.8-s holes every ~5 s (three laps, seeded; out/s12/imuholes/fill_peaks.py): the detector
    finds peaks inside the holes' fill (5 on this walk, 2 of them more than 50 ms from any real
    step); they are dropped, and every committed step is a real one."""
    from test_live_pdr import SQUARE

    imu, gt, fixes = walk("smooth", seed=1, route=SQUARE * 3 + ((0.5, 0.5),))
    fixes = fixes[::5]
    rng = np.random.default_rng(1001)
    holes, t = [], imu.t_ns[0] + 4e9
    while True:
        t += rng.uniform(0.5, 1.5) * 5e9
        if t + 0.8e9 >= imu.t_ns[-1]:
            break
        holes.append((int(t), int(t + 0.8e9)))
    runs_ = {}
    for name, hs in (("ref", []), ("holes", holes)):
        tr = PdrLiveTracker(None, None, vlp=False, live=UNDELAYED)
        feed(tr, without(imu, hs), fixes)
        runs_[name] = tr
    st = runs_["holes"].stats()
    assert len(holes) == 8 and st["imu_bridged"] == 8 and st["imu_gaps"] == 0 and st["filter_inits"] == 1
    assert st["steps_in_holes"] >= 3  # the rule fired
    t_r, t_h = runs_["ref"].committed_steps()[0], runs_["holes"].committed_steps()[0]
    assert max(np.min(np.abs(t_r - t)) for t in t_h) <= 30_000_000  # measured 25 ms at most
    assert not any(a < t < b for t in t_h for a, b in holes)
    assert len(t_r) - len(t_h) <= sum(a <= t < b for t in t_r for a, b in holes) + len(holes)


def test_output_with_short_holes_stays_near_the_no_hole_track(runs):
    _, (t_r, p_r), _, (t_h, p_h), _, gt, _ = runs
    ref = dict(zip(t_r.tolist(), p_r))
    d = np.array([np.linalg.norm(p[:2] - ref[t][:2]) for t, p in zip(t_h.tolist(), p_h)])
    assert np.percentile(d, 90) < 0.2 and d.max() < 0.45  # measured 0.14 / 0.32 m
    assert rmse_xy(t_h, p_h, gt) < 1.12 * rmse_xy(t_r, p_r, gt)  # measured 0.237 against 0.219 m


def test_long_hole_still_resets():
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    cut = (T0 + 7_000_000_000, T0 + 8_200_000_000)  # 1.2 s > max_imu_bridge_s (1 s)
    tr = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
    t_out, _ = feed(tr, imu, fixes, skip=cut)
    st = tr.stats()
    assert TrackerConfig().max_imu_bridge_s == 1.0
    assert st["imu_gaps"] == 1 and st["imu_bridged"] == 0 and st["filter_inits"] == 2
    assert tr.committed_steps()[0][0] > cut[1]  # the steps before the hole were dropped
    assert not np.any((t_out >= cut[1]) & (t_out < cut[1] + 500_000_000))  # the AHRS's new tilt
    # The same hole with max_imu_bridge_s = 1.5 is bridged.
    tr2 = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(max_imu_bridge_s=1.5), live=UNDELAYED)
    feed(tr2, imu, fixes, skip=cut)
    assert tr2.stats()["imu_bridged"] == 1 and tr2.stats()["filter_inits"] == 1
    # 0 never bridges.
    tr3 = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(max_imu_bridge_s=0.0), live=UNDELAYED)
    feed(tr3, imu, fixes, skip=(T0 + 7_000_000_000, T0 + 7_300_000_000))
    assert tr3.stats()["imu_gaps"] == 1 and tr3.stats()["imu_bridged"] == 0


def test_strapdown_bridge_is_the_offline_run_fused_on_the_same_samples():
    """PipelineTracker (sync VLP): a 0.3-s IMU hole is bridged (one ESKF step over it) and the
    live filter reproduces ``run_fused`` on the holed IMU exactly, as without holes."""
    from dataclasses import replace

    from datasets.records import CameraFrames, Recording
    from fusion.config import FusionConfig
    from fusion.run import run_fused
    from test_live_runner import drive
    from tools.live.sim_source import static_streams
    from tools.live.tracker import PipelineTracker
    from vlp.config import VlpConfig
    from vlp.estimator import run_vlp

    st = static_streams(duration_s=3.0, seed=8)
    cut = (2_500_000_000, 2_800_000_000)
    imu_h = without(st.imu, [cut])
    frames = CameraFrames(st.frame_t_ns, tuple(f"{t}.png" for t in st.frame_t_ns), None, lambda i: st.frames[i], 8)
    rec = Recording(None, st.imu_model, imu_h, st.room, st.camera, frames)
    _, results = run_vlp(rec, config=replace(VlpConfig(), hop=10))
    fixes = [r.measurement for r in results if r.measurement is not None]
    offline = run_fused(imu_h, st.imu_model, fixes, FusionConfig()).trajectory
    tracker = PipelineTracker(st.room, st.camera, st.imu_model, config=TrackerConfig(vlp_hop=10, vlp_mode="sync"))
    live = drive(tracker, st, cut)
    s = tracker.stats()
    assert s["imu_bridged"] == 1 and s["imu_gaps"] == 0 and s["filter_inits"] == 1
    kinds = [e.kind for e in tracker.drain_events()]
    assert kinds.count("imu_bridge") == 1 and "imu_gap" not in kinds
    assert np.array_equal([e.t_ns for e in live], offline.t_ns)
    assert np.max(np.abs(np.array([e.p_m for e in live]) - offline.p_m)) == 0.0


@pytest.mark.parametrize("kwargs", [dict(max_imu_bridge_s=-0.1), dict(max_imu_bridge_s=float("nan")),
                                    dict(max_imu_bridge_s=5.5), dict(imu_bridge_gyro="hold")])
def test_bridge_config_is_validated(kwargs):
    with pytest.raises(ConfigError):
        TrackerConfig(**kwargs)


def test_cli_flag_sets_the_bridge_and_is_validated():
    import argparse

    from tools.cmd_live import _session_config, add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    base = ["--sim", "x"]
    args = parser.parse_args(base + ["--max-imu-bridge", "0.4"])
    assert _session_config(args).tracker.max_imu_bridge_s == 0.4
    assert _session_config(parser.parse_args(base)).tracker.max_imu_bridge_s == 1.0
    with pytest.raises(ConfigError, match="max_imu_bridge_s"):
        _session_config(parser.parse_args(base + ["--max-imu-bridge", "9"]))


def test_runner_logs_bridged_and_reset_holes_on_one_topic():
    from test_live_runner import RecordingTracker
    from tools.live.runner import LiveRunner
    from tools.live.tracker import TrackerEvent

    class Holes(RecordingTracker):
        def drain_events(self):
            return [TrackerEvent("imu_bridge", 2_000_000_000, 305_000_000),
                    TrackerEvent("imu_gap", 5_000_000_000, 1_500_000_000)]

    class Obs:
        def __init__(self):
            self.msgs = []

        def on_message(self, topic, t_ns, payload):
            self.msgs.append((topic, t_ns, payload))

        def close(self):
            """Nothing to release."""

    obs = Obs()
    runner = LiveRunner(Holes(), observers=[obs], camera_rate_hz=50.0)
    runner._events()
    runner.pump.close()
    assert obs.msgs == [("/live/imu_gap", 2_000_000_000, {"kind": "imu_gap", "value": 305_000_000, "bridged": True}),
                        ("/live/imu_gap", 5_000_000_000, {"kind": "imu_gap", "value": 1_500_000_000, "bridged": False})]


@pytest.mark.parametrize("live", [dict(output_delay_s=1.0), dict(output_delay_s=1.5, live_switches=("split_steps_at_fixes",
                                                                                                  "stop_model"))])
def test_bridge_with_the_delayed_output_and_the_walk_model(live):
    """The delayed output (its knots) and the ported walk model (split at fixes, stop model) run
    through bridged holes: no restart, a finite pose at every IMU sample once the delay has passed,
    within 0.5 m (p90 0.15 m) of the same configuration's no-hole output (measured: max 0.39 / 0.15 m, p90
    0.09 m)."""
    from test_live_delay import feed_delayed
    from tools.live.pdr_tracker import PdrLiveConfig

    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    out = {}
    for name, hs in (("ref", []), ("holes", HOLES_03)):
        tr = PdrLiveTracker(None, None, vlp=False, live=PdrLiveConfig(**live))
        pub, ests, _, _ = feed_delayed(tr, without(imu, hs), fixes)
        out[name] = (tr.stats(), {int(p): e.p_m for p, e in zip(pub, ests)})
    st, holed = out["holes"]
    assert st["imu_bridged"] == 3 and st["imu_gaps"] == 0 and st["filter_inits"] == 1
    ref = out["ref"][1]
    assert len(holed) == sum(t in ref for t in holed) >= 3000  # a pose at every sample the no-hole run had one
    d = np.array([np.linalg.norm(p[:2] - ref[t][:2]) for t, p in holed.items()])
    assert np.all(np.isfinite(d)) and np.percentile(d, 90) < 0.15 and d.max() < 0.5


def test_hole_fill_and_the_walk_over_a_hole():
    from tools.live.pdr_events import LiveStep, walk_over_hole
    from tools.live.pdr_state import hole_fill

    g0, g1, a0, a1 = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 3.0]), np.zeros(3), np.array([4.0, 0.0, 8.0])
    fill = hole_fill(1_000_000_000, g0, a0, 1_305_000_000, g1, a1, 5_000_000)
    t = np.array([f[0] for f in fill])
    assert len(fill) == 60 and t[0] > 1_000_000_000 and t[-1] < 1_305_000_000 and np.all(np.diff(t) > 0)
    w = (t[29] - 1_000_000_000) / 305e6
    np.testing.assert_allclose(fill[29][1], (1 - w) * g0 + w * g1)
    np.testing.assert_allclose(fill[29][2], (1 - w) * a0 + w * a1)
    assert all(np.all(g == 0) for _, g, _ in hole_fill(1_000_000_000, g0, a0, 1_305_000_000, g1, a1, 5_000_000, "zero"))
    steps = [LiveStep(900_000_000, 350_000_000, 0.66, 0.3, True), LiveStep(1_200_000_000, 900_000_000, 0.7, 0.5, False)]
    assert walk_over_hole(steps, 1_000_000_000, 305_000_000, 2.0) == (pytest.approx(0.66 * 305 / 550), 0.3)
    assert walk_over_hole(steps, 1_300_000_000, 305_000_000, 2.0) == (pytest.approx(0.7 * 305 / 300), 0.5)
    assert walk_over_hole(steps, 3_300_000_000, 305_000_000, 2.0) == (0.0, 0.0)  # stood for 2.1 s
    assert walk_over_hole([], 1_000_000_000, 305_000_000, 2.0) == (0.0, 0.0)


@pytest.mark.parametrize("moved", [False, True])
def test_a_far_fix_after_a_hole_waits_for_a_second_one_live(moved, monkeypatch):
    """``fusion.pdr_holes.gate_after_hole`` live (``tools.live.pdr_state.apply_fix``): after an
    0.8-s hole, a far first fix is held, not applied: an outlier (1.5 m on x and y) is dropped
    (the committed steps after the hole within 0.6 m of the truth, measured 0.55 m at the first
    step after it, the walk over the hole's own error, then < 0.35 m, measured 0.27 m; with the
    inflated gate alone 1.74-1.93 m), a real move (``MOVED``) is taken at the second fix
    (measured 2.05 m at the first step after the hole, then 0.26 m at most; the inflated gate
    alone took it at the first fix, 0.17 m at that step); the committed steps are the offline
    ones (< 1 mm, measured 1e-7 m)."""
    from fusion import pdr_holes
    from fusion.pdr_filter import run_pdr_fused

    imu_h, fx, _, truth = far_fix_after_hole(moved)
    off = run_pdr_fused(imu_h, fx)

    def committed(tracker):
        feed(tracker, imu_h, fx)
        t, x = tracker.committed_steps()
        after = (t > HOLE_08[1]) & (t < HOLE_08[1] + 3_000_000_000)
        return t, x, np.linalg.norm(x[after, :2] - truth(t[after]), axis=1)

    tr = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
    t, x, err = committed(tr)
    assert tr.stats()["imu_bridged"] == 1 and tr.stats()["filter_inits"] == 1 and len(err) == 5
    np.testing.assert_array_equal(t, off.step_t_ns[:len(t)])
    assert np.abs(x[:, :2] - off.step_state[:len(t), :2]).max() < 1e-3
    if moved:
        assert err[0] > 1.0 and err[1:].max() < 0.35  # measured 2.05, then 0.16 0.13 0.19 0.26
    else:
        assert err.max() < 0.6 and err[1:].max() < 0.35  # measured 0.55, then 0.18 0.13 0.20 0.27
    # the session-12 gate (the inflated covariance alone; apply_fix imports gate_after_hole at
    # each call) follows the outlier, and takes the move one fix earlier
    gate = pdr_holes.gate_after_hole
    monkeypatch.setattr(pdr_holes, "gate_after_hole", lambda x, P, rej, g, *a: gate(x, P, rej, None, *a))
    _, _, err_old = committed(PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED))
    if moved:
        assert err_old[0] < 0.5  # measured 0.17
    else:
        assert err_old[:4].min() > 1.5  # measured 1.74 1.75 1.81 1.93


@pytest.mark.parametrize("moved", [False, True])
def test_after_a_long_hole_live_restarts_at_a_fix_that_agrees_with_the_one_before(moved, monkeypatch):
    """``fusion.pdr_holes.anchors_after_long_hole`` live: after a 1.5-s hole (``HOLE_15``, reset)
    the first fix 2.1 m off.  An outlier is not restarted at; the filter restarts at the fix the
    offline filter re-anchors at (the third, agreeing with the second), its committed steps in
    the 3 s after the hole within 0.5 m of the truth (measured 0.45 m at the first, then 0.27,
    0.10 m) and within 0.2 m of the offline ones (measured 0.17 m: live restarts, offline keeps
    its heading offset and scale); restarting at the first fix (the old rule) they were 2.2-2.6
    m off.  A real move (``MOVED``) is restarted at the second fix (measured 0.18 m at most;
    the old rule at the first)."""
    from fusion.pdr_filter import run_pdr_fused
    from tools.live import pdr_tracker

    imu_h, fx, k, truth = far_fix_after_hole(moved, HOLE_15)
    off = run_pdr_fused(imu_h, fx)
    reason = {lg.t_ns: lg.reason for lg in off.logs}

    def restart():
        tr = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
        feed(tr, imu_h, fx)
        inits = [e.payload for e in tr.drain_events() if e.kind == "filter_init"]
        t, x = tr.committed_steps()
        after = (t > HOLE_15[1]) & (t < HOLE_15[1] + 3_000_000_000)
        assert tr.stats()["imu_gaps"] == 1 and len(inits) == 2 and after.sum() >= 3
        return next(j for j in range(4) if fx[k + j] is inits[1]), t, x, np.linalg.norm(x[after, :2] - truth(t[after]), axis=1)

    n, t, x, err = restart()
    assert n == (1 if moved else 2) and reason[fx[k + n].t_ns] == "reanchor"  # the offline re-anchoring's fix
    common, il, io = np.intersect1d(t, off.step_t_ns, return_indices=True)
    assert len(common) == len(t) and np.abs(x[il, :2] - off.step_state[io, :2]).max() < 0.2  # measured 0.17 / 0.14
    assert err.max() < (0.25 if moved else 0.5)  # measured 0.18 / 0.45
    monkeypatch.setattr(pdr_tracker, "anchors_after_long_hole", lambda *a: True)
    n_old, _, _, err_old = restart()
    assert n_old == 0
    if not moved:
        assert err_old.min() > 2.0  # measured 2.17-2.62
