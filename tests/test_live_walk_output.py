"""The live handheld tracker's undelayed output since session 14 (``tools.live.pdr_estimate``):
the walk model live (split at fixes, stop model) and the walk past the head state in TIME, from
the instant the head describes, at the PDR's step speed, ending where a stop began; and the
head's guessed step standing still while the stop model finds the phone still.

Walks from the project's walker and IMU simulators with fixes whose error is white noise plus
a slowly varying bias (as the camera VLP's are: docs/real-data.md, docs/live.md), each handed to
the tracker 0.6 s after the instant it describes."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_live_pdr import T0, fed_samples

from datasets.records import ImuData, PoseMeasurement
from datasets.sim.imu import simulate_imu
from datasets.sim.scenario import load_scenario
from datasets.sim.walker import WalkConfig, WalkPath
from pdr.config import PdrConfig
from pdr.heading import heading_from_attitude
from tools.live.pdr_estimate import head_estimate, head_event_instant
from tools.live.pdr_events import FIX, HOLE, STEP, DoneEvent, HoleEntry, LiveStep, guessed_step, split_steps
from tools.live.pdr_state import FilterSetup, PdrState
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker
from tools.pipeline import ReplayConfig

ROUTE = ((0.5, 0.5), (3.5, 0.5), (3.5, 3.5), (0.5, 3.5), (0.5, 0.5), (3.5, 0.5))
S = 1_000_000_000  # ns per second
OLD = PdrLiveConfig(live_switches=())  # the undelayed output of sessions 2-13


def _state(t_step_ns: int, t_part_ns: int | None = None, k: float = 1.1) -> PdrState:
    return PdrState(t_step_ns, t_step_ns, np.array([1.0, 2.0, 0.0, k]), np.eye(4) * 0.01, t_part_ns=t_part_ns)


SETUP = FilterSetup(None, 13.8, 6.6, 0.1, 0.0)
STEP_AT_10 = LiveStep(10 * S, 10 * S - 500_000_000, 0.6, 0.0, True)  # 0.6 m in 0.5 s: 1.2 m/s


def _walked(est, R=np.eye(3)) -> float:
    """The output's distance from the head along the AHRS walking direction (checked to be it)."""
    cfg = PdrConfig()
    psi = float(heading_from_attitude(R, cfg.right_axis_body)) + cfg.heading_offset_rad
    u = np.array([-np.sin(psi), np.cos(psi)])
    d = est.p_m[:2] - np.array([1.0, 2.0])
    assert abs(d[0] * u[1] - d[1] * u[0]) < 1e-12  # along the heading only
    return float(d @ u)


def _time_rule(t_ns, head, *, still=False, until=None, t_head=None):
    return head_estimate(head, STEP_AT_10, 0.3, t_ns, np.eye(3), np.array([1.0, 0, 0, 0]), SETUP, max_steps=0.25,
                         still=still, pdr_config=PdrConfig(), z_sigma_m=0.1, horizon_s=0.5,
                         t_head_ns=t_head, speed_m_s=1.2, until_ns=until)


def test_the_walk_is_in_time_from_the_head_instant_at_the_step_speed_for_at_most_the_horizon():
    head = _state(10 * S, t_part_ns=10 * S + 200_000_000)
    t_h = 10 * S + 200_000_000  # the head describes the split fix's instant
    # k v dt: 1.1 x 1.2 m/s x 0.3 s
    assert _walked(_time_rule(10 * S + 500_000_000, head, t_head=t_h)) == pytest.approx(1.1 * 1.2 * 0.3, abs=1e-12)
    # at most the horizon (0.5 s), however old the head
    assert _walked(_time_rule(13 * S, head, t_head=t_h)) == pytest.approx(1.1 * 1.2 * 0.5, abs=1e-12)
    # still: the walk ends where the stop began; a stop that began before the head instant: none
    assert _walked(_time_rule(13 * S, head, still=True, until=10 * S + 300_000_000, t_head=t_h)) == pytest.approx(
        1.1 * 1.2 * 0.1, abs=1e-12)
    assert _walked(_time_rule(13 * S, head, still=True, until=10 * S, t_head=t_h)) == 0.0
    assert _walked(_time_rule(13 * S, head, still=True, until=None, t_head=t_h)) == 0.0
    # the step rule (horizon None) is the old formula: min(f_max, dt / T) k L, less the part done
    old = head_estimate(_state(10 * S), STEP_AT_10, 0.3, 10 * S + 100_000_000, np.eye(3), np.array([1.0, 0, 0, 0]),
                        SETUP, max_steps=0.25, still=False, pdr_config=PdrConfig(), z_sigma_m=0.1)
    assert _walked(old) == pytest.approx(0.2 * 1.1 * 0.6, abs=1e-12)
    capped = head_estimate(_state(10 * S), STEP_AT_10, 0.3, 12 * S, np.eye(3), np.array([1.0, 0, 0, 0]), SETUP,
                           max_steps=0.25, still=False, pdr_config=PdrConfig(), z_sigma_m=0.1)
    assert _walked(capped) == pytest.approx(0.25 * 1.1 * 0.6, abs=1e-12)


def test_the_head_instant_is_its_newest_step_applied_fix_or_bridged_hole():
    st = _state(10 * S)
    step = DoneEvent(STEP, STEP_AT_10, st, None)
    fix_ok = DoneEvent(FIX, type("F", (), {"t_ns": 11 * S})(), st, "accepted")
    fix_gated = DoneEvent(FIX, type("F", (), {"t_ns": 12 * S})(), st, "gated")
    hole = DoneEvent(HOLE, HoleEntry(13 * S, 400_000_000), st, None)
    assert head_event_instant([], 7 * S) == 7 * S  # the committed one's
    assert head_event_instant([step], 7 * S) == 10 * S
    assert head_event_instant([step, fix_ok], None) == 11 * S
    assert head_event_instant([step, fix_ok, fix_gated], None) == 11 * S  # a gated fix moved nothing
    assert head_event_instant([step, fix_ok, fix_gated, hole], None) == 13 * S + 400_000_000


def test_the_guessed_step_stands_while_the_stop_model_finds_the_phone_still():
    events = [(STEP_AT_10.t_ns, STEP, STEP_AT_10)]
    walking = guessed_step(events, None)
    assert (walking.t_ns, walking.start_t_ns, walking.length_m) == (10 * S + 500_000_000, 10 * S, 0.6)
    assert guessed_step(events, None, standing_since_ns=10 * S + 100_000_000).length_m == 0.0
    # a still stretch that began before the last step is over: that step walked
    assert guessed_step(events, None, standing_since_ns=9 * S).length_m == 0.6
    fix = type("F", (), {"unsplit": False, "t_ns": 11 * S})()
    by = split_steps(events + [(11 * S, FIX, fix)], None, True, 10 * S + 100_000_000)
    assert by[0] is None and by[1].length_m == 0.0


def _walk(seed: int, turns: str, dwell_s: float):
    rng = np.random.default_rng(seed)
    cfg = WalkConfig(waypoints_m=ROUTE, turns=turns, dwell_s=dwell_s, speed_m_s=1.1, start_pause_s=2.0,
                     end_pause_s=2.0)
    path = WalkPath(cfg, rng)
    sim = simulate_imu(path.kinematics(np.arange(0.0, path.duration_s, 0.005)), load_scenario("paper-walk").imu, T0, rng)
    imu, gt = sim.imu, sim.groundtruth
    imu = ImuData(T0 + 5_000_000 * np.arange(len(imu), dtype=np.int64), imu.gyro_rad_s, imu.accel_m_s2)
    fixes, bias, a = [], np.zeros(2), np.exp(-0.2 / 5.0)  # 5 Hz, 0.1 m white + 0.1 m bias over 5 s
    for t in range(T0 + 1_500_000_000, int(gt.t_ns[-1]), 200_000_000):
        i = int(np.searchsorted(gt.t_ns, t))
        bias = a * bias + np.sqrt(1 - a * a) * 0.1 * rng.standard_normal(2)
        p = gt.p_m[i].copy()
        p[:2] += bias + 0.1 * rng.standard_normal(2)
        R = Rotation.from_quat(gt.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
        fixes.append(PoseMeasurement(int(gt.t_ns[i]), int(gt.t_ns[i]) + 600_000_000, p, R,
                                     np.diag([0.1**2] * 3 + [0.05**2] * 3)))
    return imu, gt, fixes


def _live_p90(live: PdrLiveConfig, imu, gt, fixes) -> tuple[float, PdrLiveTracker, np.ndarray, np.ndarray]:
    cfg = ReplayConfig.preset("handheld")
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_config=cfg.pdr, pdr_filter_config=cfg.pdr_filter, live=live)
    t, p = [], []
    for _, _, est in fed_samples(tracker, imu, fixes):
        tracker.drain_events()
        if est is not None:
            t.append(est.t_ns)
            p.append(est.p_m[:2])
    t, p = np.array(t), np.array(p)
    truth = np.stack([np.interp(t, gt.t_ns, gt.p_m[:, k]) for k in (0, 1)], axis=1)
    return float(np.percentile(np.linalg.norm(p - truth, axis=1), 90)), tracker, t, p


def test_the_default_output_beats_the_old_one_walking_and_at_stops():
    """Measured: smooth turns p90 0.342 m against 0.552 (the old output), stop-and-turn corners
    with 2-s dwells 0.246 against 0.275.  Without the standing guess (the head's guessed step
    walking on through a stop's fixes) the dwell walk scores 0.364 and the output is 0.37 m off
    at its last stop, against 0.027 with it."""
    smooth = _walk(2, "smooth", 0.0)
    new, _, _, _ = _live_p90(PdrLiveConfig(), *smooth)
    old, _, _, _ = _live_p90(OLD, *smooth)
    assert new < 0.7 * old
    dwell = _walk(1, "stop", 2.0)
    new, tracker, t, p = _live_p90(PdrLiveConfig(), *dwell)
    old, _, _, _ = _live_p90(OLD, *dwell)
    assert new < 0.95 * old
    # the last stop (the walker stands from about 2 s before the end): the output stays put
    gt = dwell[1]
    end = t > gt.t_ns[-1] - 1_200_000_000
    assert np.linalg.norm(p[end] - gt.p_m[-1, :2], axis=1).max() < 0.15
    assert tracker.counts["fixes_accepted"] > 150


def test_the_delayed_outputs_fallback_walks_in_steps():
    """With ``output_delay_s`` D > 0, an instant t - D after every knot falls back to the head
    rule at t - D in STEPS, as before session 14: the phone's stillness now says nothing about
    t - D (the time rule there: RMSE 0.155 against 0.116 m on the demo walk's emulation)."""
    imu, gt, fixes = _walk(2, "smooth", 0.0)
    cfg = ReplayConfig.preset("handheld")
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_config=cfg.pdr, pdr_filter_config=cfg.pdr_filter,
                             live=PdrLiveConfig(output_delay_s=1.5))
    t_stop = T0 + 12 * S  # walking
    for _, t, _ in fed_samples(tracker, imu, [f for f in fixes if f.arrival_t_ns < t_stop]):
        tracker.drain_events()
        if t >= t_stop:
            break
    R, q = tracker._R_ahrs, tracker._q_ahrs
    fallback = tracker._head_estimate(t, R, q)
    steps = head_estimate(tracker._head, tracker._head_step, tracker._head_z, t, R, q, tracker._setup,
                          max_steps=tracker.live.extrapolate_max_steps, still=tracker._still_now,
                          pdr_config=tracker.pdr_config, z_sigma_m=tracker.filter_config.fix_sigma_floor_m)
    np.testing.assert_array_equal(fallback.p_m, steps.p_m)
    undelayed = tracker._head_estimate(t, R, q, undelayed=True)
    assert np.linalg.norm(undelayed.p_m[:2] - steps.p_m[:2]) > 0.05  # the time rule walks further on
