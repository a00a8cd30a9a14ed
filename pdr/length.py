"""Step length after Weinberg, with its constant calibrated online (issue 4, item 2).

Weinberg (2002, Analog Devices AN-602): L = K (a_max - a_min)^(1/4), with a_max and a_min the
extremes of the (filtered) acceleration over the step.  Here a is the low-passed magnitude |a|
of ``pdr.steps`` in m/s^2, so K is in m / (m/s^2)^(1/4).

Online calibration: between two reference positions (e.g. two VLP fixes) the walker covered
d = K * sum_i (a_max,i - a_min,i)^(1/4) + noise, a scalar linear measurement of K.  A scalar
Kalman filter on K (prior K0, sigma_K) absorbs each reference distance; a chi-square gate on
the innovation rejects references that disagree (a fix outlier, a curved path whose chord is
much shorter than the walk).

Inverted pendulum (Zijlstra & Hof 2003, "Assessment of spatio-temporal gait parameters from
trunk accelerations during human walking", Gait & Posture 18(2)): during a step the
centre of mass vaults over the stance leg of length l and rises and falls by h, so the step is
L = K * 2 sqrt(2 l h - h^2) (K = 1 for the ideal pendulum; Zijlstra & Hof correct their
trunk-sensor estimate with an empirical factor > 1).  A phone held in front of the walker moves up and down with the trunk, so h is taken as
the range of the phone's vertical position over the step: the world-vertical specific force
(attitude from ``pdr.heading``) minus its mean, band-passed to the gait band and integrated
twice with a high-pass after each integration (the integration drifts otherwise); see
``vertical_bounce_m``.  The acceleration peak of Weinberg's formula depends on how the hand
damps the heel strike; h is a low-frequency displacement and should depend on it less (the
motivation, not verified separately).  Both models are linear in K, so the same online calibration applies:
L = K x with x = (a_max - a_min)^(1/4) (Weinberg) or x = 2 sqrt(2 l h - h^2) (pendulum).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import butter, sosfiltfilt

from pdr.config import StepLengthConfig
from pdr.steps import StepEvents, sample_rate_hz


def weinberg_root(accel_peak_to_peak: np.ndarray) -> np.ndarray:
    """(a_max - a_min)^(1/4), clipped at zero (Weinberg's formula without K)."""
    return np.power(np.maximum(np.asarray(accel_peak_to_peak, dtype=float), 0.0), 0.25)


def weinberg_length(accel_peak_to_peak: np.ndarray, k: float, min_length_m: float = 0.0, max_length_m: float = np.inf) -> np.ndarray:
    """L = K (a_max - a_min)^(1/4) per step, clipped to [min_length_m, max_length_m]."""
    return np.clip(k * weinberg_root(accel_peak_to_peak), min_length_m, max_length_m)


def inverted_pendulum_chord(bounce_m: np.ndarray, leg_length_m: float) -> np.ndarray:
    """2 sqrt(2 l h - h^2): the chord of a pendulum of length l whose top drops by h (Zijlstra & Hof 2003).

    With h = l (1 - cos theta) this is 2 l sin theta, the distance between the two feet when
    the leg swings theta either side of vertical.  h is clipped to [0, l].
    """
    l = float(leg_length_m)
    h = np.clip(np.asarray(bounce_m, dtype=float), 0.0, l)
    return 2.0 * np.sqrt(np.maximum(2.0 * l * h - h * h, 0.0))


def _cumtrapz(y: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t_s))
    return out


def vertical_position_m(t_ns: np.ndarray, accel_m_s2: np.ndarray, R_world_from_body: np.ndarray,
                        band_hz: tuple[float, float] = (0.7, 3.0)) -> np.ndarray:
    """(N,) gait-band vertical position of the phone (m, zero mean), offline (zero-phase filters).

    a_up = e_z . (R_world_from_body a) (specific force; its mean, gravity, is removed by the
    band-pass), band-passed to ``band_hz`` (Butterworth, order 2, forward-backward), integrated
    (trapezoid) to a velocity, high-passed at the lower band edge, integrated again to a
    position and high-passed again.  A pure vertical oscillation of frequency f inside the band
    comes out with amplitude A |H_bp(f)|^2 |H_hp(f)|^4 (the squared magnitudes of zero-phase
    filtering).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if len(t_ns) < 16:
        return np.zeros(len(t_ns))
    R = np.asarray(R_world_from_body, dtype=float)
    a_up = np.einsum("nj,nj->n", R[:, 2, :], np.asarray(accel_m_s2, dtype=float))
    a_up = a_up - a_up.mean()
    rate = sample_rate_hz(t_ns)
    lo, hi = float(band_hz[0]), min(float(band_hz[1]), 0.45 * rate)
    bp = butter(2, [lo, hi], btype="bandpass", fs=rate, output="sos")
    hp = butter(2, lo, btype="highpass", fs=rate, output="sos")
    t_s = (t_ns - t_ns[0]) / 1e9
    a_up = sosfiltfilt(bp, a_up)
    v = sosfiltfilt(hp, _cumtrapz(a_up, t_s))
    return sosfiltfilt(hp, _cumtrapz(v, t_s))


def vertical_bounce_m(t_ns: np.ndarray, accel_m_s2: np.ndarray, R_world_from_body: np.ndarray, steps: StepEvents,
                      band_hz: tuple[float, float] = (0.7, 3.0)) -> np.ndarray:
    """(K,) range (max - min) of ``vertical_position_m`` over each step [start_t_ns, t_ns]: h of the pendulum."""
    z = vertical_position_m(t_ns, accel_m_s2, R_world_from_body, band_hz)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    lo = np.searchsorted(t_ns, steps.start_t_ns, side="left")
    hi = np.searchsorted(t_ns, steps.t_ns, side="right")
    out = np.zeros(len(steps))
    for k, (a, b) in enumerate(zip(lo, hi)):
        if b - a >= 2:
            out[k] = float(np.ptp(z[a:b]))
    return out


def step_rotation_rate(t_ns: np.ndarray, gyro_rad_s: np.ndarray, steps: StepEvents) -> np.ndarray:
    """(K,) mean gyro norm |w| (rad/s) over each step [start_t_ns, t_ns] (samples inside; the nearest one if none)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    w = np.linalg.norm(np.asarray(gyro_rad_s, dtype=float), axis=1)
    if len(steps) == 0 or len(w) == 0:
        return np.zeros(len(steps))
    c = np.concatenate([[0.0], np.cumsum(w)])
    lo = np.minimum(np.searchsorted(t_ns, steps.start_t_ns, side="left"), len(w) - 1)
    hi = np.minimum(np.maximum(np.searchsorted(t_ns, steps.t_ns, side="right"), lo + 1), len(w))
    return (c[hi] - c[lo]) / (hi - lo)


def rotation_factor(rotation_rate_rad_s: np.ndarray, coef_s_per_rad: float) -> np.ndarray:
    """max(0, 1 - c |w|): the turn term of the step length (``StepLengthConfig.rotation_coef_s_per_rad``)."""
    return np.maximum(1.0 - float(coef_s_per_rad) * np.asarray(rotation_rate_rad_s, dtype=float), 0.0)


def step_length_feature(steps: StepEvents, config: StepLengthConfig) -> np.ndarray:
    """x per step with L = K x: Weinberg's root, or the pendulum chord (needs ``steps.vertical_bounce_m``).

    With ``config.rotation_coef_s_per_rad`` = c > 0, x is multiplied by max(0, 1 - c |w|)
    (needs ``steps.rotation_rate_rad_s``, which ``pdr.tracker.run_pdr`` adds).
    """
    if config.model == "weinberg":
        x = weinberg_root(steps.accel_peak_to_peak)
    elif steps.vertical_bounce_m is None:
        raise ValueError("the inverted-pendulum step length needs steps with vertical_bounce_m (pdr.tracker.run_pdr adds it)")
    else:
        x = inverted_pendulum_chord(steps.vertical_bounce_m, config.leg_length_m)
    if config.rotation_coef_s_per_rad > 0.0:
        if steps.rotation_rate_rad_s is None:
            raise ValueError("length.rotation_coef_s_per_rad > 0 needs steps with rotation_rate_rad_s (pdr.tracker.run_pdr adds it)")
        x = x * rotation_factor(steps.rotation_rate_rad_s, config.rotation_coef_s_per_rad)
    return x


def initial_k(config: StepLengthConfig) -> float:
    """The prior K of the configured model (``weinberg_k`` or ``pendulum_k``)."""
    return config.weinberg_k if config.model == "weinberg" else config.pendulum_k


@dataclass(frozen=True)
class KEstimate:
    """The calibration state: K and its variance, and how many references it absorbed."""

    k: float
    var: float
    n_updates: int = 0
    n_rejected: int = 0


@dataclass(frozen=True)
class KUpdate:
    """One calibration step's outcome (kept for logging)."""

    estimate: KEstimate
    innovation_m: float  # reference distance minus predicted distance
    nis: float  # innovation^2 / innovation variance
    accepted: bool


def predict_k(est: KEstimate, n_steps: int, k_process_sigma_per_step: float) -> KEstimate:
    """Random-walk prediction of K over ``n_steps`` steps."""
    return replace(est, var=est.var + n_steps * k_process_sigma_per_step**2)


def update_k(est: KEstimate, reference_distance_m: float, sum_root: float, config: StepLengthConfig) -> KUpdate:
    """Scalar Kalman update of K with d = K * sum_root (``sum_root`` = sum of Weinberg roots).

    Measurement noise: sigma_d^2 = reference_sigma_m^2 + (reference_sigma_fraction * d)^2.
    """
    d = float(reference_distance_m)
    h = float(sum_root)
    r = config.reference_sigma_m**2 + (config.reference_sigma_fraction * d) ** 2
    y = d - est.k * h
    s = h * h * est.var + r
    nis = y * y / s
    if h <= 0.0 or nis > config.gate_chi2:
        return KUpdate(replace(est, n_rejected=est.n_rejected + 1), y, nis, False)
    gain = est.var * h / s
    k = est.k + gain * y
    var = (1.0 - gain * h) * est.var
    return KUpdate(KEstimate(k=k, var=var, n_updates=est.n_updates + 1, n_rejected=est.n_rejected), y, nis, True)


class StepLengthModel:
    """Step length L = K x (Weinberg or inverted pendulum, ``config.model``) with an online-calibrated K.

    A thin stateful shell over ``update_k``.

    >>> model = StepLengthModel(StepLengthConfig(weinberg_k=0.4))
    >>> lengths = model.lengths(steps)                     # metres per step, current K
    >>> model.update(reference_distance_m=3.1, steps=steps_between_fixes)

    ``update`` takes the steps walked between two reference positions and the distance between
    those positions; it returns the ``KUpdate`` (innovation, NIS, accepted) for logging.
    """

    def __init__(self, config: StepLengthConfig | None = None):
        self.config = config or StepLengthConfig()
        self._estimate = KEstimate(k=initial_k(self.config), var=self.config.k_sigma**2)
        self.history: list[KUpdate] = []

    @property
    def k(self) -> float:
        return self._estimate.k

    @property
    def estimate(self) -> KEstimate:
        return self._estimate

    def lengths(self, steps: StepEvents) -> np.ndarray:
        c = self.config
        return np.clip(self.k * step_length_feature(steps, c), c.min_length_m, c.max_length_m)

    def length_sigma_m(self, steps: StepEvents) -> np.ndarray:
        """1-sigma of each step length from the uncertainty of K alone."""
        return np.sqrt(self._estimate.var) * step_length_feature(steps, self.config)

    def update(self, reference_distance_m: float, steps: StepEvents) -> KUpdate:
        est = predict_k(self._estimate, len(steps), self.config.k_process_sigma_per_step)
        result = update_k(est, reference_distance_m, float(np.sum(step_length_feature(steps, self.config))), self.config)
        self._estimate = result.estimate
        self.history.append(result)
        return result


def fit_k(reference_distances_m: np.ndarray, sum_roots: np.ndarray) -> float:
    """Batch least-squares K over many (distance, sum of roots) pairs: K = sum(d h) / sum(h^2)."""
    d = np.asarray(reference_distances_m, dtype=float)
    h = np.asarray(sum_roots, dtype=float)
    return float(np.dot(d, h) / np.dot(h, h))
