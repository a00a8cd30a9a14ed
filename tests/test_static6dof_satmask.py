"""static6dof's _satmask rows: one rendering gives the plain windows bit-identical to
amplitudes_with_common_mode and the saturation-masked ones beside them."""
from __future__ import annotations

from copy import deepcopy

import numpy as np

from datasets.sim import load_scenario
from tools.experiments.common import StaticScene, pose_from_ypr_deg
from tools.experiments.static6dof_methods import amplitudes_plain_and_masked, amplitudes_with_common_mode
from tools.experiments.static6dof_rows import spread_world
from vlp.config import VlpConfig
from vlp.poi import layout_from_config


def test_plain_windows_are_bit_identical_and_the_mask_moves_only_clipping_pois():
    sc = load_scenario("paper-static")
    pose0 = sc.trajectory[0]
    p, R = pose_from_ypr_deg(pose0.position_m, pose0.yaw_deg, pose0.pitch_deg, pose0.roll_deg)
    cfg = VlpConfig(method="joint", poi_layout="spread:5x3", window_frames=100)
    layout = layout_from_config(cfg.poi_layout, cfg.poi_size_px, sc.camera.resolution)
    world, cam = spread_world(sc, layout, np.random.default_rng(0))
    scene = StaticScene(world, R, p, layout)
    rng = np.random.default_rng(7)
    ref = amplitudes_with_common_mode(scene, world.room, cam, cfg, 1, deepcopy(rng), n_sub=2)
    plain, masked = amplitudes_plain_and_masked(scene, world.room, cam, cfg, 1, rng, n_sub=2)
    for x, y in zip(plain, ref):
        np.testing.assert_array_equal(x, y)
    lr = np.log(masked[0] / plain[0])[0]  # (P, K)
    assert np.all(np.isfinite(lr))
    gain = lr.mean(axis=1)
    # leaving out the clipping (brightest) pixels lowers a POI's level: its gain only falls
    assert np.all(gain < 0.005) and np.min(gain) < -0.01
    # between the LEDs of a POI (what the pose fit uses) the mask moves a few percent (6.4 % at most here)
    between = lr - gain[:, None]
    assert 1e-3 < np.max(np.abs(between)) < 0.1
