"""vlp.joint's per-LED common-mode noise (issue 3): the closed-form nuisance projection against
the dense generalised least squares with Sigma = D + sum_k s_k^2 1_k 1_k^T, the fit absorbing a
per-LED factor, and the sub-window estimate of s_k against seeded synthetic windows."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.joint import common_mode_from_subwindows, common_mode_nuisance, fit_joint, floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, model_amplitude
from vlp.synthetic import paper_camera, pose_from_ypr_deg


def _dense_gls(e: np.ndarray, w: np.ndarray, s: np.ndarray):
    """min over lg of (e - lg 1^T)^T Sigma^-1 (e - lg 1^T), Sigma dense over the used (w > 0)
    entries, e flattened row-major (index i K + k); the BLUP of the offsets c_k = s_k^2 1_k^T
    Sigma^-1 (e - lg); returns (cost, lg, c)."""
    P, K = e.shape
    used = (w > 0).ravel()
    var = np.where(w > 0, 1.0 / np.where(w > 0, w, 1.0) ** 2, 0.0).ravel()
    ones = [np.tile(np.eye(K)[k], P) for k in range(K)]  # 1_k: the entries of LED k
    Sig = np.diag(var) + sum(s[k] ** 2 * np.outer(ones[k], ones[k]) for k in range(K))
    Sig = Sig[np.ix_(used, used)]
    Si = np.linalg.inv(Sig)
    G = np.kron(np.eye(P), np.ones((K, 1)))[used]  # d e_ik / d lg_i
    ev = e.ravel()[used]
    lg = np.linalg.solve(G.T @ Si @ G, G.T @ Si @ ev)
    res = ev - G @ lg
    c = np.array([s[k] ** 2 * ones[k][used] @ Si @ res for k in range(K)])
    return float(res @ Si @ res), lg, c


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_common_mode_nuisance_equals_the_dense_sigma_inverse(seed):
    rng = np.random.default_rng(seed)
    P, K = 6, 4
    e = rng.normal(0.0, 0.2, (P, K))
    w = rng.uniform(5.0, 60.0, (P, K))
    w[1, 2] = 0.0  # an amplitude below min_snr: no information
    s = np.array([0.02, 0.1, 0.005, 0.05])
    lg, c = common_mode_nuisance(e, w * w, 1.0 / s ** 2)
    r = np.concatenate([(w * (e - lg[:, None] - c[None, :])).ravel(), c / s])
    cost, lg_d, c_d = _dense_gls(e, w, s)
    np.testing.assert_allclose(r @ r, cost, rtol=1e-10)
    np.testing.assert_allclose(lg, lg_d, atol=1e-12)
    np.testing.assert_allclose(c, c_d, atol=1e-12)
    # and the correlation matters: the diagonal-only GLS (s -> 0) gives another cost
    lg0 = ((w * w) * e).sum(1) / (w * w).sum(1)
    cost0 = float(np.sum((w * (e - lg0[:, None])) ** 2))
    assert cost0 > 1.05 * cost


def _scene():
    cam = paper_camera((640, 360))
    uv = undistort_pixels(cam, layout_from_config("spread:5x3", 16, cam.resolution).patch_centers_px)
    led_xy = np.array([[1.0, 0.5], [1.0, 3.0], [3.2, 0.5], [3.2, 3.0]])
    model = LedModel("lambertian", np.array([1.0, 0.9, 1.1, 0.95]), np.array([0.8, 1.0, 1.2, 0.9]),
                     np.full(4, 2.6), led_xy)
    p, R = pose_from_ypr_deg([1.9, 1.4, 1.15], 30.0, 4.0, -3.0)
    pts, hits = floor_points_from_pose(cam, p, R, uv)
    assert hits.all()
    d = np.linalg.norm(pts[:, None, :2] - led_xy[None], axis=-1)
    amp = model_amplitude(model, d) * np.linspace(0.7, 1.3, len(uv))[:, None]
    return model, cam, uv, p, R, amp


def test_fit_joint_common_mode_absorbs_a_per_led_factor():
    """Noise-free amplitudes with LED k scaled by (1 + n_k): with the common mode modelled the
    pose comes back to < 1 mm / 0.01 deg and c_k = log(1 + n_k) (up to a shift shared with the
    gains); with independent weights the same factors move the pose by centimetres."""
    model, cam, uv, p, R, amp = _scene()
    factor = np.array([1.06, 0.95, 1.0, 1.04])
    a = amp * factor[None, :]
    sigma = 0.01 * a
    kw = dict(loss="linear", n_starts=1)
    jf = fit_joint(model, a, sigma, cam, uv, [(p, R)], common_mode_rel=1.0, **kw)
    assert jf is not None and jf.success
    assert np.linalg.norm(jf.p_m - p) < 1e-3
    ang = np.degrees(np.arccos(np.clip((np.trace(jf.R_world_from_body.T @ R) - 1) / 2, -1, 1)))
    assert ang < 0.01
    # gains and offsets trade one common shift; the differences between LEDs are exact
    dc = jf.led_common_log - np.log(factor)
    np.testing.assert_allclose(dc - dc.mean(), 0.0, atol=1e-4)
    plain = fit_joint(model, a, sigma, cam, uv, [(p, R)], **kw)
    assert plain.led_common_log is None
    assert np.linalg.norm(plain.p_m - p) > 10 * max(np.linalg.norm(jf.p_m - p), 1e-4)
    assert np.linalg.norm(plain.p_m - p) > 0.01
    # the covariance includes the offsets: larger than the independent-noise one on every axis
    assert np.all(np.diag(jf.cov) > np.diag(plain.cov))
    with pytest.raises(ConfigError):
        fit_joint(model, a, sigma, cam, uv, [(p, R)], common_mode_rel=-0.1, **kw)


def test_common_mode_from_subwindows_recovers_the_seeded_common_std():
    """Synthetic sub-windows: log A_mik = log A_ik + f_mk + eps_mik, f ~ N(0, s_sub_k^2) common
    to the POIs, eps ~ N(0, rel_ik^2) independent with rel the noise-bin sigma; the mean estimate
    of s_k^2 over 700 seeded windows (M = 8) is s_sub_k^2 / M (within 8 % per LED, 3 % pooled)
    for each pooling whose assumption holds, and 0 common mode gives ~0 (the independent part is
    subtracted)."""
    rng = np.random.default_rng(7)
    M, P, K, W = 8, 15, 4, 700
    A = rng.uniform(50.0, 400.0, (P, K))
    rel = rng.uniform(0.005, 0.03, (P, K)) * np.array([0.3, 1.0, 1.5, 2.0])  # LEDs differ in noise
    r_med = np.median(rel ** 2, axis=0) ** 0.5
    s_led = np.array([0.01, 0.02, 0.015, 0.03])
    # rtol: per LED M - 1 = 7 degrees of freedom per window, ~2 % sampling std of the mean; pooled ~1 %
    cases = (("none", s_led, 0.08), ("equal", np.full(K, 0.02), 0.03), ("noise", 0.8 * r_med, 0.03),
             ("equal", np.zeros(K), None))
    for pool, s_true, rtol in cases:
        est2 = np.empty((W, K))
        for i in range(W):
            f = rng.normal(0.0, 1.0, (M, 1, K)) * s_true
            a = A * np.exp(f + rng.normal(0.0, 1.0, (M, P, K)) * rel)
            est2[i] = common_mode_from_subwindows(a, rel * a, pool=pool) ** 2
        want = s_true ** 2 / M
        if s_true.max() > 0:
            np.testing.assert_allclose(est2.mean(axis=0), want, rtol=rtol, err_msg=pool)
        else:
            # clipped at 0, so positive on average, but far below any real common mode
            assert est2.mean() < 0.05 * (s_led ** 2).mean() / M
    with pytest.raises(ConfigError):
        common_mode_from_subwindows(a, rel * a, pool="median")


def test_cov_log_sigma_extra_is_the_sandwich_over_the_left_out_errors():
    """Extra log-amplitude errors proportional to the weights' own (alpha s / A): the true noise
    is (1 + alpha^2) times the weighted one, so the sandwich covariance is exactly (1 + alpha^2)
    times the plain one and the estimate is unchanged."""
    model, cam, uv, p, R, amp = _scene()
    sigma = 0.01 * amp + 0.002 * amp.max()
    alpha = 1.5
    kw = dict(loss="linear", n_starts=1)
    plain = fit_joint(model, amp, sigma, cam, uv, [(p, R)], **kw)
    sand = fit_joint(model, amp, sigma, cam, uv, [(p, R)], cov_log_sigma_extra=alpha * sigma / amp, **kw)
    np.testing.assert_allclose(sand.p_m, plain.p_m, atol=1e-12)
    np.testing.assert_allclose(sand.cov, (1 + alpha ** 2) * plain.cov, rtol=1e-6,
                               atol=1e-9 * np.abs(plain.cov).max())
    # with the common mode as well: the extra only adds (Loewner order)
    cm = fit_joint(model, amp, sigma, cam, uv, [(p, R)], common_mode_rel=0.02, **kw)
    cm_x = fit_joint(model, amp, sigma, cam, uv, [(p, R)], common_mode_rel=0.02, cov_log_sigma_extra=0.05, **kw)
    assert np.linalg.eigvalsh(cm_x.cov - cm.cov).min() > 0
