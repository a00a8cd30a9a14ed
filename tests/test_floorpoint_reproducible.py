"""``vlp.floorpoint.fit_calibration_free`` gives the same bits on every call (session 11).

Its joint refinement used ``scipy.optimize.least_squares(method="lm")``, which for the same
function, Jacobian and start returned different last bits depending on what memory freed
before the call had held (docs/limits.md "Known limits"); in an ill-conditioned window that moved a
pose by up to 2e-4 m and made replays differ run to run.  The refinement now calls MINPACK
through ``leastsq``.  The case here is such a window: 15 POIs along the room's lower edge,
4 LEDs, most of the 60 amplitudes under the SNR limit (50 for seed 0), so the problem is
nearly singular.  On the session-start code this test failed in 3 of 3 runs (seed 0: 2
different fits).
"""
from __future__ import annotations

import numpy as np

from vlp.floorpoint import fit_calibration_free
from vlp.ranging import LedModel, model_amplitude

LED_XY = np.array([[1.0, 0.5], [1.0, 3.0], [3.2, 0.5], [3.2, 3.0]])
BOUNDS = np.array([[-0.5, -0.5], [4.5, 4.5]])


def _window(seed: int):
    rng = np.random.default_rng(seed)
    model = LedModel("lambertian", np.ones(4), np.full(4, 1.0), np.full(4, 2.6), LED_XY)
    pts = np.column_stack([rng.uniform(-0.4, 4.4, 15), rng.uniform(-0.4, 1.0, 15)])
    d = np.hypot(pts[:, None, 0] - LED_XY[None, :, 0], pts[:, None, 1] - LED_XY[None, :, 1])
    true = LedModel("lambertian", np.ones(4), np.full(4, 0.7), np.full(4, 2.6), LED_XY)
    a = model_amplitude(true, d, rng.uniform(1.5, 3.0, 15))
    sigma = np.full_like(a, 0.07)
    a = np.abs(a + sigma * rng.standard_normal(a.shape))
    return model, a, sigma


def _fit(model, a, sigma):
    fit = fit_calibration_free(model, a, sigma, BOUNDS, shape_init=1.0)
    return (np.asarray(fit.xy_m).tobytes(), np.asarray(fit.log_gain).tobytes(),
            float(fit.shape_fit))


def test_same_bits_whatever_freed_memory_held():
    rng = np.random.default_rng(7)
    for seed in (0, 1, 2):  # seed 0 gave 2 different fits in 12 calls with least_squares
        window = _window(seed)
        results = set()
        for _ in range(30):
            junk = [rng.standard_normal(int(n)) * 1e3 for n in rng.integers(1, 5000, 50)]
            del junk
            results.add(_fit(*window))
        assert len(results) == 1, f"window {seed}: {len(results)} different fits"
