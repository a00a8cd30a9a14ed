"""Weinberg step length and the online calibration of its constant."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from pdr.config import StepLengthConfig
from pdr.length import KEstimate, StepLengthModel, fit_k, update_k, weinberg_length, weinberg_root
from pdr.steps import StepEvents


def make_steps(p2p: np.ndarray, t0_ns: int = 0) -> StepEvents:
    n = len(p2p)
    t = t0_ns + (np.arange(1, n + 1) * 550_000_000).astype(np.int64)
    return StepEvents(t_ns=t, start_t_ns=t - 550_000_000, accel_peak_to_peak=np.asarray(p2p, float),
                      accel_max_m_s2=10.0 + np.asarray(p2p) / 2, accel_min_m_s2=10.0 - np.asarray(p2p) / 2)


def test_weinberg_closed_form():
    # K (a_max - a_min)^(1/4): 16^(1/4) = 2, 81^(1/4) = 3.
    np.testing.assert_allclose(weinberg_length(np.array([16.0, 81.0, 0.0]), 0.3), [0.6, 0.9, 0.0], rtol=1e-15)
    np.testing.assert_allclose(weinberg_length(np.array([16.0, 81.0]), 0.3, 0.7, 0.8), [0.7, 0.8])
    assert weinberg_root(np.array([-1.0]))[0] == 0.0


def test_single_update_is_the_scalar_kalman_formula():
    cfg = StepLengthConfig(weinberg_k=0.4, k_sigma=0.1, reference_sigma_m=0.2, reference_sigma_fraction=0.0)
    h, d = 10.0, 4.5
    res = update_k(KEstimate(0.4, 0.01), d, h, cfg)
    s = h * h * 0.01 + 0.04
    gain = 0.01 * h / s
    assert res.accepted
    assert res.estimate.k == pytest.approx(0.4 + gain * (d - 0.4 * h), rel=1e-14)
    assert res.estimate.var == pytest.approx((1 - gain * h) * 0.01, rel=1e-14)
    assert res.nis == pytest.approx((d - 4.0) ** 2 / s, rel=1e-14)


def test_online_calibration_recovers_k():
    rng = np.random.default_rng(42)
    k_true = 0.43
    model = StepLengthModel(StepLengthConfig(weinberg_k=0.30, k_sigma=0.2, reference_sigma_m=0.1, reference_sigma_fraction=0.0))
    for _ in range(60):  # 60 reference distances, e.g. VLP fixes ~2 steps apart
        steps = make_steps(rng.uniform(3.0, 12.0, size=rng.integers(1, 4)))
        true_distance = float(np.sum(k_true * weinberg_root(steps.accel_peak_to_peak)))
        model.update(true_distance + 0.1 * rng.standard_normal(), steps)
    assert model.k == pytest.approx(k_true, abs=0.005)
    # The variance shrinks to what 60 references of 0.1 m noise allow: sigma_K ~ 0.1 / sqrt(sum h^2).
    assert np.sqrt(model.estimate.var) < 0.005
    # A 3-sigma gate rejects ~0.3 % of good references: at most one of 60 here.
    assert model.estimate.n_updates + model.estimate.n_rejected == 60 and model.estimate.n_rejected <= 1
    # The calibrated lengths follow.
    steps = make_steps(np.array([16.0]))
    assert model.lengths(steps)[0] == pytest.approx(2 * model.k)


def test_gate_rejects_an_outlier_reference():
    rng = np.random.default_rng(3)
    model = StepLengthModel(StepLengthConfig(weinberg_k=0.40, k_sigma=0.05))
    for _ in range(20):
        steps = make_steps(rng.uniform(4.0, 10.0, size=3))
        model.update(float(np.sum(0.40 * weinberg_root(steps.accel_peak_to_peak))), steps)
    k_before = model.k
    steps = make_steps(np.array([8.0, 8.0, 8.0]))
    outlier = model.update(6.0, steps)  # 6 m in three steps
    assert not outlier.accepted
    assert outlier.nis > 9.0
    assert model.k == k_before
    assert model.estimate.n_rejected == 1


def test_batch_fit_is_least_squares():
    h = np.array([10.0, 20.0, 30.0])
    d = 0.45 * h + np.array([0.1, -0.2, 0.05])
    k = fit_k(d, h)
    # Normal equation: derivative of sum (d - k h)^2 vanishes.
    assert abs(np.sum((d - k * h) * h)) < 1e-12


def test_config_validation():
    with pytest.raises(ConfigError, match="weinberg_k"):
        StepLengthConfig(weinberg_k=-1.0)
    with pytest.raises(ConfigError, match="max_length_m"):
        StepLengthConfig(min_length_m=1.0, max_length_m=0.5)
