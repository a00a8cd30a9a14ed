"""The consider update (``PdrFilterConfig.position_fix_consider_heading``, session 6) runs live:
``fusion.pdr_model.apply_fix`` is the live tracker's fix too, so the committed live states are
``run_pdr_fused``'s with the switch on, to rounding, and differ from the full update's."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fusion.pdr_filter import run_pdr_fused
from tools.live.pdr_tracker import PdrLiveTracker, live_filter_config
from tools.pipeline import ReplayConfig

from test_live_pdr import UNDELAYED, compare, feed, walk


def test_live_pdr_runs_the_consider_update_as_offline():
    cfg = replace(ReplayConfig.preset("handheld").pdr_filter, position_fix_consider_heading=True)
    live_cfg, off_live = live_filter_config(cfg)
    assert live_cfg.position_fix_consider_heading and "position_fix_consider_heading" not in off_live
    imu, gt, fixes = walk("smooth")
    off = run_pdr_fused(imu, fixes, config=live_cfg)
    tracker = PdrLiveTracker(None, None, vlp=False, pdr_filter_config=cfg, live=UNDELAYED)
    feed(tracker, imu, fixes)
    t_live, x_live, t_off, x_off = compare(tracker, off)
    assert len(t_live) >= 11
    np.testing.assert_array_equal(t_live, t_off)
    np.testing.assert_allclose(x_live, x_off, rtol=0, atol=1e-9)
    full = run_pdr_fused(imu, fixes, config=replace(live_cfg, position_fix_consider_heading=False))
    assert np.abs(full.step_state[:len(x_live), 2] - x_live[:, 2]).max() > 1e-4  # dpsi: not a no-op
