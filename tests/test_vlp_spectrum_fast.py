"""vlp.spectrum / vlp.intensity hot path (issue 3 latency): the single-frame timing offset, the
rank-2 sliding timed DFT with its cached solve, the noise amplitude and the cv2 look-up table,
each against a plain reference."""
from __future__ import annotations

import numpy as np

from vlp.intensity import linearisation_lut, patch_index, poi_means
from vlp.poi import layout_from_config
from vlp.spectrum import (AmplitudeCorrection, SlidingTimedDft, _solve_spd, amplitude_noise, timed_dft,
                          timing_offset)

PAPER_F = np.array([101.0, 106.0, 113.0, 120.0])


def _reference_offset(x, t, B, f, mean, iterations):
    """Gauss-Newton on delta per frame with (T, P, K) arrays (the formula of vlp.spectrum)."""
    w = 2.0 * np.pi * f
    delta = np.zeros(len(t))
    for _ in range(iterations):
        z = B[None] * np.exp(1j * np.outer(t + delta, w))[:, None, :]
        pred = mean[None] + 2.0 * z.real.sum(-1)
        g = -2.0 * (z.imag * w).sum(-1)
        delta = delta + np.sum((x - pred) * g, axis=1) / np.sum(g * g, axis=1)
    return delta


def test_timing_offset_single_frame_equals_batch_and_recovers_a_known_shift():
    rng = np.random.default_rng(21)
    P = 9
    B = rng.normal(0.0, 0.03, (P, 4)) + 1j * rng.normal(0.0, 0.03, (P, 4))
    mean = rng.uniform(0.3, 0.6, P)
    t = rng.uniform(0.0, 5.0, 12)
    true = rng.normal(0.0, 4e-4, 12)
    zt = np.exp(1j * np.outer(t + true, 2.0 * np.pi * PAPER_F))
    x = mean[None] + 2.0 * (zt @ B.T).real  # noiseless frames at the shifted instants
    batch = timing_offset(x, t, B, PAPER_F, mean)
    single = np.array([timing_offset(x[i][None], t[i:i + 1], B, PAPER_F, mean)[0] for i in range(len(t))])
    np.testing.assert_allclose(single, batch, rtol=0, atol=1e-17)
    np.testing.assert_allclose(batch, _reference_offset(x, t, B, PAPER_F, mean, 2), rtol=0, atol=1e-17)
    converged = timing_offset(x, t, B, PAPER_F, mean, iterations=8)
    np.testing.assert_allclose(converged, true, rtol=0, atol=1e-12)  # Gauss-Newton's fixed point
    assert np.max(np.abs(batch - true)) < 0.1 * np.max(np.abs(true))  # two steps: most of the way
    # a frame equal to the mean carries no timing information: offset 0, not NaN
    assert timing_offset(np.zeros((1, P)), t[:1], np.zeros((P, 4), complex), PAPER_F, np.zeros(P))[0] == 0.0


def test_sliding_timed_dft_long_run_cache_and_retime_match_the_batch_fit():
    rng = np.random.default_rng(22)
    N, P = 50, 9
    f = np.concatenate([PAPER_F, [12.0, 17.0]])
    n = 2600  # > 2 default resyncs (20 N)
    x = rng.normal(0.5, 0.05, (n, P))
    tau = np.arange(n) / 50.0 + rng.normal(0.0, 3e-4, n)
    sd = SlidingTimedDft(N, f, P)
    for i in range(n):
        sd.push(x[i], tau[i])
        if i < N - 1:
            np.testing.assert_allclose(sd.mean(), x[: i + 1].mean(axis=0), rtol=1e-14)
        if sd.full and (i % 97 == 0 or i > n - 3):
            ref = timed_dft(x[i - N + 1: i + 1], tau[i - N + 1: i + 1], f)
            B = sd.spectrum()
            np.testing.assert_allclose(B, ref, rtol=0, atol=1e-11)
            B[:] = 0.0  # the caller's copy: the cached spectrum is not touched
            np.testing.assert_allclose(sd.spectrum(), ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(sd.mean(), x[-N:].mean(axis=0), rtol=1e-14)
    xs, ts = sd.window()
    np.testing.assert_array_equal(xs, x[-N:])
    new_tau = ts + 1e-4
    sd.retime(new_tau)
    np.testing.assert_allclose(sd.spectrum(), timed_dft(x[-N:], new_tau, f), rtol=0, atol=1e-11)
    np.testing.assert_array_equal(sd.window()[1], new_tau)


def test_noise_amplitude_and_spd_solve_equal_their_definitions():
    rng = np.random.default_rng(23)
    Bn = rng.normal(size=(7, 9, 4)) + 1j * rng.normal(size=(7, 9, 4))
    corr = AmplitudeCorrection(np.array([0.9, 0.8, 0.7, 0.95]))
    ref = np.sqrt(2.0 * np.mean(np.abs(Bn) ** 2, axis=-1))[..., None] / corr.gain
    np.testing.assert_allclose(amplitude_noise(Bn, corr), ref, rtol=1e-15)
    M = rng.normal(size=(17, 17))
    A, Y = M @ M.T + np.eye(17), rng.normal(size=(17, 9))
    np.testing.assert_allclose(_solve_spd(A, Y), np.linalg.solve(A, Y), rtol=1e-11)
    np.testing.assert_allclose(_solve_spd(A - 30.0 * np.eye(17), Y), np.linalg.solve(A - 30.0 * np.eye(17), Y),
                               rtol=1e-9)


def test_poi_means_lookup_table_paths_agree():
    rng = np.random.default_rng(24)
    lay = layout_from_config("paper3x3", 32, (640, 360))
    idx = patch_index(lay, 640)
    for bits, curve in ((8, "srgb"), (8, "gamma:2.2"), (16, "srgb")):
        frame = rng.integers(0, 2**bits, (360, 640)).astype(np.uint8 if bits == 8 else np.uint16)
        lut = linearisation_lut(bits, curve)
        expect = np.array([lut[frame[v0:v1, u0:u1]].mean() for (v0, v1), (u0, u1) in zip(lay.rows, lay.cols)])
        np.testing.assert_allclose(poi_means(frame, lay, lut, idx), expect, rtol=1e-14)
        np.testing.assert_allclose(poi_means(frame, lay, None, idx),
                                   [frame[v0:v1, u0:u1].mean() for (v0, v1), (u0, u1) in zip(lay.rows, lay.cols)],
                                   rtol=1e-14)
