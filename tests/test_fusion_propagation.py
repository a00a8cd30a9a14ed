"""Propagation kernels: Jacobians against finite differences, Q against Van Loan, reset."""
from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import van_loan_discretization
from scipy.spatial.transform import Rotation

from fusion.propagation import (
    ProcessNoise,
    propagate_with_transition,
    continuous_noise_model,
    error_transition,
    integrate_nominal,
    propagate,
)
from fusion.state import (
    ERROR_DIM,
    FilterState,
    NominalState,
    difference,
    inject,
    reset_jacobian,
    so3_exp,
    so3_log,
    so3_right_jacobian,
)

G = np.array([0.0, 0.0, -9.80665])
NOISE = ProcessNoise(1.6e-3, 1.2e-4, 3e-4, 2e-5)


def _nominal(rng: np.random.Generator) -> NominalState:
    R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    return NominalState(0, rng.normal(size=3), rng.normal(size=3), R,
                        0.1 * rng.normal(size=3), 0.01 * rng.normal(size=3))


@pytest.mark.parametrize("dt", [0.005, 0.05])
def test_error_transition_matches_finite_differences(dt):
    rng = np.random.default_rng(3)
    nom = _nominal(rng)
    omega = np.array([0.3, -0.7, 1.1])
    f = np.array([0.4, -0.2, 9.9])
    F = error_transition(nom, omega, f, dt)
    base = integrate_nominal(nom, omega, f, dt, G, int(dt * 1e9))
    eps = 1e-6
    F_num = np.empty((ERROR_DIM, ERROR_DIM))
    for j in range(ERROR_DIM):
        dx = np.zeros(ERROR_DIM)
        dx[j] = eps
        plus = integrate_nominal(inject(nom, dx), omega, f, dt, G, int(dt * 1e9))
        minus = integrate_nominal(inject(nom, -dx), omega, f, dt, G, int(dt * 1e9))
        F_num[:, j] = (difference(plus, base) - difference(minus, base)) / (2 * eps)
    np.testing.assert_allclose(F, F_num, atol=2e-9, rtol=0)


def test_fast_propagate_equals_reference_kernels():
    rng = np.random.default_rng(4)
    nom = _nominal(rng)
    A = rng.normal(size=(ERROR_DIM, ERROR_DIM))
    P = A @ A.T
    omega = np.array([0.2, 0.1, -0.4])
    f = np.array([0.3, 0.5, 9.7])
    dt = 0.005
    out = propagate(FilterState(nom, P), omega, f, int(dt * 1e9), NOISE, G)
    ref_nom = integrate_nominal(nom, omega, f, dt, G, int(dt * 1e9))
    F = error_transition(nom, omega, f, dt)
    ref_P = F @ P @ F.T + np.diag(NOISE.impulse_variances(dt))
    np.testing.assert_allclose(out.nominal.p_m, ref_nom.p_m, rtol=0, atol=1e-14)
    np.testing.assert_allclose(out.nominal.v_m_s, ref_nom.v_m_s, rtol=0, atol=1e-14)
    np.testing.assert_allclose(out.nominal.R_world_from_body, ref_nom.R_world_from_body,
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(out.P, ref_P, rtol=1e-12, atol=1e-12)
    _, F_fast = propagate_with_transition(FilterState(nom, P), omega, f, int(dt * 1e9), NOISE, G)
    np.testing.assert_allclose(F_fast, F, rtol=0, atol=1e-15)
    # tiny-angle branch of the closed forms
    out0 = propagate(FilterState(nom, P), nom.gyro_bias_rad_s + 1e-9, f, int(dt * 1e9), NOISE, G)
    ref0 = error_transition(nom, nom.gyro_bias_rad_s + 1e-9, f, dt)
    np.testing.assert_allclose(out0.P, ref0 @ P @ ref0.T + np.diag(NOISE.impulse_variances(dt)),
                               rtol=1e-12, atol=1e-12)


def test_so3_exp_log_and_right_jacobian():
    rng = np.random.default_rng(5)
    for _ in range(5):
        phi = rng.normal(size=3)
        np.testing.assert_allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(),
                                   atol=1e-14)
        np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=1e-12)
    for phi in (np.array([1e-9, -2e-9, 3e-9]), np.array([0.0, 0.0, 0.0]),
                np.array([3.1, 0.1, -0.05]), np.array([0.0, np.pi - 1e-6, 0.0]),
                np.array([0.3, -2.9, 0.2])):
        np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=1e-9)
        Jr = so3_right_jacobian(phi)
        eps = 1e-6
        num = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = eps
            num[:, j] = (so3_log(so3_exp(phi).T @ so3_exp(phi + d))
                         - so3_log(so3_exp(phi).T @ so3_exp(phi - d))) / (2 * eps)
        np.testing.assert_allclose(Jr, num, atol=1e-8)


def test_reset_jacobian_matches_finite_differences():
    """After injecting dtheta_hat, the new local error of a true error dtheta_hat + d is
    Log(Exp(dtheta_hat)^T Exp(dtheta_hat + d)); its Jacobian is J_r(dtheta_hat), whose first
    order is Sola's G = I - [dtheta_hat/2]x."""
    dtheta = np.array([0.01, -0.02, 0.015])
    G_reset = reset_jacobian(dtheta)
    eps = 1e-7
    num = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num[:, j] = (so3_log(so3_exp(dtheta).T @ so3_exp(dtheta + d))
                     - so3_log(so3_exp(dtheta).T @ so3_exp(dtheta - d))) / (2 * eps)
    block = G_reset[6:9, 6:9]
    # first order in |dtheta| (~0.027): the remainder [dtheta]x^2 / 6 is <= |dtheta|^2 / 6
    np.testing.assert_allclose(block, num, atol=float(dtheta @ dtheta) / 6.0 + 1e-9)
    assert np.abs(block - num).max() < 0.2 * np.abs(block - np.eye(3)).max()
    np.testing.assert_allclose(np.delete(np.delete(G_reset, np.s_[6:9], 0), np.s_[6:9], 1),
                               np.eye(12), atol=0)


def test_discrete_noise_matches_filterpy_van_loan():
    """Impulse Q (Sola eq. 271-272) agrees with filterpy's exact Van Loan discretisation of
    the continuous error model to first order in dt, and so does F with Phi."""
    rng = np.random.default_rng(6)
    nom = _nominal(rng)
    nom = NominalState(0, nom.p_m, nom.v_m_s, nom.R_world_from_body, np.zeros(3), np.zeros(3))
    dt = 0.005
    A, Gc = continuous_noise_model(NOISE, nom)
    # A lacks the [a]x and [w]x terms: compare at zero specific force and rate
    Phi, Qd = van_loan_discretization(A, Gc, dt)
    F = error_transition(nom, np.zeros(3), np.zeros(3), dt)
    np.testing.assert_allclose(F, Phi, atol=dt**2)
    Q = np.diag(NOISE.impulse_variances(dt))
    for sl in (slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)):
        np.testing.assert_allclose(np.diag(Q[sl, sl]), np.diag(Qd[sl, sl]), rtol=0.02)
    # what the impulse form leaves out is O(dt^2) relative to the diagonal
    assert np.abs(Qd - Q).max() < 0.02 * np.abs(np.diag(Q)).max()
