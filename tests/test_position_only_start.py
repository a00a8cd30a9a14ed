"""``PdrFilterConfig.position_only_start_m``: with fixes that carry no attitude (a photodiode
receiver's) the handheld filter starts after a walk of that length, at the fix reached then, with
the yaw that best turns the PDR track onto the fixes so far (``fusion.pdr_start``); offline
(``run_pdr_fused``) and live (``PdrLiveTracker``) alike."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_live_pdr import fed_samples, walk

from datasets.frames import euler_ypr_from_matrix
from datasets.records import PoseMeasurement
from fusion.pdr_filter import run_pdr_fused
from fusion.pdr_start import position_only_start
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker, live_filter_config
from tools.pipeline import ReplayConfig

PRESET = ReplayConfig.preset("handheld")


def test_the_alignment_recovers_a_known_rotation_and_waits_for_the_walk():
    rng = np.random.default_rng(2)
    t = np.arange(0, 20) * 500_000_000
    track = np.cumsum(np.column_stack([np.full(20, 0.4), rng.normal(0, 0.1, 20)]), axis=0)  # ~0.4 m a row
    theta = np.radians(123.0)
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    fix_t = t[2:] + 100_000_000
    truth = np.stack([np.interp(fix_t, t, track[:, j]) for j in (0, 1)], axis=1) @ R.T + [3.0, -1.0]
    k, got = position_only_start(t, track, fix_t, truth, 2.0)
    assert got == pytest.approx(theta, abs=1e-12)  # exact points: the rotation itself
    walked = np.interp(fix_t, t, np.r_[0, np.cumsum(np.linalg.norm(np.diff(track, axis=0), axis=1))])
    walked -= walked[0]
    assert walked[k] >= 2.0 > walked[k - 1]  # the first fix that far
    assert position_only_start(t, track, fix_t[:k], truth[:k], 2.0) is None  # not yet
    # noisy fixes: within a few degrees; an outlier 1.5 m off among them is fitted again without
    noisy = truth + rng.normal(0, 0.1, truth.shape)
    _, got = position_only_start(t, track, fix_t, noisy, 2.0)
    assert abs(np.degrees(got - theta)) < 6.0
    bad = noisy.copy()
    bad[1] += [1.5, 1.5]
    _, robust = position_only_start(t, track, fix_t, bad, 2.0)
    assert abs(np.degrees(robust - got)) < 1.0


def _position_only(fixes):
    """Position-only fixes as vlp0 rows and a live fix stream give them: cov 3x3
    (``PoseMeasurement``; session 14's test padded it to 6x6, which hid a crash in
    ``with_start_yaw`` on real position-only fixes)."""
    return [PoseMeasurement(f.t_ns, f.arrival_t_ns, f.p_m, None, np.asarray(f.cov)[:3, :3]) for f in fixes]


def _true_yaw(gt, t_ns) -> float:
    from scipy.spatial.transform import Rotation

    i = int(np.searchsorted(gt.t_ns, t_ns))
    return float(euler_ypr_from_matrix(Rotation.from_quat(gt.q_wxyz[i][[1, 2, 3, 0]]).as_matrix())[0])


def test_offline_and_live_start_after_the_walk_with_the_walked_heading():
    imu, gt, fixes = walk("smooth")  # the walker heads along +x first: yaw -90 deg, not 0
    fixes = _position_only(fixes)  # 10 Hz, 5 cm noise and 5 % of 1.5-m outliers
    cfg = replace(PRESET.pdr_filter, position_only_start_m=3.0)
    live_cfg, _ = live_filter_config(cfg, PdrLiveConfig().live_switches)
    off = run_pdr_fused(imu, fixes, PRESET.pdr, live_cfg)
    t0 = int(off.trajectory.t_ns[0])
    start = next(f for f in fixes if f.t_ns == t0)  # it starts at a fix ...
    assert t0 > fixes[0].t_ns + 2_000_000_000  # ... after the walk
    yaw0 = float(euler_ypr_from_matrix(_R(off.trajectory.q_wxyz[0]))[0])
    assert abs(np.degrees(np.angle(np.exp(1j * (yaw0 - _true_yaw(gt, t0)))))) < 8.0
    # without it: the first fix, yaw 0, 90 deg off
    bare = run_pdr_fused(imu, fixes, PRESET.pdr, replace(live_cfg, position_only_start_m=None))
    assert bare.trajectory.t_ns[0] == fixes[0].t_ns
    bare_yaw = float(euler_ypr_from_matrix(_R(bare.trajectory.q_wxyz[0]))[0])
    assert abs(np.degrees(bare_yaw - _true_yaw(gt, fixes[0].t_ns))) > 45
    # live: the same start fix, the same yaw to 0.5 deg, the same committed states to millimetres
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_config=PRESET.pdr, pdr_filter_config=cfg, live=PdrLiveConfig())
    for _ in fed_samples(tracker, imu, fixes):
        tracker.drain_events()
    assert tracker._t0 == start.t_ns and tracker.counts["filter_inits"] == 1
    off_yaw = float(euler_ypr_from_matrix(_R(off.trajectory.q_wxyz[0]))[0])
    live_R = tracker._ahrs_room_at(int(start.t_ns))
    assert abs(np.degrees(float(euler_ypr_from_matrix(live_R)[0]) - off_yaw)) < 0.5
    t_live, x_live = tracker.committed_steps()
    assert len(t_live) > 5
    np.testing.assert_array_equal(t_live, off.step_t_ns[:len(t_live)])
    # live's yaw comes from the buffer's steps when the start fix arrives (the newest still
    # provisional), offline's from the final ones: measured 0.36 deg and 1.7 mm apart
    np.testing.assert_allclose(x_live[:, :2], off.step_state[:len(t_live), :2], atol=5e-3)


def _R(q_wxyz):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q_wxyz)[[1, 2, 3, 0]]).as_matrix()
