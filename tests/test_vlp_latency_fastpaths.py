"""Session-8 latency fast paths (issue 3) against straightforward references of the same maths:
the POI gather by strided views, the warm-started floor fit (shared geometry, scalar damping,
whole-array updates, the finiteness shortcut), the PnP Jacobian about the body origin, the
finiteness helper, the written-out amplitudes, and the estimator end to end."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator, grid_patches, poi_grid_view, window_amplitudes
from vlp.floorpoint import _lambertian_terms, _lm, _stacked, amplitude_weights, solve_floor_points
from vlp.intensity import linearisation_lut, patch_index, poi_means
from vlp.poi import layout_from_config, make_layout
from vlp.pose import _all_finite, _terms, pnp_setup, project_body, solve_pnp
from vlp.ranging import log_model
from vlp.spectrum import AmplitudeCorrection, amplitude_noise, amplitudes
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg, render_frames

from floorcases import floor_problem, led_model


# --- POI gather ---------------------------------------------------------------------------

@pytest.mark.parametrize("layout,size,res", [("paper3x3", 32, (640, 360)), ("paper3x3", 16, (1920, 1080)),
                                             ("spread:5x3", 32, (640, 360)), ("paper3x3", 1, (320, 240)),
                                             ("paper3x3", 64, (640, 360))])
def test_grid_view_gathers_the_same_pixels_as_patch_index(layout, size, res):
    lay = layout_from_config(layout, size, res)
    grid = poi_grid_view(lay, *res)
    assert grid is not None
    rng = np.random.default_rng(1)
    for dtype, top in ((np.uint8, 256), (np.uint16, 65536)):
        frame = rng.integers(0, top, (res[1], res[0]), dtype=dtype)
        assert np.array_equal(grid_patches(frame, grid), np.ravel(frame).take(patch_index(lay, res[0])))


def test_grid_view_rejects_layouts_it_cannot_address():
    res = (640, 360)
    lay = layout_from_config("paper3x3", 32, res)
    assert poi_grid_view(lay, *res) == (51, 3, 100, 32, 51, 3, 100, 32)
    # uneven rounded pitches, reordered POIs, a subset that is not a full grid, a frame too small
    assert poi_grid_view(layout_from_config("grid:4", 8, (640, 480)), 640, 480) is None
    assert poi_grid_view(lay.subset(np.array([1, 0, 2, 3, 4, 5, 6, 7, 8])), *res) is None
    assert poi_grid_view(lay.subset(np.array([0, 1, 2, 3, 4])), *res) is None
    assert poi_grid_view(lay, 640, 282) is None  # the last band ends at row 283
    assert poi_grid_view(layout_from_config("paper3x3", 256, res), *res) is None  # clipped, overlapping
    assert poi_grid_view(lay, 640, 283) == (51, 3, 100, 32, 51, 3, 100, 32)
    assert poi_grid_view(make_layout(np.array([[100.0, 100.0]]), 32, res), *res) == (84, 1, 32, 32, 84, 1, 32, 32)


def test_estimator_intensities_equal_poi_means_bit_for_bit():
    camera = paper_camera((640, 360))
    rng = np.random.default_rng(5)
    for cfg in (VlpConfig(ranging="nominal", model="lambertian", poi_size_px=32),
                VlpConfig(ranging="nominal", model="lambertian", poi_size_px=16, poi_layout="grid:4"),
                VlpConfig(ranging="nominal", model="lambertian", poi_layout="spread:5x3")):
        est = VlpEstimator(paper_room(), camera, cfg)
        frame = rng.integers(0, 256, (360, 640), dtype=np.uint8)
        lut = linearisation_lut(8, camera.tone_curve)
        ref = poi_means(frame, est.layout, lut, patch_index(est.layout, 640))
        assert np.array_equal(est._intensities(frame), ref)
        # a non-contiguous frame and a 16-bit frame take the general gather: the same values
        assert np.array_equal(est._intensities(np.asfortranarray(frame)), ref)
    est16 = VlpEstimator(paper_room(), camera, VlpConfig(ranging="nominal", model="lambertian"))
    f16 = rng.integers(0, 65536, (360, 640), dtype=np.uint16)
    ref16 = poi_means(f16, est16.layout, linearisation_lut(16, camera.tone_curve), patch_index(est16.layout, 640))
    assert np.array_equal(est16._intensities(f16), ref16)


# --- floor points ---------------------------------------------------------------------------

def _reference_floor(model, a, sig, xy0, iterations=12, min_snr=2.0):
    """The warm-started eq. (9) fit written plainly, one POI at a time: closed-form gain at the
    start, the ~3 sigma acceptance test, Levenberg-Marquardt with numpy.linalg.solve, covariance
    by numpy.linalg.inv.  Returns (xy, log gain, cov_xy, valid, cost, iterations per POI, whether
    any trial was rejected) or None (start rejected)."""
    w = amplitude_weights(a, sig, min_snr)
    y = np.log(np.maximum(a, 1e-300))
    used = (w > 0).sum(axis=1)

    def res_jac(i, th):
        diff = th[:2] - model.led_xy_m
        d = np.sqrt(np.sum(diff**2, axis=1))
        c, half_m3, h2 = _lambertian_terms(model)
        q = d**2 + h2
        r = w[i] * (y[i] - th[2] - (c - half_m3 * np.log(q)))
        J = np.column_stack([(w[i] * 2.0 * half_m3 / q)[:, None] * diff, -w[i]])
        return r, J

    lg0 = np.array([np.sum(w[i]**2 * (y[i] - log_model(model, np.linalg.norm(xy0[i] - model.led_xy_m, axis=1))))
                    / max(np.sum(w[i]**2), 1e-300) for i in range(len(a))])
    c0 = np.array([np.sum(res_jac(i, np.r_[xy0[i], lg0[i]])[0]**2) for i in range(len(a))])
    if not np.all(c0 <= 9.0 * np.maximum(used, 1)):
        return None
    out, iters, rejected = [], [], False
    for i in range(len(a)):
        th = np.r_[xy0[i], lg0[i]]
        r, J = res_jac(i, th)
        cost, lam = float(r @ r), 1e-3
        for it in range(iterations):
            JtJ = J.T @ J
            diag = np.diag(JtJ)
            trial = th - np.linalg.solve(JtJ + np.diag(lam * diag + 1e-12 * (diag.max() + 1.0)), J.T @ r)
            r2, J2 = res_jac(i, trial)
            cost2 = float(r2 @ r2)
            stop = abs(cost - cost2) <= 1e-3 + 1e-9 * cost
            if cost2 <= cost:
                th, r, J, cost, lam = trial, r2, J2, cost2, lam * 0.2
            else:
                lam *= 10.0
                rejected = True
            if stop:
                break
        iters.append(it + 1)
        try:
            cov = np.linalg.inv(J.T @ J)[:2, :2]
        except np.linalg.LinAlgError:
            cov = np.full((2, 2), np.inf)
        out.append((th, cov, used[i] >= 3 and np.all(np.isfinite(cov)), cost))
    return (np.array([o[0][:2] for o in out]), np.array([o[0][2] for o in out]), np.array([o[1] for o in out]),
            np.array([o[2] for o in out]), np.array([o[3] for o in out]), np.array(iters), rejected)


def test_warm_floor_fit_equals_the_plain_reference_and_scipy():
    rng = np.random.default_rng(21)
    model = led_model("lambertian")
    bounds = np.array([[0.0, 0.0], [3.5, 3.2]])
    seen = set()
    for trial in range(16):
        xy, lg, a, sig = floor_problem(model, rng, n_poi=9, rel_noise=0.02)
        # warm starts from right at the solution (one LM step, every row stops at once) to a few
        # cm off (several steps, rows stopping at different iterations, rejected trials)
        off = (0.0, 0.002, 0.02, 0.05)[trial % 4]
        xy0 = xy + rng.normal(0.0, off, xy.shape)
        if off == 0.0:  # the previous window's solution of the same amplitudes (the bench's case)
            xy0 = solve_floor_points(model, a, sig, bounds).xy_m
        ref = _reference_floor(model, a, sig, xy0)
        fit = solve_floor_points(model, a, sig, bounds, xy_init=xy0)
        if ref is None:  # the start is rejected: the cold path (grid starts), tested elsewhere
            continue
        xy_r, lg_r, cov_r, valid_r, cost_r, iters, rejected = ref
        # (a start at the optimum leaves "cost2 <= cost" to rounding: a kept or a dropped step of
        # ~1e-9 m; a wrong Jacobian or damping is off by mm)
        np.testing.assert_allclose(fit.xy_m, xy_r, rtol=0, atol=1e-8)
        np.testing.assert_allclose(fit.log_gain, lg_r, rtol=0, atol=1e-8)
        np.testing.assert_allclose(fit.cov_xy, cov_r, rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(fit.cost, cost_r, rtol=1e-8, atol=1e-9)
        assert np.array_equal(fit.valid, valid_r)
        seen.add("all stop at once" if iters.max() == 1 else "rows stop apart" if iters.min() < iters.max() else "")
        seen.add("rejected trial" if rejected else "")
        # the LM's stopping rule leaves each POI within its tolerance of the optimum
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        for i in range(len(a)):
            if not fit.valid[i]:
                continue
            sol = least_squares(lambda th: _stacked(model, y[i:i + 1], w[i:i + 1], th[None])[0, :, 3],
                                np.r_[xy_r[i], lg_r[i]], method="lm", xtol=1e-14, ftol=1e-14)
            assert fit.cost[i] - 2.0 * sol.cost <= 1e-3 + 1e-9 * fit.cost[i]
            assert np.linalg.norm(fit.xy_m[i] - sol.x[:2]) <= 3.0 * np.sqrt(np.trace(fit.cov_xy[i])) * 0.1
    assert {"all stop at once", "rows stop apart"} <= seen


def test_lm_from_far_starts_with_rejected_trials_equals_the_plain_reference():
    """``_lm``'s scalar damping until the first update and its whole-array update when every
    row improved, on starts far enough for rejected trials and rows stopping apart."""
    rng = np.random.default_rng(13)
    model = led_model("lambertian")
    rejected_seen = 0
    for trial in range(3):
        xy, lg, a, sig = floor_problem(model, rng, n_poi=12, rel_noise=0.02)
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        theta0 = np.column_stack([xy + rng.normal(0.0, 0.4, xy.shape), lg + rng.normal(0.0, 1.0, len(lg))])
        theta, r, J, cost, JtJ = _lm(model, y, w, theta0, 12)
        for i in range(len(a)):
            th = theta0[i].copy()
            M = _stacked(model, y[i:i + 1], w[i:i + 1], th[None])[0]
            c, lam = float(M[:, 3] @ M[:, 3]), 1e-3
            for _ in range(12):
                JtJi, g = M[:, :3].T @ M[:, :3], M[:, :3].T @ M[:, 3]
                diag = np.diag(JtJi)
                tr = th - np.linalg.solve(JtJi + np.diag(lam * diag + 1e-12 * (diag.max() + 1.0)), g)
                M2 = _stacked(model, y[i:i + 1], w[i:i + 1], tr[None])[0]
                c2 = float(M2[:, 3] @ M2[:, 3])
                stop = abs(c - c2) <= 1e-3 + 1e-9 * c
                if c2 <= c:
                    th, M, c, lam = tr, M2, c2, lam * 0.2
                else:
                    lam, rejected_seen = lam * 10.0, rejected_seen + 1
                if stop:
                    break
            np.testing.assert_allclose(theta[i], th, rtol=0, atol=1e-9)
            np.testing.assert_allclose(cost[i], c, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(JtJ[i], M[:, :3].T @ M[:, :3], rtol=1e-9)
    assert rejected_seen > 0


def test_warm_floor_fit_marks_degenerate_pois_invalid():
    rng = np.random.default_rng(8)
    model = led_model("lambertian")
    bounds = np.array([[0.0, 0.0], [3.5, 3.2]])
    xy, lg, a, sig = floor_problem(model, rng, n_poi=9, rel_noise=0.01)
    sig[2, :2] = 10.0 * a[2, :2]  # POI 2: two LEDs below min_snr -> 2 used amplitudes, invalid
    fit = solve_floor_points(model, a, sig, bounds, xy_init=xy)
    ref = _reference_floor(model, a, sig, xy)
    assert ref is not None
    assert not fit.valid[2] and np.array_equal(fit.valid, ref[3])
    assert fit.valid[np.arange(9) != 2].all()
    # a NaN start: the warm test fails (NaN cost); the cold path keeps the NaN start's NaN row
    # (argmin prefers NaN, as at the session start): the finiteness check must mark it invalid
    xy_nan = xy.copy()
    xy_nan[4] = np.nan
    cold = solve_floor_points(model, a, sig, bounds, xy_init=xy_nan)
    assert np.isnan(cold.xy_m[4]).all() and np.isinf(cold.cov_xy[4]).all()
    assert np.array_equal(cold.valid, (np.arange(9) != 2) & (np.arange(9) != 4))
    np.testing.assert_allclose(cold.xy_m[np.arange(9) != 4], fit.xy_m[np.arange(9) != 4], atol=1e-6)


# --- PnP ------------------------------------------------------------------------------------

def _terms_world_origin(pr, p, R, Pw, uv_flat):
    """The session-start Jacobian: points rotated about the world origin, t = -R_cw p - c, and
    the [R_cw p]_x R_cb block in T."""
    import cv2
    A = pr.R_cb @ R.T
    Ap = A @ p
    img, jac = cv2.projectPoints(Pw @ A.T, np.zeros(3), -pr.c_m - Ap, pr.K, None)
    T = pr.T_template.copy()
    T[3:, :3] = -A
    T[3:, 3:] = (Ap @ pr.neg_skew_R_cb).reshape(3, 3)
    return np.column_stack([jac[:, :6] @ T, img.reshape(-1) - uv_flat])


def test_pnp_jacobian_about_the_body_origin_equals_the_world_origin_form_and_finite_differences():
    from vlp.pose import so3_exp
    rng = np.random.default_rng(3)
    cam = paper_camera((640, 360), lever_arm_m=(0.02, -0.03, 0.005))
    pr = pnp_setup(cam)
    for k in range(5):
        p, R = pose_from_ypr_deg([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(0.8, 2.0)],
                                 rng.uniform(-180, 180), rng.uniform(-10, 10), rng.uniform(-10, 10))
        Pw = np.column_stack([p[:2] + rng.uniform(-0.6, 0.6, (9, 2)), np.zeros(9)])
        uv = project_body(cam, p, R, Pw) + rng.normal(0.0, 2.0, (9, 2))
        uvf = uv.reshape(-1)
        Jr = _terms(pr, p, R, Pw, uvf)
        ref = _terms_world_origin(pr, p, R, Pw, uvf)
        scale = np.abs(ref).max(axis=0)
        assert np.all(np.abs(Jr - ref) <= 1e-12 * scale * max(1.0, np.linalg.norm(p)))
        e = 1e-6
        for j in range(6):
            d = np.zeros(6)
            d[j] = e
            rp = _terms(pr, p + d[:3], R @ so3_exp(d[3:]), Pw, uvf)[:, 6]
            rm = _terms(pr, p - d[:3], R @ so3_exp(-d[3:]), Pw, uvf)[:, 6]
            np.testing.assert_allclose((rp - rm) / (2 * e), Jr[:, j], rtol=1e-6, atol=1e-6 * scale[j])


def test_all_finite_matches_isfinite_including_overflowing_sums():
    a = np.full((6, 6), 1e308)  # finite entries whose sum would overflow
    assert _all_finite(a) and np.isfinite(a).all()
    for bad in (np.nan, np.inf, -np.inf):
        b = np.eye(6)
        b[2, 3] = bad
        assert not _all_finite(b)
    c = np.eye(6)
    c[0, 0], c[1, 1] = np.inf, -np.inf  # inf - inf: NaN sum, still rejected
    assert not _all_finite(c)
    assert _all_finite(np.eye(6))


def test_solve_pnp_on_random_scenes_recovers_the_pose_and_zero_weights_a_nan_floor_covariance():
    rng = np.random.default_rng(12)
    cam = paper_camera((640, 360))
    for k in range(4):
        p, R = pose_from_ypr_deg([1.0 + k * 0.3, 0.5, 1.15], 30.0 * k)
        Pw = np.column_stack([rng.uniform(0.2, 2.4, (9, 2)), np.zeros(9)])
        uv = project_body(cam, p, R, Pw)
        fit = solve_pnp(cam, Pw, uv, floor_cov_xy=np.tile(1e-6 * np.eye(2), (9, 1, 1)), undistorted=True,
                        setup=pnp_setup(cam))
        assert fit.accepted and np.linalg.norm(fit.p_m - p) < 1e-6
        assert np.abs(fit.R_world_from_body - R).max() < 1e-6
    covF = np.tile(1e-6 * np.eye(2), (9, 1, 1))
    covF[0] = np.nan  # weight 0 for that POI (vlp.pose._inv2): the others still solve it
    fit = solve_pnp(cam, Pw, uv, floor_cov_xy=covF, undistorted=True)
    assert fit.accepted and np.linalg.norm(fit.p_m - p) < 1e-6


# --- spectrum to amplitudes, end to end -----------------------------------------------------

def test_window_amplitudes_equal_the_spectrum_functions():
    rng = np.random.default_rng(4)
    B = rng.standard_normal((9, 8)) + 1j * rng.standard_normal((9, 8))
    B[0, 0], B[1, 2] = 0.0, -1.0 + 0.0j
    corr = AmplitudeCorrection(rng.uniform(0.5, 1.0, 4))
    amp, sig, ph = window_amplitudes(B, 4, corr)
    assert np.array_equal(amp, amplitudes(B[:, :4], corr))
    assert np.array_equal(sig, amplitude_noise(B[:, 4:], corr))
    assert np.array_equal(ph, np.angle(B[:, :4]))


class _ReferenceEstimator(VlpEstimator):
    """POI means by ``vlp.intensity.poi_means`` with the index gather (the general path)."""

    def _intensities(self, frame):
        return poi_means(frame, self.layout, linearisation_lut(8, self.camera.tone_curve),
                         patch_index(self.layout, self.camera.width))


def test_estimator_fast_paths_give_the_general_paths_estimates():
    rng = np.random.default_rng(0)
    room, camera = paper_room(), paper_camera((640, 360))
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0)
    t_ns, frames = render_frames(room, camera, p, R, 50, rng, noise_std=1.0)
    cfg = VlpConfig(ranging="nominal", model="lambertian", poi_size_px=32)
    fast, ref = VlpEstimator(room, camera, cfg), _ReferenceEstimator(room, camera, cfg)
    n = 0
    for i in range(70):
        a = fast.push(int(t_ns[0] + i * 20_000_000), frames[i % 50])
        b = ref.push(int(t_ns[0] + i * 20_000_000), frames[i % 50])
        assert (a is None) == (b is None)
        if a is None:
            continue
        n += 1
        assert a.accepted and b.accepted
        assert np.array_equal(a.p_m, b.p_m) and np.array_equal(a.cov, b.cov)
        assert np.array_equal(a.floor_points_m, b.floor_points_m)
        assert np.linalg.norm(a.p_m - p) < 0.3
    assert n == 21
