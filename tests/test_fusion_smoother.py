"""The offline RTS smoother (estimator ``smoothed``) on a simulated walk."""
from __future__ import annotations

import numpy as np

from datasets.records import ImuModel
from fusion.config import FusionConfig, InitConfig
from fusion.smoother import run_smoothed
from fusion.synthetic import pose_fixes, simulate_walk

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)


def test_smoother_beats_the_filter_and_agrees_at_the_end():
    rng = np.random.default_rng(41)
    imu, gt = simulate_walk(15.0, imu_model=MODEL, rng=rng, accel_bias_m_s2=(0.03, -0.02, 0.01))
    fixes = pose_fixes(gt, 1.0, sigma_p_m=0.1, sigma_theta_rad=0.02, rng=rng)
    sm, fl = run_smoothed(imu, MODEL, fixes, FusionConfig(init=InitConfig(sigma_p_m=0.1)))
    assert len(sm) == len(fl) == len(imu)
    idx = np.searchsorted(gt.t_ns, sm.t_ns)
    e_s = np.linalg.norm(sm.p_m - gt.p_m[idx], axis=1)
    e_f = np.linalg.norm(fl.p_m - gt.p_m[idx], axis=1)
    # measured: p90 0.104 m smoothed vs 0.318 m filtered
    assert np.percentile(e_s, 90) < 0.13
    assert np.percentile(e_s, 90) < 0.5 * np.percentile(e_f, 90)
    # the last node has no future data: smoothed == filtered there
    np.testing.assert_allclose(sm.p_m[-1], fl.p_m[-1], atol=0)
    np.testing.assert_allclose(sm.cov_p[-1], fl.cov_p[-1], atol=0)
    # smoothing never increases the covariance
    tr_s = np.trace(sm.cov_p, axis1=1, axis2=2)
    tr_f = np.trace(fl.cov_p, axis1=1, axis2=2)
    assert np.all(tr_s <= tr_f * (1 + 1e-9))
    assert np.all(np.linalg.eigvalsh(sm.cov_p) > 0)
