"""Session-4 fast paths of the VLP pipeline against the formulas they replace (issue 3 latency,
issue 6 replay): the grid start by products, the LM's shrinking working set, the stacked LAPACK
calls, the cached PnP set-up, the inline timing offset, the gather of the POI means, and the
opt-in PnP warm start."""
from __future__ import annotations

import numpy as np
import pytest

from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator
from vlp.floorpoint import (_best_gain_cost, _finish, _grid_gain_cost, _inv3, _lm, _solve3, _stacked,
                            amplitude_weights, grid_start, make_floor_grid, solve_floor_points)
from vlp.intensity import poi_means
from vlp.pose import _refine, _terms, pnp_setup, project_body, solve_pnp
from vlp.poi import layout_from_config
from vlp.ranging import log_model
from vlp.spectrum import timing_offset
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames

from floorcases import floor_problem, led_model

_model = led_model


def _problem(model, rng, n_poi=15, rel_noise=0.03):
    return floor_problem(model, rng, n_poi, rel_noise)[2:]


def _lm_all_rows(model, y, w, theta, iterations):
    """The session-3 LM: every row iterated until all have stopped (numpy.linalg.solve)."""
    M = _stacked(model, y, w, theta)
    N = np.matmul(M.transpose(0, 2, 1), M)
    cost = N[:, 3, 3]
    lam = np.full(len(theta), 1e-3)
    done = np.zeros(len(theta), dtype=bool)
    eye = np.eye(3)
    for _ in range(iterations):
        diag = np.diagonal(N, axis1=1, axis2=2)[:, :3]
        A = N[:, :3, :3] + (lam[:, None] * diag + 1e-12 * (diag.max(axis=1, keepdims=True) + 1.0))[..., None] * eye
        trial = theta - np.linalg.solve(A, N[:, :3, 3:])[..., 0]
        M2 = _stacked(model, y, w, trial)
        N2 = np.matmul(M2.transpose(0, 2, 1), M2)
        cost2 = N2[:, 3, 3]
        better = (cost2 <= cost) & ~done
        done |= np.abs(cost - cost2) <= 1e-3 + 1e-9 * cost
        theta = np.where(better[:, None], trial, theta)
        M = np.where(better[:, None, None], M2, M)
        N = np.where(better[:, None, None], N2, N)
        cost = N[:, 3, 3]
        lam = np.where(better, lam * 0.2, lam * 10.0)
        if done.all():
            break
    return theta, M[..., 3], M[..., :3], cost, N[:, :3, :3]


@pytest.mark.parametrize("kind", ["lambertian", "sech"])
def test_grid_cost_by_products_equals_the_direct_sums_and_picks_the_same_starts(kind):
    rng = np.random.default_rng(7)
    model = _model(kind)
    grid = make_floor_grid(model, np.array([[0.0, 0.0], [3.5, 3.2]]))
    for _ in range(5):
        a, sig = _problem(model, rng)
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        lg_ref, cost_ref = _best_gain_cost(grid.log_amplitude[None], y, w)
        lg, cost = _grid_gain_cost(grid, y, w)
        scale = cost_ref.max()
        assert np.max(np.abs(cost - cost_ref)) <= 1e-11 * scale
        assert np.max(np.abs(lg - lg_ref)) <= 1e-11
        xy, lgb, cb = grid_start(model, y, w, None, grid, n_best=3)
        best = np.argsort(cost_ref, axis=1)[:, :3]  # no ties on noisy data
        assert np.array_equal(xy, grid.points_m[best])
        np.testing.assert_allclose(cb, np.take_along_axis(cost_ref, best, axis=1), rtol=1e-9, atol=1e-9 * scale)


@pytest.mark.parametrize("kind", ["lambertian", "sech"])
def test_lm_with_a_shrinking_working_set_equals_iterating_every_row(kind):
    rng = np.random.default_rng(11)
    model = _model(kind)
    for trial in range(4):
        a, sig = _problem(model, rng, n_poi=45)
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        theta0 = np.column_stack([rng.uniform([0.3, 0.3], [3.2, 3.0], (45, 2)), rng.normal(0.0, 1.0, 45)])
        got = _lm(model, y, w, theta0.copy(), 12)
        ref = _lm_all_rows(model, y, w, theta0.copy(), 12)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12)
        assert not np.array_equal(got[0], theta0)  # the rows did move


def test_stacked_lapack_calls_equal_numpy_linalg_and_singular_rows_are_invalid():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((9, 3, 3))
    A = X @ X.transpose(0, 2, 1) + 0.1 * np.eye(3)
    b = rng.standard_normal((9, 3, 1))
    assert np.array_equal(_solve3(A, b), np.linalg.solve(A, b))
    assert np.array_equal(_inv3(A), np.linalg.inv(A))
    A[4] = 0.0  # singular: NaN instead of an exception
    assert np.all(np.isnan(_inv3(A)[4])) and np.all(np.isfinite(np.delete(_inv3(A), 4, axis=0)))
    # _finish: that POI is invalid with an infinite covariance, the others are numpy's inverse
    model = _model()
    w = np.ones((9, 4))
    theta = np.column_stack([rng.uniform(0.5, 3.0, (9, 2)), np.zeros(9)])
    fit = _finish(model, np.ones((9, 4)), w, theta, np.zeros((9, 4)), None, np.zeros(9), JtJ=A)
    assert not fit.valid[4] and np.all(np.isinf(fit.cov_xy[4]))
    keep = np.arange(9) != 4
    assert fit.valid[keep].all()
    assert np.array_equal(fit.cov_xy[keep], np.linalg.inv(A[keep])[:, :2, :2])


def test_solve_floor_points_recovers_noiseless_points_on_the_grid_path():
    rng = np.random.default_rng(5)
    model = _model()
    xy = rng.uniform([0.4, 0.4], [3.0, 2.8], (15, 2))
    d = np.linalg.norm(xy[:, None, :] - model.led_xy_m, axis=-1)
    a = np.exp(0.3 + log_model(model, d))
    fit = solve_floor_points(model, a, 1e-3 * a, np.array([[0.0, 0.0], [3.5, 3.2]]))
    assert fit.valid.all()
    np.testing.assert_allclose(fit.xy_m, xy, atol=1e-6)
    np.testing.assert_allclose(fit.log_gain, 0.3, atol=1e-6)


@pytest.fixture(scope="module")
def scene():
    """One second of a static pose (50 frames, repeated periodically by the tests), 320 x 180."""
    rng = np.random.default_rng(0)
    room, camera = paper_room(), paper_camera((320, 180))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t_ns, frames = render_frames(room, camera, p, R, 50, rng, noise_std=1.0)
    return room, camera, p, R, t_ns, frames


def test_estimator_inline_timing_offset_and_cached_setup_equal_the_public_functions(scene):
    """The estimator's per-frame offset (inline ``_timing_offset_one``) equals ``timing_offset``
    on the same window, and its solve (cached ``pnp_setup``, no B copies) equals the stateless
    ``estimate_from_amplitudes`` path of ``solve_pnp`` without a set-up, bit for bit (the offset
    to rounding: BLAS dot products may round by memory alignment)."""
    room, camera, p, R, t_ns, frames = scene
    est = VlpEstimator(room, camera, VlpConfig(ranging="nominal", model="lambertian"))
    k = len(est._freqs)
    for i in range(60):
        x = est._intensities(frames[i % 50])
        expected = None
        if est._sdft.full:
            t_s = (int(t_ns[0] + i * 20_000_000) - est._t0_ns) * 1e-9
            expected = float(timing_offset(x[None], np.array([t_s]), est._sdft.spectrum()[:, :k], est._freqs,
                                           est._sdft.mean())[0])
            expected = min(max(expected, -2e-3), 2e-3)
        res = est.push_intensities(int(t_ns[0] + i * 20_000_000), x)
        if expected is not None:
            assert abs(est.last_timing_offset_s - expected) <= 1e-12 * max(abs(expected), 1e-9)
    assert res is not None and res.accepted
    fl = res.floor
    ref = solve_pnp(camera, fl.points_m, est.pixels_undist_px, floor_cov_xy=fl.cov_xy, pixel_sigma_px=0.25,
                    undistorted=True, refine_iterations=3)
    assert np.array_equal(ref.p_m, res.p_m) and np.array_equal(ref.cov, res.cov)
    assert np.linalg.norm(res.p_m - p) < 0.3


def test_poi_means_gather_equals_patch_slices():
    rng = np.random.default_rng(2)
    layout = layout_from_config("spread:5x3", 32, (640, 360))
    frame = rng.integers(0, 256, (360, 640), dtype=np.uint8)
    lut = np.linspace(0.0, 1.0, 256) ** 2.2
    from vlp.intensity import patch_index

    fast = poi_means(frame, layout, lut, patch_index(layout, 640))
    ref = np.array([lut[frame[v0:v1, u0:u1]].mean() for (v0, v1), (u0, u1) in zip(layout.rows, layout.cols)])
    np.testing.assert_allclose(fast, ref, rtol=1e-14, atol=0)


def test_pnp_warm_start_converges_to_the_frozen_weight_optimum_and_falls_back_to_sqpnp():
    rng = np.random.default_rng(4)
    camera = paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.2, 0.8, 1.2], 30.0)
    pts = np.column_stack([rng.uniform(0.2, 2.2, (12, 2)), np.zeros(12)])
    uv = project_body(camera, p, R, pts)
    pts_noisy = pts + np.column_stack([rng.normal(0.0, 0.01, (12, 2)), np.zeros(12)])
    cov_f = np.tile(np.diag([1e-4, 1e-4]), (12, 1, 1))
    cold = solve_pnp(camera, pts_noisy, uv, floor_cov_xy=cov_f, undistorted=True, refine_iterations=3)
    # a start far below the floor: not converged / camera not above it -> the SQPNP path, bit for bit
    bad_p = np.array([5.0, -4.0, -2.0])
    fallback = solve_pnp(camera, pts_noisy, uv, floor_cov_xy=cov_f, undistorted=True, refine_iterations=3,
                         start=(bad_p, R), setup=pnp_setup(camera))
    assert np.array_equal(fallback.p_m, cold.p_m) and np.array_equal(fallback.cov, cold.cov)
    # from the cold solution: one more converged refinement, weights frozen at that start
    warm = solve_pnp(camera, pts_noisy, uv, floor_cov_xy=cov_f, undistorted=True, refine_iterations=3,
                     start=(cold.p_m, cold.R_world_from_body))
    pr = pnp_setup(camera)
    uvf = np.ascontiguousarray(uv).reshape(-1)
    status: list = []
    p_ref, R_ref, cov_ref, _ = _refine(pr, cold.p_m, cold.R_world_from_body, pts_noisy, uvf,
                                       _terms(pr, cold.p_m, cold.R_world_from_body, pts_noisy, uvf), cov_f, 1.0, 3,
                                       status)
    assert status == [True] and warm.accepted
    assert np.array_equal(warm.p_m, p_ref) and np.array_equal(warm.cov, cov_ref)
    sigma = np.sqrt(np.diag(cold.cov)[:3])
    assert np.all(np.abs(warm.p_m - cold.p_m) < 0.2 * sigma)
    assert np.linalg.norm(warm.p_m - p) < 0.05


def test_estimator_pnp_warm_start_first_window_equal_later_ones_close(scene):
    room, camera, p, R, t_ns, frames = scene
    cfg = VlpConfig(ranging="nominal", model="lambertian")
    cold, warm = VlpEstimator(room, camera, cfg), VlpEstimator(room, camera, cfg, pnp_warm_start=True)
    pairs = []
    for i in range(56):
        a = cold.push(int(t_ns[0] + i * 20_000_000), frames[i % 50])
        b = warm.push(int(t_ns[0] + i * 20_000_000), frames[i % 50])
        if a is not None:
            pairs.append((a, b))
    assert len(pairs) == 7 and all(a.accepted and b.accepted for a, b in pairs)
    assert np.array_equal(pairs[0][0].p_m, pairs[0][1].p_m)  # no previous pose yet: the same solve
    for a, b in pairs[1:]:
        sigma = np.sqrt(np.diag(a.cov)[:3])
        assert np.all(np.abs(a.p_m - b.p_m) < 0.4 * sigma)
        s = np.sqrt(np.diag(a.cov))
        # the warm path re-weights at the previous solution: measured 0.19-0.29 sigma, 0.11-0.16
        assert np.all(np.abs(b.cov - a.cov) <= 0.25 * np.outer(s, s))
