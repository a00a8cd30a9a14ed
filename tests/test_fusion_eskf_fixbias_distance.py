"""Fix bias that decorrelates with the distance moved (``FixBiasConfig.correlation_distance_m``):
closed forms of the discrete Gauss-Markov step with a speed-driven rate, the rest case equal to
the time-only model, the stationary variance, config validation and the pass-through to the
filter."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from fusion.config import FixBiasConfig, FusionConfig
from fusion.eskf import fix_bias_model
from fusion.propagation import FixBiasModel, ProcessNoise, propagate_with_transition
from fusion.state import AUGMENTED_DIM, DBFIX, ERROR_DIM, FilterState, NominalState

NOISE = ProcessNoise(1.6e-3, 1.2e-4, 3e-4, 2e-5)
G = np.array([0.0, 0.0, -9.80665])


def _state(v_m_s, b0, rng):
    R = Rotation.from_rotvec([0.0, 0.0, 0.7]).as_matrix()
    nom = NominalState(0, np.array([1.0, 2.0, 0.3]), np.asarray(v_m_s, dtype=float), R,
                       np.zeros(3), np.zeros(3), np.asarray(b0, dtype=float))
    A = rng.normal(size=(AUGMENTED_DIM, AUGMENTED_DIM))
    return FilterState(nom, A @ A.T / AUGMENTED_DIM + np.eye(AUGMENTED_DIM) * 1e-3)


def test_decay_rate_adds_speed_over_distance():
    m = FixBiasModel(0.1, 20.0, (0, 1), correlation_distance_m=2.0)
    dt = 0.005
    assert m.decay(dt) == pytest.approx(math.exp(-dt / 20.0), rel=1e-15)  # at rest: time only
    phi = math.exp(-dt * (1.0 / 20.0 + 0.4 / 2.0))
    assert m.decay(dt, 0.4) == pytest.approx(phi, rel=1e-15)
    assert m.decay(dt, -0.4) == m.decay(dt, 0.4)
    np.testing.assert_allclose(m.step_variance(dt, 0.4),
                               0.1**2 * (1.0 - phi**2) * np.array([1.0, 1.0, 1e-8]), rtol=1e-12)
    # without a distance the speed is ignored (the time-only model of session 5)
    t_only = FixBiasModel(0.1, 20.0, (0, 1))
    assert t_only.decay(dt, 5.0) == t_only.decay(dt)
    # over 1 m at 0.5 m/s with L = 2 m and a very long tau: exp(-0.5)
    slow = FixBiasModel(0.1, 1e9, (0, 1), correlation_distance_m=2.0)
    assert slow.decay(2.0, 0.5) == pytest.approx(math.exp(-0.5), rel=1e-8)


def test_augmented_propagation_uses_the_nominal_horizontal_speed():
    rng = np.random.default_rng(11)
    b0 = np.array([0.08, -0.05, 0.0])
    v = np.array([0.3, -0.4, 2.0])  # horizontal speed 0.5 m/s; the vertical part is ignored
    st = _state(v, b0, rng)
    model = FixBiasModel(0.1, 20.0, (0, 1), correlation_distance_m=1.5)
    omega, f = np.array([0.01, -0.02, 0.3]), np.array([0.1, 0.2, 9.8])
    dt = 0.005
    out, F = propagate_with_transition(st, omega, f, int(dt * 1e9), NOISE, G, model)
    phi = math.exp(-dt * (1.0 / 20.0 + 0.5 / 1.5))
    np.testing.assert_allclose(out.nominal.fix_bias_m, phi * b0, rtol=1e-14)
    np.testing.assert_allclose(np.diag(F)[DBFIX.slice], phi, rtol=1e-14)
    q = 0.1**2 * (1.0 - phi**2)
    P = st.P
    expect_bb = phi**2 * P[DBFIX.slice, DBFIX.slice] + np.diag([q, q, q * 1e-8])
    np.testing.assert_allclose(out.P[DBFIX.slice, DBFIX.slice], expect_bb, rtol=1e-12)
    # the 15-state part does not see the bias model
    ref, _ = propagate_with_transition(
        FilterState(replace(st.nominal, fix_bias_m=None), P[:ERROR_DIM, :ERROR_DIM]),
        omega, f, int(dt * 1e9), NOISE, G)
    np.testing.assert_allclose(out.P[:ERROR_DIM, :ERROR_DIM], ref.P, rtol=1e-12, atol=1e-15)
    # at rest the step equals the time-only model's exactly
    rest = _state(np.zeros(3), b0, rng)
    a, _ = propagate_with_transition(rest, omega, f, int(dt * 1e9), NOISE, G, model)
    b, _ = propagate_with_transition(rest, omega, f, int(dt * 1e9), NOISE, G,
                                     FixBiasModel(0.1, 20.0, (0, 1)))
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.nominal.fix_bias_m, b.nominal.fix_bias_m)


def test_stationary_variance_is_kept_while_moving():
    """From var = sigma^2 the speed-driven step keeps it (1 s at 0.5 m/s, L = 0.5 m)."""
    nom = NominalState(0, np.zeros(3), np.array([0.5, 0.0, 0.0]), np.eye(3), np.zeros(3),
                       np.zeros(3), np.zeros(3))
    P = np.eye(AUGMENTED_DIM) * 1e-4
    P[DBFIX.slice, DBFIX.slice] = np.diag([0.1**2, 0.1**2, 0.1**2 * 1e-8])
    model = FixBiasModel(0.1, 20.0, (0, 1), correlation_distance_m=0.5)
    s = FilterState(nom, P)
    for k in range(1, 201):
        s, _ = propagate_with_transition(s, np.zeros(3), -G, k * 5_000_000, NOISE, G, model)
    np.testing.assert_allclose(np.diag(s.P)[DBFIX.slice][:2], 0.1**2, rtol=1e-9)
    # the bias' correlation with the (fixed) initial position decays by exp(-t/tau - d/L):
    # 1 s at 0.5 m/s over L = 0.5 m and tau = 20 s (the velocity stays 0.5 m/s: f = -g)
    start = np.eye(AUGMENTED_DIM) * 1e-4
    start[DBFIX.slice, DBFIX.slice] = np.diag([0.1**2, 0.1**2, 0.1**2 * 1e-8])
    start[0, DBFIX.offset] = start[DBFIX.offset, 0] = 5e-5
    s = FilterState(nom, start)
    for k in range(1, 201):
        s, _ = propagate_with_transition(s, np.zeros(3), -G, k * 5_000_000, NOISE, G, model)
    assert s.P[0, DBFIX.offset] == pytest.approx(5e-5 * math.exp(-1.0 / 20.0 - 1.0), rel=1e-6)


def test_config_validates_and_reaches_the_filter():
    with pytest.raises(ConfigError, match="correlation_distance_m"):
        FixBiasConfig(enabled=True, correlation_distance_m=0.0)
    with pytest.raises(ConfigError):
        FixBiasModel(0.1, 20.0, correlation_distance_m=-1.0)
    assert FixBiasConfig().correlation_distance_m is None
    cfg = FusionConfig(fix_bias=FixBiasConfig(enabled=True, sigma_m=0.1, correlation_time_s=60.0,
                                              correlation_distance_m=2.0))
    model = fix_bias_model(cfg)
    assert (model.sigma_m, model.correlation_time_s, model.axes,
            model.correlation_distance_m) == (0.1, 60.0, (0, 1), 2.0)
    from tools.pipeline import dataclass_from_dict

    assert dataclass_from_dict(FusionConfig, cfg.to_dict()) == cfg
