"""Floor edges inside a walking window and the outlier-robust floor pose (vlp.edges)."""
from __future__ import annotations

import numpy as np
import pytest

from vlp.edges import EdgeConfig, fit_floor_steps, robust_floor_pose, step_corrected_tones

FPS = 50.0
N = 50
ALIAS_HZ = np.array([1.0, 6.0, 13.0, 20.0])  # 101, 106, 113, 120 Hz LEDs at 50 fps
AMPS = np.array([30.0, 22.0, 15.0, 9.0])
PHASES = np.array([0.3, -1.1, 2.0, 0.7])


def _poi_signal(albedo: np.ndarray) -> np.ndarray:
    """x(t) = a(t) (E0(t) + sum A_k cos(w_k t + phi_k)): a walking POI over a floor of albedo a(t)."""
    t = np.arange(N) / FPS
    E = 200.0 + 20.0 * t + sum(a * np.cos(2 * np.pi * f * t + p) for a, f, p in zip(AMPS, ALIAS_HZ, PHASES))
    return albedo * E


def test_step_is_found_and_divided_out():
    t = np.arange(N) / FPS
    w = 2 * np.pi * ALIAS_HZ
    step = np.where(np.arange(N) >= 23, 0.5, 1.0)  # white mat -> gray mat at frame 23
    xs = np.column_stack([_poi_signal(np.ones(N)), _poi_signal(step), _poi_signal(np.where(np.arange(N) >= 30, 4.0, 1.0))])
    cfg = EdgeConfig(level_order=1)
    st = fit_floor_steps(xs, t, w, cfg)
    assert list(st.edge) == [False, True, True]
    assert st.index[1] == 23 and st.index[2] == 30
    # the ratio from the step fit iterated on the divided samples (one additive fit: 0.571, 3.10)
    assert st.ratio[1] == pytest.approx(0.5, rel=2e-3)
    assert st.ratio[2] == pytest.approx(4.0, rel=2e-3)
    assert fit_floor_steps(xs, t, w, EdgeConfig(level_order=1, ratio_rounds=1)).ratio[1] == pytest.approx(0.571, abs=2e-3)
    assert st.ratio[0] == pytest.approx(1.0, abs=1e-6)  # no step: nothing to read
    B = step_corrected_tones(xs, t, w, st, cfg)
    a = 2.0 * np.abs(B)
    np.testing.assert_allclose(a[0], AMPS, rtol=1e-9)  # the exact model without a step
    # with the step divided out (and 3 frames each side left out) the amplitudes are the
    # pre-edge floor's up to the POI gain; the uncorrected fit is off by tens of %
    np.testing.assert_allclose(a[1] / a[1, 1] * AMPS[1], AMPS, rtol=2e-3)
    np.testing.assert_allclose(a[2] / a[2, 1] * AMPS[1], AMPS, rtol=2e-3)
    raw = 2.0 * np.abs(step_corrected_tones(xs, t, w, type(st)(st.index, st.ratio, st.snr, np.zeros(3, bool)), cfg))
    assert np.max(np.abs(raw[1] / raw[1, 1] * AMPS[1] / AMPS - 1)) > 0.2


def test_edge_config_validates():
    with pytest.raises(Exception, match="mode"):
        EdgeConfig(mode="split")
    with pytest.raises(Exception, match="level_order"):
        EdgeConfig(level_order=5)


def test_robust_floor_pose_drops_the_outlier_pois():
    from dataclasses import replace

    from datasets.sim import load_scenario
    from datasets.sim.engine import camera_model
    from vlp.config import VlpConfig
    from vlp.estimator import VlpResult
    from vlp.joint import floor_points_from_pose
    from vlp.poi import layout_from_config
    from vlp.pose import solve_pnp, undistort_pixels
    from vlp.synthetic import pose_from_ypr_deg

    cam = camera_model(load_scenario("materials-walk"))
    cfg = VlpConfig(poi_layout="spread:5x3")
    lay = layout_from_config(cfg.poi_layout, cfg.poi_size_px, cam.resolution)
    uv = undistort_pixels(cam, lay.patch_centers_px)
    p, R = pose_from_ypr_deg([2.0, 1.4, 1.15], 180.0, 28.0, 2.0)
    F, hit = floor_points_from_pose(cam, p, R, uv)
    assert hit.all()
    bad = np.array([1, 6, 12])
    Fb = F.copy()
    Fb[bad, :2] += np.array([[0.4, -0.2], [-0.3, 0.3], [0.2, 0.4]])  # POIs whose window crossed an edge
    P = len(F)
    C = np.tile(np.eye(2) * 0.05**2, (P, 1, 1))
    full = solve_pnp(cam, Fb, uv, floor_cov_xy=C, pixel_sigma_px=cfg.pixel_sigma_px, max_rms_px=30.0, undistorted=True)
    assert full is not None and not full.accepted  # the outliers spoil the all-POI pose
    res = VlpResult(0, 0, "paper", np.ones((P, 4)), np.ones((P, 4)), np.zeros((P, 4)), Fb, C, np.ones(P, bool),
                    np.zeros((P, 4)), full.p_m, full.R_world_from_body, full.cov, full.reprojection_rms_px, False)
    out = robust_floor_pose(res, cam, uv, cfg, target_rms_px=10.0, min_pois=8)
    assert out.accepted
    assert set(np.nonzero(~out.poi_valid)[0]) == set(bad)
    np.testing.assert_allclose(out.p_m, p, atol=1e-6)
    np.testing.assert_allclose(out.R_world_from_body, R, atol=1e-6)
    # an accepted result is returned as it is; too few POIs left: unchanged (rejected)
    assert robust_floor_pose(replace(out, accepted=True), cam, uv, cfg) is not None
    assert not robust_floor_pose(res, cam, uv, cfg, target_rms_px=30.0, min_pois=14).accepted
