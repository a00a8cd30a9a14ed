"""The handheld filter's output covariance (``Trajectory.cov_p`` of ``run_pdr_fused``) and the
RTS smoother's covariances (``fusion.smoother.rts_covariances``)."""
from __future__ import annotations

import numpy as np

from fusion.smoother import rts_covariances, rts_gains
from test_fusion_pdr_filter import _fake_walk


def test_rts_covariances_equal_the_batch_posterior_of_a_random_walk() -> None:
    """x_n+1 = x_n + w (var q), z_n = x_n + v (var r), prior var p0: the smoothed covariances
    of the RTS recursion are the diagonal of the inverse of the whole run's information
    matrix (the batch least-squares posterior)."""
    q, r, p0, N = 0.3, 0.5, 2.0, 12
    P, P_pred = np.zeros((N, 1, 1)), np.zeros((N, 1, 1))
    p = p0
    for n in range(N):
        if n:
            p = p + q
        P_pred[n] = p
        p = p * r / (p + r)  # measurement update
        P[n] = p
    F = np.ones((N, 1, 1))
    Ps = rts_covariances(P, P_pred, rts_gains(P, P_pred, F))
    info = np.zeros((N, N))
    info[0, 0] += 1 / p0
    info[np.arange(N), np.arange(N)] += 1 / r
    for n in range(N - 1):  # the random-walk differences
        info[n:n + 2, n:n + 2] += np.array([[1, -1], [-1, 1]]) / q
    np.testing.assert_allclose(Ps[:, 0, 0], np.diag(np.linalg.inv(info)), rtol=1e-12)
    assert Ps[-1, 0, 0] == P[-1, 0, 0] and np.all(Ps[:-1, 0, 0] < P[:-1, 0, 0])


def test_fused_output_carries_the_step_states_covariance(monkeypatch) -> None:
    """At each step instant cov_p's horizontal block is the filter's P after that step, linear
    in time between; z has the height variance; the smoothed output's covariance is never
    larger; every matrix is symmetric positive definite."""
    from fusion import pdr_filter

    fake, truth, fixes, imu = _fake_walk()
    monkeypatch.setattr("pdr.tracker.run_pdr", lambda *a, **k: fake)
    pdr = pdr_filter.start_pdr(imu, fixes[0])
    filt = pdr_filter.PdrFilter(fixes[0], pdr.attitude)
    steps = pdr_filter.pdr_steps_after(pdr.log, fixes[0].t_ns)
    P_after_step, fi = {}, 1
    for s in steps:
        while fi < len(fixes) and fixes[fi].t_ns <= s.t_ns:
            filt.update(fixes[fi])
            fi += 1
        filt.predict(s)
        P_after_step[int(s.t_ns)] = filt.P[:2, :2].copy()
    res = filt.result(imu.t_ns, with_smoothed=True)
    tr = res.trajectory
    assert tr.cov_p is not None and tr.cov_p.shape == (len(tr.t_ns), 3, 3)
    for t_step in list(P_after_step)[5:60:7]:
        i = int(np.searchsorted(tr.t_ns, t_step))
        assert tr.t_ns[i] == t_step
        np.testing.assert_allclose(tr.cov_p[i, :2, :2], P_after_step[t_step], rtol=1e-12)
        # half-way to the next step: the mean of the two knots' covariances
        t_next = min(t for t in P_after_step if t > t_step)
        j = int(np.searchsorted(tr.t_ns, (t_step + t_next) // 2))
        a = (tr.t_ns[j] - t_step) / (t_next - t_step)
        np.testing.assert_allclose(tr.cov_p[j, :2, :2],
                                   (1 - a) * P_after_step[t_step] + a * P_after_step[t_next], rtol=1e-9)
    # every fix of the fake walk is at 1.1 m (MAD 0): only the bob term remains
    assert np.ptp([f.p_m[2] for f in fixes]) == 0.0
    np.testing.assert_allclose(tr.cov_p[:, 2, 2], pdr_filter.Z_BOB_SIGMA_M**2, rtol=1e-12)
    sm = res.smoothed
    assert sm.cov_p is not None
    assert np.all(np.linalg.eigvalsh(tr.cov_p) > 0) and np.all(np.linalg.eigvalsh(sm.cov_p) > 0)
    np.testing.assert_allclose(tr.cov_p, np.transpose(tr.cov_p, (0, 2, 1)), atol=0)
    tr_f = np.trace(tr.cov_p[:, :2, :2], axis1=1, axis2=2)
    tr_s = np.trace(sm.cov_p[:, :2, :2], axis1=1, axis2=2)
    assert np.all(tr_s <= tr_f * (1 + 1e-9)) and np.median(tr_s / tr_f) < 0.8
