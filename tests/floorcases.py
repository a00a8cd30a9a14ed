"""Seeded floor-point problems shared by the floor-point tests: a four-LED model and the
amplitudes of random floor points at random POI gains with multiplicative noise."""
from __future__ import annotations

import numpy as np

from vlp.ranging import LedModel, log_model

LED_XY = np.array([[0.8, 0.6], [2.6, 0.7], [0.9, 2.4], [2.7, 2.5]])
LED_HEIGHT = np.array([2.9, 3.0, 2.95, 3.05])


def led_model(kind: str = "lambertian") -> LedModel:
    if kind == "lambertian":
        return LedModel("lambertian", np.array([1.0, 1.3, 0.8, 1.1]), np.array([1.0, 1.5, 0.8, 2.0]), LED_HEIGHT, LED_XY)
    return LedModel("sech", np.array([1.0, 1.3, 0.8, 1.1]), np.array([0.6, 0.5, 0.7, 0.55]), LED_HEIGHT, LED_XY)


def floor_problem(model: LedModel, rng: np.random.Generator, n_poi: int = 9, rel_noise: float = 0.02):
    """(xy (P, 2), log gains (P,), amplitudes (P, K), sigmas (P, K)); amplitude [0, 3] is below
    min_snr (weight 0: a missing amplitude)."""
    xy = rng.uniform([0.2, 0.2], [3.3, 3.1], (n_poi, 2))
    lg = rng.normal(0.0, 0.5, n_poi)
    d = np.linalg.norm(xy[:, None, :] - model.led_xy_m, axis=-1)
    a = np.exp(lg[:, None] + log_model(model, d)) * (1.0 + rel_noise * rng.standard_normal((n_poi, len(model))))
    sig = np.full(a.shape, rel_noise * np.median(a))
    sig[0, 3] = 10.0 * a[0, 3]
    return xy, lg, a, sig
