"""Attenuation models and ranging (paper eq. 5, 7, 8).

Amplitude of LED k at a POI whose floor point lies a horizontal distance d from the LED's foot
(the "d_i^k" of the paper), up to that POI's unknown gain g_i (floor albedo, texture, lens
shading, exposure, ISO: they scale every LED at the POI alike, so no gain is shared across
POIs, and only ratios between LEDs at one POI carry geometry):

- ``sech`` (eq. 5, 8):  A = g C'_k / (e^{pi sigma_k d / 2} + e^{-pi sigma_k d / 2})
                          = g C'_k / (2 cosh(pi sigma_k d / 2)).
  Its inverse (eq. 7, written here consistently with eq. 8; the paper's eq. 7 drops the
  factors 2 and pi/2):  d = (2 / (pi sigma_k)) arccosh(g C'_k / (2 A)).
- ``lambertian`` (generalised Lambertian point source at height h above a Lambertian floor):
  irradiance E = P_k (m_k + 1) / (2 pi) cos^m(phi) cos(psi) / D^2 with cos phi = cos psi = h / D,
  D^2 = d^2 + h^2, so A = g P_k (m_k + 1) / (2 pi) h^(m_k + 1) / D^(m_k + 3).
  Inverse: D = (g P_k (m_k + 1) h^(m_k + 1) / (2 pi A))^(1 / (m_k + 3)), d = sqrt(D^2 - h^2).

``LedModel`` holds per-LED ``scale`` (C'_k or P_k, relative: a POI gain absorbs any common
factor) and ``shape`` (sigma_k in 1/m, or m_k), and optionally ``correction``, the learnt
multipath factor of ``vlp.multipath`` (log A_k gains c_k(x, y) at floor point (x, y):
``log_model_xy``), and ``log_sigma_model``, the std of the law's remaining error in log A
(both from the calibration walk).  The calibration-free fit of eq. (8) assumes
equal C' for all LEDs and one shared spread; ``fit_calibration_free`` fits that spread jointly
over all POIs of a window (each POI keeping its own gain and floor point; ``vlp.floorpoint``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from datasets.errors import ConfigError
from datasets.records import Room

from .multipath import FloorCorrection, correction_from_calibration

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class LedModel:
    """Per-LED attenuation parameters; ``height_m`` is each LED's height above the floor z = 0."""

    kind: str  # "sech" | "lambertian"
    scale: np.ndarray  # (K,) C'_k (sech) or P_k (lambertian), relative
    shape: np.ndarray  # (K,) sigma_k [1/m] (sech) or m_k (lambertian)
    height_m: np.ndarray  # (K,)
    led_xy_m: np.ndarray  # (K, 2) foot of each LED on the floor
    correction: FloorCorrection | None = None  # learnt multipath factor c_k(x, y) (vlp.multipath)
    log_sigma_model: float = 0.0  # std of the law's remaining error in log A (calibration walk)

    def __post_init__(self) -> None:
        if self.kind not in ("sech", "lambertian"):
            raise ConfigError(f"unknown attenuation model {self.kind!r}")
        if np.any(~(np.asarray(self.scale) > 0)) or np.any(~(np.asarray(self.shape) > 0)):
            raise ConfigError(f"{self.kind} model needs positive scale and shape per LED")

    def __len__(self) -> int:
        return len(self.scale)

    @cached_property
    def lambertian_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(c, (m + 3) / 2, h^2) per LED of a Lambertian model without multipath term, else None:
        log A = c - (m + 3)/2 log(d^2 + h^2), c = log P + log(m + 1) - log 2 pi + (m + 1) log h
        (``vlp.floorpoint``'s written-out law; computed on first use, the model being frozen)."""
        if self.kind != "lambertian" or self.correction is not None:
            return None
        m, h = self.shape, self.height_m
        return np.log(self.scale) + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h), 0.5 * (m + 3.0), h * h

    def with_shape(self, shape: float | np.ndarray) -> "LedModel":
        return replace(self, shape=np.broadcast_to(np.asarray(shape, float), self.scale.shape).copy())


def uniform_model(room: Room, kind: str, shape: float) -> LedModel:
    """Equal C' / power for every LED and one spread: the calibration-free assumption of eq. (8)."""
    pos = room.led_positions_m
    k = len(pos)
    return LedModel(kind, np.ones(k), np.full(k, float(shape)), pos[:, 2].copy(), pos[:, :2].copy())


def nominal_lambertian_model(room: Room) -> LedModel:
    """Lambertian model from room.yaml ``power`` and ``lambertian_m`` (defaults 1 and 1)."""
    pos = room.led_positions_m
    power = np.array([1.0 if led.power is None else float(led.power) for led in room.leds])
    m = np.array([1.0 if led.lambertian_m is None else float(led.lambertian_m) for led in room.leds])
    return LedModel("lambertian", power, m, pos[:, 2].copy(), pos[:, :2].copy())


def log_model(model: LedModel, d_m: np.ndarray) -> np.ndarray:
    """log A at unit gain for horizontal distances ``d_m`` (…, K)."""
    d = np.asarray(d_m, dtype=float)
    if model.kind == "sech":
        x = (0.5 * np.pi * model.shape) * d
        return np.log(model.scale) - np.logaddexp(x, -x)  # log(C' / (e^x + e^-x)), eq. (8)
    m, h = model.shape, model.height_m
    return (np.log(model.scale) + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h)
            - 0.5 * (m + 3.0) * np.log(d * d + h * h))


def log_model_xy(model: LedModel, xy_m: np.ndarray, d_m: np.ndarray) -> np.ndarray:
    """log A at unit gain at floor points ``xy_m`` (…, 2) whose distances to the LED feet are
    ``d_m`` (…, K): ``log_model`` plus the learnt multipath term c_k(x, y) when the model has one."""
    f = log_model(model, d_m)
    return f if model.correction is None else f + model.correction.log_factor(xy_m)


def dlog_dxy(model: LedModel, diff_m: np.ndarray, d_m: np.ndarray, xy_m: np.ndarray) -> np.ndarray:
    """d log_model_xy / d (x, y) (…, K, 2); ``diff_m`` (…, K, 2) = xy - LED foot, ``d_m`` its norm."""
    g = dlog_dd_over_d(model, d_m)[..., None] * diff_m
    return g if model.correction is None else g + model.correction.gradient(xy_m)


def inflate_sigma(model: LedModel, amplitude: np.ndarray, amplitude_sigma: np.ndarray) -> np.ndarray:
    """Amplitude std including the model error: sqrt(s^2 + (log_sigma_model A)^2) (first order:
    a relative model error e adds e A to A)."""
    s = np.asarray(amplitude_sigma, float)
    if not model.log_sigma_model:
        return s
    return np.sqrt(s * s + (model.log_sigma_model * np.asarray(amplitude, float)) ** 2)


def model_amplitude(model: LedModel, d_m: np.ndarray, gain: np.ndarray | float = 1.0) -> np.ndarray:
    """A of eq. (5) / the Lambertian law, times ``gain`` (broadcast over the leading axes)."""
    return np.asarray(gain, dtype=float)[..., None] * np.exp(log_model(model, d_m)) \
        if np.ndim(gain) else float(gain) * np.exp(log_model(model, d_m))


def dlog_dd_over_d(model: LedModel, d_m: np.ndarray) -> np.ndarray:
    """(d log A / d d) / d, finite at d = 0 (for the chain rule through d = |xy - xy_led|)."""
    d = np.asarray(d_m, dtype=float)
    if model.kind == "sech":
        a = 0.5 * np.pi * model.shape
        ad = a * d
        # tanh(ad) / d -> a as d -> 0; below 1e-6 the series 1 - (ad)^2/3 is exact to 1e-12
        return -a * np.where(np.abs(ad) < 1e-6, a * (1.0 - ad * ad / 3.0), np.tanh(ad) / np.where(ad == 0, 1.0, d))
    m, h = model.shape, model.height_m
    return -(m + 3.0) / (d * d + h * h)


def dlog_dshape(model: LedModel, d_m: np.ndarray) -> np.ndarray:
    """d log A / d shape_k (sigma_k or m_k) at distances ``d_m`` (…, K)."""
    d = np.asarray(d_m, dtype=float)
    if model.kind == "sech":
        a = 0.5 * np.pi * model.shape
        return -0.5 * np.pi * d * np.tanh(a * d)
    m, h = model.shape, model.height_m
    return 1.0 / (m + 1.0) + np.log(h) - 0.5 * np.log(d * d + h * h)


def range_from_amplitude(model: LedModel, amplitude: np.ndarray, gain: np.ndarray | float = 1.0) -> np.ndarray:
    """eq. (7): horizontal distance d_i^k from amplitudes (…, K) at POI gain ``gain`` (…,).

    Amplitudes above the model's peak (d = 0) give 0; non-positive amplitudes give +inf.
    """
    a_obs = np.asarray(amplitude, dtype=float)
    g = np.asarray(gain, dtype=float)
    if g.ndim:
        g = g[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        if model.kind == "sech":
            ratio = g * model.scale / (2.0 * a_obs)
            d = np.arccosh(np.maximum(ratio, 1.0)) / (0.5 * np.pi * model.shape)
        else:
            m, h = model.shape, model.height_m
            log_d = (np.log(g * model.scale) + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h)
                     - np.log(a_obs)) / (m + 3.0)
            d = np.sqrt(np.maximum(np.exp(2.0 * log_d) - h * h, 0.0))
    return np.where(a_obs > 0, d, np.inf)


def range_sigma(model: LedModel, d_m: np.ndarray, amplitude: np.ndarray, amplitude_sigma: np.ndarray) -> np.ndarray:
    """First-order std of eq. (7)'s range: sigma_A / |dA/dd| (inf where the slope vanishes)."""
    slope = np.abs(dlog_dd_over_d(model, d_m) * d_m) * np.asarray(amplitude, float)
    with np.errstate(divide="ignore"):
        return np.where(slope > 0, np.asarray(amplitude_sigma, float) / slope, np.inf)


def models_from_calibration(room: Room) -> dict[str, LedModel] | None:
    """The ``sech`` and ``lambertian`` models stored by ``vlp.calibration`` in room.yaml, each
    with its multipath correction and model-error std when the file has them (optional keys
    ``<kind>_multipath_log_coef`` and ``<kind>_log_sigma_model``; ``vlp.multipath``).

    None when any LED lacks a ``calibration`` mapping.
    """
    if not room.leds or any(not led.calibration for led in room.leds):
        return None
    pos = room.led_positions_m
    out = {}
    entries = [led.calibration for led in room.leds]
    keys = {"sech": ("sech_c_rel", "sech_sigma_per_m"), "lambertian": ("lambertian_power_rel", "lambertian_m")}
    try:
        for kind, (k_scale, k_shape) in keys.items():
            sig = [float(e.get(f"{kind}_log_sigma_model", 0.0)) for e in entries]
            out[kind] = LedModel(kind, np.array([float(e[k_scale]) for e in entries]),
                                 np.array([float(e[k_shape]) for e in entries]),
                                 pos[:, 2].copy(), pos[:, :2].copy(),
                                 correction=correction_from_calibration(entries, kind),
                                 log_sigma_model=float(np.max(sig)))
    except KeyError as exc:
        raise ConfigError(f"room.yaml LED calibration lacks key {exc.args[0]!r} "
                          "(run `refrec calibrate` again)") from None
    return out
