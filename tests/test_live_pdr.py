"""The live PDR tracker (``--motion handheld``) against the offline PDR-propagated filter.

Walks from the project's walker and IMU simulators (``datasets.sim.walker``, ``datasets.sim.imu``:
no frames), position fixes from the truth with noise and 1.5 m outliers, each handed to the
live tracker when the IMU clock reaches its ``arrival_t_ns`` (0.6 s after the instant it
describes, like a VLP window's centre), and to ``fusion.pdr_filter.run_pdr_fused`` all at once.

Exactness: with IMU stamps on an exact 5 ms grid and one walking bout whose first step comes
before the first fix, the live checkpoint reproduces the offline step states to rounding
(1e-9); with jittered stamps too once the detector is given the recording's sample rate
(``PdrLiveConfig.detector_rate_hz``; by default it takes the median interval of the buffer,
which is not the recording's).  What breaks exactness otherwise, by construction (pdr/online.py
docstring): the start of a bout's first step is its peak minus the median step period, over
the buffer instead of the whole walk.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuData, PoseMeasurement
from datasets.sim.imu import simulate_imu
from datasets.sim.scenario import load_scenario
from datasets.sim.walker import WalkConfig, WalkPath
from fusion.pdr_filter import run_pdr_fused
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker
from tools.live.tracker import TrackerConfig

SQUARE = ((0.5, 0.5), (3.5, 0.5), (3.5, 3.5), (0.5, 3.5))
LAP_AND_A_HALF = SQUARE + ((0.5, 0.5), (3.5, 0.5), (3.5, 3.5))
T0 = 1_000_000_000
# the live output of sessions 2-4 (the latest state, no walk-model switches), which these tests
# were written for; the delayed output of the default is tests/test_live_delay.py's
UNDELAYED = PdrLiveConfig(live_switches=(), output_delay_s=0.0)


def walk(turns: str, seed: int = 3, regular_stamps: bool = True, first_fix_s: float = 3.5, route=SQUARE):
    rng = np.random.default_rng(seed)
    cfg = WalkConfig(waypoints_m=route, turns=turns, speed_m_s=1.0, start_pause_s=2.0, end_pause_s=1.0)
    path = WalkPath(cfg, rng)
    kin = path.kinematics(np.arange(0.0, path.duration_s, 0.005))
    sim = simulate_imu(kin, load_scenario("paper-walk").imu, T0, rng)
    imu, gt = sim.imu, sim.groundtruth
    if regular_stamps:
        imu = ImuData(T0 + 5_000_000 * np.arange(len(imu), dtype=np.int64), imu.gyro_rad_s, imu.accel_m_s2)
    fixes = []
    for t in range(T0 + int(first_fix_s * 1e9), int(gt.t_ns[-1]), 100_000_000):
        i = int(np.searchsorted(gt.t_ns, t))
        R = Rotation.from_quat(gt.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
        p = gt.p_m[i] + 0.05 * rng.standard_normal(3)
        if rng.random() < 0.05:
            p[:2] += 1.5  # an outlier for the gate
        fixes.append(PoseMeasurement(int(gt.t_ns[i]), int(gt.t_ns[i]) + 600_000_000, p, R,
                                     np.diag([0.05**2] * 3 + [0.02**2] * 3)))
    return imu, gt, fixes


def fed_samples(tracker: PdrLiveTracker, imu: ImuData, fixes, skip=None):
    """Every IMU sample in order, each fix handed over once the IMU clock passed its arrival;
    yields (k, t_ns, estimate) per sample fed.  ``skip`` (t0, t1) silences the IMU over that
    span (fixes still come)."""
    fi = 0
    for k in range(len(imu)):
        t = int(imu.t_ns[k])
        while fi < len(fixes) and fixes[fi].arrival_t_ns <= t:
            tracker.on_fix(fixes[fi])
            fi += 1
        if skip is not None and skip[0] <= t < skip[1]:
            continue
        yield k, t, tracker.on_imu(t, imu.gyro_rad_s[k], imu.accel_m_s2[k])


def feed(tracker: PdrLiveTracker, imu: ImuData, fixes, skip=None):
    """``fed_samples`` to the end; returns the fused outputs (t, p)."""
    out_t, out_p = [], []
    for k, t, est in fed_samples(tracker, imu, fixes, skip):
        if est is not None:
            assert est.name == "fused" and est.R_world_from_body is not None
            if k % 500 == 0:  # the quaternion handed to the runner is the same attitude
                R_q = Rotation.from_quat(est.q_wxyz[[1, 2, 3, 0]]).as_matrix()
                np.testing.assert_allclose(R_q, est.R_world_from_body, atol=1e-12)
            out_t.append(est.t_ns)
            out_p.append(est.p_m)
    return np.array(out_t, np.int64), np.array(out_p)


def rmse_xy(t, p, gt) -> float:
    truth = np.column_stack([np.interp(t, gt.t_ns, gt.p_m[:, k]) for k in range(2)])
    return float(np.sqrt(np.mean(np.sum((p[:, :2] - truth) ** 2, axis=1))))


def compare(tracker, off):
    t_live, x_live = tracker.committed_steps()
    return t_live, x_live, off.step_t_ns[:len(t_live)], off.step_state[:len(t_live)]


def test_live_pdr_reproduces_the_offline_filter():
    imu, gt, fixes = walk("smooth")
    off = run_pdr_fused(imu, fixes)
    tracker = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
    t_out, p_out = feed(tracker, imu, fixes)
    st = tracker.stats()
    # Every step but those within final_lag_s (1.5 s, plus one 0.1 s detection hop) of the end
    # was committed, at the same instants, with the same states (position, heading offset,
    # scale) to rounding.
    t_live, x_live, t_off, x_off = compare(tracker, off)
    recent = np.sum(off.step_t_ns > imu.t_ns[-1] - 1.6e9), np.sum(off.step_t_ns > imu.t_ns[-1] - 1.5e9)
    assert len(off.step_t_ns) == 13 and recent[1] <= len(off.step_t_ns) - len(t_live) <= recent[0]
    np.testing.assert_array_equal(t_live, t_off)
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-9)
    # The fixes went through the same gate: the outliers were gated out, none was late.
    assert st["fixes_gated"] >= 3 and st["fixes_late"] == 0 and st["fixes_dropped"] == 0
    fed = sum(f.arrival_t_ns <= imu.t_ns[-1] for f in fixes)
    assert st["fixes"] == st["fixes_fused"] == fed and st["filter_inits"] == 1
    # The output starts at the first fix's arrival, at the IMU rate, and is as accurate as the
    # offline trajectory (which interpolates between step states, i.e. uses the next step).
    assert t_out[0] == imu.t_ns[np.searchsorted(imu.t_ns, fixes[0].arrival_t_ns)]
    assert len(t_out) == np.sum(imu.t_ns >= t_out[0])
    live, offline = rmse_xy(t_out, p_out, gt), rmse_xy(off.trajectory.t_ns, off.trajectory.p_m, gt)
    assert live < 1.10 * offline and live < 0.35


def test_live_pdr_with_jittered_stamps_is_exact_given_the_detector_rate():
    """The simulator's jittered stamps (one bout): with the recording's rate handed to the step
    detector the committed states are the offline ones to rounding; with the buffer's own median
    interval they are off by ~1e-5 (filter coefficients from a slightly different rate).  The
    step lengths' turn term (shorter steps while rotating) is on: its per-step gyro norm comes
    from the buffer, exactly as offline."""
    from pdr.config import PdrConfig, StepLengthConfig
    from pdr.steps import sample_rate_hz

    imu, gt, fixes = walk("smooth", regular_stamps=False)
    assert np.ptp(np.diff(imu.t_ns)) > 0  # jittered
    cfg = PdrConfig(length=StepLengthConfig(rotation_coef_s_per_rad=0.3))
    off = run_pdr_fused(imu, fixes, pdr_config=cfg)
    err = {}
    for rate in (None, sample_rate_hz(imu.t_ns)):
        tracker = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), pdr_config=cfg,
                                 live=PdrLiveConfig(detector_rate_hz=rate))
        feed(tracker, imu, fixes)
        t_live, x_live, t_off, x_off = compare(tracker, off)
        assert len(t_live) >= 11
        np.testing.assert_array_equal(t_live, t_off)
        err[rate is None] = np.abs(x_live - x_off).max()
    assert err[False] < 1e-9 and 1e-7 < err[True] < 1e-3
    no_turn_term = run_pdr_fused(imu, fixes).step_state[:len(x_live)]
    assert np.abs(x_live[:, :2] - no_turn_term[:, :2]).max() > 0.05  # the term matters here


def test_live_pdr_with_stops_and_jittered_stamps_differs_only_by_rounding_of_the_detector():
    """Stops make new walking bouts after the first fix, and the simulator's stamps jitter: the
    same steps, states within 1 mm (the bouts' first steps start at the buffer's median step
    period; the detector rate given or not: 5.6e-5 m either way)."""
    imu, gt, fixes = walk("stop", regular_stamps=False, first_fix_s=1.0)
    off = run_pdr_fused(imu, fixes)
    tracker = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig())
    feed(tracker, imu, fixes)
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 12
    np.testing.assert_array_equal(t_live, t_off)
    err = np.abs(x_live - x_off)
    assert err[:, :2].max() < 1e-3 and err[:, 2].max() < 1e-3
    assert err[:, :2].max() > 1e-7  # not exact: the two causes of the module docstring


def test_live_pdr_survives_a_5_s_imu_cut():
    """IMU silent for 5 s mid-walk: the filter is dropped, restarts at the newest fix once the AHRS
    has its tilt again (one agreeing with the fix before it), and from there is the offline
    filter run on the IMU after the cut."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    cut = (T0 + 6_000_000_000, T0 + 11_000_000_000)
    tracker = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), live=UNDELAYED)
    t_out, p_out = feed(tracker, imu, fixes, skip=cut)
    st = tracker.stats()
    assert st["imu_gaps"] == 1 and st["filter_inits"] == 2 and st["tracking"]
    assert not np.any((t_out >= cut[0]) & (t_out < cut[1]))
    after = t_out >= cut[1]
    assert np.sum(after) > 1500 and t_out[-1] == imu.t_ns[-1]
    # The restart: the newest fix with an instant after the cut that had arrived once the AHRS
    # had 0.5 s of samples again, or the first after it that agrees with the fix before it
    # (``fusion.pdr_holes.fixes_agree``: the one at 10.9 s is an outlier, so 11.1 s, not 11.0 s).
    # The first pose is that fix moved by the steps walked between its instant and its arrival
    # (0.6 s): within a step of it, at the fix's height exactly.
    from fusion.pdr_holes import fixes_agree

    after_cut = [f for f in fixes if f.t_ns >= cut[1]]
    start_t = max(cut[1] + 500_000_000, after_cut[0].arrival_t_ns)
    i = fixes.index([f for f in after_cut if f.arrival_t_ns <= start_t][-1])
    while not fixes_agree(fixes[i - 1], fixes[i], tracker.filter_config):
        i += 1
    first = fixes[i]
    assert first.t_ns == T0 + 11_100_000_000
    p_first = p_out[np.argmax(after)]
    assert np.linalg.norm(p_first[:2] - first.p_m[:2]) < 0.8 and p_first[2] == first.p_m[2]
    keep = imu.t_ns >= cut[1]
    off = run_pdr_fused(ImuData(imu.t_ns[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep]),
                        [f for f in fixes if f.t_ns >= first.t_ns])
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 5
    np.testing.assert_array_equal(t_live, t_off)
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-9)
    assert rmse_xy(t_out[after], p_out[after], gt) < 0.5


def test_live_pdr_config_is_validated():
    from pdr.config import AhrsConfig, PdrConfig, StepLengthConfig

    with pytest.raises(ConfigError, match="gyro_bias_from_standing"):
        PdrLiveTracker(None, None, vlp=False, pdr_config=PdrConfig(gyro_bias_from_standing=True))
    with pytest.raises(ConfigError, match="ki_rad_s2"):
        PdrLiveTracker(None, None, vlp=False, pdr_config=PdrConfig(ahrs=AhrsConfig(ki_rad_s2=0.01)))
    with pytest.raises(ConfigError, match="extrapolate_max_steps"):
        PdrLiveConfig(extrapolate_max_steps=3.5)
    with pytest.raises(ConfigError, match="buffer_s"):
        PdrLiveTracker(None, None, vlp=False, live=PdrLiveConfig(buffer_s=3.0))  # < lag + 2 s
    with pytest.raises(ConfigError, match="room and a camera"):
        PdrLiveTracker(None, None)
    with pytest.raises(ConfigError, match="rate_hz"):
        PdrLiveTracker(None, None, vlp=False, live=PdrLiveConfig(detector_rate_hz=-200.0))
    with pytest.raises(ConfigError, match="inverted-pendulum"):
        PdrLiveTracker(None, None, vlp=False, pdr_config=PdrConfig(length=StepLengthConfig(model="inverted-pendulum")))


def test_motion_presets_pick_the_live_tracker(tmp_path):
    """``--motion`` as ``refrec replay``: handheld = PDR tracker with the replay's VLP, the
    strapdown motions = ESKF without the pseudo-updates it cannot run live."""
    import argparse

    from tools import cmd_live
    from tools.live.session import SessionConfig, make_tracker
    from tools.live.sim_source import static_streams
    from tools.live.tracker import PipelineTracker
    from tools.pipeline import tracker_vlp_config

    st = static_streams(duration_s=0.1)
    for motion, kind in (("handheld", PdrLiveTracker), ("handheld-imu", PipelineTracker), ("cart", PipelineTracker)):
        tracker = make_tracker(st.room, st.camera, st.imu_model,
                               SessionConfig(motion=motion, tracker=TrackerConfig(vlp_mode="sync")))
        try:
            assert type(tracker) is kind
            if kind is PipelineTracker:
                fc = tracker.fusion_config
                # what looks ahead is off live; the cart's causal ZUPT and its NHC run
                # (tests/test_live_external_fixes.py: on the offline samples)
                assert not fc.step_speed.enabled
                assert fc.zero_velocity.enabled == fc.nonholonomic.enabled == (motion == "cart")
                assert not fc.zero_velocity.enabled or fc.zero_velocity.causal
            else:
                assert tracker.vlp_config == tracker_vlp_config()  # the replay's VLP, its hop (10) included
        finally:
            tracker.close()
    with pytest.raises(ConfigError, match="motion"):
        SessionConfig(motion="bike")
    parser = argparse.ArgumentParser()
    cmd_live.add_arguments(parser)
    args = parser.parse_args(["--sim", "paper-walk", "--motion", "cart", "--room", str(tmp_path / "r.yaml")])
    assert cmd_live._session_config(args).motion == "cart" and args.room.endswith("r.yaml")
    assert cmd_live._session_config(parser.parse_args(["--sim", "x"])).motion == "handheld"


def test_live_pdr_runs_the_rate_state_and_names_the_switches_off_live():
    """The session-4 live filter (``UNDELAYED``): the fifth state (heading-offset rate) runs live
    and the committed (K, 5) states are ``run_pdr_fused``'s with ``live_filter_config``'s
    switches, to rounding; the switches not run live (stop model, split at fixes) are set off by
    name, in the stats and in the session's configuration, not ignored.  The default since
    session 14 runs both ported switches undelayed, as the delayed opt-in of session 5 does (only
    the AHRS yaw scale state is off live, and since session 7 the analysed covariance, an
    offline output)."""
    from tools.live.pdr_tracker import live_filter_config
    from tools.live.session import SessionConfig
    from tools.pipeline import ReplayConfig

    cfg = ReplayConfig.preset("handheld").pdr_filter
    live_cfg, off_live = live_filter_config(cfg)
    # the AHRS yaw scale state (session 5) and the analysed covariance (session 7, offline only)
    # are not run live: named off like the others
    assert off_live == ("split_steps_at_fixes", "stop_model", "heading_scale_sigma", "covariance_analysis")
    assert not (live_cfg.stop_model or live_cfg.split_steps_at_fixes) and live_cfg.heading_scale_sigma is None
    assert live_cfg.covariance_analysis is None
    assert replace(live_cfg, stop_model=True, split_steps_at_fixes=True, heading_scale_sigma=cfg.heading_scale_sigma,
                   covariance_analysis=cfg.covariance_analysis) == cfg
    assert live_filter_config(live_cfg) == (live_cfg, ())
    imu, gt, fixes = walk("smooth")
    off = run_pdr_fused(imu, fixes, config=live_cfg)
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_filter_config=cfg, live=UNDELAYED)
    assert tracker.filter_config == live_cfg and tracker.requested_filter_config == cfg
    t_out, p_out = feed(tracker, imu, fixes)
    st = tracker.stats()
    # 8 states since session 5: [p, dpsi, k, rate, heading fix bias, position fix bias (2)]
    assert st["filter_off_live"] == ["split_steps_at_fixes", "stop_model", "heading_scale_sigma",
                                     "covariance_analysis"] and st["filter_states"] == 8
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert x_live.shape[1] == 8 and len(t_live) >= 11
    np.testing.assert_array_equal(t_live, t_off)
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-9)
    assert np.abs(x_live[:, 4]).max() > 1e-5  # the rate state was estimated, not held at 0
    # the 4-state run of the same walk differs: the fifth state is not a no-op
    four = run_pdr_fused(imu, fixes, config=replace(live_cfg, heading_rate_walk_rad_s_per_sqrt_s=None))
    assert np.abs(four.step_state[:len(x_live), :2] - x_live[:, :2]).max() > 1e-4
    assert rmse_xy(t_out, p_out, gt) < 0.35
    d = SessionConfig(pdr_live=UNDELAYED).to_dict()
    assert d["pdr_filter_off_live"] == ["split_steps_at_fixes", "stop_model", "heading_scale_sigma", "covariance_analysis"]
    assert d["pdr_filter"]["stop_model"] and not d["pdr_filter_live"]["stop_model"]
    from tools.live.pdr_tracker import LIVE_PORTED

    # the default since session 14: the undelayed output with both ported switches live
    default = SessionConfig().to_dict()
    assert default == SessionConfig(pdr_live=PdrLiveConfig(live_switches=LIVE_PORTED, output_delay_s=0.0)).to_dict()
    assert default["pdr_filter_off_live"] == ["heading_scale_sigma", "covariance_analysis"]
    assert default["pdr_filter_live"]["stop_model"] and default["pdr_filter_live"]["split_steps_at_fixes"]
    assert default["pdr_live"]["extrapolate_horizon_s"] == 0.5 and default["pdr_live"]["output_delay_s"] == 0.0

    d = SessionConfig(pdr_live=PdrLiveConfig(live_switches=LIVE_PORTED, output_delay_s=1.5)).to_dict()
    assert d["pdr_filter_off_live"] == ["heading_scale_sigma", "covariance_analysis"] and d["pdr_filter_live"]["stop_model"]
    assert d["pdr_live"]["output_delay_s"] == 1.5 and d["pdr_filter_live"]["split_steps_at_fixes"]


def test_live_pdr_splits_steps_at_fixes_as_offline():
    """``split_steps_at_fixes`` ported (``PdrLiveConfig.live_switches``): a fix between two steps
    meets the state at its own instant, the part of the next step up to it predicted first; live,
    a fix newer than every detected step meets the last step's state and is re-applied split
    when its step comes.  The committed states are ``run_pdr_fused``'s with the split, to
    rounding, and differ from the unsplit filter's by centimetres."""
    from tools.live.pdr_tracker import live_filter_config
    from tools.pipeline import ReplayConfig

    cfg = ReplayConfig.preset("handheld").pdr_filter
    live = PdrLiveConfig(live_switches=("split_steps_at_fixes",))
    live_cfg, off_live = live_filter_config(cfg, live.live_switches)
    assert off_live == ("stop_model", "heading_scale_sigma", "covariance_analysis") and live_cfg.split_steps_at_fixes
    imu, gt, fixes = walk("smooth")
    off = run_pdr_fused(imu, fixes, config=live_cfg)
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_filter_config=cfg, live=live)
    t_out, p_out = feed(tracker, imu, fixes)
    st = tracker.stats()
    assert st["filter_off_live"] == ["stop_model", "heading_scale_sigma", "covariance_analysis"] and st["fixes_late"] == 0 and st["fixes_unsplit"] == 0
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 11
    np.testing.assert_array_equal(t_live, t_off)
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-9)
    unsplit = run_pdr_fused(imu, fixes, config=replace(live_cfg, split_steps_at_fixes=False))
    assert np.abs(unsplit.step_state[:len(x_live), :2] - x_live[:, :2]).max() > 0.01
    # the output lags (head + a quarter step; measured 0.363 m against 0.114 offline, which
    # interpolates to the next step): why the switch is off live by default
    assert rmse_xy(t_out, p_out, gt) < 0.40
    with pytest.raises(ConfigError, match="not ported live"):
        PdrLiveConfig(live_switches=("smoother",))


def test_online_still_detector_finds_the_offline_still_stretches():
    """``fusion.pdr_online_stops.OnlineStill`` on an 8-s ring buffer updated every 0.1 s: the
    stretches of ``fusion.pdr_stops.still_intervals`` over the whole walk, to the sample, except
    the one still open within ``margin_s`` of the end."""
    from fusion.pdr_online_stops import OnlineStill
    from fusion.pdr_stops import still_intervals
    from tools.pipeline import ReplayConfig

    cfg = ReplayConfig.preset("handheld").pdr_filter
    imu, gt, fixes = walk("stop", route=LAP_AND_A_HALF)
    offline = still_intervals(imu, cfg)
    still = OnlineStill(cfg)
    for k in range(20, len(imu) + 1, 20):
        lo = int(np.searchsorted(imu.t_ns, imu.t_ns[k - 1] - 8_000_000_000))
        still.update(ImuData(imu.t_ns[lo:k], imu.gyro_rad_s[lo:k], imu.accel_m_s2[lo:k]))
    assert still.horizon_ns == imu.t_ns[-1] - still.margin_ns
    closed = np.array(still.closed, np.int64)
    assert len(offline) >= 7 and len(closed) == len(offline) - 1  # the end pause is still open
    np.testing.assert_array_equal(closed, offline[:-1])
    assert still.open_start_ns == offline[-1, 0] and still.intervals()[-1, 1] == still.horizon_ns


@pytest.mark.parametrize("switches", [("stop_model",), ("split_steps_at_fixes", "stop_model")])
def test_live_pdr_stop_model_commits_the_offline_states(switches):
    """``stop_model`` ported: steps inside still stretches dropped, the deceleration leg into each
    stop, the zero-length hold at its end and the shortened first step after it, from the online
    still detector; committed only once final (``fusion.pdr_online_stops.final_horizon_ns``).
    With stops after the first fix: the same step instants as ``run_pdr_fused`` with these
    switches, states within 1e-3 (measured 3e-5: the bouts' first steps, as without the stop
    model), and far from the filter without the stop model."""
    from fusion.pdr_stops import still_intervals
    from tools.live.pdr_tracker import live_filter_config
    from tools.pipeline import ReplayConfig

    cfg = ReplayConfig.preset("handheld").pdr_filter
    live = PdrLiveConfig(live_switches=switches)
    live_cfg, off_live = live_filter_config(cfg, live.live_switches)
    assert live_cfg.stop_model and live_cfg.split_steps_at_fixes == ("split_steps_at_fixes" in switches)
    imu, gt, fixes = walk("stop", first_fix_s=1.0)
    off = run_pdr_fused(imu, fixes, config=live_cfg)
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_filter_config=cfg, live=live)
    t_out, p_out = feed(tracker, imu, fixes)
    st = tracker.stats()
    assert st["filter_off_live"] == list(off_live) and st["fixes_late"] == 0 and st["fixes_unsplit"] == 0
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 18 and len(off.step_t_ns) - len(t_live) <= 3
    np.testing.assert_array_equal(t_live, t_off)
    err = np.abs(x_live - x_off)
    assert err[:, :2].max() < 1e-3 and err[:, 2:].max() < 1e-3
    stretches = still_intervals(imu, live_cfg)  # the legs at their starts, the holds at their ends
    assert np.isin(stretches[:, 0], t_live).sum() >= 2 and np.isin(stretches[:, 1], t_live).sum() >= 2
    no_stops = run_pdr_fused(imu, fixes, config=replace(live_cfg, stop_model=False))
    assert not np.array_equal(no_stops.step_t_ns[:len(t_live)], t_live)
    assert rmse_xy(t_out, p_out, gt) < 0.40


def test_fixes_that_wait_for_the_ahrs_start_the_filter_at_the_newest():
    """Three fixes before the AHRS has its tilt (an external receiver faster than the phone's IMU
    stream): the filter starts at the newest once the tilt is there, the two older dropped.
    (Until session 14 this crashed: the hold bookkeeping of a long IMU hole was read before any
    hole had set it.)"""
    imu, _, fixes = walk("smooth")
    tracker = PdrLiveTracker(None, None, vlp=False, live=UNDELAYED)
    for f in fixes[:3]:
        tracker.on_fix(f)
    for k in range(400):
        tracker.on_imu(int(imu.t_ns[k]), imu.gyro_rad_s[k], imu.accel_m_s2[k])
    assert tracker.counts["filter_inits"] == 1 and tracker.counts["fixes_dropped"] == 2
    assert tracker._t0 == fixes[2].t_ns
