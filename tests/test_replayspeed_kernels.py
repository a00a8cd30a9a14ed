"""Session-9 replay-speed kernels (issue 6): ``vlp.joint_fast._solve_kernel`` (the joint pose
fit's trust-region loop) and ``vlp.spectrum._envelope_kernel`` (the per-solve envelope
re-timing), compiled by numba when it is installed, else run as the same plain-Python source,
against the numpy paths they replace; plus the kernel's Jacobi eigen-decomposition and the
fallbacks (sech model, rank-deficient design, REFREC_JIT=0)."""
from __future__ import annotations

import numpy as np
import pytest

import vlp.joint_fast as jf
import vlp.spectrum as sp
from vlp.joint_kernel import _jacobi_eigh
from datasets.frames import matrix_from_euler_ypr, rotation_error_deg
from vlp.floorpoint import amplitude_weights
from vlp.joint import floor_points_from_pose
from vlp.multipath import FloorCorrection
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import LedModel, model_amplitude
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

ROOM = paper_room()
LED_XY = ROOM.led_positions_m[:, :2]
CAM = paper_camera((640, 360), distortion=(0.05, -0.02, 0.0, 0.0), lever_arm_m=(0.01, 0.04, -0.003))
UV = undistort_pixels(CAM, layout_from_config("paper3x3", 32, CAM.resolution).patch_centers_px)
F_HZ = np.array([101.0, 106.0, 113.0, 120.0])


def _lamb(correction=None):
    return LedModel("lambertian", np.array([1.0, 0.7, 1.2, 0.9]), np.array([1.0, 2.0, 1.5, 3.0]),
                    np.full(4, 2.6), LED_XY, correction=correction)


def _correction(rng):
    return FloorCorrection(np.array([-1.5, -1.5]), 1.0, rng.normal(0.0, 0.05, size=(4, 8, 8)))


def _problem(model, seed, up=True, rel_noise=0.03):
    """A window at a random pose with POI gains, noise and two gross outliers (the fit's input)."""
    rng = np.random.default_rng(seed)
    p, R = pose_from_ypr_deg([rng.uniform(0.6, 3.4), rng.uniform(0.6, 3.0), rng.uniform(0.9, 1.4)],
                             rng.uniform(-180, 180), rng.uniform(-15, 15), rng.uniform(-15, 15))
    pts, hits = floor_points_from_pose(CAM, p, R, UV)
    assert np.all(hits)
    d = np.linalg.norm(pts[:, None, :2] - LED_XY[None], axis=-1)
    a = model_amplitude(model, d, rng.uniform(0.5, 2.0, size=len(UV)))
    if model.correction is not None:
        a = a * np.exp(model.correction.log_factor(pts[:, :2]))
    sigma = rel_noise * a
    a = a * (1.0 + rel_noise * rng.standard_normal(a.shape))
    a.flat[rng.choice(a.size, 2, replace=False)] *= 1.7
    w = amplitude_weights(a, sigma, 2.0)
    up_b = R[2] + rng.normal(0.0, 0.01, 3) if up else None
    prob = jf._Problem(model, np.log(a), w, CAM, UV, None if up_b is None else up_b / np.linalg.norm(up_b), 0.02)
    start_p = p + rng.normal(0.0, 0.15, 3)
    start_R = R @ matrix_from_euler_ypr(*rng.normal(0.0, 0.08, 3))
    return prob, start_p, start_R


def _same(a, b, tol_m=1e-9):
    assert (a is None) == (b is None)
    if a is None:
        return
    assert np.max(np.abs(a.p_m - b.p_m)) < tol_m
    assert rotation_error_deg(a.R_world_from_body, b.R_world_from_body) < 1e-7
    assert b.cost == pytest.approx(a.cost, rel=1e-10, abs=1e-14)
    assert a.converged == b.converged and a.n_eval == b.n_eval
    np.testing.assert_allclose(b.jac, a.jac, rtol=0, atol=1e-9 * np.abs(a.jac).max())


def _kernel_solve(prob, p0, R0, **kw):
    """solve_pose through the compiled kernel, or the kernel's plain-Python source without numba."""
    kernel = jf._jit_solve() or jf._solve_kernel
    defaults = dict(loss="soft_l1", f_scale=3.0, max_nfev=100, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    defaults.update(kw)
    out = jf._solve_jit(kernel, prob, p0, R0, 0.02, 2.58, **defaults)
    return out or None


@pytest.mark.parametrize("corr", [False, True], ids=["lambertian", "multipath"])
@pytest.mark.parametrize("loss", jf.FAST_LOSSES)
def test_joint_kernel_equals_the_numpy_loop(loss, corr):
    rng = np.random.default_rng(7)
    model = _lamb(_correction(rng) if corr else None)
    assert (model.lambertian_terms is None) == corr  # the multipath model takes the general law
    for seed in range(3):
        prob, p0, R0 = _problem(model, 100 + seed, up=seed != 1)
        ref = jf.solve_pose(prob, p0, R0, z_lo=0.02, z_hi=2.58, loss=loss, f_scale=3.0, jit=False)
        assert ref is not None and ref.n_eval > 3  # a real iteration, not the start
        _same(ref, _kernel_solve(prob, p0, R0, loss=loss))


def test_joint_kernel_at_the_bound_with_missed_rays_and_a_small_budget():
    model = _lamb()
    prob, p0, R0 = _problem(model, 5)
    # a start tilted so far that some rays miss the floor (the penalty residual), z at its upper bound
    for tilt in np.linspace(0.8, 2.0, 25):
        R_far = R0 @ matrix_from_euler_ypr(0.0, tilt, 0.0)
        _, _, hits = prob.residuals(np.array([p0[0], p0[1], 2.58]), R_far, False)
        if 2 <= hits.sum() <= len(hits) - 2:
            break
    assert 2 <= hits.sum() <= len(hits) - 2
    for kw in (dict(max_nfev=4), dict(max_nfev=100)):
        ref = jf.solve_pose(prob, np.array([p0[0], p0[1], 2.58]), R_far, z_lo=0.02, z_hi=2.58, jit=False, **kw)
        _same(ref, _kernel_solve(prob, np.array([p0[0], p0[1], 2.58]), R_far, **kw))


def test_joint_kernel_returns_none_on_a_non_finite_start_and_sech_takes_numpy():
    model = _lamb()
    prob, p0, R0 = _problem(model, 9)
    bad = jf._Problem(model, prob.y.copy(), prob.w, CAM, UV, prob.up, 0.02)
    bad.y[0, 0] = np.nan
    assert jf.solve_pose(bad, p0, R0, z_lo=0.02, z_hi=2.58, jit=False) is None
    assert _kernel_solve(bad, p0, R0) is None
    sech = LedModel("sech", np.array([1.0, 0.8, 1.3, 0.9]), np.array([0.5, 0.7, 0.6, 0.9]), np.full(4, 2.6), LED_XY)
    prob_s, p0, R0 = _problem(sech, 11)
    assert jf._kernel_args(prob_s) is None  # not a kernel model: solve_pose runs the numpy loop, bit for bit
    a = jf.solve_pose(prob_s, p0, R0, z_lo=0.02, z_hi=2.58, jit=False)
    b = jf.solve_pose(prob_s, p0, R0, z_lo=0.02, z_hi=2.58)
    assert np.array_equal(a.p_m, b.p_m) and np.array_equal(a.jac, b.jac) and a.cost == b.cost


def test_jacobi_eigh_reconstructs_spd_matrices():
    rng = np.random.default_rng(3)
    lam, Q, W = np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6))
    for _ in range(200):
        B = rng.normal(size=(6, 6)) * np.exp(rng.uniform(-5, 5, 6))
        A = B @ B.T
        _jacobi_eigh(A, lam, Q, W)
        np.testing.assert_allclose(Q @ np.diag(lam) @ Q.T, A, rtol=0, atol=1e-13 * np.abs(A).max())
        np.testing.assert_allclose(Q.T @ Q, np.eye(6), rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.sort(lam), np.linalg.eigvalsh(A), rtol=0, atol=1e-13 * np.abs(A).max())
    D = np.diag([3.0, 1.0, 2.0, 5.0, 4.0, 0.0])  # already diagonal: no rotation, exact
    _jacobi_eigh(D, lam, Q, W)
    assert np.array_equal(lam, np.diag(D)) and np.array_equal(Q, np.eye(6))


def _walking_window(seed, n=50, n_poi=15, jitter_s=2.2e-4):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 50.0 + 3.0
    tau = t + rng.normal(0.0, jitter_s, n)
    s = (tau - tau.mean()) / np.ptp(tau)
    w = 2 * np.pi * F_HZ
    level = rng.uniform(60, 140, n_poi) + np.outer(s, rng.normal(0, 15, n_poi)) + np.outer(s * s, rng.normal(0, 5, n_poi))
    amp = rng.uniform(2, 12, (n_poi, 4))
    x = level.copy()
    for k in range(4):
        env = amp[:, k] * (1.0 + np.outer(s, rng.normal(0, 0.2, n_poi)))
        x += env * np.cos(np.outer(tau, [w[k]] * n_poi) + rng.uniform(0, 2 * np.pi, n_poi))
    return x + rng.normal(0, 0.4, x.shape), t


@pytest.mark.parametrize("prior", [None, 3e-4])
def test_envelope_kernel_equals_the_numpy_path(prior):
    kernel = sp._jit_envelope() or sp._envelope_kernel
    for seed in range(4):
        x, t = _walking_window(seed)
        ref = sp.envelope_timing_offsets(x, t, F_HZ, rounds=3, max_offset_s=0.002, prior_sigma_s=prior, jit=False)
        rcond = np.finfo(float).eps * 50
        status, d = kernel(x, t, 2 * np.pi * F_HZ, 3, 3, 0.002, -1.0 if prior is None else prior, rcond)
        assert status == 1
        assert np.max(np.abs(ref)) > 5e-5  # offsets of the jitter's size, not zeros
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-13)
        np.testing.assert_allclose(sp.envelope_timing_offsets(x, t, F_HZ, prior_sigma_s=prior), ref, rtol=0, atol=1e-13)


def test_envelope_kernel_declines_a_rank_deficient_design():
    x, t = _walking_window(1)
    f = np.array([101.0, 106.0, 106.0, 120.0])  # a repeated frequency: two equal columns
    kernel = sp._jit_envelope() or sp._envelope_kernel
    status, _ = kernel(x, t, 2 * np.pi * f, 3, 3, 0.002, 3e-4, np.finfo(float).eps * 50)
    assert status == -1  # the numpy path (lstsq's cut-off) takes the window, bit for bit
    a = sp.envelope_timing_offsets(x, t, f, prior_sigma_s=3e-4, jit=False)
    assert np.array_equal(sp.envelope_timing_offsets(x, t, f, prior_sigma_s=3e-4), a)


def test_refrec_jit_0_turns_the_kernels_off(monkeypatch):
    monkeypatch.setenv("REFREC_JIT", "0")
    assert jf._jit_solve.__wrapped__() is None
    assert sp._jit_envelope.__wrapped__() is None
