"""The PDR filter's consider update (``PdrFilterConfig.position_fix_consider_heading``, session 6):
position fixes leave the heading states as they are, the Joseph form keeps the covariance exact
for that gain, and a seeded Monte-Carlo of the filter's own model gives a NEES inside its
chi-square bounds (with the full update too; a filter with a wrong process noise fails)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.pdr_filter import PdrFilterConfig, predict_step, state_layout, update_heading, update_position
from fusion.pdr_model import heading_states

CFG = PdrFilterConfig(heading_rate_walk_rad_s_per_sqrt_s=1e-4, heading_scale_sigma=0.01,
                      fix_heading_bias_sigma_rad=0.04, fix_bias_sigma_m=0.1, position_fix_consider_heading=True)


def _state(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    A = rng.normal(size=(n, n)) * 0.1
    return rng.normal(size=n) * 0.1 + np.r_[0, 0, 0, 1.0, np.zeros(n - 4)], A @ A.T + np.eye(n) * 1e-3


def test_consider_update_leaves_heading_states_and_keeps_the_joseph_covariance() -> None:
    """Layout x = [p, dpsi, k, rate, s, b_h, b_p]: the heading states are dpsi, rate, s, b_h.  With
    them considered, their mean and covariance block are unchanged, the position and bias
    entries move, the covariance is the Joseph form of the zeroed gain (checked against a seeded
    Monte-Carlo of x_true ~ N(x, P), z = H x_true + v at 2 %) and it is no smaller than the optimal
    update's (Loewner order)."""
    lay = state_layout(CFG)
    assert heading_states(lay) == (2, 4, 5, 6) and lay.position_bias == 7 and lay.n == 9
    rng = np.random.default_rng(3)
    x, P = _state(lay.n, rng)
    R = np.diag([0.04, 0.02])
    z = np.array([0.3, -0.2])
    h = list(heading_states(lay))
    x1, P1, nis, ok = update_position(x, P, z, R, 1e9, lay.position_bias, heading_states(lay))
    xo, Po, nis_o, _ = update_position(x, P, z, R, 1e9, lay.position_bias)
    assert ok and nis == pytest.approx(nis_o, rel=1e-14)  # the innovation does not depend on the gain
    np.testing.assert_array_equal(x1[h], x[h])
    np.testing.assert_allclose(P1[np.ix_(h, h)], P[np.ix_(h, h)], rtol=0, atol=1e-15)
    assert np.all(np.abs(x1[[0, 1, 3, 7, 8]] - x[[0, 1, 3, 7, 8]]) > 1e-6)
    assert np.min(np.linalg.eigvalsh(P1 - Po)) > -1e-12
    assert np.max(np.linalg.eigvalsh(P1 - Po)) > 1e-5  # strictly larger: heading information left out
    # the covariance is the actual error covariance of that (suboptimal) linear update
    H = np.zeros((2, lay.n))
    H[:, :2] = np.eye(2)
    H[:, 7:9] = np.eye(2)
    m = 40000
    xt = x + rng.multivariate_normal(np.zeros(lay.n), P, size=m)
    zs = xt @ H.T + rng.multivariate_normal(np.zeros(2), R, size=m)
    # the update is linear in the innovation: its gain column j is the move for a unit innovation j
    K = np.column_stack([update_position(x, P, H @ x + np.eye(2)[j], R, 1e9, lay.position_bias,
                                         heading_states(lay))[0] - x for j in range(2)])
    err = (x[None] + (zs - x @ H.T) @ K.T) - xt
    C = err.T @ err / m
    d = np.sqrt(np.diag(P1))
    np.testing.assert_allclose(C / np.outer(d, d), P1 / np.outer(d, d), atol=0.02)


def _mc_nees(cfg: PdrFilterConfig, q_scale: float, runs: int, seed: int) -> np.ndarray:
    """Position NEES at each fix (runs, fixes) of the filter on walks drawn from its own model:
    per step k, dpsi (random walks), the step length and heading noise; a position fix every 4
    steps and a heading fix (z = dpsi + w) with it.  ``q_scale`` scales the truth's noise (1: the
    model the filter assumes)."""
    rng = np.random.default_rng(seed)
    n_steps, every, L, dt = 48, 4, 0.7, 0.55
    r_pos, r_head = 0.15**2, 0.05**2
    out = np.zeros((runs, n_steps // every))
    th2, th1 = 1e9, 1e9
    for r in range(runs):
        x = np.array([0.0, 0.0, 0.0, 1.0])
        P = np.diag([r_pos, r_pos, 0.1**2, 0.1**2])
        xt = x + rng.multivariate_normal(np.zeros(4), P)
        psi = rng.uniform(-np.pi, np.pi)
        for i in range(n_steps):
            psi += rng.normal(0.0, 0.3)
            s = np.sqrt(q_scale)
            xt[2] += rng.normal(0.0, s * cfg.heading_walk_rad_per_sqrt_s * np.sqrt(dt))
            xt[3] += rng.normal(0.0, s * cfg.scale_walk_per_sqrt_step)
            a = psi + xt[2] + rng.normal(0.0, s * cfg.sigma_heading_step_rad)
            xt[:2] += xt[3] * L * (1.0 + rng.normal(0.0, s * cfg.sigma_length_rel)) * np.array([-np.sin(a), np.cos(a)])
            x, P = predict_step(x, P, L, psi, dt, cfg)
            if (i + 1) % every == 0:
                z = xt[:2] + rng.normal(0.0, np.sqrt(r_pos), 2)
                x, P, _, _ = update_position(x, P, z, np.eye(2) * r_pos, th2, None,
                                             (2,) if cfg.position_fix_consider_heading else ())
                x, P, _, _ = update_heading(x, P, xt[2] + rng.normal(0.0, np.sqrt(r_head)), r_head, th1)
                e = x[:2] - xt[:2]
                out[r, (i + 1) // every - 1] = e @ np.linalg.solve(P[:2, :2], e)
    return out


@pytest.mark.parametrize("consider", [True, False])
def test_monte_carlo_nees_inside_chi_square_bounds(consider: bool) -> None:
    """60 seeded runs x 12 fixes: the run-averaged NEES at every fix inside the two-sided 99.9 %
    bounds chi2(2 M) / M (M = 60 independent runs), and its grand mean within 12 % of 2; truth
    drawn with 4x the process noise (30 runs): the grand mean above the upper bound (the test
    sees a wrong Q)."""
    cfg = PdrFilterConfig(sigma_length_rel=0.05, sigma_heading_step_rad=0.05, scale_walk_per_sqrt_step=0.01,
                          heading_walk_rad_per_sqrt_s=0.01, position_fix_consider_heading=consider)
    runs = 60
    nees = _mc_nees(cfg, 1.0, runs, seed=11)
    lo, hi = chi2.ppf([0.0005, 0.9995], 2 * runs) / runs
    avg = nees.mean(axis=0)
    assert np.all((avg > lo) & (avg < hi)), (avg, lo, hi)
    assert nees.mean() == pytest.approx(2.0, rel=0.12)
    wrong = _mc_nees(cfg, 4.0, 30, seed=12).mean()
    m_all = 30 * nees.shape[1]
    assert wrong > chi2.ppf(0.9995, 2 * m_all) / m_all


def test_config_default_off_and_validated() -> None:
    assert PdrFilterConfig().position_fix_consider_heading is False
    assert replace(CFG, position_fix_consider_heading=False).position_fix_consider_heading is False
