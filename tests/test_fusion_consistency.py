"""Statistical consistency: Monte-Carlo average NEES inside its 95% chi-square bounds."""
from __future__ import annotations

import numpy as np

from datasets.records import ImuModel
from fusion.consistency import monte_carlo_nees, nees, nees_bounds

MODEL = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)


def test_nees_bounds_and_values():
    lo, hi = nees_bounds(1, 3)
    # chi-square quantiles with 3 dof (tables: 0.2158, 9.3484)
    np.testing.assert_allclose([lo, hi], [0.215795, 9.348404], rtol=1e-5)
    lo20, hi20 = nees_bounds(20, 3)  # average of 20 runs: chi2(60) / 20
    np.testing.assert_allclose([lo20 * 20, hi20 * 20], [40.4817, 83.2977], rtol=1e-5)
    e = np.array([[1.0, 2.0, 0.0]])
    P = np.array([np.diag([1.0, 4.0, 1.0])])
    np.testing.assert_allclose(nees(e, P), [2.0], rtol=1e-12)


def test_monte_carlo_nees_inside_chi_square_bounds_on_simulated_walks():
    result = monte_carlo_nees(12, 10.0, np.random.default_rng(2024), imu_model=MODEL,
                              eval_every_s=1.0)
    lo, hi = result.bounds
    assert result.dof == 9
    assert result.nees.shape == (12, 10)
    # the average over runs at each evaluation time (10 times, 1 s apart) ...
    assert result.fraction_inside >= 0.9
    # ... and over all times and runs (chi-square with 12 * 10 * 9 dof)
    lo_all, hi_all = nees_bounds(12 * 10, 9)
    assert lo_all < float(result.nees.mean()) < hi_all
    assert 0.5 * 9 < float(result.average.min()) and float(result.average.max()) < 2.0 * 9
