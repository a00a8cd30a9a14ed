"""Session-9 latency paths (issue 3): the PnP refinement in cv2's coordinates (``_refine_cam``)
against the body-coordinate form it replaces, and the two loop kernels (``_refine_kernel``,
``_warm_kernel``, compiled by numba when it is installed, else run as plain Python: the same
source) against the numpy paths, including their fallbacks."""
from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

import vlp.floorpoint as F
import vlp.pose as P
from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator
from vlp.joint import floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames

from floorcases import floor_problem, led_model


def _refine_kernel():
    return P._jit_refine() or P._refine_kernel


def _warm_kernel():
    return F._jit_warm() or F._warm_kernel


def _scene(rng, yaw=45.0, pitch=8.0, roll=-6.0, noise_m=0.02):
    cam = paper_camera((640, 360), lever_arm_m=(0.01, 0.04, -0.003))
    pb, R = pose_from_ypr_deg((1.0, 0.5, 1.15), yaw, pitch, roll)
    uv = P.undistort_pixels(cam, layout_from_config("paper3x3", 32, cam.resolution).patch_centers_px)
    pts, hits = floor_points_from_pose(cam, pb, R, uv)
    assert np.all(hits)
    n = len(pts)
    L = rng.normal(size=(n, 2, 2)) * noise_m
    covF = L @ np.transpose(L, (0, 2, 1)) + np.eye(2) * 1e-4
    noisy = pts.copy()
    noisy[:, :2] += (np.linalg.cholesky(covF) @ rng.standard_normal((n, 2, 1)))[..., 0]
    return cam, pb, R, np.ascontiguousarray(uv), noisy, covF


def _start(rng, p, R, dp=0.05, dth=0.03):
    return p + rng.normal(0.0, dp, 3), R @ Rotation.from_rotvec(rng.normal(0.0, dth, 3)).as_matrix()


def test_camera_coordinate_refinement_equals_the_body_coordinate_form():
    """The same iterates (T orthogonal): pose, covariance and residuals of ``_refine_cam`` equal
    ``_refine`` to rounding for 1, 3 and 10 iterations, from near and far starts (far ones take
    halvings), with and without floor covariances."""
    rng = np.random.default_rng(31)
    moved = 0
    for trial in range(6):
        cam, p, R, uv, pts, covF = _scene(rng, yaw=(45.0, -120.0, 170.0)[trial % 3])
        pr = P.pnp_setup(cam)
        uvf = uv.reshape(-1)
        p0, R0 = _start(rng, p, R, *((0.05, 0.03) if trial % 2 else (0.4, 0.2)))
        for iterations in (1, 3, 10):
            for cf in (covF, None):
                ref = P._refine(pr, p0, R0, pts, uvf, P._terms(pr, p0, R0, pts, uvf), cf, 0.5, iterations)
                A0 = pr.R_cb @ R0.T
                new = P._refine_cam(pr, A0, p0, pts, uvf, P._eval_cam(pr, A0, p0, pts, uvf), cf, 0.5, iterations)
                np.testing.assert_allclose(new[0], ref[0], rtol=0, atol=1e-10)
                np.testing.assert_allclose(new[1], ref[1], rtol=0, atol=1e-10)
                sd = np.sqrt(np.diag(ref[2]))
                np.testing.assert_allclose(new[2] / np.outer(sd, sd), ref[2] / np.outer(sd, sd), rtol=0, atol=1e-9)
                np.testing.assert_allclose(new[3], ref[3], rtol=0, atol=1e-8)
                moved += np.abs(ref[0] - p0).max() > 1e-2
    assert moved > 10  # the refinements did move the poses


def test_refine_kernel_equals_the_numpy_refinement_and_flags_what_it_leaves_to_numpy():
    rng = np.random.default_rng(32)
    kernel = _refine_kernel()
    for trial in range(6):
        cam, p, R, uv, pts, covF = _scene(rng, yaw=(30.0, -75.0, 150.0)[trial % 3], noise_m=0.01 + 0.03 * (trial % 2))
        pr = P.pnp_setup(cam)
        uvf = uv.reshape(-1)
        p0, R0 = _start(rng, p, R, *((0.05, 0.03) if trial % 2 else (0.4, 0.2)))
        A0 = pr.R_cb @ R0.T
        K = pr.K
        for iterations in (1, 3, 10):
            for cf in (covF, None):
                ref = P._refine_cam(pr, A0, p0, pts, uvf, P._eval_cam(pr, A0, p0, pts, uvf), cf, 0.5, iterations)
                out = np.empty(3), np.empty((3, 3)), np.empty((6, 6)), np.empty(len(uvf))
                cfa = np.zeros((0, 2, 2)) if cf is None else np.ascontiguousarray(cf)
                status = kernel(pts, uvf, cfa, 0.25, K[0, 0], K[1, 1], K[0, 2], K[1, 2], pr.R_cb, pr.c_m, A0, p0,
                                iterations, *out)
                assert status == 0
                np.testing.assert_allclose(out[0], ref[0], rtol=0, atol=1e-10)
                np.testing.assert_allclose(out[1].T @ pr.R_cb, ref[1], rtol=0, atol=1e-10)
                sd = np.sqrt(np.diag(ref[2]))
                np.testing.assert_allclose(out[2] / np.outer(sd, sd), ref[2] / np.outer(sd, sd), rtol=0, atol=1e-9)
                np.testing.assert_allclose(out[3], ref[3].reshape(-1), rtol=0, atol=1e-8)
    # the start untouched; a NaN floor covariance: weight 0 for that POI inside the kernel (as _inv2)
    cam, p, R, uv, pts, covF = _scene(rng)
    pr, uvf, K = P.pnp_setup(cam), uv.reshape(-1), P.pnp_setup(cam).K
    A0, p0 = pr.R_cb @ R.T, p.copy()
    A0_copy, p0_copy = A0.copy(), p0.copy()
    bad = covF.copy()
    bad[2] = np.nan
    ref = P._refine_cam(pr, A0, p0, pts, uvf, P._eval_cam(pr, A0, p0, pts, uvf), bad, 1.0, 3)
    out = np.empty(3), np.empty((3, 3)), np.empty((6, 6)), np.empty(len(uvf))
    args = (uvf, bad, 1.0, K[0, 0], K[1, 1], K[0, 2], K[1, 2], pr.R_cb, pr.c_m)
    assert kernel(pts, *args, A0, p0, 3, *out) == 0
    assert np.array_equal(A0, A0_copy) and np.array_equal(p0, p0_copy)
    np.testing.assert_allclose(out[0], ref[0], rtol=0, atol=1e-10)
    # a NaN floor point: residuals not finite at the start -> 2 (solve_pnp tries its other paths);
    # every floor covariance NaN: all weights 0, the information 0, its Cholesky fails -> 1 (the
    # numpy path's LU fallback then raises and the fit carries an infinite covariance, rejected)
    nan_pts = pts.copy()
    nan_pts[4, 0] = np.nan
    assert kernel(nan_pts, *args, A0, p0, 3, *out) == 2
    all_nan = np.full_like(covF, np.nan)
    assert kernel(pts, uvf, all_nan, *args[2:], A0, p0, 3, *out) == 1
    fit = P.solve_pnp(cam, pts, uv, floor_cov_xy=all_nan, undistorted=True, refine_iterations=3)
    assert not fit.accepted and np.all(np.isinf(fit.cov))


def test_solve_pnp_compiled_and_numpy_paths_agree(monkeypatch):
    """``solve_pnp`` with the kernel (compiled or plain) and without it (``_jit_refine`` None,
    as without numba): the same fits to rounding on seeded windows, accepted flags equal."""
    rng = np.random.default_rng(33)
    cases = []
    for trial in range(8):
        cam, p, R, uv, pts, covF = _scene(rng, yaw=rng.uniform(-180.0, 180.0), pitch=rng.uniform(-10, 10),
                                          roll=rng.uniform(-10, 10))
        cases.append((cam, pts, uv, covF if trial % 4 else None))
    kernel = _refine_kernel()
    monkeypatch.setattr(P, "_jit_refine", lambda: kernel)
    fast = [P.solve_pnp(c, pts, uv, floor_cov_xy=cf, undistorted=True, refine_iterations=3, pixel_sigma_px=0.5)
            for c, pts, uv, cf in cases]
    monkeypatch.setattr(P, "_jit_refine", lambda: None)
    slow = [P.solve_pnp(c, pts, uv, floor_cov_xy=cf, undistorted=True, refine_iterations=3, pixel_sigma_px=0.5)
            for c, pts, uv, cf in cases]
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a.p_m, b.p_m, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.R_world_from_body, b.R_world_from_body, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(a.residuals_px, b.residuals_px, rtol=0, atol=1e-8)
        assert a.accepted == b.accepted and abs(a.reprojection_rms_px - b.reprojection_rms_px) < 1e-9
        assert np.allclose(a.cov, a.cov.T, rtol=0, atol=0)


def _fit_pair(monkeypatch, kernel, *args, **kwargs):
    monkeypatch.setattr(F, "_jit_warm", lambda: kernel)
    fast = F.solve_floor_points(*args, **kwargs)
    monkeypatch.setattr(F, "_jit_warm", lambda: None)
    return fast, F.solve_floor_points(*args, **kwargs)


def test_warm_kernel_equals_the_numpy_floor_fit(monkeypatch):
    """Warm starts at, near and a few cm off the solution (one step / rows stopping apart /
    rejected trials), a masked amplitude, a rejected warm start (the grid path) and NaN inputs
    (the numpy path): the same floor fits to rounding."""
    rng = np.random.default_rng(34)
    model = led_model("lambertian")
    bounds = np.array([[0.0, 0.0], [3.5, 3.2]])
    kernel = _warm_kernel()
    status_seen = set()
    for trial in range(16):
        xy, lg, a, sig = floor_problem(model, rng, n_poi=9, rel_noise=0.02)
        off = (0.0, 0.002, 0.02, 0.08)[trial % 4]
        xy0 = xy + rng.normal(0.0, off, xy.shape)
        if trial % 8 == 7:
            xy0[3] += 1.5  # far off: the warm start is rejected
        if trial == 5:
            a = a.copy()
            a[2, 1] = np.nan
        fast, slow = _fit_pair(monkeypatch, kernel, model, a, sig, bounds, xy_init=xy0)
        th, cov, res, cost, valid = np.empty((9, 3)), np.empty((9, 2, 2)), np.empty((9, 4)), np.empty(9), np.empty(9, bool)
        status_seen.add(kernel(np.ascontiguousarray(a), sig, 2.0, np.ascontiguousarray(xy0), model.led_xy_m,
                               *model.lambertian_terms, 12, th, cov, res, cost, valid))
        np.testing.assert_allclose(fast.xy_m, slow.xy_m, rtol=0, atol=1e-10)
        np.testing.assert_allclose(fast.log_gain, slow.log_gain, rtol=0, atol=1e-10)
        np.testing.assert_allclose(fast.cov_xy, slow.cov_xy, rtol=1e-9, atol=1e-16)
        np.testing.assert_allclose(fast.cost, slow.cost, rtol=1e-9, atol=1e-12)
        assert np.array_equal(np.isnan(fast.residuals), np.isnan(slow.residuals))
        np.testing.assert_allclose(np.nan_to_num(fast.residuals), np.nan_to_num(slow.residuals), rtol=0, atol=1e-9)
        assert np.array_equal(fast.valid, slow.valid)
    assert status_seen == {0, 1, 3}
    # two used amplitudes at a POI: not valid, in both paths
    xy, lg, a, sig = floor_problem(model, rng, n_poi=9, rel_noise=0.02)
    sig = sig.copy()
    sig[6, :2] = 10.0 * a[6, :2]
    fast, slow = _fit_pair(monkeypatch, kernel, model, a, sig, bounds, xy_init=xy + 0.001)
    assert not fast.valid[6] and not slow.valid[6] and fast.valid.sum() == 8
    np.testing.assert_allclose(fast.xy_m[fast.valid], slow.xy_m[slow.valid], rtol=0, atol=1e-10)


def test_estimator_windows_equal_on_both_paths(monkeypatch):
    """The bench's receiver over 20 windows: compiled (or plain-Python) kernels vs the numpy
    path, the same poses, covariances and floor points to rounding."""
    room, camera = paper_room(), paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t_ns, frames = render_frames(room, camera, p, R, 50, np.random.default_rng(0), noise_std=1.0)
    cfg = VlpConfig(ranging="nominal", model="lambertian", poi_size_px=32)

    def run(refine, warm):
        monkeypatch.setattr(P, "_jit_refine", refine)
        monkeypatch.setattr(F, "_jit_warm", warm)
        est = VlpEstimator(room, camera, cfg)
        return [r for i in range(70) if (r := est.push(int(t_ns[0] + i * 20_000_000), frames[i % 50])) is not None]

    refine, warm = _refine_kernel(), _warm_kernel()
    fast = run(lambda: refine, lambda: warm)
    slow = run(lambda: None, lambda: None)
    assert len(fast) == len(slow) == 21
    for a, b in zip(fast, slow):
        assert a.accepted and b.accepted
        np.testing.assert_allclose(a.p_m, b.p_m, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-8, atol=1e-16)
        np.testing.assert_allclose(a.floor_points_m, b.floor_points_m, rtol=0, atol=1e-10)
    assert np.abs(fast[-1].p_m - p).max() < 0.3  # (the paper receiver's error here: ~0.14 m)


def test_warm_up_compiles_every_kernel_once_per_process():
    """``vlp.jit.warm_up`` (called by the live VLP stage before its streams start) leaves every
    kernel with a compiled signature when numba is there, and nothing when it is not; the
    second call is the cached result."""
    import importlib.util

    from vlp import floorpoint, joint_fast, pose, spectrum
    from vlp.jit import warm_up

    got = warm_up()
    assert set(got) == {"pnp_refine", "floor_warm", "joint_solve", "envelope_timing"}
    has_numba = importlib.util.find_spec("numba") is not None and os.environ.get("REFREC_JIT", "1") != "0"
    assert all(got.values()) if has_numba else not any(got.values())
    if has_numba:
        for get in (pose._jit_refine, floorpoint._jit_warm, joint_fast._jit_solve, spectrum._jit_envelope):
            assert len(get().signatures) >= 1
    assert warm_up() is got
