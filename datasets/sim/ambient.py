"""Ambient light: sunlight (DC) and fluorescent lamps flickering at twice the mains frequency.

- Sunlight through shaded windows is modelled as a uniform, constant irradiance E_sun on the
  floor (diffuse sky light; it adds only to the DC bin and to the shot noise).
- A fluorescent lamp's output follows the rectified mains current, |sin(2 pi f_mains t)|
  (leds.py, ``waveform="rectified"``), whose Fourier series
  |sin x| = 2/pi - (4/pi) sum_n cos(2 n x) / (4 n^2 - 1) has its first tone at 2 f_mains: 100 Hz
  on 50 Hz mains (east Japan), 120 Hz on 60 Hz mains.  Sampled at 50 fps, 100 Hz lands on DC
  (the paper's reason for 50 fps, Section 4.2) but 120 Hz lands on bin 20 -- the bin of the
  120 Hz LED.  The simulator renders that collision; nothing removes it.
- Lamps are generalized Lambertian point sources (order 1 by default) on the ceiling, lit and
  shadowed like the LEDs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .leds import LightSource


@dataclass(frozen=True)
class AmbientConfig:
    sun_irradiance_w_m2: float = 0.0  # uniform DC floor irradiance
    fluorescent_mains_hz: float | None = None  # 50 or 60 (lamps then flicker at 100 / 120 Hz)
    fluorescent_power_w: float = 3.0  # radiant flux scale per lamp (LED nominal is 4 W)
    fluorescent_flicker_depth: float = 1.0
    fluorescent_positions_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.sun_irradiance_w_m2 < 0:
            raise ConfigError(f"ambient.sun_irradiance_w_m2 must be >= 0, got {self.sun_irradiance_w_m2}")
        if self.fluorescent_mains_hz is not None and self.fluorescent_mains_hz not in (50, 60, 50.0, 60.0):
            raise ConfigError(f"ambient.fluorescent_mains_hz must be 50 or 60, got {self.fluorescent_mains_hz}")
        if not 0.0 <= self.fluorescent_flicker_depth <= 1.0:
            raise ConfigError("ambient.fluorescent_flicker_depth must be in [0, 1]")


def fluorescent_sources(cfg: AmbientConfig) -> tuple[LightSource, ...]:
    if cfg.fluorescent_mains_hz is None:
        return ()
    return tuple(
        LightSource(
            position_m=np.asarray(p, dtype=float),
            frequency_hz=float(cfg.fluorescent_mains_hz),
            power_w=cfg.fluorescent_power_w,
            lambertian_m=1.0,
            waveform="rectified",
            flicker_depth=cfg.fluorescent_flicker_depth,
        )
        for p in cfg.fluorescent_positions_m
    )
