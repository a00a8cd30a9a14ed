"""The delayed live output (``PdrLiveConfig.output_delay_s``, tools/live/pdr_output.py): the pose
published at IMU sample t describes t - D, interpolated between the filter's knots like the
offline output, so once the knots around t - D are committed it IS ``run_pdr_fused``'s
trajectory at t - D; D = 0 is the undelayed output of before, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest
from test_live_pdr import fed_samples, walk

from datasets.errors import ConfigError
from fusion.pdr_filter import run_pdr_fused
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker, live_filter_config

D_NS = 2_000_000_000  # the delay of the first test (> final_lag_s + a hop: the knots are committed)


def feed_delayed(tracker: PdrLiveTracker, imu, fixes):
    """Every IMU sample in order, each fix once the IMU clock passed its arrival.  Returns the
    publication instants, the estimates, the checkpoint's instant at each publication and the
    tracker's events."""
    pub, ests, ck, events = [], [], [], []
    for _, t, est in fed_samples(tracker, imu, fixes):
        events += tracker.drain_events()
        if est is not None:
            pub.append(t)
            ests.append(est)
            ck.append(tracker._ck.t_ns)
    return np.array(pub, np.int64), ests, np.array(ck, np.int64), events


def yaw_of(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def test_delayed_output_is_the_offline_trajectory_at_t_minus_d_once_committed():
    """Handheld preset, split at fixes live (fix knots on), regular 5-ms stamps (the committed
    states are the offline ones to 1e-9, tests/test_live_pdr.py), D = 2 s: every output whose
    knots around t - D were committed when it was published equals the offline trajectory of
    the same filter at t - D in position, heading and horizontal covariance to 1e-7 (measured
    1.6e-8: the fix states of the split are rounded differently)."""
    from tools.pipeline import ReplayConfig

    cfg = ReplayConfig.preset("handheld").pdr_filter
    live = PdrLiveConfig(live_switches=("split_steps_at_fixes",), output_delay_s=D_NS * 1e-9)
    live_cfg, _ = live_filter_config(cfg, live.live_switches)
    imu, gt, fixes = walk("smooth")
    off = run_pdr_fused(imu, fixes, config=live_cfg)
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_filter_config=cfg, live=live)
    pub, ests, ck, events = feed_delayed(tracker, imu, fixes)
    t_q = np.array([e.t_ns for e in ests], np.int64)
    # stamped D before publication, from the filter's start (the first fix) on
    np.testing.assert_array_equal(t_q, pub - D_NS)
    t0 = int(off.trajectory.t_ns[0])
    first_pub = imu.t_ns[np.searchsorted(imu.t_ns, max(fixes[0].arrival_t_ns, t0 + D_NS))]
    assert pub[0] == first_pub and len(pub) == np.sum(imu.t_ns >= first_pub)
    # the offline knots: the start, every step, every accepted fix (fix_knots)
    knots = np.sort(np.concatenate([[t0], off.step_t_ns, [lg.t_ns for lg in off.logs[1:] if lg.accepted]]))
    nxt = knots[np.minimum(np.searchsorted(knots, t_q, side="left"), len(knots) - 1)]
    committed = (nxt >= t_q) & (nxt <= ck)
    assert committed.mean() > 0.9 and committed.sum() >= 1400
    i_off = np.searchsorted(off.trajectory.t_ns, t_q)
    assert np.array_equal(off.trajectory.t_ns[i_off], t_q)  # regular stamps: t - D is an IMU instant
    sel = np.flatnonzero(committed)
    p_live = np.array([ests[i].p_m for i in sel])
    np.testing.assert_allclose(p_live[:, :2], off.trajectory.p_m[i_off[sel], :2], rtol=0, atol=1e-7)
    cov_live = np.array([ests[i].cov_p[:2, :2] for i in sel])
    np.testing.assert_allclose(cov_live, off.trajectory.cov_p[i_off[sel], :2, :2], rtol=0, atol=1e-7)
    from scipy.spatial.transform import Rotation

    R_off = Rotation.from_quat(off.trajectory.q_wxyz[i_off[sel]][:, [1, 2, 3, 0]]).as_matrix()
    d_yaw = [np.angle(np.exp(1j * (yaw_of(ests[i].R_world_from_body) - yaw_of(R)))) for i, R in zip(sel, R_off)]
    assert np.abs(d_yaw).max() < 1e-7
    # the quaternion handed on is the same attitude
    e = ests[sel[len(sel) // 2]]
    R_q = Rotation.from_quat(e.q_wxyz[[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_q, e.R_world_from_body, atol=1e-12)
    # the stats say the output is late; every fused fix was reached by the delayed output
    # (fix_output, after fix_fused) but those within D of the end
    st = tracker.stats()
    assert st["output_delay_s"] == D_NS * 1e-9 and st["output_interpolated"] + st["output_extrapolated"] == len(ests)
    fused = [ev for ev in events if ev.kind == "fix_fused"]
    reached = [ev for ev in events if ev.kind == "fix_output"]
    assert len(reached) == sum(int(ev.payload.t_ns) <= pub[-1] - D_NS for ev in fused) > 50
    assert all(ev.t_ns - int(ev.payload.t_ns) >= D_NS for ev in reached)


# HEAD ec7ebdd's PdrLiveTracker (before the delayed output) on walk("smooth") with the default
# configurations: (t_ns, p_x, p_y, p_z) of outputs 0, 700, 1400 and 1779 of 1780, printed with
# repr by out/s5-livedelay/golden.py, which also found the whole output (p, R, q, cov) of
# that tracker and of output_delay_s = 0 bit-identical on this walk, a stop walk with both
# switches and the 120-s soak walk.  (A change to the filter's or PDR's defaults moves them:
# regenerate with that script.)
GOLDEN = {0: (5100000000, 2.18761360783756, 0.1441675550907627, 1.168249132006102),
          700: (8600000000, 3.7770985043232126, 2.4164148792410853, 1.1505103509821077),
          1400: (12100000000, 0.9949381716964887, 3.493606898464853, 1.1495852360745498),
          1779: (13995000000, 0.39095447976256026, 3.3642242187618483, 1.1442054813090423)}


def test_zero_delay_is_the_undelayed_output_bit_for_bit():
    imu, gt, fixes = walk("smooth")
    tracker = PdrLiveTracker(None, None, vlp=False, live=PdrLiveConfig(output_delay_s=0.0))
    pub, ests, _, events = feed_delayed(tracker, imu, fixes)
    assert len(ests) == 1780
    for k, (t, x, y, z) in GOLDEN.items():
        assert ests[k].t_ns == t == pub[k]
        assert ests[k].p_m.tolist() == [x, y, z]  # exact
    assert not any(ev.kind == "fix_output" for ev in events)
    st = tracker.stats()
    assert st["output_delay_s"] == 0.0 and st["output_interpolated"] == st["output_extrapolated"] == 0


@pytest.mark.parametrize("bad", [dict(output_delay_s=-0.1), dict(output_delay_s=float("nan")),
                                 dict(output_delay_s=5.5), dict(output_delay_s=3.0, buffer_s=4.0)])
def test_bad_output_delay_raises(bad):
    with pytest.raises(ConfigError, match="output_delay_s"):
        PdrLiveConfig(**bad)


def test_delayed_output_restarts_after_an_imu_hole():
    """IMU silent for 5 s mid-walk (as tests/test_live_pdr.py's cut), D = 1 s: no pose describes
    an instant in the hole or in the first D after it was published; after the restart the first
    pose describes the restart fix's instant exactly (its xy, the first knot), and
    the poses go on at the IMU rate, D before each publication, to the end."""
    from test_live_pdr import LAP_AND_A_HALF, T0

    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    cut = (T0 + 6_000_000_000, T0 + 11_000_000_000)
    keep = (imu.t_ns < cut[0]) | (imu.t_ns >= cut[1])
    from datasets.records import ImuData

    imu_cut = ImuData(imu.t_ns[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep])
    tracker = PdrLiveTracker(None, None, vlp=False, live=PdrLiveConfig(output_delay_s=1.0))
    pub, ests, _, events = feed_delayed(tracker, imu_cut, fixes)
    st = tracker.stats()
    assert st["imu_gaps"] == 1 and st["filter_inits"] == 2
    t_q = np.array([e.t_ns for e in ests], np.int64)
    np.testing.assert_array_equal(t_q, pub - 1_000_000_000)
    inits = [ev for ev in events if ev.kind == "filter_init"]
    restart_fix = inits[1].payload
    after = t_q >= cut[1]
    assert t_q[np.argmax(after)] == restart_fix.t_ns  # the restart's first pose: the fix's instant
    first = ests[int(np.argmax(after))]
    assert first.p_m[:2].tolist() == [float(v) for v in restart_fix.p_m[:2]]
    # its height: the median of the fixes accepted by its publication, D later (0.05-m noise)
    assert abs(first.p_m[2] - restart_fix.p_m[2]) < 0.1
    assert not np.any((t_q >= cut[0] - 1_000_000_000) & (t_q < restart_fix.t_ns) & (pub >= cut[1]))
    assert not np.any((pub >= cut[0]) & (pub < cut[1]))
    assert pub[-1] == imu.t_ns[-1] and np.sum(after) == np.sum(pub >= pub[np.argmax(after)])
