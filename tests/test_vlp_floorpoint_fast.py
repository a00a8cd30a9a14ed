"""vlp.floorpoint hot path (issue 3 latency): the written-out Lambertian residuals / Jacobian and
the fused batched Levenberg-Marquardt against plain per-POI references of the same formulas."""
from __future__ import annotations

import numpy as np

from vlp.floorpoint import (_lambertian_terms, _lm, _stacked, amplitude_weights, make_floor_grid,
                            solve_floor_points)
from vlp.ranging import dlog_dxy, log_model, nominal_lambertian_model, uniform_model
from vlp.synthetic import paper_room

from floorcases import floor_problem, led_model

_model = led_model
_problem = floor_problem


def _plain_residuals(model, y, w, theta):
    """Per POI: r_k = w_k (y_k - log g - log A_k(|xy - xy_k|)), J = d r / d(x, y, log g)."""
    r, J = np.zeros(w.shape), np.zeros(w.shape + (3,))
    for i, (x, yy, lg) in enumerate(theta):
        diff = np.array([x, yy]) - model.led_xy_m
        d = np.sqrt(np.sum(diff**2, axis=1))
        r[i] = w[i] * (y[i] - lg - log_model(model, d))
        J[i, :, :2] = -w[i][:, None] * dlog_dxy(model, diff, d, np.array([x, yy]))
        J[i, :, 2] = -w[i]
    return r, J


def _plain_lm(model, y, w, theta, iterations):
    """The LM of vlp.floorpoint one POI at a time (numpy.linalg.solve per 3 x 3 system)."""
    out, costs, iters = theta.copy(), np.zeros(len(theta)), np.zeros(len(theta), int)
    for i in range(len(theta)):
        th = theta[i].copy()
        r, J = _plain_residuals(model, y[i:i + 1], w[i:i + 1], th[None])
        cost, lam = float(np.sum(r**2)), 1e-3
        for it in range(iterations):
            JtJ, g = J[0].T @ J[0], J[0].T @ r[0]
            diag = np.diag(JtJ)
            A = JtJ + np.diag(lam * diag + 1e-12 * (diag.max() + 1.0))
            trial = th - np.linalg.solve(A, g)
            r2, J2 = _plain_residuals(model, y[i:i + 1], w[i:i + 1], trial[None])
            cost2 = float(np.sum(r2**2))
            done = abs(cost - cost2) <= 1e-3 + 1e-9 * cost
            if cost2 <= cost:
                th, r, J, cost, lam = trial, r2, J2, cost2, lam * 0.2
            else:
                lam *= 10.0
            if done:
                iters[i] = it + 1
                break
        out[i], costs[i] = th, cost
    return out, costs, iters


def test_stacked_lambertian_equals_generic_formulas_and_finite_differences():
    rng = np.random.default_rng(3)
    for kind in ("lambertian", "sech"):
        model = _model(kind)
        xy, lg, a, sig = _problem(model, rng)
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        theta = np.column_stack([xy + rng.normal(0, 0.2, xy.shape), lg + 0.1])
        M = _stacked(model, y, w, theta)
        r, J = _plain_residuals(model, y, w, theta)
        np.testing.assert_allclose(M[..., 3], r, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(M[..., :3], J, rtol=1e-11, atol=1e-12)
        # central differences of r in each parameter
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1e-6
            fd = (_stacked(model, y, w, theta + e)[..., 3] - _stacked(model, y, w, theta - e)[..., 3]) / 2e-6
            np.testing.assert_allclose(M[..., j], fd, rtol=1e-6, atol=1e-6 * np.abs(M[..., j]).max())
    assert _lambertian_terms(_model("sech")) is None


def test_lambertian_terms_reproduce_log_model():
    model = _model()
    c, half_m3, h2 = _lambertian_terms(model)
    d = np.array([[0.0, 0.5, 1.7, 3.2]])
    np.testing.assert_allclose(c - half_m3 * np.log(d * d + h2), log_model(model, d), rtol=0, atol=1e-13)


def test_batched_lm_equals_per_poi_reference():
    rng = np.random.default_rng(7)
    for kind in ("lambertian", "sech"):
        model = _model(kind)
        xy, lg, a, sig = _problem(model, rng, n_poi=12)
        w = amplitude_weights(a, sig, 2.0)
        y = np.log(a)
        theta0 = np.column_stack([xy + rng.normal(0, 0.3, xy.shape), np.zeros(len(xy))])
        theta, r, J, cost, JtJ = _lm(model, y, w, theta0, 12)
        ref, ref_cost, ref_iters = _plain_lm(model, y, w, theta0, 12)
        assert np.all(ref_iters >= 2)  # the references really iterated
        np.testing.assert_allclose(theta, ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cost, ref_cost, rtol=1e-9, atol=1e-12)
        # the returned r, J, J^T J are those at the returned point
        r_ref, J_ref = _plain_residuals(model, y, w, theta)
        np.testing.assert_allclose(r, r_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(JtJ, np.einsum("pki,pkj->pij", J_ref, J_ref), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(cost, np.sum(r_ref**2, axis=1), rtol=1e-10, atol=1e-12)


def test_solve_floor_points_covariance_and_recovery_noiseless():
    """Noiseless nominal paper room: every floor point to 1e-7 m, cov = (J^T J)^-1 xy block, and
    the warm start returns the same points as the grid start."""
    rng = np.random.default_rng(11)
    room = paper_room()
    model = nominal_lambertian_model(room)
    xy, lg, a, sig = _problem(model, rng, rel_noise=0.0)
    sig = np.full(a.shape, 1e-3 * a.min())
    bounds = room.floor_bounds_m
    grid = make_floor_grid(model, bounds)
    cold = solve_floor_points(model, a, sig, bounds, grid=grid)
    warm = solve_floor_points(model, a, sig, bounds, grid=grid, xy_init=xy + 0.01)
    for fit in (cold, warm):
        assert np.all(fit.valid)
        np.testing.assert_allclose(fit.xy_m, xy, rtol=0, atol=1e-7)
        np.testing.assert_allclose(fit.log_gain, lg, rtol=0, atol=1e-7)
        _, J = _plain_residuals(model, np.log(a), amplitude_weights(a, sig, 2.0),
                                np.column_stack([fit.xy_m, fit.log_gain]))
        cov_ref = np.linalg.inv(np.einsum("pki,pkj->pij", J, J))[:, :2, :2]
        np.testing.assert_allclose(fit.cov_xy, cov_ref, rtol=1e-8)
    # the calibration-free model (uniform sech) goes through the generic path
    sech = uniform_model(room, "sech", 0.6)
    d = np.linalg.norm(xy[:, None, :] - sech.led_xy_m, axis=-1)
    a2 = np.exp(lg[:, None] + log_model(sech, d))
    fit = solve_floor_points(sech, a2, np.full(a2.shape, 1e-3 * a2.min()), bounds)
    np.testing.assert_allclose(fit.xy_m, xy, rtol=0, atol=1e-7)
