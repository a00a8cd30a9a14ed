"""The handheld filter's walk model (fusion.pdr_filter, session 4): stops, fixes at their own
instant, and the fixed-lag / RTS smoother."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.records import ImuData, PoseMeasurement
from fusion.pdr_filter import PdrFilter, PdrFilterConfig, PdrStep, predict_step, step_jacobian
from fusion.pdr_stops import still_intervals, stop_aware_steps
from fusion.smoother import fixed_lag_smooth, rts_gains

S = 1_000_000_000


def _steps(t_s, length_m=0.6, heading_rad=0.0):
    return [PdrStep(int(round(t * S)), length_m, heading_rad) for t in t_s]


def test_stop_aware_steps_follow_the_closed_form() -> None:
    cfg = PdrFilterConfig(stop_model=True, stop_decel_gain=0.6, stop_accel_gain=0.5)
    walk = _steps([1.0, 1.5, 2.0, 2.5]) + [PdrStep(int(3.6 * S), 0.4, np.pi)] + _steps([4.8, 5.3], heading_rad=1.0)
    still = np.array([[int(2.9 * S), int(4.5 * S)]])
    out = stop_aware_steps(walk, still, cfg)
    t = [s.t_ns for s in out]
    assert int(3.6 * S) not in t  # the turn shuffle inside the stop is dropped
    dec = out[t.index(int(2.9 * S))]
    # g L / T (a - t_k): 0.6 * 0.6 / 0.5 * 0.4 s
    assert dec.length_m == pytest.approx(0.6 * 0.6 / 0.5 * 0.4, abs=1e-12) and dec.heading_rad == 0.0
    hold = out[t.index(int(4.5 * S))]
    assert hold.length_m == 0.0 and hold.heading_rad == 1.0
    first = out[t.index(int(4.8 * S))]
    assert first.length_m == pytest.approx(0.5 * 0.6 / 0.5 * 0.3, abs=1e-12)  # T from the step after it
    assert [s.length_m for s in out if s.t_ns == int(5.3 * S)] == [0.6]
    # a stop long after the last step: the leg is capped at one step; no step between two stops: no leg
    far = stop_aware_steps(_steps([1.0, 1.5]), np.array([[int(4.0 * S), int(5.0 * S)], [int(5.5 * S), int(6 * S)]]), cfg)
    assert [(s.t_ns, s.length_m) for s in far][2] == (int(4.0 * S), 0.6)
    assert len(far) == 3  # no hold without a step after the stops, no leg into the second stop
    assert stop_aware_steps(walk, np.zeros((0, 2)), cfg) == walk


def _turn_on_the_spot_imu(duration_s: float, stop_s: float, go_s: float, turn_rad_s: float) -> ImuData:
    """200 Hz: walking (|a| bounces 1.5 m/s^2 at 1.8 Hz) except in [stop_s, go_s), where the
    walker stands and turns at ``turn_rad_s``; time starts at 1 s."""
    t = np.arange(0, duration_s, 0.005)
    walking = (t < stop_s) | (t >= go_s)
    acc = np.zeros((len(t), 3))
    acc[:, 2] = 9.81 + np.where(walking, 1.5 * np.sin(2 * np.pi * 1.8 * t), 0.0)
    gyro = np.zeros((len(t), 3))
    gyro[~walking, 2] = turn_rad_s
    return ImuData((t * S).astype(np.int64) + S, gyro, acc)


def test_still_intervals_find_a_turn_on_the_spot() -> None:
    """Walking (|a| bounces at 1.8 Hz), 2 s standing while turning at 2 rad/s, walking: the
    accelerometer-only detector finds the stop; the rotation does not hide it."""
    imu = _turn_on_the_spot_imu(8.0, 3.0, 5.0, 2.0)
    iv = still_intervals(imu, PdrFilterConfig())
    assert iv.shape == (1, 2)
    assert (iv[0, 0] - S) / S == pytest.approx(3.0, abs=0.3) and (iv[0, 1] - S) / S == pytest.approx(5.0, abs=0.3)
    from pdr.tracker import standing_intervals, zero_velocity

    assert len(standing_intervals(imu.t_ns, zero_velocity(imu))) == 0  # the gyro test misses it


def test_a_step_split_at_a_fix_composes_to_the_whole_step() -> None:
    cfg = PdrFilterConfig(scale_walk_per_sqrt_step=1e-9)
    x = np.array([0.3, -0.2, 0.25, 0.9])
    P = np.diag([0.01, 0.02, 0.05, 0.01])
    xa, Pa = predict_step(x, P, 0.65, 1.1, 0.0, cfg, fraction=0.3)
    xb, Pb = predict_step(xa, Pa, 0.65, 1.1, 0.0, cfg, fraction=0.7)
    xw, Pw = predict_step(x, P, 0.65, 1.1, 0.0, cfg)
    np.testing.assert_allclose(xb, xw, atol=1e-14)
    np.testing.assert_allclose(Pb, Pw, atol=1e-12)
    J = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = 1e-7
        J[:, i] = (predict_step(x + dx, P, 0.65, 1.1, 0.0, cfg, fraction=0.3)[0] - xa) / 1e-7
    np.testing.assert_allclose(step_jacobian(x, 0.65, 1.1, 0.3), J, atol=1e-6)


class _Att:
    def __init__(self):
        self.t_ns = np.array([0, 100 * S], dtype=np.int64)
        self.q_wxyz = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]])


def _first():
    return PoseMeasurement(S, S, np.array([0.0, 0.0, 1.0]), None, np.eye(3) * 0.01)


def test_a_fix_meets_the_state_at_its_own_instant() -> None:
    """Exact steps of 0.6 m north every 0.5 s; a fix at the true position 0.2 s after a step.
    Split: the innovation (NIS) is zero and the state is untouched, also when the fix came
    before the step that contains it (streaming); unsplit: the fix meets the state of the step
    before and pulls it."""
    fix = PoseMeasurement(int(2.2 * S), int(2.7 * S), np.array([0.0, 1.2 + 0.6 * 0.4, 1.0]), None, np.eye(3) * 0.01)
    for split in (True, False):
        cfg = PdrFilterConfig(split_steps_at_fixes=split, initial_sigma_scale=0.01)
        f = PdrFilter(_first(), _Att(), cfg)
        for s in _steps([1.5, 2.0], heading_rad=0.0):
            f.predict(s)
        f.update(fix)  # before the step at 2.5 s arrives
        f.predict(_steps([2.5])[0])
        nis = f.logs[-1].nis
        if split:
            assert nis == pytest.approx(0.0, abs=1e-20)
            np.testing.assert_allclose(f.x[:2], [0.0, 1.8], atol=1e-12)
        else:
            assert nis > 0.2 and f.x[1] > 1.8 + 0.05


def test_rts_and_fixed_lag_against_filterpy() -> None:
    """A constant-velocity Kalman filter (filterpy): our RTS gains and recursion give filterpy's
    ``rts_smoother`` states; lag 0 gives the filtered states, a lag over the whole run the RTS."""
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(3)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F = np.eye(4)
    kf.F[0, 2] = kf.F[1, 3] = 0.1
    kf.H = np.eye(2, 4)
    kf.Q = np.diag([1e-4, 1e-4, 1e-2, 1e-2])
    kf.R = np.eye(2) * 0.04
    kf.P = np.eye(4)
    xs, Ps, xp, Pp = [kf.x.ravel().copy()], [kf.P.copy()], [kf.x.ravel().copy()], [kf.P.copy()]
    truth = np.zeros(4)
    truth[2:] = [0.5, -0.3]
    for _ in range(60):
        truth = kf.F @ truth
        kf.predict()
        xp.append(kf.x.ravel().copy())
        Pp.append(kf.P.copy())
        kf.update(truth[:2] + rng.normal(0, 0.2, 2))
        xs.append(kf.x.ravel().copy())
        Ps.append(kf.P.copy())
    xs, Ps, xp, Pp = map(np.array, (xs, Ps, xp, Pp))
    Fs = np.array([kf.F] * len(xs))
    ref, _, _, _ = kf.rts_smoother(xs[:, :, None], Ps, Fs, np.array([kf.Q] * len(xs)))
    C = rts_gains(Ps, Pp, Fs)
    t = np.arange(len(xs), dtype=np.int64) * 100_000_000
    np.testing.assert_allclose(fixed_lag_smooth(xs, xp, C, t, None), ref[:, :, 0], atol=1e-10)
    np.testing.assert_allclose(fixed_lag_smooth(xs, xp, C, t, 10.0), ref[:, :, 0], atol=1e-10)
    np.testing.assert_array_equal(fixed_lag_smooth(xs, xp, C, t, 0.0), xs)
    lag = fixed_lag_smooth(xs, xp, C, t, 0.5)  # five states ahead: the RTS of the first 6 states
    ref6, _, _, _ = kf.rts_smoother(xs[:6, :, None], Ps[:6], Fs[:6], np.array([kf.Q] * 6))
    np.testing.assert_allclose(lag[0], ref6[0, :, 0], atol=1e-10)
    err = lambda a: np.abs(a[:, 0] - np.array([0.05 * k for k in range(len(a))])).mean()  # noqa: E731
    assert err(ref[:, :, 0]) < err(xs)


def test_smoother_fixes_a_short_first_stretch_afterwards() -> None:
    """Steps 20 % short, fixes only after the 20th step: the causal output is behind early on,
    the smoothed one (k learnt from the later fixes) is not; both end on the same state."""
    true_len, n = 0.6, 60
    t_s = 1.0 + 0.5 * np.arange(1, n + 1)
    cfg = PdrFilterConfig(split_steps_at_fixes=True, initial_sigma_scale=0.3)
    outs, filters = {}, {}
    for smooth in (False, True):
        rng = np.random.default_rng(11)
        f = PdrFilter(_first(), _Att(), replace(cfg, smoother=smooth))
        for k, t in enumerate(t_s):
            f.predict(PdrStep(int(round(t * S)), 0.8 * true_len, 0.0))
            if k >= 20 and k % 3 == 0:
                f.update(PoseMeasurement(int(round(t * S)) + 1, int(round(t * S)) + 1,
                                         np.array([0.0, true_len * (k + 1) + rng.normal(0, 0.05), 1.0]), None,
                                         np.eye(3) * 0.0025))
        outs[smooth] = f.result(np.arange(S, int(31 * S), 10_000_000)).trajectory
        filters[smooth] = f
    tt = outs[True].t_ns / S
    truth_y = np.clip((tt - 1.0) / 0.5, 0, n) * true_len
    early = (tt > 5.0) & (tt < 10.0)
    causal_err = np.abs(outs[False].p_m[early, 1] - truth_y[early]).mean()
    smooth_err = np.abs(outs[True].p_m[early, 1] - truth_y[early]).mean()
    assert causal_err > 0.6 and smooth_err < 0.2
    np.testing.assert_allclose(filters[True].smoothed_states()[-1], filters[False].x, atol=1e-12)
    # one causal run also hands out the smoothed output (replay's `smoothed`), bit for bit
    both = filters[False].result(np.arange(S, int(31 * S), 10_000_000), with_smoothed=True)
    np.testing.assert_array_equal(both.trajectory.p_m, outs[False].p_m)
    np.testing.assert_array_equal(both.smoothed.p_m, outs[True].p_m)
    np.testing.assert_array_equal(both.smoothed.q_wxyz, outs[True].q_wxyz)
    assert both.smoothed.name == "smoothed" and filters[False].result(tt[:1] * S).smoothed is None


def test_new_fields_are_validated_and_the_handheld_default_uses_them() -> None:
    with pytest.raises(ConfigError):
        PdrFilterConfig(stop_step_period_min_s=1.2, stop_step_period_max_s=1.0)
    with pytest.raises(ConfigError):
        PdrFilterConfig(stop_decel_gain=0.0)
    with pytest.raises(ConfigError):
        PdrFilterConfig(smoother_lag_s=-1.0)
    from tools.pipeline import ReplayConfig

    d = ReplayConfig().pdr_filter
    assert d.stop_model and d.split_steps_at_fixes and not d.smoother
    assert ReplayConfig.from_dict(ReplayConfig().to_dict()).pdr_filter == d


def test_heading_rate_state_jacobian_and_drift_recovery() -> None:
    """The fifth state drives dpsi (x[2] += x[4] dt; F against finite differences), and a walk
    whose true heading drifts from the AHRS heading at 0.01 rad/s gets that rate back from
    position fixes alone."""
    cfg = PdrFilterConfig(heading_rate_walk_rad_s_per_sqrt_s=1e-4, initial_sigma_heading_rate_rad_s=0.02)
    x = np.array([0.3, -0.2, 0.25, 0.9, 0.004])
    P = np.eye(5) * 0.01
    x1, _ = predict_step(x, P, 0.65, 1.1, 0.5, cfg, fraction=0.7)
    assert x1[2] == pytest.approx(0.25 + 0.004 * 0.5, abs=1e-15)
    J = np.zeros((5, 5))
    for i in range(5):
        dx = np.zeros(5)
        dx[i] = 1e-7
        J[:, i] = (predict_step(x + dx, P, 0.65, 1.1, 0.5, cfg, fraction=0.7)[0] - x1) / 1e-7
    F = step_jacobian(x, 0.65, 1.1, 0.7, 0.5)
    np.testing.assert_allclose(F, J, atol=1e-6)
    assert F[2, 4] == 0.5
    rate, L = 0.01, 0.6
    rng = np.random.default_rng(5)
    f = PdrFilter(_first(), _Att(), replace(cfg, split_steps_at_fixes=True))
    p = np.zeros(2)
    for k in range(1, 121):
        t = 1.0 + 0.5 * k
        psi = rate * (t - 1.0 - 0.25)  # the step's true direction (AHRS says 0)
        p = p + L * np.array([-np.sin(psi), np.cos(psi)])
        f.predict(PdrStep(int(round(t * S)), L, 0.0))
        if k % 2 == 0:
            f.update(PoseMeasurement(int(round(t * S)), int(round(t * S)), np.r_[p + rng.normal(0, 0.05, 2), 1.0],
                                     None, np.eye(3) * 0.0025))
    assert len(f.x) == 5 and f.x[4] == pytest.approx(rate, rel=0.15)
    assert f.x[2] == pytest.approx(rate * 60.0, abs=0.05)


def test_run_pdr_fused_holds_through_a_detected_stop(monkeypatch) -> None:
    """End to end (``run_pdr_fused`` with ``stop_model``): a fake PDR walk north, a 2 s stop
    with a turn and a spurious step in it, then south.  The output holds through the stop, the
    spurious step is gone, and the position at the stop's start is the closed-form leg."""
    from fusion import pdr_filter
    from pdr.heading import Attitude
    from pdr.steps import StepEvents
    from pdr.tracker import PdrResult, StepLog

    imu = _turn_on_the_spot_imu(10.0, 4.0, 6.0, 1.5)
    still = still_intervals(imu, PdrFilterConfig())
    a, b = int(still[0, 0]), int(still[0, 1])
    step_s = np.r_[np.arange(1.5, 4.01, 0.5), 5.0, np.arange(6.5, 10.0, 0.5)]
    step_t = (S + step_s * S).astype(np.int64)
    heading = np.where(step_s < 4.5, 0.0, np.pi)
    n = len(step_t)
    log = StepLog(step_t, np.full(n, 0.6), heading, np.zeros((n, 2)), np.zeros((n, 3)))
    att = Attitude(imu.t_ns, np.tile([1.0, 0, 0, 0], (len(imu.t_ns), 1)))
    fake = PdrResult(None, StepEvents(step_t, step_t, np.ones(n), np.ones(n), np.ones(n)), log, att,
                     np.zeros(len(imu.t_ns), bool))
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *args, **kw: fake)
    first = PoseMeasurement(int(1.2 * S), int(1.2 * S), np.array([0.0, 0.0, 1.0]), None, np.eye(3) * 0.01)
    res = pdr_filter.run_pdr_fused(imu, [first], None, PdrFilterConfig(stop_model=True, stop_decel_gain=0.6))
    assert int(S + 5.0 * S) not in set(res.step_t_ns.tolist())
    tr = res.trajectory
    inside = (tr.t_ns >= a) & (tr.t_ns <= b)
    assert inside.sum() > 200 and np.ptp(tr.p_m[inside, :2], axis=0).max() < 1e-12
    t_last = (S + 4.0 * S)
    y_stop = 0.6 * 6 + 0.6 * 0.6 / 0.5 * (a - t_last) * 1e-9  # steps at 1.5 .. 4.0 s, then the leg
    assert tr.p_m[inside, 1][0] == pytest.approx(y_stop, abs=1e-9)


def in_order_and_late(cfg, steps, fixes):
    """Two filters over the same steps and fixes: fixes fed at their own instants (in time
    order) and fed at their arrival (rollback)."""
    def run(fix_time):
        f = PdrFilter(_first(), _Att(), cfg)
        events = sorted([(s.t_ns, 1, s) for s in steps] + [(fix_time(x), 0, x) for x in fixes],
                        key=lambda e: (e[0], e[1]))
        for _, kind, item in events:
            f.update(item) if kind == 0 else f.predict(item)
        return f

    return run(lambda x: x.t_ns), run(lambda x: x.arrival_t_ns)


def test_split_filter_with_late_fixes_equals_the_in_order_run() -> None:
    """Fixes arriving 0.9 s (two steps) after the instant they describe, fed at arrival
    (rollback), give the states of the same fixes fed in time order, with the step split at
    each fix and the heading-rate state on."""
    cfg = PdrFilterConfig(split_steps_at_fixes=True, heading_rate_walk_rad_s_per_sqrt_s=1e-4)
    rng = np.random.default_rng(2)
    steps = [PdrStep(int(S + 0.5 * k * S), 0.56, 0.3 * np.sin(0.1 * k)) for k in range(1, 41)]
    fixes = [PoseMeasurement(int(S + (0.5 * k + 0.2) * S), int(S + (0.5 * k + 1.1) * S),
                             np.r_[rng.normal(0, 0.3, 2) + [0.0, 0.7 * k], 1.0], None, np.eye(3) * 0.01)
             for k in range(2, 38, 3)]
    in_order, late = in_order_and_late(cfg, steps, fixes)
    np.testing.assert_array_equal(late.step_states()[1], in_order.step_states()[1])
    assert late.logs == in_order.logs and sum(log.accepted for log in late.logs) > 5
