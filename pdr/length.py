"""Step length after Weinberg, with its constant calibrated online (issue 4, item 2).

Weinberg (2002, Analog Devices AN-602): L = K (a_max - a_min)^(1/4), with a_max and a_min the
extremes of the (filtered) acceleration over the step.  Here a is the low-passed magnitude |a|
of ``pdr.steps`` in m/s^2, so K is in m / (m/s^2)^(1/4).

Online calibration: between two reference positions (e.g. two VLP fixes) the walker covered
d = K * sum_i (a_max,i - a_min,i)^(1/4) + noise, a scalar linear measurement of K.  A scalar
Kalman filter on K (prior K0, sigma_K) absorbs each reference distance; a chi-square gate on
the innovation rejects references that disagree (a fix outlier, a curved path whose chord is
much shorter than the walk).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pdr.config import StepLengthConfig
from pdr.steps import StepEvents


def weinberg_root(accel_peak_to_peak: np.ndarray) -> np.ndarray:
    """(a_max - a_min)^(1/4), clipped at zero (Weinberg's formula without K)."""
    return np.power(np.maximum(np.asarray(accel_peak_to_peak, dtype=float), 0.0), 0.25)


def weinberg_length(accel_peak_to_peak: np.ndarray, k: float, min_length_m: float = 0.0, max_length_m: float = np.inf) -> np.ndarray:
    """L = K (a_max - a_min)^(1/4) per step, clipped to [min_length_m, max_length_m]."""
    return np.clip(k * weinberg_root(accel_peak_to_peak), min_length_m, max_length_m)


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
    """Weinberg step length with an online-calibrated K (thin stateful shell over ``update_k``).

    >>> model = StepLengthModel(StepLengthConfig(weinberg_k=0.4))
    >>> lengths = model.lengths(steps)                     # metres per step, current K
    >>> model.update(reference_distance_m=3.1, steps=steps_between_fixes)

    ``update`` takes the steps walked between two reference positions and the distance between
    those positions; it returns the ``KUpdate`` (innovation, NIS, accepted) for logging.
    """

    def __init__(self, config: StepLengthConfig | None = None):
        self.config = config or StepLengthConfig()
        self._estimate = KEstimate(k=self.config.weinberg_k, var=self.config.k_sigma**2)
        self.history: list[KUpdate] = []

    @property
    def k(self) -> float:
        return self._estimate.k

    @property
    def estimate(self) -> KEstimate:
        return self._estimate

    def lengths(self, steps: StepEvents) -> np.ndarray:
        c = self.config
        return weinberg_length(steps.accel_peak_to_peak, self.k, c.min_length_m, c.max_length_m)

    def length_sigma_m(self, steps: StepEvents) -> np.ndarray:
        """1-sigma of each step length from the uncertainty of K alone."""
        return np.sqrt(self._estimate.var) * weinberg_root(steps.accel_peak_to_peak)

    def update(self, reference_distance_m: float, steps: StepEvents) -> KUpdate:
        est = predict_k(self._estimate, len(steps), self.config.k_process_sigma_per_step)
        result = update_k(est, reference_distance_m, float(np.sum(weinberg_root(steps.accel_peak_to_peak))), self.config)
        self._estimate = result.estimate
        self.history.append(result)
        return result


def fit_k(reference_distances_m: np.ndarray, sum_roots: np.ndarray) -> float:
    """Batch least-squares K over many (distance, sum of roots) pairs: K = sum(d h) / sum(h^2)."""
    d = np.asarray(reference_distances_m, dtype=float)
    h = np.asarray(sum_roots, dtype=float)
    return float(np.dot(d, h) / np.dot(h, h))
