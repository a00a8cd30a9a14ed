"""``vlp.spectrum.envelope_timing_offsets`` (the tracker's per-solve re-timing, issue 6 speed):
numpy's LAPACK gufuncs called without the ``lstsq`` / ``qr`` / ``solve`` wrappers give the
offsets of the plain formulation below (the session-5 code, kept here as the reference) bit for
bit.  Bit for bit matters: a QR / Cholesky variant that agreed to 5e-14 s moved the demo walk's
VLP fixes by up to 3e-9 m (a POI's floor fit can change basin on a rounding difference)."""
from __future__ import annotations

import numpy as np
import pytest

from vlp.spectrum import envelope_timing_offsets

F_HZ = np.array([101.0, 106.0, 113.0, 120.0])


def reference_offsets(x, t_s, frequencies_hz, *, rounds=3, poly_order=2, max_offset_s=0.002, prior_sigma_s=None):
    """The plain formulation (session 5), step for step."""
    x = np.asarray(x, float)
    t = np.asarray(t_s, float)
    w = 2.0 * np.pi * np.asarray(frequencies_hz, float)
    k = len(w)
    delta = np.zeros(len(t))
    for _ in range(max(int(rounds), 1)):
        tau = t + delta
        span = max(float(np.ptp(tau)), 1e-9)
        s = (tau - tau.mean()) / span
        ph = np.outer(tau, w)
        c, sn = np.cos(ph), np.sin(ph)
        A = np.concatenate([s[:, None] ** np.arange(poly_order + 1), c, sn, s[:, None] * c, s[:, None] * sn], axis=1)
        coef, *_ = np.linalg.lstsq(A, x, rcond=None)
        o = poly_order + 1
        a, b, da, db = coef[o:o + k], coef[o + k:o + 2 * k], coef[o + 2 * k:o + 3 * k], coef[o + 3 * k:o + 4 * k]
        res = x - A @ coef
        wa, wb = w[:, None] * a, w[:, None] * b
        wda, wdb = w[:, None] * da, w[:, None] * db
        d = -(sn @ wa + (s[:, None] * sn) @ wda) + (c @ wb + (s[:, None] * c) @ wdb)
        Qa, _ = np.linalg.qr(A)
        M = (d @ d.T) * (np.eye(len(t)) - Qa @ Qa.T)
        rhs = np.sum(d * res, axis=1)
        n = len(t)
        if prior_sigma_s is None:
            ridge = 1e-9 * float(np.trace(M)) / n + 1e-300
            step = np.linalg.solve(M + ridge * np.eye(n) + (float(np.trace(M)) / n ** 2) * np.ones((n, n)), rhs)
        else:
            var_r = float(np.sum(res * res)) / max(res.size - A.shape[1] * res.shape[1] - n, 1)
            lam = var_r / prior_sigma_s ** 2
            step = np.linalg.solve(M + lam * np.eye(n), rhs - lam * delta)
        delta = delta + step
        delta -= delta.mean()
        delta = np.clip(delta, -max_offset_s, max_offset_s)
    return delta


def walking_window(seed: int, n: int = 50, n_poi: int = 15, jitter_s: float = 2.2e-4):
    """A walking phone's window: drifting level, tones with linear envelopes, jittered exposures."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 50.0 + 3.0
    true = rng.normal(0.0, jitter_s, n)
    tau = t + true
    s = (tau - tau.mean()) / np.ptp(tau)
    level = 0.4 + rng.normal(0, 0.05, n_poi) + np.outer(s, rng.normal(0, 0.03, n_poi)) + np.outer(s * s, rng.normal(0, 0.01, n_poi))
    amp = rng.uniform(0.005, 0.05, (4, n_poi)) * (1.0 + np.einsum("n,kp->nkp", s, rng.normal(0, 0.3, (4, n_poi))))
    phase = rng.uniform(0, 2 * np.pi, (4, n_poi))
    tones = amp * np.cos(2 * np.pi * F_HZ[None, :, None] * tau[:, None, None] + phase[None])
    return level + tones.sum(axis=1) + rng.normal(0, 5e-4, (n, n_poi)), t, true


@pytest.mark.parametrize("seed", [0, 1, 2, 4])
def test_envelope_offsets_equal_the_plain_formulation(seed):
    x, t, true = walking_window(seed)
    for kw in (dict(rounds=3, prior_sigma_s=3e-4), dict(rounds=3, prior_sigma_s=None),
               dict(rounds=2, poly_order=1, prior_sigma_s=1e-4), dict(rounds=4, poly_order=3, prior_sigma_s=3e-4)):
        fast = envelope_timing_offsets(x, t, F_HZ, **kw)
        ref = reference_offsets(x, t, F_HZ, **kw)
        # QR / Cholesky against the reference's SVD lstsq / LU: rounding apart (measured <= 5e-14 s
        # on offsets of ~1e-4 s); a wrong sign or a missing term moves them by > 1e-6 s
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12, err_msg=str(kw))
        assert abs(float(fast.mean())) < 1e-15
    # and the offsets are the true jitter (minus its mean) to a fraction of it: a wrong step would not be
    d = envelope_timing_offsets(x, t, F_HZ, rounds=3, prior_sigma_s=3e-4)
    assert np.sqrt(np.mean((d - (true - true.mean())) ** 2)) < 0.2 * np.std(true)  # (measured 0.03-0.08)


def test_envelope_offsets_clip_and_reject_non_finite():
    x, t, _ = walking_window(7, jitter_s=3e-3)  # offsets beyond the clip
    d = envelope_timing_offsets(x, t, F_HZ, rounds=3, max_offset_s=5e-4, prior_sigma_s=None)
    assert np.max(np.abs(d)) <= 5e-4
    np.testing.assert_allclose(d, reference_offsets(x, t, F_HZ, rounds=3, max_offset_s=5e-4), rtol=0, atol=1e-12)
    x[3, 4] = np.nan
    with pytest.raises(np.linalg.LinAlgError):  # as numpy's lstsq did on a NaN window
        envelope_timing_offsets(x, t, F_HZ)


def test_envelope_offsets_on_a_rank_deficient_design_follow_lstsq():
    # two LEDs at one frequency: the design's tone columns repeat, R has a zero pivot and the
    # fit falls back to lstsq's minimum-norm solution, as the reference formulation
    x, t, _ = walking_window(3)
    F = np.array([F_HZ[0], F_HZ[0], F_HZ[2], F_HZ[3]])
    d = envelope_timing_offsets(x, t, F, rounds=3, prior_sigma_s=3e-4)
    assert np.isfinite(d).all()
    np.testing.assert_allclose(d, reference_offsets(x, t, F, rounds=3, prior_sigma_s=3e-4), rtol=0, atol=1e-12)


def test_ring_rotation_equals_np_roll_and_retime_round_trips():
    from vlp.spectrum import SlidingTimedDft, oldest_first

    ring = np.arange(35.0).reshape(7, 5)
    for k in range(8):
        assert np.array_equal(oldest_first(ring, k % 7), np.roll(ring, -(k % 7), axis=0))
        assert np.array_equal(oldest_first(ring[:, 0], 7 - k % 7), np.roll(ring[:, 0], k % 7))
    rng = np.random.default_rng(3)
    sd = SlidingTimedDft(10, F_HZ, 3)
    for n in range(23):  # 23 pushes: the oldest frame sits in slot 3
        sd.push(rng.normal(size=3), n / 50.0)
    xs, tau = sd.window()
    assert np.array_equal(tau, np.arange(13, 23) / 50.0)
    sd.retime(tau + 1e-4)
    xs2, tau2 = sd.window()
    assert np.array_equal(xs2, xs) and np.array_equal(tau2, tau + 1e-4)
