"""PDR-propagated filter (fusion.pdr_filter): motion model, gated updates, re-anchoring."""
from __future__ import annotations

import numpy as np
import pytest

from fusion.pdr_filter import PdrFilterConfig, predict_step, update_position


def _numeric_jacobian(x, length, heading):
    cfg = PdrFilterConfig()
    P = np.zeros((4, 4))
    f0, _ = predict_step(x, P, length, heading, 0.5, cfg)
    J = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = 1e-7
        f1, _ = predict_step(x + dx, P, length, heading, 0.5, cfg)
        J[:, i] = (f1 - f0) / 1e-7
    return J


def test_step_moves_along_the_heading_and_scales_with_k() -> None:
    cfg = PdrFilterConfig()
    x = np.array([1.0, 2.0, 0.1, 1.2])
    x1, _ = predict_step(x, np.eye(4) * 1e-4, 0.7, 0.4, 0.5, cfg)
    psi = 0.5
    np.testing.assert_allclose(x1[:2], [1.0 - 0.84 * np.sin(psi), 2.0 + 0.84 * np.cos(psi)], atol=1e-12)
    np.testing.assert_array_equal(x1[2:], x[2:])


def test_covariance_propagation_uses_the_true_jacobian() -> None:
    cfg = PdrFilterConfig()
    x = np.array([0.3, -0.2, 0.25, 0.9])
    P = np.diag([0.01, 0.02, 0.05, 0.01])
    _, P1 = predict_step(x, P, 0.65, 1.1, 0.0, cfg)
    J = _numeric_jacobian(x, 0.65, 1.1)
    psi = 1.1 + x[2]
    u, n = np.array([-np.sin(psi), np.cos(psi)]), np.array([-np.cos(psi), -np.sin(psi)])
    step = 0.65 * x[3]
    Q = np.zeros((4, 4))
    Q[:2, :2] = (cfg.sigma_length_rel * step) ** 2 * np.outer(u, u) + (step * cfg.sigma_heading_step_rad) ** 2 * np.outer(n, n)
    Q[3, 3] = cfg.scale_walk_per_sqrt_step**2
    np.testing.assert_allclose(P1, J @ P @ J.T + Q, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(P1) > 0)


def test_update_pulls_toward_fix_and_gate_rejects_outlier() -> None:
    x = np.array([0.0, 0.0, 0.0, 1.0])
    P = np.diag([0.04, 0.04, 0.01, 0.01])
    R = np.eye(2) * 0.04
    x1, P1, nis, ok = update_position(x, P, np.array([0.2, 0.0]), R, threshold=13.8)
    assert ok and nis == pytest.approx(0.2**2 / 0.08)
    assert x1[0] == pytest.approx(0.1) and P1[0, 0] == pytest.approx(0.02)
    _, _, nis, ok = update_position(x, P, np.array([2.0, 0.0]), R, threshold=13.8)
    assert not ok and nis == pytest.approx(4.0 / 0.08)


def test_filter_recovers_heading_offset_and_scale_from_fixes(monkeypatch) -> None:
    """Steps with a wrong heading (0.3 rad) and 20% short lengths: fixes correct both."""
    from datasets.records import ImuData, PoseMeasurement
    from fusion import pdr_filter
    from pdr.heading import Attitude
    from pdr.steps import StepEvents
    from pdr.tracker import PdrResult, StepLog

    rng = np.random.default_rng(7)
    n_steps = 120
    step_t = (1_000_000_000 + 500_000_000 * np.arange(1, n_steps + 1)).astype(np.int64)
    true_heading = np.where(np.arange(n_steps) < 60, -np.pi / 2, np.pi / 2 + 0.0)  # east, then west
    true_len = np.full(n_steps, 0.7)
    d = np.stack([-np.sin(true_heading), np.cos(true_heading)], 1) * true_len[:, None]
    truth = np.vstack([[0.0, 0.0], np.cumsum(d, axis=0)])

    log = StepLog(step_t, true_len * 0.8, true_heading - 0.3, d, np.zeros((n_steps, 3)))
    t_imu = np.arange(0, 62_000_000_000, 5_000_000, dtype=np.int64) + 1_000_000_000
    att = Attitude(t_imu, np.tile([1.0, 0, 0, 0], (len(t_imu), 1)))
    fake = PdrResult(None, StepEvents(step_t, step_t, np.ones(n_steps), np.ones(n_steps), np.ones(n_steps)),
                     log, att, np.zeros(len(t_imu), bool))
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *a, **k: fake)

    fixes = []
    for k in range(0, n_steps, 4):  # a fix every 2 s, 0.1 m noise
        p = np.array([*truth[k], 1.1]) + np.r_[rng.normal(0, 0.1, 2), 0]
        fixes.append(PoseMeasurement(int(step_t[k] - 1), int(step_t[k]), p, None, np.eye(3) * 0.01))
    outlier = np.array([*truth[61] + [2.0, 0.0], 1.1])
    fixes.append(PoseMeasurement(int(step_t[61] - 1), int(step_t[61]), outlier, None, np.eye(3) * 0.01))
    imu = ImuData(t_imu, np.zeros((len(t_imu), 3)), np.zeros((len(t_imu), 3)))
    res = pdr_filter.run_pdr_fused(imu, fixes)
    assert res.step_state[-1, 2] == pytest.approx(0.3, abs=0.05)
    assert res.step_state[-1, 3] == pytest.approx(1.25, abs=0.06)
    err = np.linalg.norm(res.step_state[:, :2] - truth[1:], axis=1)
    assert np.percentile(err[80:], 90) < 0.12  # converged: heading and scale learnt
    gated = [log for log in res.logs if not log.accepted]
    assert len(gated) == 1 and gated[0].t_ns == int(step_t[61] - 1)
    assert np.all(np.diff(res.trajectory.t_ns) == 5_000_000)
