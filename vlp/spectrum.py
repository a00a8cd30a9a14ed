"""Amplitude of each LED at each POI over a window of N frames (paper eq. 3, 4, 6).

LED k emits f_k (101, 106, 113, 120 Hz) and the camera samples at f_c, so the POI intensity
sequence carries f_k aliased to ``aliased_frequency_hz(f_k, f_c)`` in [0, f_c / 2], i.e. the
DFT bin q_k = f_alias N / f_c of eq. (3) (1, 6, 13, 20 for the paper's 50 fps, N = 50).  The bin is
derived here from the frequency and the frame rate, never stored.  q_k need not be an integer
(another frame rate): the same single-bin DFT is then evaluated at the fractional bin.

eq. (3)  B_q = (1/N) sum_n I_n exp(-j 2 pi n q / N),  n = 0..N-1 inside the window.

``SlidingDft`` updates B at the LED bins (plus a few noise bins) per frame in O(bins x POIs):
S <- (S - I_old) e^{j w} + I_new e^{-j w (N - 1)}, w = 2 pi q / N, re-summed from its ring
buffer every ``resync`` frames so rounding cannot accumulate.  ``window_spectra`` is the batch
equivalent for experiments.

Amplitude (eq. 4, 6): an exposure of tau seconds integrates the sinusoid, multiplying its
amplitude by sinc(pi f_k tau) (sinc x = sin x / x, the true f_k, not the alias).  A rolling
shutter starts row r later by r * line_time, so a POI of H rows averages H phases of f_k:
factor |sin(pi f_k H lt) / (H sin(pi f_k lt))|.  ``amplitudes`` returns
a_k = 2 |B_{q_k}| / (|sinc| x rolling factor), the sinusoid's amplitude in intensity units
before exposure and row averaging; the common factor eta |beta| of eq. (6) is left in C'.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.linalg.lapack import dgeqrf as _dgeqrf, dorgqr as _dorgqr, dposv as _dposv, dtrtrs as _dtrtrs

from datasets.errors import ConfigError

from .jit import compile_kernel
from .spectrum_kernel import _envelope_kernel

try:  # numpy's LAPACK gufuncs behind linalg.lstsq / qr / solve (``envelope_timing_offsets``)
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - other numpy builds: the public functions
    _umath_linalg = None


def _lstsq(A: np.ndarray, b: np.ndarray, rcond: float) -> np.ndarray:
    """``np.linalg.lstsq(A, b, rcond)[0]`` for finite 2-D float arrays, without the wrapper."""
    if _umath_linalg is None:
        return np.linalg.lstsq(A, b, rcond=rcond)[0]
    return _umath_linalg.lstsq(A, b, rcond, signature="ddd->ddid")[0]


def _qr_q_r(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reduced QR of a finite tall 2-D float array through LAPACK (dgeqrf, dorgqr): (Q, R)."""
    qr, tau, _, _ = _dgeqrf(A)
    R = np.triu(qr[:A.shape[1]])
    return _dorgqr(qr, tau, overwrite_a=1)[0], R


def _spd_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """M^-1 b for a symmetric positive definite M by Cholesky (LAPACK dposv), ``_solve1`` (LU)
    where the factorisation fails."""
    _, x, info = _dposv(M, b[:, None])
    return x[:, 0] if info == 0 else _solve1(M, b)


def _solve1(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(M, b)`` for a finite square M and a vector b, without the wrapper."""
    if _umath_linalg is None:
        return np.linalg.solve(M, b)
    return _umath_linalg.solve1(M, b, signature="dd->d")


def aliased_frequency_hz(frequency_hz: np.ndarray | float, frame_rate_hz: float) -> np.ndarray:
    """f folded into [0, f_c / 2] by sampling at f_c."""
    f = np.mod(np.asarray(frequency_hz, dtype=float), frame_rate_hz)
    return np.where(f > frame_rate_hz / 2.0, frame_rate_hz - f, f)


def aliased_bin(frequency_hz: np.ndarray | float, frame_rate_hz: float, n_window: int) -> np.ndarray:
    """Bin q_k of eq. (3) for LED frequency f_k: f_alias N / f_c (fractional when not exact)."""
    q = aliased_frequency_hz(frequency_hz, frame_rate_hz) * n_window / frame_rate_hz
    qr = np.round(q)
    return np.where(np.abs(q - qr) < 1e-9, qr, q)


class LedConflictError(ConfigError):
    """The camera's timing and the LED frequencies leave some LEDs unmeasurable: the frame rate
    (with the window length) puts them on one DFT bin or at DC / Nyquist (``led_bins_checked``),
    or the exposure or the rolling shutter nulls their flicker (``AmplitudeCorrection``).
    ``leds``: the indices (into the frequencies) of the LEDs at fault; ``camera_keys``: the
    camera model's fields at fault (``rate_hz``, ``exposure_s``, ``line_time_s``), for a caller
    that knows which files those values came from (this library does not)."""

    def __init__(self, message: str, leds: tuple[int, ...], camera_keys: tuple[str, ...]):
        super().__init__(message)
        self.leds = leds
        self.camera_keys = camera_keys


def led_bins_checked(frequency_hz: np.ndarray, frame_rate_hz: float, n_window: int) -> np.ndarray:
    """``aliased_bin`` plus a check that LEDs do not share a bin nor sit at DC / Nyquist
    (``LedConflictError`` otherwise)."""
    q = aliased_bin(frequency_hz, frame_rate_hz, n_window)
    bad = (q < 0.5) | (q > n_window / 2.0 - 0.5)
    if np.any(bad):
        raise LedConflictError(f"LED frequencies {[float(f) for f in np.asarray(frequency_hz)[bad]]} Hz alias to "
                               f"DC/Nyquist at {frame_rate_hz:g} fps, N = {n_window}",
                               tuple(np.flatnonzero(bad).tolist()), ("rate_hz",))
    d = np.abs(q[:, None] - q[None, :]) + np.eye(len(q)) * 1e9
    if len(q) > 1 and d.min() < 1.0:
        freqs, bins = [float(f) for f in frequency_hz], [float(b) for b in q]  # (not "np.float64(101.0)")
        raise LedConflictError(f"LED frequencies {freqs} Hz alias to bins {bins} closer "
                               f"than one bin at {frame_rate_hz:g} fps, N = {n_window}",
                               tuple(np.flatnonzero(d.min(axis=1) < 1.0).tolist()), ("rate_hz",))
    return q


def noise_bins_for(led_bins: np.ndarray, n_window: int, count: int) -> np.ndarray:
    """``count`` integer bins in 2..N/2-1, away (>= 2 bins) from every LED bin, evenly spread."""
    candidates = [q for q in range(2, (n_window + 1) // 2)
                  if np.all(np.abs(q - np.asarray(led_bins)) >= 2.0)]
    if not candidates:
        candidates = [q for q in range(1, (n_window + 1) // 2)
                      if np.all(np.abs(q - np.asarray(led_bins)) >= 1.0)]
    if not candidates:
        raise ConfigError(f"no DFT bin is free of LEDs for the noise estimate at N = {n_window}")
    idx = np.unique(np.linspace(0, len(candidates) - 1, min(count, len(candidates))).round().astype(int))
    return np.array([candidates[i] for i in idx], dtype=float)


def exposure_gain(frequency_hz: np.ndarray, exposure_s: float | None) -> np.ndarray:
    """|sinc(pi f tau)| of eq. (4, 6): amplitude kept by an exposure of ``exposure_s``."""
    f = np.asarray(frequency_hz, dtype=float)
    if not exposure_s:
        return np.ones_like(f)
    return np.abs(np.sinc(f * exposure_s))  # numpy sinc(x) = sin(pi x) / (pi x)


def rolling_shutter_gain(frequency_hz: np.ndarray, line_time_s: float, n_rows: int) -> np.ndarray:
    """|mean_r exp(j 2 pi f r lt)| over the ``n_rows`` rows of a POI (1 for a global shutter)."""
    f = np.asarray(frequency_hz, dtype=float)
    if not line_time_s or n_rows <= 1:
        return np.ones_like(f)
    x = f * line_time_s
    return np.abs(np.sinc(n_rows * x) / np.sinc(x))


def dft_at_bins(intensities: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """eq. (3) on one window: (N, P) intensities -> (P, M) complex B at ``bins`` (M,)."""
    x = np.asarray(intensities, dtype=float)
    n = x.shape[0]
    phasor = np.exp(-2j * np.pi * np.outer(np.arange(n), np.asarray(bins, float)) / n)  # (N, M)
    return x.T @ phasor / n


def window_spectra(intensities: np.ndarray, bins: np.ndarray, n_window: int, hop: int = 1) -> np.ndarray:
    """(T, P) intensities -> (W, P, M) eq. (3) spectra of windows ending at N-1, N-1+hop, ..."""
    x = np.asarray(intensities, dtype=float)
    if x.shape[0] < n_window:
        return np.zeros((0, x.shape[1], len(bins)), dtype=complex)
    win = sliding_window_view(x, n_window, axis=0)[::hop]  # (W, P, N)
    phasor = np.exp(-2j * np.pi * np.outer(np.arange(n_window), np.asarray(bins, float)) / n_window)
    return win @ phasor / n_window


def window_end_indices(n_frames: int, n_window: int, hop: int = 1) -> np.ndarray:
    """Index of the last frame of each window of ``window_spectra``."""
    return np.arange(n_window - 1, n_frames, hop)


@dataclass(frozen=True)
class AmplitudeCorrection:
    """Per-LED divisor of 2|B|: exposure sinc times rolling-shutter factor (eq. 4, 6)."""

    gain: np.ndarray  # (K,)

    @staticmethod
    def for_camera(frequency_hz: np.ndarray, exposure_s: float | None, line_time_s: float,
                   poi_rows: int, enabled: bool = True) -> "AmplitudeCorrection":
        f = np.asarray(frequency_hz, dtype=float)
        if not enabled:
            return AmplitudeCorrection(np.ones_like(f))
        g_exposure, g_shutter = exposure_gain(f, exposure_s), rolling_shutter_gain(f, line_time_s, poi_rows)
        g = g_exposure * g_shutter
        if np.any(g < 1e-3):
            nulled = g < 1e-3
            keys = tuple(k for k, gk in (("exposure_s", g_exposure), ("line_time_s", g_shutter))
                         if np.any(gk[nulled] < 1e-3)) or ("exposure_s", "line_time_s")
            by = [f"exposure {exposure_s:g} s" if k == "exposure_s" else
                  f"line time {line_time_s:g} s over {poi_rows}-row POIs" for k in keys]
            raise LedConflictError(f"{' and '.join(by)} null{'s' if len(by) == 1 else ''} LED frequencies "
                                   f"{[float(x) for x in f[nulled]]} Hz (sinc zero)",
                                   tuple(np.flatnonzero(nulled).tolist()), keys)
        return AmplitudeCorrection(g)


def amplitudes(spectrum_leds: np.ndarray, correction: AmplitudeCorrection) -> np.ndarray:
    """(…, P, K) complex B at the LED bins -> corrected sinusoid amplitudes a = 2|B| / gain."""
    return 2.0 * np.abs(spectrum_leds) / correction.gain


def amplitude_noise(spectrum_noise: np.ndarray, correction: AmplitudeCorrection) -> np.ndarray:
    """(…, P, K) std of ``amplitudes`` from the noise bins (…, P, M_noise).

    White noise of variance s^2 gives E|B|^2 = s^2 / N at every bin, and an amplitude 2|B| whose
    in-phase part has std 2 sqrt(s^2 / 2N) = sqrt(2 E|B|^2).
    """
    a = np.abs(spectrum_noise)
    p = np.add.reduce(a * a, axis=-1) / a.shape[-1]  # (…, P) mean |B|^2
    return np.sqrt(2.0 * p)[..., None] / correction.gain


def phases(spectrum_leds: np.ndarray) -> np.ndarray:
    """Phase of B at each LED bin (rad), relative to the window's first frame (eq. 4)."""
    return np.angle(spectrum_leds)


def oldest_first(ring: np.ndarray, k: int) -> np.ndarray:
    """A ring buffer's rows from slot ``k`` (the oldest) on: ``np.roll(ring, -k, axis=0)``
    without its per-call overhead (a new array either way)."""
    return np.concatenate((ring[k:], ring[:k]))


class _FrameWindow:
    """Fill state shared by the sliding spectra: ``n_window`` frames, ``_count`` pushed so far."""

    n_window: int
    _count: int

    @property
    def full(self) -> bool:
        return self._count >= self.n_window

    @property
    def count(self) -> int:
        return self._count


class SlidingDft(_FrameWindow):
    """eq. (3) at fixed bins, updated per frame (O(bins x POIs) per push).

    ``push(x)`` with the (P,) POI means of a new frame; ``full`` once N frames are in;
    ``spectrum()`` -> (P, M) complex B of the last N frames (window start = n 0 of eq. 3).
    """

    def __init__(self, n_window: int, bins: np.ndarray, n_poi: int, resync: int | None = None):
        self.n_window = int(n_window)
        self.bins = np.asarray(bins, dtype=float)
        w = 2.0 * np.pi * self.bins / self.n_window
        self._rot = np.exp(1j * w)  # (M,)
        self._tail = np.exp(-1j * w * (self.n_window - 1))  # (M,)
        self._phasor = np.exp(-1j * np.outer(np.arange(self.n_window), w))  # (N, M)
        self._ring = np.zeros((self.n_window, n_poi))
        self._sum = np.zeros((n_poi, len(self.bins)), dtype=complex)
        self._count = 0
        self._resync = int(resync) if resync else 20 * self.n_window


    def window(self) -> np.ndarray:
        """(N, P) intensities of the current window, oldest first."""
        return oldest_first(self._ring, self._count % self.n_window)

    def push(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float)
        slot = self._count % self.n_window
        if self._count < self.n_window:
            self._ring[slot] = x
            self._count += 1
            if self._count == self.n_window:
                self._sum = self._ring.T @ self._phasor
            return
        old = self._ring[slot]
        self._sum = (self._sum - old[:, None]) * self._rot + x[:, None] * self._tail
        self._ring[slot] = x
        self._count += 1
        if self._count % self._resync == 0:
            self._sum = self.window().T @ self._phasor

    def spectrum(self) -> np.ndarray:
        if not self.full:
            raise ValueError(f"sliding DFT holds {self._count} of {self.n_window} frames")
        return self._sum / self.n_window


# --------------------------------------------------------------------------------------------
# Frame-timing correction (beyond the paper).  A phone's true exposure starts jitter around the
# frame stamps (the simulator: 0.22 ms rms).  At 101-120 Hz that is a phase noise of ~0.15 rad,
# which smears the strongest LED over every bin and buries the weak ones.  The offset delta_n of
# frame n is common to all POIs and LEDs, so it is estimated from the window's own spectrum:
#   x_ni ~ c_i + sum_k 2 Re(B_ik exp(j 2 pi f_k (t_n + delta_n)))
# linearised in delta_n and solved over the P POIs (one scalar per frame, O(K P) work).  The DFT
# is then evaluated at the true LED frequencies f_k on the corrected instants t_n + delta_n; on
# uniform instants this is eq. (3) at the aliased bin (same magnitude), and the leakage between
# LEDs under jitter shrinks from 2 pi f_k delta to 2 pi (f_k - f_l) delta.


def timing_offset(x: np.ndarray, t_s: np.ndarray, B: np.ndarray, frequencies_hz: np.ndarray,
                  mean: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Per-frame offsets delta (T,) [s] of frames ``x`` (T, P) at nominal ``t_s`` (T,), given the
    window's time-referenced spectrum ``B`` (P, K) at ``frequencies_hz`` (K,) and POI means (P,).

    Gauss-Newton on pred_n = mean + 2 Re(sum_k B_k e^{j w_k (t_n + delta_n)}), one scalar per
    frame: with z = e^{j w (t + delta)} (T, K), pred = mean + 2 Re(z B^T) and
    d pred / d delta = -2 Im((z w) B^T), both from one (T, K) x (K, 2P) product per iteration.
    """
    x = np.atleast_2d(np.asarray(x, float))
    t = np.atleast_1d(np.asarray(t_s, float))
    w = 2.0 * np.pi * np.asarray(frequencies_hz, float)  # (K,)
    B = np.asarray(B)
    n_poi = B.shape[0]
    C = np.concatenate([B, B * w], axis=0).T  # (K, 2P): [B^T | (B w)^T]
    xm = x - mean
    if len(t) == 1:  # the streaming case: one frame, scalar arithmetic (same steps)
        return np.array([_timing_offset_one(xm[0], float(t[0]), C, w, n_poi, iterations)])
    delta = np.zeros(len(t))
    for _ in range(iterations):
        Z = np.exp(1j * np.outer(t + delta, w)) @ C  # (T, 2P)
        res = xm - 2.0 * Z.real[:, :n_poi]  # x - pred
        g = Z.imag[:, n_poi:]  # -(d pred / d delta) / 2
        den = np.add.reduce(g * g, axis=1)
        num = np.add.reduce(res * g, axis=1)
        # step = sum(res * dpred) / sum(dpred^2) with dpred = -2 g
        step = np.where(den > 0, -0.5 * num / np.where(den > 0, den, 1.0), 0.0)
        delta = delta + step
    return delta


def _timing_offset_one(xm: np.ndarray, t: float, C: np.ndarray, w: np.ndarray, n_poi: int,
                       iterations: int) -> float:
    """``timing_offset`` of one frame: ``xm`` (P,) = x - mean, ``C`` (K, 2P) as there."""
    delta = 0.0
    for _ in range(iterations):
        Z = np.exp((1j * (t + delta)) * w) @ C  # (2P,)
        res = xm - 2.0 * Z.real[:n_poi]
        g = Z.imag[n_poi:]
        den = float(g @ g)
        if den > 0:
            delta += -0.5 * float(res @ g) / den
    return delta


def envelope_timing_offsets(x: np.ndarray, t_s: np.ndarray, frequencies_hz: np.ndarray, *, rounds: int = 3,
                            poly_order: int = 2, max_offset_s: float = 0.002,
                            prior_sigma_s: float | None = None, jit: bool = True) -> np.ndarray:
    """(N,) exposure-start offsets [s] of one window's frames ``x`` (N, P) at nominal instants
    ``t_s`` (N,) under a moving-window model (``VlpConfig.timing_model`` "envelope"): per POI a
    polynomial level of order ``poly_order`` in time plus each tone with a LINEAR envelope,
    x_n = sum_j c_j s_n^j + sum_k (a_k + a'_k s_n) cos(w_k tau_n) + (b_k + b'_k s_n) sin(w_k tau_n),
    s = (tau - mean tau) / span, tau_n = t_n + delta_n.  ``rounds`` Gauss-Newton steps on the
    N offsets (shared by all POIs) with the linear coefficients projected out (variable
    projection, Golub and Pereyra 1973); the offsets' mean is removed (a common offset is a
    phase) and they are clipped to +- ``max_offset_s``.  ``prior_sigma_s``: a zero-mean Gaussian
    prior on each offset (MAP step, the residual variance of the fit as the data's variance:
    where the model does not describe the window, the offsets stay near 0).

    Why: a walking phone's POI slides ~1 m per window, its DC level drifts by several LED
    amplitudes and its amplitudes change by tens of percent; the streaming estimate compares
    each new frame, at the window's edge, with the window's mean level and mean tones, and
    reads the difference as a timing offset (paper-walk: 0.8 ms rms against 0.22 ms true).

    Speed (issue 6; this runs at every solve of the tracker): the fit is a reduced QR of the
    design (LAPACK dgeqrf / dorgqr, whose Q is also the hat matrix's) and the Gauss-Newton step a
    Cholesky solve (dposv), about 0.65x the CPU of numpy's SVD lstsq, QR and LU solve; where R's
    pivots say the design is (near) rank-deficient the coefficients come from lstsq with its
    default cut-off, as before.  The offsets equal that formulation's to rounding (<= 5e-14 s,
    tests/test_vlp_spectrum_envelope.py); the demo walk's VLP fixes moved by <= 3e-9 m (session 6).

    ``jit`` (default True): with numba installed (REFREC_JIT not 0) the same rounds run as one
    compiled kernel (``_envelope_kernel``: 0.26-0.30 against 0.39 ms a window on the bench walk;
    the offsets equal to <= 1.1e-13 s on the bench and demo walks' windows, the demo's VLP fixes
    to 1.3e-12 m, tests/test_replayspeed_kernels.py); False, or a window the kernel declines: the
    numpy path."""
    x = np.asarray(x, float)
    t = np.asarray(t_s, float)
    w = 2.0 * np.pi * np.asarray(frequencies_hz, float)
    if not (np.isfinite(x).all() and np.isfinite(t).all()):
        raise np.linalg.LinAlgError("envelope timing fit: non-finite POI intensities or instants")
    k = len(w)
    n = len(t)
    o = poly_order + 1
    powers = np.arange(o)
    rcond = np.finfo(float).eps * max(n, o + 4 * k)  # numpy lstsq's default cut-off
    kernel = _jit_envelope() if jit and n >= o + 4 * k and (prior_sigma_s is None or prior_sigma_s > 0) else None
    if kernel is not None:
        status, delta = kernel(np.ascontiguousarray(x), np.ascontiguousarray(t), np.ascontiguousarray(w), int(rounds),
                               o, float(max_offset_s), -1.0 if prior_sigma_s is None else float(prior_sigma_s), rcond)
        if status > 0:
            return delta
    diag = np.arange(n) * (n + 1)  # flat indices of an (n, n) matrix's diagonal
    delta = np.zeros(n)
    for _ in range(max(int(rounds), 1)):
        tau = t + delta
        span = max(float(tau.max() - tau.min()), 1e-9)  # (np.ptp)
        s = (tau - np.add.reduce(tau) / n) / span  # (tau.mean())
        ph = np.multiply(tau[:, None], w)  # (np.outer)
        c, sn = np.cos(ph), np.sin(ph)
        sc = s[:, None]
        A = np.concatenate([sc ** powers, c, sn, sc * c, sc * sn], axis=1)
        Qa, R = _qr_q_r(A)
        r_diag = np.abs(np.diagonal(R))
        if r_diag.min() > rcond * r_diag.max():  # well conditioned: A = Q R, coef = R^-1 Q^T x
            Qx = Qa.T @ x
            coef = _dtrtrs(R, Qx)[0]
            res = x - Qa @ Qx  # (N, P) = x - A coef
        else:  # (near) rank-deficient: lstsq's cut-off decides, as np.linalg.lstsq(A, x, rcond=None)
            coef = _lstsq(A, x, rcond)
            res = x - A @ coef
        a, b, da, db = coef[o:o + k], coef[o + k:o + 2 * k], coef[o + 2 * k:o + 3 * k], coef[o + 3 * k:o + 4 * k]
        # d x_n / d tau_n of the tones (the envelopes' and the level's slopes are ~1/span, negligible
        # against w_k and left out): sum_k w_k [-(a + a' s) sin + (b + b' s) cos]
        wc = w[:, None]
        d = -(sn @ (wc * a) + (sc * sn) @ (wc * da)) + (c @ (wc * b) + (sc * c) @ (wc * db))  # (N, P)
        # Gauss-Newton on the offsets with the coefficients projected out (variable projection):
        # every POI shares the design A, so with H = Q Q^T its hat matrix the normal matrix is
        # (sum_p d_p d_p^T) o (I - H) (Hadamard) and the right side sum_p d_p o r_p.
        G = d @ d.T
        M = G * (Qa @ Qa.T)
        np.negative(M, out=M)
        M.flat[diag] += G.flat[diag]  # G o (I - H), in place
        rhs = np.add.reduce(d * res, axis=1)
        if prior_sigma_s is None:
            trace = float(np.trace(M))
            M += trace / n ** 2  # (+ trace / n^2 * ones: the offsets' mean, a phase, is fixed)
            M.flat[diag] += 1e-9 * trace / n + 1e-300
            b_rhs = rhs
        else:  # MAP with delta ~ N(0, prior^2) and the residual variance the fit leaves (model error included)
            var_r = float(np.add.reduce((res * res).ravel())) / max(res.size - A.shape[1] * res.shape[1] - n, 1)
            lam = var_r / prior_sigma_s ** 2
            M.flat[diag] += lam
            b_rhs = rhs - lam * delta
        step = _spd_solve(M, b_rhs)
        delta = delta + step
        delta -= np.add.reduce(delta) / n
        delta = np.minimum(np.maximum(delta, -max_offset_s), max_offset_s)  # (np.clip)
    return delta


def _design(t_s: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 1 + 2M) columns [1, cos(w t), sin(w t)] of the sinusoid fit."""
    wt = np.outer(np.asarray(t_s, float), w)
    return np.concatenate([np.ones((len(wt), 1)), np.cos(wt), np.sin(wt)], axis=1)


def _coefficients_to_B(coef: np.ndarray, m: int) -> np.ndarray:
    """(1 + 2M, P) fit coefficients -> (P, M) B with x = c0 + sum 2 Re(B exp(j w t))."""
    return ((coef[1:1 + m] - 1j * coef[1 + m:]) / 2.0).T


def timed_dft(x: np.ndarray, t_s: np.ndarray, frequencies_hz: np.ndarray) -> np.ndarray:
    """Spectrum on arbitrary instants: least-squares fit of a constant plus a sinusoid at each
    frequency, returned as B (P, M) with x ~ c + sum 2 Re(B exp(j 2 pi f t)).

    On uniform instants with integer bins the fit's columns are orthogonal and B is exactly
    eq. (3) (with the phase referenced to t = 0).  On jittered instants the DFT is not: the DC
    term and the images at -f leak w sigma_delta / sqrt(N) of every LED into every bin; the fit
    does not.
    """
    w = 2.0 * np.pi * np.asarray(frequencies_hz, float)
    A = _design(t_s, w)
    coef, *_ = np.linalg.lstsq(A, np.asarray(x, float), rcond=None)
    return _coefficients_to_B(coef, len(w))


def corrected_window_spectrum(x: np.ndarray, t_s: np.ndarray, led_frequencies_hz: np.ndarray,
                              extra_frequencies_hz: np.ndarray = np.zeros(0), rounds: int = 16
                              ) -> tuple[np.ndarray, np.ndarray]:
    """((P, K + M) spectrum at the LED and extra frequencies on timing-corrected instants,
    (N,) offsets) of one window: fit, offsets, fit again (``rounds`` times)."""
    f_led = np.asarray(led_frequencies_hz, float)
    f_all = np.concatenate([f_led, np.asarray(extra_frequencies_hz, float)])
    t = np.asarray(t_s, float)
    delta = np.zeros(len(t))
    for _ in range(rounds):
        B = timed_dft(x, t + delta, f_all)
        mean = np.asarray(x, float).mean(axis=0)
        delta = delta + timing_offset(x, t + delta, B[:, : len(f_led)], f_led, mean)
        delta -= delta.mean()  # a common offset is a phase, not information
    return timed_dft(x, t + delta, f_all), delta


def _solve_spd(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A X = B for a small symmetric positive-definite A (Cholesky, cv2: a fraction of the call
    overhead of numpy.linalg.solve at this size); numpy.linalg.solve when A is not SPD."""
    ok, X = cv2.solve(A, B, flags=cv2.DECOMP_CHOLESKY)
    if ok:
        return X
    return np.linalg.solve(A, B)


class SlidingTimedDft(_FrameWindow):
    """``timed_dft`` over the last N frames, updated per frame.

    The fit's normal equations A^T A ((1 + 2M)^2) and A^T x ((1 + 2M) x P) are sliding sums,
    kept side by side as G = A^T [A | X] ((1 + 2M) x (1 + 2M + P)): ``push(x, tau_s)`` adds
    the newest frame's row a_new = [1, cos(w tau), sin(w tau)] and drops the oldest one in a
    single rank-2 product G += [a_new; a_old]^T [[a_new, x_new]; -[a_old, x_old]], O(M^2 + M P)
    work; ``spectrum()`` solves the small system once per push (Cholesky) and caches B.  With
    uniform instants and integer bins it equals eq. (3) at the aliased bins (``frequencies`` may
    be any alias).  G is re-summed from the window every ``resync`` frames.
    """

    def __init__(self, n_window: int, frequencies_hz: np.ndarray, n_poi: int, resync: int | None = None):
        self.n_window = int(n_window)
        self.frequencies_hz = np.asarray(frequencies_hz, float)
        self._w = 2.0 * np.pi * self.frequencies_hz
        self._m = m = 1 + 2 * len(self._w)
        self._n_freq = len(self._w)
        self._buf = np.zeros((self.n_window, m + n_poi))  # rows [a_n | x_n], by slot
        self._rows = self._buf[:, :m]  # views
        self._ring = self._buf[:, m:]
        self._tau = np.zeros(self.n_window)
        self._G = np.zeros((m, m + n_poi))
        self._pair = np.zeros((2, m + n_poi))  # [a_new, x_new], [a_old, x_old] of one push
        self._sign = np.array([[1.0], [-1.0]])
        self._B: np.ndarray | None = None
        self._count = 0
        self._resync = int(resync) if resync else 20 * self.n_window

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["_rows"], state["_ring"]  # views of _buf: pickle would copy them apart
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._rows = self._buf[:, : self._m]  # the views again (the live stage solves a pickled copy)
        self._ring = self._buf[:, self._m:]

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        """((N, P) intensities, (N,) instants) oldest first."""
        k = self._count % self.n_window
        return oldest_first(self._ring, k), oldest_first(self._tau, k)

    def mean(self) -> np.ndarray:
        n = max(min(self._count, self.n_window), 1)
        return np.add.reduce(self._ring, axis=0) / n

    def push(self, x: np.ndarray, tau_s: float) -> None:
        slot = self._count % self.n_window
        m, k = self._m, self._n_freq
        pair = self._pair
        new = pair[0]
        new[0] = 1.0
        wt = self._w * tau_s
        np.cos(wt, out=new[1:1 + k])
        np.sin(wt, out=new[1 + k:m])
        new[m:] = x
        if self._count >= self.n_window:
            pair[1] = self._buf[slot]
            self._G += pair[:, :m].T @ (pair * self._sign)
        else:
            self._G += new[:m, None] * new
        self._buf[slot] = new
        self._tau[slot] = tau_s
        self._count += 1
        self._B = None
        if self._count % self._resync == 0:
            self._G = self._rows.T @ self._buf

    def retime(self, tau_s: np.ndarray) -> None:
        """Replace the instants of the frames in the window (oldest first) and re-sum."""
        k = self._count % self.n_window
        tau = np.asarray(tau_s, float)
        self._tau = oldest_first(tau, len(tau) - k)  # (slot order: the inverse rotation)
        self._rows[:] = _design(self._tau, self._w)
        self._G = self._rows.T @ self._buf
        self._B = None

    def spectrum(self) -> np.ndarray:
        """(P, M) B of ``timed_dft`` over the window (cached until the next push / retime)."""
        return self.spectrum_view().copy()

    def spectrum_view(self) -> np.ndarray:
        """``spectrum()`` without the copy: the cached array itself, read-only by contract."""
        if not self.full:
            raise ValueError(f"sliding DFT holds {self._count} of {self.n_window} frames")
        if self._B is None:
            G = self._G
            coef = _solve_spd(G[:, : self._m], G[:, self._m:])
            self._B = _coefficients_to_B(coef, self._n_freq)
        return self._B


# Session 9 (replayspeed): ``envelope_timing_offsets`` as one compiled kernel (optional numba,
# as ``vlp.joint_fast._jit_solve``): the same rounds, the QR (Householder), triangular and
# Cholesky solves and products written as loops (no numba linalg / BLAS: their first use in a
# process costs ~0.4 s); a window the kernel does not take (a (near) rank-deficient
# design, a failed Cholesky pivot) returns status -1 and the numpy path above runs from the start.
@functools.lru_cache(maxsize=None)
def _jit_envelope():
    """``_envelope_kernel`` compiled by numba (cached on disk), or None without numba or with
    REFREC_JIT=0 (``envelope_timing_offsets`` then runs its numpy path)."""
    return compile_kernel(_envelope_kernel, error_model="numpy")
