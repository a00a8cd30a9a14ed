"""Step detection from accelerometer-magnitude peaks (issue 4, item 2).

The magnitude |a| of the specific force does not depend on how the phone is held; walking
makes it bounce once per step (heel strike).  The detector:

1. low-passes |a| (Butterworth, ``lowpass_hz``; zero-phase for offline replay, or causal),
2. removes its moving mean over ``window_s`` and computes the moving standard deviation,
3. keeps local maxima above max(``min_peak_m_s2``, ``threshold_std_factor`` x moving std)
   (the adaptive threshold: it follows the walking intensity and rejects standing noise),
4. enforces ``min_step_interval_s`` (the larger peak wins) and a minimum swing
   ``min_peak_to_peak_m_s2`` between a peak and the valley before it.

Each step carries a_max and a_min of the filtered magnitude over the step (from the previous
step's peak to this one), the inputs of Weinberg's step length (``pdr.length``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import butter, sosfilt, sosfilt_zi, sosfiltfilt

from pdr.config import StepDetectorConfig


@dataclass(frozen=True)
class StepEvents:
    """Detected steps, in time order.

    ``t_ns`` is the instant of the magnitude peak; ``start_t_ns`` the start of the step (the
    previous step's peak, or ``t_ns`` minus the typical step period for the first step of a
    walking bout).  ``accel_max_m_s2``/``accel_min_m_s2`` are the filtered |a| at the peak and
    at the lowest point of the step; ``accel_peak_to_peak`` their difference (m/s^2).
    ``vertical_bounce_m`` is the phone's vertical displacement range over the step (m) when the
    attitude was known (``pdr.length.vertical_bounce_m``, the inverted-pendulum model's input),
    else None.  ``rotation_rate_rad_s`` is the mean gyro norm |w| over the step (rad/s,
    ``pdr.length.step_rotation_rate``) when the gyro was known (the step-length model's turn
    term), else None.
    """

    t_ns: np.ndarray  # (K,) int64
    start_t_ns: np.ndarray  # (K,) int64
    accel_peak_to_peak: np.ndarray  # (K,) m/s^2
    accel_max_m_s2: np.ndarray  # (K,)
    accel_min_m_s2: np.ndarray  # (K,)
    vertical_bounce_m: np.ndarray | None = None  # (K,) or None
    rotation_rate_rad_s: np.ndarray | None = None  # (K,) or None

    def __len__(self) -> int:
        return len(self.t_ns)

    def between(self, t0_ns: int, t1_ns: int) -> "StepEvents":
        """The steps whose peak lies in (t0_ns, t1_ns]."""
        return self.select((self.t_ns > t0_ns) & (self.t_ns <= t1_ns))

    def select(self, keep: np.ndarray) -> "StepEvents":
        """The steps where the boolean (or index) array ``keep`` says so."""
        return StepEvents(
            t_ns=self.t_ns[keep],
            start_t_ns=self.start_t_ns[keep],
            accel_peak_to_peak=self.accel_peak_to_peak[keep],
            accel_max_m_s2=self.accel_max_m_s2[keep],
            accel_min_m_s2=self.accel_min_m_s2[keep],
            vertical_bounce_m=None if self.vertical_bounce_m is None else self.vertical_bounce_m[keep],
            rotation_rate_rad_s=None if self.rotation_rate_rad_s is None else self.rotation_rate_rad_s[keep],
        )

    def with_bounce(self, vertical_bounce_m: np.ndarray) -> "StepEvents":
        """The same steps carrying one vertical bounce (m) each."""
        h = np.asarray(vertical_bounce_m, dtype=float)
        if h.shape != self.t_ns.shape:
            raise ValueError(f"need one bounce per step: {h.shape} vs {self.t_ns.shape}")
        return replace(self, vertical_bounce_m=h)

    def with_rotation_rate(self, rotation_rate_rad_s: np.ndarray) -> "StepEvents":
        """The same steps carrying one mean rotation rate |w| (rad/s) each."""
        w = np.asarray(rotation_rate_rad_s, dtype=float)
        if w.shape != self.t_ns.shape:
            raise ValueError(f"need one rotation rate per step: {w.shape} vs {self.t_ns.shape}")
        return replace(self, rotation_rate_rad_s=w)

    @property
    def duration_s(self) -> np.ndarray:
        return (self.t_ns - self.start_t_ns) / 1e9


def empty_steps() -> StepEvents:
    z_i = np.zeros(0, dtype=np.int64)
    z_f = np.zeros(0, dtype=float)
    return StepEvents(z_i, z_i.copy(), z_f, z_f.copy(), z_f.copy())


def sample_rate_hz(t_ns: np.ndarray) -> float:
    """Nominal rate from the median sample interval."""
    dt = np.diff(np.asarray(t_ns, dtype=np.int64))
    if len(dt) == 0 or np.median(dt) <= 0:
        raise ValueError("need at least two increasing timestamps")
    return 1e9 / float(np.median(dt))


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 2, causal: bool = False) -> np.ndarray:
    """Butterworth low-pass along axis 0; zero-phase (filtfilt) unless ``causal``."""
    x = np.asarray(x, dtype=float)
    nyquist = 0.5 * rate_hz
    if cutoff_hz >= nyquist:
        return x.copy()
    sos = butter(order, cutoff_hz / nyquist, btype="low", output="sos")
    if causal:
        # Start from the first value, so the filter does not ring up from zero.
        zi = sosfilt_zi(sos)[:, :, None] * x[0] if x.ndim > 1 else sosfilt_zi(sos) * x[0]
        y, _ = sosfilt(sos, x, axis=0, zi=zi)
        return y
    padlen = min(3 * (2 * len(sos) + 1), len(x) - 1)
    if padlen < 1:
        return x.copy()
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def filtered_magnitude(accel_m_s2: np.ndarray, rate_hz: float, config: StepDetectorConfig) -> np.ndarray:
    """Low-passed |a| (m/s^2), the signal the detector and Weinberg's formula use."""
    magnitude = np.linalg.norm(np.asarray(accel_m_s2, dtype=float), axis=1)
    return lowpass(magnitude, rate_hz, config.lowpass_hz, config.lowpass_order, config.causal)


def detect_steps(t_ns: np.ndarray, accel_m_s2: np.ndarray, config: StepDetectorConfig | None = None, *,
                 rate_hz: float | None = None) -> StepEvents:
    """Steps in an accelerometer stream (body-frame specific force, any phone orientation).

    ``rate_hz``: the nominal sample rate (Hz) that sets the filter and window lengths; None
    (default) estimates it from the median timestamp interval (``sample_rate_hz``).  A live
    caller that knows the sensor's rate passes it, so a short buffer with jittery timestamps
    gets the same filters as the whole recording.
    """
    config = config or StepDetectorConfig()
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if len(t_ns) < 3:
        return empty_steps()
    if rate_hz is None:
        rate_hz = sample_rate_hz(t_ns)
    elif not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
    rate_hz = float(rate_hz)
    smooth = filtered_magnitude(accel_m_s2, rate_hz, config)
    window = max(3, int(round(config.window_s * rate_hz)))
    mean = uniform_filter1d(smooth, window, mode="nearest")
    detrended = smooth - mean
    std = np.sqrt(np.maximum(uniform_filter1d(detrended**2, window, mode="nearest"), 0.0))
    threshold = np.maximum(config.min_peak_m_s2, config.threshold_std_factor * std)

    d = detrended
    is_max = np.zeros(len(d), dtype=bool)
    is_max[1:-1] = (d[1:-1] > d[:-2]) & (d[1:-1] >= d[2:])
    candidates = np.flatnonzero(is_max & (d > threshold))

    min_gap_ns = int(config.min_step_interval_s * 1e9)
    peaks = _enforce_min_interval(candidates, t_ns, d, min_gap_ns)
    # The swing criterion depends on the valley before each peak, which depends on which peaks
    # survive: iterate to a fixed point (two or three passes in practice).
    max_gap_ns = int(config.max_step_interval_s * 1e9)
    for _ in range(10):
        valleys = _valleys(peaks, t_ns, smooth, max_gap_ns)
        swing = smooth[peaks] - valleys
        keep = swing >= config.min_peak_to_peak_m_s2
        if keep.all():
            break
        peaks = peaks[keep]
    if len(peaks) == 0:
        return empty_steps()
    valleys = _valleys(peaks, t_ns, smooth, max_gap_ns)

    t_peak = t_ns[peaks]
    gaps = np.diff(t_peak)
    in_bout = gaps <= max_gap_ns
    typical_ns = int(np.median(gaps[in_bout])) if in_bout.any() else int(0.55e9)
    start = np.empty_like(t_peak)
    start[0] = t_peak[0] - typical_ns
    start[1:] = np.where(in_bout, t_peak[:-1], t_peak[1:] - typical_ns)
    a_max = smooth[peaks]
    return StepEvents(
        t_ns=t_peak,
        start_t_ns=start,
        accel_peak_to_peak=a_max - valleys,
        accel_max_m_s2=a_max,
        accel_min_m_s2=valleys,
    )


def _enforce_min_interval(candidates: np.ndarray, t_ns: np.ndarray, score: np.ndarray, min_gap_ns: int) -> np.ndarray:
    kept: list[int] = []
    for i in candidates:
        if kept and t_ns[i] - t_ns[kept[-1]] < min_gap_ns:
            if score[i] > score[kept[-1]]:
                kept[-1] = int(i)
            continue
        kept.append(int(i))
    return np.array(kept, dtype=np.int64)


def _valleys(peaks: np.ndarray, t_ns: np.ndarray, smooth: np.ndarray, max_gap_ns: int) -> np.ndarray:
    """Lowest filtered |a| before each peak: since the previous peak, at most ``max_gap_ns``."""
    out = np.empty(len(peaks), dtype=float)
    for k, p in enumerate(peaks):
        lo_t = t_ns[p] - max_gap_ns
        if k > 0:
            lo_t = max(lo_t, t_ns[peaks[k - 1]])
        lo = int(np.searchsorted(t_ns, lo_t, side="left"))
        out[k] = float(np.min(smooth[lo : p + 1]))
    return out
