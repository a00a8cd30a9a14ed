"""The tone curves that cam0/sensor.yaml names (RECORDING.md: ``linear | srgb | gamma:<g>``).

pixel = f(irradiance), both normalised to [0, 1].  One definition serves the simulator (which
encodes with it, as a camera's image pipeline does) and the estimator (which inverts it to
linearise intensities, the paper's Section 6.1 proposal).  sRGB is IEC 61966-2-1.
"""
from __future__ import annotations

import numpy as np

from datasets.errors import ConfigError


def gamma_of(name: str) -> float:
    """The exponent g of ``gamma:<g>``; ConfigError when it is not a positive number."""
    try:
        g = float(name.split(":", 1)[1])
    except (IndexError, ValueError):
        raise ConfigError(f"tone_curve {name!r}: gamma must be a number") from None
    if not g > 0:
        raise ConfigError(f"tone_curve {name!r}: gamma must be > 0")
    return g


def check(name: str) -> str:
    """``name`` if it is a known tone curve, else ConfigError."""
    if name in ("linear", "srgb"):
        return name
    if name.startswith("gamma:"):
        gamma_of(name)
        return name
    raise ConfigError(f"unknown tone_curve {name!r} (linear | srgb | gamma:<g>)")


def encode(irradiance01: np.ndarray, name: str) -> np.ndarray:
    """pixel = f(irradiance)."""
    e = np.clip(np.asarray(irradiance01, dtype=float), 0.0, None)
    if check(name) == "linear":
        return e
    if name == "srgb":
        return np.where(e <= 0.0031308, 12.92 * e, 1.055 * e ** (1 / 2.4) - 0.055)
    return e ** (1.0 / gamma_of(name))


def decode(pixel01: np.ndarray, name: str) -> np.ndarray:
    """irradiance = f^-1(pixel)."""
    c = np.asarray(pixel01, dtype=float)
    if check(name) == "linear":
        return c
    if name == "srgb":
        return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.clip(c, 0.0, None) ** gamma_of(name)
