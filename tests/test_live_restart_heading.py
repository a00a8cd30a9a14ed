"""The live handheld tracker's restart after an unbridged IMU hole at fixes WITHOUT attitude
(``PdrLiveTracker._restart_yaw``, session 15).

Before session 15 such a restart took yaw 0 of the new AHRS frame: an arbitrary heading, which
the position-only fixes then had to turn by up to 180 deg.  Now it starts at the newest pose's
yaw before the hole, turned on over the hole as a bridge's fill turns (the yaw rates around it
held), with that pose's heading variance plus ``hole_inflation``'s.  Walks as tests/test_live_pdr.py
(the walker and IMU simulators, 2 Hz fixes with 5 cm noise and 5 % of 1.5-m outliers, arriving
0.6 s late), the tracker as ``refrec live --motion handheld`` runs it.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.frames import euler_ypr_from_matrix
from datasets.records import PoseMeasurement
from tools.live.pdr_tracker import PdrLiveTracker
from tools.live.tracker import TrackerConfig
from tools.pipeline import ReplayConfig

from test_live_pdr import LAP_AND_A_HALF, T0, fed_samples, walk

PRESET = ReplayConfig.preset("handheld")


def _tracker() -> PdrLiveTracker:
    return PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), pdr_config=PRESET.pdr,
                          pdr_filter_config=PRESET.pdr_filter)


def _position_only(fixes):
    return [PoseMeasurement(f.t_ns, f.arrival_t_ns, f.p_m, None, np.asarray(f.cov)[:3, :3]) for f in fixes[::5]]


def _true_yaw(gt, t_ns: int) -> float:
    i = int(np.clip(np.searchsorted(gt.t_ns, t_ns), 0, len(gt.t_ns) - 1))
    return float(euler_ypr_from_matrix(Rotation.from_quat(gt.q_wxyz[i][[1, 2, 3, 0]]).as_matrix())[0])


def _after_cut(tracker, imu, gt, fixes, cut):
    """(t, horizontal error, yaw error in deg) of the fused outputs after the cut."""
    rows = []
    for _, t, est in fed_samples(tracker, imu, fixes, skip=cut):
        if est is not None and est.name == "fused" and t >= cut[1]:
            truth = np.array([np.interp(t, gt.t_ns, gt.p_m[:, k]) for k in range(2)])
            d = euler_ypr_from_matrix(est.R_world_from_body)[0] - _true_yaw(gt, t)
            rows.append((t, np.linalg.norm(est.p_m[:2] - truth), abs(np.degrees(np.angle(np.exp(1j * d))))))
    return np.array(rows)


@pytest.mark.parametrize("cut_s", [10.0, 12.0])
def test_a_position_only_restart_keeps_the_heading_from_before_the_hole(cut_s, monkeypatch):
    """A 1.5-s IMU cut (longer than ``max_imu_bridge_s``, so a restart): the first 3 s after the
    restart are within 17 deg p90 of the true yaw, and the rest of the walk within 0.5 m p90.
    The old rule (yaw 0 of the new AHRS frame), run on the same input: 140 / 165 deg and 1.5 /
    4.2 m (measured; asserted > 90 deg and > 1 m)."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    fixes = _position_only(fixes)
    cut = (T0 + int(cut_s * 1e9), T0 + int((cut_s + 1.5) * 1e9))
    tracker = _tracker()
    now = _after_cut(tracker, imu, gt, fixes, cut)
    st = tracker.stats()
    assert st["imu_gaps"] == 1 and st["filter_inits"] == 2
    first3 = now[:, 0] < now[0, 0] + 3e9
    assert np.percentile(now[first3, 2], 90) < 17.0
    assert np.percentile(now[:, 1], 90) < 0.5
    monkeypatch.setattr(PdrLiveTracker, "_restart_yaw", lambda self: (None, None))
    old = _after_cut(_tracker(), imu, gt, fixes, cut)
    assert np.percentile(old[old[:, 0] < old[0, 0] + 3e9, 2], 90) > 90.0
    assert np.percentile(old[:, 1], 90) > 1.0


def test_fixes_with_attitude_restart_as_before(monkeypatch):
    """Fixes that carry an attitude give the restart its yaw themselves: the rule never applies,
    the output is the same sample for sample."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    fixes = fixes[::5]
    cut = (T0 + 10_000_000_000, T0 + 11_500_000_000)
    now = _after_cut(_tracker(), imu, gt, fixes, cut)
    monkeypatch.setattr(PdrLiveTracker, "_restart_yaw", lambda self: (None, None))
    old = _after_cut(_tracker(), imu, gt, fixes, cut)
    np.testing.assert_array_equal(now, old)


def test_a_second_hole_before_the_restart_drops_the_heading(monkeypatch):
    """Two cuts 0.3 s apart (the AHRS has no tilt again before the second, so no restart between):
    the turn over the samples between is lost with the second AHRS, so the restart takes the
    fixes' heading as at a first start; after the single cut it predicts the yaw within 10 deg."""
    imu, gt, fixes = walk("smooth", route=LAP_AND_A_HALF)
    fixes = _position_only(fixes)
    got = []
    real = PdrLiveTracker._restart_yaw

    def spy(self):
        out = real(self)
        if self._restart_t is not None:  # (the first start asks too: (None, None))
            got.append((int(self._restart_t), None if self._restart_heading is None else self._restart_heading[0], out))
        return out

    monkeypatch.setattr(PdrLiveTracker, "_restart_yaw", spy)
    cut1 = (T0 + 10_000_000_000, T0 + 11_500_000_000)
    list(fed_samples(_tracker(), imu, fixes, skip=cut1))  # (the whole walk fed)
    restart_t, yaw_pred, (theta, sigma) = got[-1]
    assert restart_t == cut1[1] and theta is not None and 0.0 < sigma <= PRESET.pdr_filter.initial_sigma_heading_position_only_rad
    assert abs(np.degrees(np.angle(np.exp(1j * (yaw_pred - _true_yaw(gt, restart_t)))))) < 10.0
    got.clear()
    cut2 = (cut1[1] + 300_000_000, cut1[1] + 1_800_000_000)
    tracker = _tracker()
    keep = (imu.t_ns < cut1[0]) | (imu.t_ns >= cut1[1]) & (imu.t_ns < cut2[0]) | (imu.t_ns >= cut2[1])
    fi = 0
    for k in np.flatnonzero(keep):
        t = int(imu.t_ns[k])
        while fi < len(fixes) and fixes[fi].arrival_t_ns <= t:
            tracker.on_fix(fixes[fi])
            fi += 1
        tracker.on_imu(t, imu.gyro_rad_s[k], imu.accel_m_s2[k])
    assert tracker.stats()["imu_gaps"] == 2 and tracker.stats()["filter_inits"] == 2
    assert got and all(out == (None, None) for _, _, out in got)


def test_an_imu_only_restart_from_the_start_pose_turns_on_over_the_hole():
    """`--start-pose`, no fixes: after a 1.5-s cut in a corner (the walker turns 58 deg in it, its
    rate peaking inside) the stand-in fix 0.5 s after the cut has the pre-hole yaw turned on at the
    rates around the hole, then as the new AHRS turned: 21.6 deg off the truth (measured; the rate
    held misses the corner's peak), where session 14's pre-hole yaw alone is 74 deg off and the
    hole's turn without the AHRS's since 35 deg.  (IMU-only on session 13's holed walks: yaw p90
    162 -> 24 deg with 1.2-s holes, out/s15/restart/startpose.py.)"""
    from tools.live.pdr_tracker import PdrLiveConfig

    imu, gt, _ = walk("smooth")
    cut = (T0 + 8_000_000_000, T0 + 9_500_000_000)
    y0 = float(np.degrees(_true_yaw(gt, int(gt.t_ns[0]))))
    tracker = PdrLiveTracker(None, None, vlp=False, config=TrackerConfig(), pdr_config=PRESET.pdr,
                             pdr_filter_config=PRESET.pdr_filter,
                             live=PdrLiveConfig(start_pose=(float(gt.p_m[0, 0]), float(gt.p_m[0, 1]),
                                                            float(gt.p_m[0, 2]), y0)))
    yaw_before = None
    for _, t, est in fed_samples(tracker, imu, [], skip=cut):
        tracker.drain_events()
        if est is not None and t < cut[0]:
            yaw_before = float(euler_ypr_from_matrix(est.R_world_from_body)[0])
    assert tracker.counts["imu_gaps"] == 1 and tracker.counts["filter_inits"] == 2
    fix = tracker._start_fix
    restart_yaw = float(euler_ypr_from_matrix(fix.R_world_from_body)[0])
    true_turn = np.degrees(np.angle(np.exp(1j * (_true_yaw(gt, cut[1]) - _true_yaw(gt, cut[0])))))
    assert abs(true_turn) > 50.0
    err = np.degrees(np.angle(np.exp(1j * (restart_yaw - _true_yaw(gt, int(fix.t_ns))))))
    assert abs(err) < 25.0
    assert abs(np.degrees(np.angle(np.exp(1j * (yaw_before - _true_yaw(gt, int(fix.t_ns))))))) > 60.0
