"""The moving-window timing model (``VlpConfig.timing_model`` "envelope",
``vlp.spectrum.envelope_timing_offsets``): a walking POI's level drifts by several LED
amplitudes and its amplitudes change along the window; the per-frame streaming estimate reads
that as timing offsets several times the jitter, the envelope fit recovers the offsets exactly
where its model holds and stays below the jitter with the default prior."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.config import VlpConfig
from vlp.spectrum import envelope_timing_offsets

F_HZ = np.array([101.0, 106.0, 113.0, 120.0])


def _walking_window(rng, N=50, P=15, jitter_s=2.2e-4, t0_s=3.0):
    """x (N, P) of a moving POI set: quadratic level 4.5x the amplitudes with a 40 % drift, and
    tones whose amplitudes change linearly by up to +-35 % over the window (closed form)."""
    t = t0_s + np.arange(N) / 50.0
    jit = rng.normal(0.0, jitter_s, N)
    tau = t + jit
    s = (t - t.mean()) / np.ptp(t)  # the envelopes are smooth in real time; nominal s is enough
    a0 = rng.uniform(0.05, 0.2, (P, 4))
    slope = rng.uniform(-0.7, 0.7, (P, 4))  # a(s) = a0 (1 + slope s), s in [-1/2, 1/2]
    ph = rng.uniform(0, 2 * np.pi, 4)
    dc0 = 4.5 * a0.sum(axis=1) / 4
    level = dc0[None] * (1 + 0.4 * s[:, None] + 0.2 * s[:, None] ** 2)
    amp = a0[None] * (1 + slope[None] * s[:, None, None])
    x = level + (amp * np.sin(2 * np.pi * F_HZ * tau[:, None, None] + ph)).sum(-1)
    return x, t, jit, a0


def test_envelope_offsets_recover_jitter_on_a_moving_window():
    """Exact model, no prior, 10 Gauss-Newton steps: the true offsets to 2 us (seed 1; the
    steps from zero do not converge on every seeded window: 5 of seeds 0-7 reach < 1 us)."""
    x, t, jit, _ = _walking_window(np.random.default_rng(1))
    d = envelope_timing_offsets(x, t, F_HZ, rounds=10, prior_sigma_s=None)
    assert np.sqrt(np.mean((d - (jit - jit.mean())) ** 2)) < 2e-6  # measured 0.5 us


def test_default_envelope_offsets_beat_no_correction_and_the_streaming_model():
    """Default (0.3 ms prior, 3 steps) on seeded moving windows: mean rms offset error about
    half the jitter itself (no correction), while the original per-frame estimate (each new
    frame against the window's mean level and tones) errs several times the jitter."""
    from vlp.spectrum import _timing_offset_one, timed_dft

    cfg = VlpConfig()
    w = 2 * np.pi * F_HZ
    env, raw, stream = [], [], []
    for seed in range(8):
        x, t, jit, _ = _walking_window(np.random.default_rng(seed), N=100)
        xs, ts, js = x[50:], t[50:], jit[50:]
        d = envelope_timing_offsets(xs, ts, F_HZ, rounds=cfg.timing_rounds, prior_sigma_s=cfg.timing_prior_s)
        env.append(np.sqrt(np.mean((d - (js - js.mean())) ** 2)))
        raw.append(np.std(js))
        for n in range(50, 100, 10):  # frame n against the window of the 50 frames before it
            B = timed_dft(x[n - 50:n], t[n - 50:n] + jit[n - 50:n], F_HZ)  # even with true instants
            C = np.concatenate([B, B * w], axis=0).T
            stream.append(_timing_offset_one(x[n] - x[n - 50:n].mean(0), t[n], C, w, x.shape[1], 2) - jit[n])
    assert np.mean(env) < 0.7 * np.mean(raw)
    assert np.sqrt(np.mean(np.square(stream))) > 2 * np.mean(raw)


def test_estimator_retimes_the_window_with_envelope_offsets_before_solving():
    from vlp.estimator import VlpEstimator
    from vlp.synthetic import paper_camera, paper_room

    x, t, jit, a0 = _walking_window(np.random.default_rng(7), N=50, P=9)
    cam = replace(paper_camera(exposure_s=None), line_time_s=0.0)
    cfg = VlpConfig(poi_layout="paper3x3", hop=10**6, timing_model="envelope", exposure_correction=False)
    est = VlpEstimator(paper_room(), cam, cfg)
    for n in range(50):  # hop beyond the window: one retime at the first full window, no pose solved
        est.push_intensities(int(1_000_000_000 + round(t[n] * 1e9)), x[n])
    xs, tau = est._sdft.window()
    d = envelope_timing_offsets(xs, t - t[0], F_HZ, rounds=cfg.timing_rounds, prior_sigma_s=cfg.timing_prior_s)
    np.testing.assert_allclose(tau, t - t[0] + d, atol=1e-12)  # refitted from the stamps, not the stream's
    est._retime_envelope()  # what push_intensities does before each solve: from the stamps again
    np.testing.assert_allclose(est._sdft.window()[1], t - t[0] + d, atol=1e-12)
    assert np.max(np.abs(d)) > 1e-5


def test_timing_model_config_is_checked_and_defaults_to_old_behaviour():
    assert VlpConfig().timing_model == "window"
    with pytest.raises(ConfigError):
        VlpConfig(timing_model="bogus")
    with pytest.raises(ConfigError):
        VlpConfig(timing_rounds=0)


def test_a_copy_solved_elsewhere_is_re_timed_like_the_offline_estimator():
    """The live VLP stage pushes every frame into an estimator that never solves by itself and
    solves a pickled copy (``tools.live.vlp_stage``): with "envelope" the copy's window must be
    re-timed as the offline estimator's is (it once was not: live solved on nominal instants),
    so the two give the same amplitudes and pose, bit for bit."""
    import pickle

    from vlp.estimator import VlpEstimator
    from vlp.synthetic import paper_camera, paper_room

    x, t, _, _ = _walking_window(np.random.default_rng(3), N=70, P=9)
    cam = replace(paper_camera(exposure_s=None), line_time_s=0.0)
    cfg = VlpConfig(poi_layout="paper3x3", hop=5, timing_model="envelope", exposure_correction=False)
    offline = VlpEstimator(paper_room(), cam, cfg)
    live = VlpEstimator(paper_room(), cam, replace(cfg, hop=10**6))
    compared = 0
    for n in range(70):
        t_ns = int(1_000_000_000 + round(t[n] * 1e9))
        r_off = offline.push_intensities(t_ns, x[n])
        live.push_intensities(t_ns, x[n])
        if r_off is not None and n >= 54:  # solved windows after the first (the first is solved inline live)
            r_live = pickle.loads(pickle.dumps(live)).estimate()
            np.testing.assert_array_equal(r_live.amplitudes, r_off.amplitudes)
            np.testing.assert_array_equal(r_live.p_m, r_off.p_m)
            compared += 1
    assert compared == 4  # the windows ending at frames 54, 59, 64, 69
