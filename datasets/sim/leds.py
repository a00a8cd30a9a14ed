"""Light sources: generalized Lambertian point sources and their temporal waveforms.

Spatial part (Gfeller and Bapst 1979; Komine and Nakagawa 2004, the usual VLC channel model):
the radiant intensity of LED k at emission angle phi from its downward axis is
``I(phi) = P_k (m_k + 1) / (2 pi) cos^m_k(phi)`` [W/sr], so the irradiance on a surface element
at distance D, seen at incidence angle psi from its normal, is

    E = P_k (m_k + 1) / (2 pi) cos^m_k(phi) cos(psi) / D^2                       [W/m^2]

For the horizontal floor below a downward LED at height h, cos(phi) = cos(psi) = h / D, hence the
closed form E = P (m+1)/(2 pi) h^(m+1) / D^(m+3) used by the falloff test.

Temporal part, the paper's eq. (1): b_k(t) = sin(2 pi f_k t + phase_k) + alpha.  The camera sees
its integral over the exposure window [t0, t0 + T] (eq. 2), computed here in closed form:

    int b = alpha T + [cos(2 pi f t0 + ph) - cos(2 pi f (t0 + T) + ph)] / (2 pi f)
          = alpha T + T sinc(pi f T) sin(2 pi f (t0 + T/2) + ph),    sinc x = sin x / x,

which is the origin of the sinc attenuation of eq. (4).  The simulator never uses the
estimator's hyperbolic-secant model (eq. 5).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class LightSource:
    """One point source in the room frame.

    ``waveform`` is ``"sine"`` (an LED, eq. 1) or ``"rectified"`` (a fluorescent lamp on mains
    of ``frequency_hz`` Hz: b(t) = (1 - depth) + depth (pi/2) |sin(2 pi f_mains t + phase)|, mean
    1, content at 2 f_mains and its harmonics; ``flicker_depth`` = depth, 1 = pure |sin|).
    ``power_w`` is the radiant flux scale P_k of the Lambertian law; ``lambertian_m`` the order.
    """

    position_m: np.ndarray  # (3,) room frame; the source points straight down (-z)
    frequency_hz: float
    power_w: float
    lambertian_m: float
    phase_rad: float = 0.0
    alpha: float = 1.0  # DC component of eq. (1)
    waveform: str = "sine"
    led_id: int | None = None  # index in room.yaml, None for ambient lamps
    flicker_depth: float = 1.0  # rectified waveform only

    def __post_init__(self) -> None:
        if self.waveform not in ("sine", "rectified"):
            raise ConfigError(f"light source waveform must be 'sine' or 'rectified', got {self.waveform!r}")
        if not (self.power_w >= 0 and self.lambertian_m >= 0 and self.frequency_hz > 0):
            raise ConfigError("light source needs power_w >= 0, lambertian_m >= 0 and frequency_hz > 0")


def lambertian_irradiance(
    p_led_in_world: np.ndarray,
    power_w: float,
    lambertian_m: float,
    p_surface_in_world: np.ndarray,
    n_surface: np.ndarray = np.array([0.0, 0.0, 1.0]),
) -> np.ndarray:
    """Irradiance (W/m^2) from a downward generalized Lambertian source at surface points.

    ``p_surface_in_world`` is (..., 3), ``n_surface`` (3,) or (..., 3) unit normals.  Points behind
    the source (above it) or facing away get zero.  Formula in the module docstring.
    """
    d = np.asarray(p_led_in_world, dtype=float) - np.asarray(p_surface_in_world, dtype=float)
    dist2 = np.einsum("...i,...i->...", d, d)
    dist = np.sqrt(dist2)
    cos_phi = np.clip(d[..., 2] / dist, 0.0, 1.0)  # emission angle from the downward axis
    cos_psi = np.clip(np.einsum("...i,...i->...", d, np.broadcast_to(n_surface, d.shape)) / dist, 0.0, 1.0)
    return power_w * (lambertian_m + 1.0) / (2.0 * np.pi) * cos_phi**lambertian_m * cos_psi / dist2


def floor_irradiance(p_led_in_world: np.ndarray, power_w: float, lambertian_m: float,
                     fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """The Lambertian law on the floor z = 0 below a downward source, on components (fast path):
    cos(phi) = cos(psi) = h / D, so E = P (m+1)/(2 pi) (h/D)^(m+1) / D^2 (h = source height)."""
    h = float(p_led_in_world[2])
    dx = p_led_in_world[0] - fx
    dy = p_led_in_world[1] - fy
    d2 = dx * dx + dy * dy + h * h
    cos = h / np.sqrt(d2)
    return power_w * (lambertian_m + 1.0) / (2.0 * np.pi) * cos ** (lambertian_m + 1.0) / d2


def floor_irradiance_closed_form(height_m: float, horizontal_m: np.ndarray, power_w: float, m: float) -> np.ndarray:
    """E = P (m+1)/(2 pi) h^(m+1) / (h^2 + d^2)^((m+3)/2) on the floor below a downward source."""
    d = np.asarray(horizontal_m, dtype=float)
    return power_w * (m + 1.0) / (2.0 * np.pi) * height_m ** (m + 1.0) / (height_m**2 + d**2) ** ((m + 3.0) / 2.0)


def _rectified_antiderivative(theta: np.ndarray) -> np.ndarray:
    """G(theta) = int_0^theta |sin x| dx = 2 k + 1 - cos(theta - k pi), k = floor(theta / pi)."""
    k = np.floor(theta / np.pi)
    return 2.0 * k + 1.0 - np.cos(theta - k * np.pi)


def exposure_integral(src: LightSource, t_start_s: np.ndarray, exposure_s: float) -> np.ndarray:
    """Exact integral of the source waveform over [t_start, t_start + exposure] (seconds).

    Sine (eq. 1): closed form of the module docstring.  Rectified mains lamp:
    (1 - depth) T + depth (pi/2) (G(w t1) - G(w t0)) / w with w = 2 pi f_mains and G the
    antiderivative of |sin|.
    ``t_start_s`` may be any array (e.g. frames x rows); the result has its shape.
    """
    t0 = np.asarray(t_start_s, dtype=float)
    w = 2.0 * np.pi * src.frequency_hz
    if src.waveform == "sine":
        ac = (np.cos(w * t0 + src.phase_rad) - np.cos(w * (t0 + exposure_s) + src.phase_rad)) / w
        return src.alpha * exposure_s + ac
    th0 = w * t0 + src.phase_rad
    th1 = th0 + w * exposure_s
    rect = (_rectified_antiderivative(th1) - _rectified_antiderivative(th0)) / w
    return (1.0 - src.flicker_depth) * exposure_s + src.flicker_depth * (np.pi / 2.0) * rect


def sinc_attenuation(frequency_hz: float, exposure_s: float) -> float:
    """|int over T of sin(2 pi f t)| peak / T = |sinc(pi f T)| (eq. 4 and 6 with eta T_c = T)."""
    x = np.pi * frequency_hz * exposure_s
    return float(abs(np.sinc(x / np.pi)))


def aliased_bin(frequency_hz: float, frame_rate_hz: float, n_frames: int) -> int:
    """DFT bin (0..N/2) on which a tone at ``frequency_hz`` lands when sampled at the frame rate."""
    q = int(round(frequency_hz * n_frames / frame_rate_hz)) % n_frames
    return min(q, n_frames - q)
