"""vlp.poi, vlp.intensity, vlp.spectrum: closed forms of eq. (3, 4, 6) and the sliding DFT."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.intensity import inverse_tone_curve, linearisation_lut, patch_index, poi_means, tone_curve
from vlp.poi import layout_from_config, make_layout, paper_grid_px
from vlp.spectrum import (AmplitudeCorrection, LedConflictError, SlidingDft, aliased_bin, amplitude_noise,
                          amplitudes, dft_at_bins, exposure_gain, led_bins_checked, noise_bins_for,
                          rolling_shutter_gain, window_spectra)

PAPER_F = np.array([101.0, 106.0, 113.0, 120.0])


def exposed_sinusoid(f_hz, amp, phase, t_start_s, exposure_s, dc=1.0):
    """Mean of dc + amp sin(2 pi f t + phase) over [t, t + exposure] (exact antiderivative)."""
    w = 2 * np.pi * f_hz
    t1 = t_start_s + exposure_s
    return dc + amp * (np.cos(w * t_start_s + phase) - np.cos(w * t1 + phase)) / (w * exposure_s)


def test_paper_bins_are_1_6_13_20_and_derived_for_other_rates():
    assert np.array_equal(aliased_bin(PAPER_F, 50.0, 50), [1, 6, 13, 20])
    # 30 fps: 101 -> 11 Hz, 106 -> 16 -> folded 14 Hz, bins f_alias N / f_c
    np.testing.assert_allclose(aliased_bin([101.0, 106.0], 30.0, 60), [22.0, 28.0])
    with pytest.raises(ConfigError):
        led_bins_checked(np.array([101.0, 151.0]), 50.0, 50)  # both alias to 1 Hz


def test_led_conflicts_name_the_leds_and_the_camera_keys_at_fault():
    """``LedConflictError`` (a ConfigError) carries the indices of the LEDs at fault and the camera
    model's keys, so that the CLI can name the lines of the files they came from (session 16)."""
    cases = [
        (lambda: led_bins_checked(np.array([120.0, 101.0, 151.0, 113.0]), 50.0, 50), (1, 2), ("rate_hz",),
         "LED frequencies [120.0, 101.0, 151.0, 113.0] Hz alias to bins [20.0, 1.0, 1.0, 13.0] closer than one bin "
         "at 50 fps, N = 50"),
        (lambda: led_bins_checked(np.array([101.0, 100.0, 125.0]), 50.0, 50), (1, 2), ("rate_hz",),
         "LED frequencies [100.0, 125.0] Hz alias to DC/Nyquist at 50 fps, N = 50"),  # (0 Hz and 25 Hz)
        (lambda: AmplitudeCorrection.for_camera([106.0, 101.0], 1 / 101, 0.0, 32), (1,), ("exposure_s",),
         "exposure 0.00990099 s nulls LED frequencies [101.0] Hz (sinc zero)"),
        (lambda: AmplitudeCorrection.for_camera([106.0, 101.0], 0.002, 1 / (32 * 106), 32), (0,), ("line_time_s",),
         "line time 0.000294811 s over 32-row POIs nulls LED frequencies [106.0] Hz (sinc zero)"),
        (lambda: AmplitudeCorrection.for_camera([106.0, 101.0], None, 1 / (32 * 106), 32), (0,), ("line_time_s",),
         "line time 0.000294811 s over 32-row POIs nulls LED frequencies [106.0] Hz (sinc zero)"),  # (no exposure)
        (lambda: AmplitudeCorrection.for_camera([101.0], 0.97 / 101, 0.97 / (32 * 101), 32), (0,),
         ("exposure_s", "line_time_s"), "exposure 0.00960396 s and line time 0.000300124 s over 32-row POIs null "
                                        "LED frequencies [101.0] Hz (sinc zero)")]  # (each alone keeps 3 %)
    for call, leds, keys, message in cases:
        with pytest.raises(LedConflictError) as info:
            call()
        assert isinstance(info.value, ConfigError)
        assert (info.value.leds, info.value.camera_keys, str(info.value)) == (leds, keys, message)


def test_amplitude_of_exposed_sinusoid_matches_closed_form_with_sinc():
    """Frames integrate over the exposure: 2|B_q| = a |sinc(pi f tau)|, corrected back to a."""
    fc, N, tau = 50.0, 50, 1.0 / 500.0
    amps = np.array([0.3, 0.2, 0.15, 0.1])
    phases = np.array([0.1, 1.2, 2.3, -0.4])
    t = 0.013 + np.arange(N) / fc
    x = sum(exposed_sinusoid(f, a, ph, t, tau, dc=0.25) for f, a, ph in zip(PAPER_F, amps, phases))
    B = dft_at_bins(x[:, None], aliased_bin(PAPER_F, fc, N))  # (1, 4)
    sinc = np.abs(np.sin(np.pi * PAPER_F * tau) / (np.pi * PAPER_F * tau))
    np.testing.assert_allclose(2 * np.abs(B[0]), amps * sinc, rtol=1e-10)
    np.testing.assert_allclose(exposure_gain(PAPER_F, tau), sinc, rtol=1e-12)
    corr = AmplitudeCorrection.for_camera(PAPER_F, tau, 0.0, 32)
    np.testing.assert_allclose(amplitudes(B, corr)[0], amps, rtol=1e-10)
    # sinc(pi f tau) at 1/500 s for 120 Hz is 0.908: uncorrected, LED 3 reads 9 % low
    assert sinc[3] == pytest.approx(0.90791, abs=1e-5)


def test_rolling_shutter_row_average_factor():
    """A POI of H rows, row r delayed r*lt, averages H phases: Dirichlet factor, then corrected."""
    fc, N, tau, lt, H = 50.0, 50, 0.002, 3.0e-5, 32
    f, a = 113.0, 0.4
    t = np.arange(N) / fc
    rows = np.arange(H) * lt
    x = np.mean([exposed_sinusoid(f, a, 0.3, t + d, tau) for d in rows], axis=0)
    B = dft_at_bins(x[:, None], aliased_bin([f], fc, N))
    expect = abs(np.mean(np.exp(2j * np.pi * f * rows)))
    np.testing.assert_allclose(rolling_shutter_gain([f], lt, H), [expect], rtol=1e-12)
    corr = AmplitudeCorrection.for_camera([f], tau, lt, H)
    np.testing.assert_allclose(amplitudes(B, corr), [[a]], rtol=1e-10)


def test_sliding_dft_equals_batch_dft_and_fft():
    rng = np.random.default_rng(3)
    N, P, T = 50, 9, 400
    x = rng.normal(100.0, 5.0, size=(T, P))
    bins = np.array([1.0, 6.0, 13.0, 20.0, 7.5])  # 7.5: a fractional bin (another frame rate)
    sd = SlidingDft(N, bins, P, resync=137)
    batch = window_spectra(x, bins, N)
    fft = np.fft.fft(x[np.arange(T - N, T)], axis=0)[[1, 6, 13, 20]].T / N
    for i in range(T):
        sd.push(x[i])
        if sd.full:
            ref = dft_at_bins(x[i - N + 1: i + 1], bins)
            np.testing.assert_allclose(sd.spectrum(), ref, rtol=0, atol=1e-9)
            np.testing.assert_allclose(batch[i - N + 1], ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sd.spectrum()[:, :4], fft, atol=1e-9)
    np.testing.assert_allclose(sd.window(), x[-N:], atol=0)


def test_amplitude_noise_estimate_matches_monte_carlo():
    """White noise s: noise-bin estimate sqrt(2 E|B|^2) = s sqrt(2/N) = std of the amplitude."""
    rng = np.random.default_rng(7)
    N, trials, s = 50, 4000, 0.5
    n = np.arange(N)
    x = 3.0 * np.cos(2 * np.pi * 6 * n / N + 0.4) + s * rng.standard_normal((trials, N))
    q = np.array([6.0])
    qn = noise_bins_for(q, N, 4)
    assert not np.any(np.abs(qn - 6) < 2)
    B = window_spectra(x.T, np.concatenate([q, qn]), N, hop=N)[0]  # (trials, 5)
    corr = AmplitudeCorrection(np.ones(1))
    a = amplitudes(B[:, :1], corr)[:, 0]
    est = amplitude_noise(B[:, 1:], corr)[:, 0]
    assert np.std(a) == pytest.approx(s * np.sqrt(2 / N), rel=0.05)
    assert np.mean(est**2) ** 0.5 == pytest.approx(s * np.sqrt(2 / N), rel=0.05)
    assert np.mean(a) == pytest.approx(3.0, abs=0.005)


def test_paper_poi_grid_and_scaling():
    g = paper_grid_px((1920, 1080))
    expect = np.array([(300 * j + 200, 300 * k + 200) for k in range(3) for j in range(3)], float)
    np.testing.assert_allclose(g, expect)
    g640 = paper_grid_px((640, 360))
    np.testing.assert_allclose(g640, expect / 3.0)
    lay = layout_from_config("paper3x3", 32, (1920, 1080))
    assert lay.rows[0] == (184, 216) and lay.cols[0] == (184, 216)
    np.testing.assert_allclose(lay.patch_centers_px, expect - 0.5)  # 32 px: centre between pixels
    assert len(layout_from_config("grid:4", 8, (640, 360))) == 16
    with pytest.raises(ConfigError):
        make_layout(g, 24, (1920, 1080))


def test_tone_curves_round_trip_and_linearised_means():
    e = np.linspace(0.0, 1.0, 101)
    for name in ("linear", "srgb", "gamma:2.2"):
        np.testing.assert_allclose(inverse_tone_curve(tone_curve(e, name), name), e, atol=1e-12)
    assert inverse_tone_curve(np.array([0.5]), "gamma:2.2")[0] == pytest.approx(0.5**2.2)
    # a frame whose pixels encode irradiance through sRGB: the linearised POI mean is the mean irradiance
    rng = np.random.default_rng(1)
    irr = rng.uniform(0.1, 0.9, size=(64, 64))
    frame = np.round(tone_curve(irr, "srgb") * 65535).astype(np.uint16)
    lay = make_layout(np.array([[16.0, 16.0], [40.0, 30.0]]), 16, (64, 64))
    lut = linearisation_lut(16, "srgb")
    m = poi_means(frame, lay, lut)
    for i, ((v0, v1), (u0, u1)) in enumerate(zip(lay.rows, lay.cols)):
        assert m[i] == pytest.approx(irr[v0:v1, u0:u1].mean(), abs=2e-5)
    np.testing.assert_allclose(poi_means(frame, lay, lut, patch_index(lay, 64)), m, rtol=1e-14)
    with pytest.raises(ConfigError):
        inverse_tone_curve(e, "log")


def test_timed_fit_is_eq3_on_uniform_instants_and_slides_exactly():
    from vlp.spectrum import SlidingTimedDft, timed_dft

    rng = np.random.default_rng(9)
    N, P = 50, 9
    x = rng.normal(0.5, 0.05, size=(300, P))
    t = np.arange(300) / 50.0
    B_fit = timed_dft(x[:N], t[:N], PAPER_F)  # true frequencies; eq. (3) at the aliased bins
    B_dft = dft_at_bins(x[:N], aliased_bin(PAPER_F, 50.0, N))
    np.testing.assert_allclose(np.abs(B_fit), np.abs(B_dft), rtol=1e-9, atol=1e-12)
    tau = t + rng.normal(0.0, 3e-4, size=len(t))  # jittered instants
    sd = SlidingTimedDft(N, PAPER_F, P, resync=77)
    for i in range(len(t)):
        sd.push(x[i], tau[i])
        if sd.full:
            np.testing.assert_allclose(sd.spectrum(), timed_dft(x[i - N + 1: i + 1], tau[i - N + 1: i + 1], PAPER_F),
                                       atol=1e-9)
    np.testing.assert_allclose(sd.mean(), x[-N:].mean(axis=0), rtol=1e-12)


def test_timing_correction_recovers_frame_jitter_and_amplitudes():
    """0.22 ms rms exposure-start jitter (the simulator's figure): the per-frame offsets are
    recovered from the window itself and the amplitudes with them; the plain DFT errs ~7x more."""
    from vlp.spectrum import corrected_window_spectrum, timed_dft

    rng = np.random.default_rng(12)
    N, P = 50, 9
    a = rng.uniform(0.02, 0.16, size=(P, 4))
    ph = rng.uniform(0, 2 * np.pi, size=4)
    t = np.arange(N) / 50.0
    jit = rng.normal(0.0, 2.2e-4, size=N)
    x = (a[None] * (1 + np.sin(2 * np.pi * PAPER_F * (t + jit)[:, None, None] + ph))).sum(-1)
    B, delta = corrected_window_spectrum(x, t, PAPER_F)
    assert np.std(delta - (jit - jit.mean())) < 4e-5
    err_corr = np.abs(2 * np.abs(B) - a).max()
    err_plain = np.abs(2 * np.abs(timed_dft(x, t, PAPER_F)) - a).max()
    assert err_corr < 2.5e-3 and err_plain > 4 * err_corr  # measured 1.8e-3 vs 1.2e-2
