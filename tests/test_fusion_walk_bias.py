"""Gauss-Markov fix-bias states and the start scale of the handheld filter (fusion.pdr_filter,
session 5): exact discretisation, Jacobian, the first-fix correlation, correlated fixes not
counted as independent, rollback exactness and the live start state."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.records import PoseMeasurement
from fusion.pdr_filter import (PdrFilter, PdrFilterConfig, PdrStep, initial_state, predict_step, state_layout,
                               step_jacobian, update_heading, update_position)

from test_fusion_walk_stops import S, _Att, _first, in_order_and_late  # level attitude, first fix at 1 s

BIAS = PdrFilterConfig(heading_rate_walk_rad_s_per_sqrt_s=1e-4, fix_bias_sigma_m=0.2, fix_bias_correlation_time_s=1.5,
                       fix_heading_bias_sigma_rad=0.06, fix_heading_bias_correlation_time_s=0.8)


def test_layout_and_gauss_markov_discretisation_are_exact() -> None:
    """x = [p, dpsi, k, rate, b_h, b_p]; over dt the biases decay by exp(-dt / tau) and their
    variance follows phi^2 P + sigma^2 (1 - phi^2): two half intervals equal one whole, and the
    stationary variance stays put."""
    lay = state_layout(BIAS)
    assert (lay.n, lay.rate, lay.heading_bias, lay.position_bias) == (8, 4, 5, 6)
    assert state_layout(PdrFilterConfig()).n == 4 and state_layout(PdrFilterConfig(fix_bias_sigma_m=0.1)).position_bias == 4
    x = np.array([0.0, 0.0, 0.1, 1.0, 0.0, 0.05, 0.3, -0.1])
    P = np.diag([0.01, 0.01, 0.01, 0.01, 1e-6, 0.001, 0.09, 0.01])
    dt = 0.7
    x1, P1 = predict_step(x, P, 0.0, 0.2, dt, BIAS)  # a zero-length step: only time passes
    phi_h, phi_p = np.exp(-dt / 0.8), np.exp(-dt / 1.5)
    np.testing.assert_allclose(x1[5:], [0.05 * phi_h, 0.3 * phi_p, -0.1 * phi_p], rtol=0, atol=1e-15)
    assert P1[5, 5] == pytest.approx(phi_h**2 * 0.001 + 0.06**2 * (1 - phi_h**2), rel=1e-12)
    assert P1[6, 6] == pytest.approx(phi_p**2 * 0.09 + 0.2**2 * (1 - phi_p**2), rel=1e-12)
    xa, Pa = predict_step(*predict_step(x, P, 0.0, 0.2, dt / 2, BIAS), 0.0, 0.2, dt / 2, BIAS)
    np.testing.assert_allclose(xa[5:], x1[5:], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Pa[5:, 5:], P1[5:, 5:], rtol=0, atol=1e-15)
    Ps = np.diag([0.01, 0.01, 0.01, 0.01, 1e-6, 0.06**2, 0.04, 0.04])
    _, Ps1 = predict_step(x, Ps, 0.0, 0.2, 3.0, BIAS)
    np.testing.assert_allclose(np.diag(Ps1)[5:], [0.06**2, 0.04, 0.04], rtol=1e-12)


def test_step_jacobian_with_bias_states_matches_finite_differences() -> None:
    x = np.array([0.3, -0.2, 0.25, 0.9, 0.004, 0.03, 0.1, -0.05])
    P = np.eye(8) * 0.01
    x1, _ = predict_step(x, P, 0.65, 1.1, 0.5, BIAS, fraction=0.7)
    J = np.zeros((8, 8))
    for i in range(8):
        dx = np.zeros(8)
        dx[i] = 1e-7
        J[:, i] = (predict_step(x + dx, P, 0.65, 1.1, 0.5, BIAS, fraction=0.7)[0] - x1) / 1e-7
    F = step_jacobian(x, 0.65, 1.1, 0.7, 0.5, BIAS)
    np.testing.assert_allclose(F, J, atol=1e-6)
    assert F[6, 6] == pytest.approx(np.exp(-0.5 / 1.5), rel=1e-14)
    # without the config (legacy callers) the bias rows are not known: identity there
    assert step_jacobian(x, 0.65, 1.1, 0.7, 0.5)[6, 6] == 1.0


def test_the_first_fix_carries_its_bias() -> None:
    """p = z0 - b - w: cov(p, b) = -sigma^2, so p + b (what the next fix sees at the same place)
    has exactly the first fix's own variance, and the state covariance is positive definite."""
    x, P = initial_state(_first(), BIAS, 0.35)
    R0 = 0.01 + BIAS.fix_sigma_floor_m**2
    H = np.zeros((2, 8))
    H[:, :2] = H[:, 6:8] = np.eye(2)
    np.testing.assert_allclose(H @ P @ H.T, np.eye(2) * R0, rtol=0, atol=1e-15)
    h = np.zeros(8)
    h[[2, 5]] = 1.0
    assert h @ P @ h == pytest.approx(0.35**2 - 0.06**2, rel=1e-12)
    assert np.linalg.eigvalsh(P).min() > 0
    assert x[3] == 1.0 and initial_state(_first(), replace(BIAS, initial_scale=1.12), 0.35)[0][3] == 1.12
    assert PdrFilter(_first(), _Att(), replace(BIAS, initial_scale=1.12)).x[3] == 1.12


def test_correlated_fixes_are_not_counted_as_independent() -> None:
    """N fixes at one instant, z_i = d + b + w_i: the sequential updates give the batch closed
    form var(d | z) = 1 / (1 / P0 + 1 / (sigma_b^2 + r / N)) (z-bar is sufficient, b is shared);
    without the bias state the variance falls as r / N instead.  Heading (scalar) and position."""
    P0, sb2, r = 0.04, 0.06**2, 0.1**2
    x = np.zeros(8)
    P = np.diag([0.01, 0.01, P0, 0.01, 1e-6, sb2, 0.04, 0.04])
    xw, Pw = x[:5].copy(), np.diag([0.01, 0.01, P0, 0.01, 1e-6])
    for n in range(1, 21):
        x, P, _, ok = update_heading(x, P, 0.02, r, 1e9, bias_index=5)
        xw, Pw, _, _ = update_heading(xw, Pw, 0.02, r, 1e9)
        assert ok
        assert P[2, 2] == pytest.approx(1 / (1 / P0 + 1 / (sb2 + r / n)), rel=1e-10)
        assert Pw[2, 2] == pytest.approx(1 / (1 / P0 + n / r), rel=1e-10)
    assert P[2, 2] > 0.9 * 1 / (1 / P0 + 1 / sb2) and Pw[2, 2] < 0.15 * P[2, 2]
    # the same for the position, 2-D: var(p_x | z) with the position bias at x[6:8]
    Pp0, Rp = 0.09, np.diag([0.3**2, 0.3**2])
    xp, Pp = np.zeros(8), np.diag([Pp0, Pp0, 0.01, 0.01, 1e-6, sb2, 0.04, 0.04])
    for n in range(1, 11):
        xp, Pp, _, _ = update_position(xp, Pp, np.array([0.1, -0.1]), Rp, 1e9, bias_index=6)
        assert Pp[0, 0] == pytest.approx(1 / (1 / Pp0 + 1 / (0.04 + 0.09 / n)), rel=1e-10)
    assert xp[0] == pytest.approx(0.1 * Pp0 / (Pp0 + 0.04 + 0.009), rel=1e-10)


def test_bias_filter_with_late_fixes_equals_the_in_order_run() -> None:
    """Rollback exactness with the bias states: fixes fed at arrival (0.9 s late) give the
    in-order states bit for bit; the position bias is estimated (not held at 0)."""
    cfg = replace(BIAS, split_steps_at_fixes=True, fix_heading_sigma_floor_rad=0.1)
    rng = np.random.default_rng(7)
    steps = [PdrStep(int(S + 0.5 * k * S), 0.56, 0.3 * np.sin(0.1 * k)) for k in range(1, 41)]
    common = rng.normal(0, 0.2, 2)  # one shared error: a cluster of correlated fixes
    fixes = [PoseMeasurement(int(S + (0.5 * k + 0.2) * S), int(S + (0.5 * k + 1.1) * S),
                             np.r_[common + rng.normal(0, 0.05, 2) + [0.0, 0.7 * k], 1.0], None, np.eye(3) * 0.01)
             for k in range(2, 38, 3)]
    in_order, late = in_order_and_late(cfg, steps, fixes)
    np.testing.assert_array_equal(late.step_states()[1], in_order.step_states()[1])
    assert late.logs == in_order.logs and sum(log.accepted for log in late.logs) > 5
    assert np.abs(in_order.step_states()[1][:, 6:8]).max() > 1e-3
    sm = in_order.smoothed_states()
    assert sm.shape[1] == 8 and np.all(np.isfinite(sm))


def test_live_start_state_is_the_filter_start_and_config_is_validated() -> None:
    from tools.live.pdr_state import start_state
    from tools.pipeline import ReplayConfig

    cfg = replace(ReplayConfig().pdr_filter, initial_scale=1.1)
    st, setup = start_state(_first(), cfg)
    f = PdrFilter(_first(), _Att(), cfg)
    np.testing.assert_array_equal(st.x, f.x)
    np.testing.assert_array_equal(st.P, f.P)
    assert st.x.shape == (9,) and st.x[3] == 1.1  # the handheld default: 9 states
    from tools.live.pdr_state import live_filter_config

    live_cfg, off = live_filter_config(cfg)
    assert "heading_scale_sigma" in off and start_state(_first(), live_cfg)[0].x.shape == (8,)
    for bad in ({"fix_bias_sigma_m": 0.0}, {"fix_heading_bias_sigma_rad": -0.1},
                {"fix_bias_correlation_time_s": 0.0}, {"initial_scale": 0.0}):
        with pytest.raises(ConfigError):
            PdrFilterConfig(**bad)


class _YawAtt:
    """An AHRS attitude that is a pure yaw psi_a(t) (flat phone), sampled at 100 Hz."""

    def __init__(self, t_s: np.ndarray, yaw: np.ndarray):
        self.t_ns = (t_s * S).astype(np.int64)
        self.q_wxyz = np.column_stack([np.cos(yaw / 2), np.zeros((len(yaw), 2)), np.sin(yaw / 2)])


def test_turn_scale_state_jacobian_and_recovery() -> None:
    """The AHRS yaw scale state: dpsi += s x (AHRS heading turned) in ``predict_step`` (F against
    finite differences), and on three square loops whose AHRS heading turns 2 % too much
    (psi_a = 1.02 psi_true) the filter learns s = -0.02 / 1.02 from position fixes alone, with
    a final position error far below the filter without the state."""
    cfg = replace(BIAS, heading_scale_sigma=0.01)
    lay = state_layout(cfg)
    assert (lay.n, lay.rate, lay.turn_scale, lay.heading_bias, lay.position_bias) == (9, 4, 5, 6, 7)
    x = np.array([0.3, -0.2, 0.25, 0.9, 0.004, 0.01, 0.03, 0.1, -0.05])
    x1, _ = predict_step(x, np.eye(9) * 0.01, 0.65, 1.1, 0.5, cfg, fraction=0.7, turn_rad=1.3)
    assert x1[2] == pytest.approx(0.25 + 0.004 * 0.5 + 0.01 * 1.3, abs=1e-15)
    J = np.zeros((9, 9))
    for i in range(9):
        dx = np.zeros(9)
        dx[i] = 1e-7
        J[:, i] = (predict_step(x + dx, np.eye(9) * 0.01, 0.65, 1.1, 0.5, cfg, fraction=0.7, turn_rad=1.3)[0] - x1) / 1e-7
    np.testing.assert_allclose(step_jacobian(x, 0.65, 1.1, 0.7, 0.5, cfg, 1.3), J, atol=1e-6)
    # the walk: 0.5 m steps every 0.5 s, a +90 deg corner every 8 steps, turned between steps
    b, n_steps = 0.02, 96
    t_s = np.arange(0.0, 1.0 + 0.5 * n_steps + 1.0, 0.01)
    k_float = np.clip((t_s - 1.0) / 0.5, 0, None)  # step index as a function of time
    psi_t = (np.pi / 2) * np.clip(np.floor(k_float / 8) + np.clip((k_float % 8) - 7, 0, 1), 0, None)
    att = _YawAtt(t_s, (1 + b) * psi_t)
    rng = np.random.default_rng(11)
    steps, fixes, p = [], [], np.zeros(2)
    for k in range(1, n_steps + 1):
        tk = 1.0 + 0.5 * k
        pt = float(np.interp(tk, t_s, psi_t))
        p = p + 0.5 * np.array([-np.sin(pt), np.cos(pt)])
        steps.append(PdrStep(int(round(tk * S)), 0.5, (1 + b) * pt))
        if k % 2 == 0:
            fixes.append(PoseMeasurement(int(round(tk * S)) + 1, int(round(tk * S)) + 1,
                                         np.r_[p + rng.normal(0, 0.05, 2), 1.0], None, np.eye(3) * 0.05**2))
    base = PdrFilterConfig(fix_sigma_floor_m=0.05, heading_walk_rad_per_sqrt_s=1e-3, initial_sigma_heading_position_only_rad=0.05)
    runs = {}
    for name, c in (("scale", replace(base, heading_scale_sigma=0.05)), ("none", base)):
        f = PdrFilter(_first(), att, c)
        fi = 0
        for st in steps:
            while fi < len(fixes) and fixes[fi].t_ns <= st.t_ns:
                f.update(fixes[fi])
                fi += 1
            f.predict(st)
        runs[name] = f
    s_hat = runs["scale"].x[4]
    assert s_hat == pytest.approx(-b / (1 + b), rel=0.08)
    err = {name: float(np.linalg.norm(f.x[:2] - p)) for name, f in runs.items()}
    # measured: s -0.0189 (true -0.0196), final error 0.007 m with the state, 0.56 m without
    assert err["scale"] < 0.05 * err["none"] and err["scale"] < 0.03
