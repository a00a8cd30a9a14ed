"""Session 6 additions to tools.real_pdr_eval: the waypoint lag and the noise floor of the metric."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pdr.waypoint_score import perfect_pdr_floor, rigid_align_2d, segment_residuals, waypoint_noise_bounds
from tools.real_pdr_eval import HEADLINE_METHOD, WAYPOINT_LAG_S, _Walk, evaluate_indoor_competition, noise_floor

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
COMPETITION = DATA / "indoor-location-competition-20"


def _random_polyline(rng: np.random.Generator, n: int, step_m: float = 6.0) -> np.ndarray:
    angles = np.cumsum(rng.uniform(-2.0, 2.0, n - 1))
    return np.vstack([np.zeros((1, 2)), np.cumsum(step_m * np.column_stack([np.cos(angles), np.sin(angles)]), axis=0)])


def test_rigid_alignment_residual_sum_has_the_least_squares_expectation():
    # Points x, observations y = x + N(0, s^2 I): after the least-squares rigid fit (3 parameters)
    # E[sum |residual|^2] = s^2 (2n - 3).  A fit that is not least squares leaves more.
    rng = np.random.default_rng(3)
    x = _random_polyline(rng, 6)
    s, draws = 0.5, 4000
    total = 0.0
    for _ in range(draws):
        y = x + rng.normal(0.0, s, x.shape)
        R, t = rigid_align_2d(x, y)
        total += np.sum((x @ R.T + t - y) ** 2)
    assert total / draws == pytest.approx(s * s * (2 * len(x) - 3), rel=0.03)  # relative s.e. 0.0075


def test_waypoint_noise_bounds_recover_the_waypoint_sigma():
    rng = np.random.default_rng(4)
    sigma, tau = 0.5, 0.6
    walks = [_random_polyline(rng, 40) for _ in range(40)]
    t_ns = np.arange(40, dtype=np.int64) * 5_000_000_000

    def residuals(pdr_segment_noise: float, scale: float = 1.0) -> list[np.ndarray]:
        out = []
        for w in walks:
            d = np.diff(w, axis=0) * scale + rng.normal(0.0, pdr_segment_noise, (len(w) - 1, 2))
            track = np.vstack([w[:1], w[:1] + np.cumsum(d, axis=0)])  # PDR positions at the waypoint times
            out.append(segment_residuals(t_ns, track, t_ns, w + rng.normal(0.0, sigma, w.shape)))
        return out

    # A perfect PDR: both bounds are sigma (the alignment absorbs 3 of 80 coordinates per walk).
    b = waypoint_noise_bounds(residuals(0.0))
    assert b["n_segments"] == 40 * 39 and b["n_pairs"] == 40 * 38
    assert b["lower_m"] == pytest.approx(sigma, rel=0.06) and b["upper_m"] == pytest.approx(sigma, rel=0.06)
    # Independent PDR segment errors (tau per axis): the lower bound stays sigma, the upper one is
    # sqrt(sigma^2 + tau^2 / 2).
    b = waypoint_noise_bounds(residuals(tau))
    assert b["lower_m"] == pytest.approx(sigma, rel=0.08)
    assert b["upper_m"] == pytest.approx(np.sqrt(sigma**2 + tau**2 / 2), rel=0.06)
    # A persisting PDR error (a 10 % length scale) makes consecutive segment errors correlate:
    # the lower bound falls below sigma (it is a bound, not an estimate, then).
    assert waypoint_noise_bounds(residuals(0.0, scale=1.1))["lower_m"] < 0.9 * sigma


def test_perfect_pdr_floor_closed_form_and_seeding():
    # One long straight trace of 200 waypoints 10 m apart: the residuals are nearly N(0, s^2 I)
    # with 3 of 400 coordinates absorbed, so the mean error is s sqrt(pi / 2) sqrt(1 - 3 / 400)
    # over a surveyed distance of about 1990 m.
    w = np.column_stack([np.arange(200) * 10.0, np.zeros(200)])
    f = perfect_pdr_floor([w], 0.5, np.random.default_rng(5), reps=50)
    expected = 100.0 * 0.5 * np.sqrt(np.pi / 2) * np.sqrt(1 - 3 / 400) / 1990.0
    assert f["all_median_pct"] == pytest.approx(expected, rel=0.02)
    assert f["all_median_p5_pct"] < f["all_median_pct"] < f["all_median_p95_pct"]
    assert perfect_pdr_floor([w], 0.0, np.random.default_rng(5), reps=3)["all_median_pct"] < 1e-12
    a = perfect_pdr_floor([w, w[:50]], 0.3, np.random.default_rng(6), reps=5, tune_mask=np.array([True, False]))
    b = perfect_pdr_floor([w, w[:50]], 0.3, np.random.default_rng(6), reps=5, tune_mask=np.array([True, False]))
    assert a == b and a["tune_median_pct"] < a["test_median_pct"]  # same seed, same figures; the shorter trace scores worse


def test_waypoint_lag_moves_the_tap_times():
    # An L-shaped walk (10 steps of 0.5 m along +x, then 10 along +y, one step each 0.5 s) and
    # waypoints at its positions tapped 0.6 s early: with waypoint_lag_s = 0.6 the error is zero,
    # without it positive (a corner: the alignment cannot absorb a time shift).
    t_ns = np.arange(21, dtype=np.int64) * 500_000_000
    heading = np.r_[np.full(10, -np.pi / 2), np.zeros(10)]  # (-sin psi, cos psi) = +x, then +y
    track = np.vstack([np.zeros((1, 2)), np.cumsum(0.5 * np.column_stack([-np.sin(heading), np.cos(heading)]), axis=0)])
    at = np.array([0, 4, 10, 14, 20])
    trace = SimpleNamespace(waypoints=SimpleNamespace(t_ns=t_ns[at] - 600_000_000, p_m=np.column_stack([track[at] + [3.0, -2.0], np.zeros(5)])))
    run = SimpleNamespace(trajectory=SimpleNamespace(t_ns=t_ns), log=SimpleNamespace(heading_rad=heading), steps=np.zeros(20))
    walk = _Walk("L", trace, run, np.ones(20))
    assert walk.score(np.full(20, 0.5), 0.6)["error_pct"] < 1e-9
    assert walk.score(np.full(20, 0.5))["error_pct"] > 0.5


@pytest.mark.skipif(not COMPETITION.is_dir(), reason=f"../shared/data not present: {COMPETITION}")
def test_real_walks_lag_and_noise_floor_figures():
    base = evaluate_indoor_competition(DATA)
    lagged = evaluate_indoor_competition(DATA, method=HEADLINE_METHOD, waypoint_lag_s=WAYPOINT_LAG_S)
    assert lagged["waypoint_lag_s"] == WAYPOINT_LAG_S == 0.6 and base["waypoint_lag_s"] == 0.0
    split = np.array([f["split"] for f in base["traces"].values()])
    pct = {k: np.array([f["error_pct"] for f in r["traces"].values()]) for k, r in (("base", base), ("lag", lagged))}
    # Measured (session 6): the lag helps the tune half and hurts the held-out one, so it is not used.
    assert (lagged["median_error_pct"], lagged["tune_median_error_pct"], lagged["test_median_error_pct"]) == pytest.approx(
        (3.92, 2.98, 4.33), abs=0.01)
    assert pct["lag"][split == "tune"].mean() < pct["base"][split == "tune"].mean() - 0.05
    assert pct["lag"][split == "test"].mean() > pct["base"][split == "test"].mean() + 0.05
    floor = noise_floor(base, reps=100)
    b = floor["bounds"]
    assert (b["n_segments"], b["n_pairs"]) == (72, 57)
    assert (b["lower_m"], b["upper_m"]) == pytest.approx((0.51, 0.72), abs=0.005)
    # A perfect PDR would score 1.9-2.6 % on these waypoints: the 3 % target is close to the floor.
    assert floor["floor_lower"]["all_median_pct"] == pytest.approx(1.86, abs=0.06)
    assert floor["floor_upper"]["all_median_pct"] == pytest.approx(2.63, abs=0.08)
