"""The calibration's saturation mask (vlp.calibration.saturation_masked_means): pixels that reach
the top code in some frame of a window are left out of that window's POI means."""
import numpy as np

from vlp.calibration import saturation_masked_means
from vlp.spectrum import dft_at_bins


def test_masked_means_closed_form_and_fraction():
    rng = np.random.default_rng(3)
    T, P, S, N = 30, 2, 16, 10
    patches = rng.integers(0, 200, (T, P, S)).astype(np.uint8)
    patches[12, 0, 5] = 255  # POI 0, pixel 5 clips once in window 1 (frames 10..19)
    patches[25, 1, :] = 255  # POI 1: every pixel clips in window 2 -> plain mean kept
    ends = np.array([9, 19, 29])
    lut = np.arange(256) / 255.0
    out, frac = saturation_masked_means(patches, ends, N, 255, lut)
    vals = lut[patches]
    # window 0: nothing clips -> the plain means
    np.testing.assert_allclose(out[0], vals[0:10].mean(axis=2), rtol=0, atol=1e-15)
    # window 1, POI 0: mean over the 15 other pixels in every frame of the window
    keep = np.ones(S, bool)
    keep[5] = False
    np.testing.assert_allclose(out[1, :, 0], vals[10:20, 0][:, keep].mean(axis=1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[1, :, 1], vals[10:20, 1].mean(axis=1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(frac, [[0, 0], [1 / 16, 0], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(out[2, :, 1], vals[20:30, 1].mean(axis=1), rtol=0, atol=1e-15)


def test_clipping_over_weights_the_bright_tone_and_the_mask_removes_it():
    """Two tones on a patch whose pixel gains spread +-30 %: clipping the brightest pixels at 255
    makes the plain mean's bright / dim amplitude ratio too large (the level-dependent error of
    the simulated stops); the masked mean gives the true ratio to rounding precision."""
    N, S = 50, 256
    n = np.arange(N)
    a_bright, a_dim = 60.0, 6.0
    wave = 150.0 + a_bright * np.cos(2 * np.pi * 6 * n / N) + a_dim * np.cos(2 * np.pi * 13 * n / N + 0.7)
    gains = np.linspace(0.7, 1.3, S)  # floor albedo / lens shading across the POI
    lin = gains[None, :] * wave[:, None]  # (N, S) linear values, peaks up to 280
    clipped = np.minimum(lin, 255.0)
    B_plain = dft_at_bins(clipped.mean(axis=1)[:, None], np.array([6, 13]))[0]
    ratio_plain = abs(B_plain[0]) / abs(B_plain[1])
    # the same through the mask (codes as float "patches", top code 255)
    out, frac = saturation_masked_means(clipped[:, None, :], np.array([N - 1]), N, 255.0)
    B_mask = dft_at_bins(out[0], np.array([6, 13]))[0]
    assert 0.05 < frac[0, 0] < 0.3
    assert abs(abs(B_mask[0]) / abs(B_mask[1]) - a_bright / a_dim) < 1e-9
    assert ratio_plain > 1.005 * a_bright / a_dim  # expansion: the bright tone over-weighted
