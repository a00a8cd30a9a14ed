"""Fixture-to-fixture spread of the LEDs, drawn once per room.

Real fixtures of one type differ: binning of the LED dies, driver tolerance and the optic.
Each LED gets a relative power factor uniform in [1 - power_spread, 1 + power_spread]
(default +-15 %) and a generalized Lambertian order uniform in [m_min, m_max] (default 0.7-1.3;
the photodiode data in ../shared/data fits 0.7-1.0).  The draw uses only the room's own seed,
so every scenario of one room (its calibration walk and its other walks) sees the same
fixtures whatever ``--seed`` a recording uses.  A scenario may fix either value per LED.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

# Stream label mixed into the room seed so the fixture draw never shares a stream with the
# room's floor texture or anything else derived from the same seed.
_FIXTURE_STREAM = 0xF1C7


@dataclass(frozen=True)
class FixtureSpread:
    power_spread: float = 0.15  # relative, uniform +-
    m_min: float = 0.7
    m_max: float = 1.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.power_spread < 1.0:
            raise ConfigError(f"fixtures.power_spread must be in [0, 1), got {self.power_spread}")
        if not 0.0 < self.m_min <= self.m_max:
            raise ConfigError(f"fixtures need 0 < m_min <= m_max, got {self.m_min}, {self.m_max}")


@dataclass(frozen=True)
class Fixtures:
    power_factor: np.ndarray  # (K,) multiplies the nominal LED power
    lambertian_m: np.ndarray  # (K,)


def draw_fixtures(
    room_seed: int,
    n_leds: int,
    spread: FixtureSpread = FixtureSpread(),
    fixed_power: list[float | None] | None = None,
    fixed_m: list[float | None] | None = None,
) -> Fixtures:
    """Per-LED power factors and Lambertian orders from the room seed (fixed values win)."""
    rng = np.random.default_rng([int(room_seed), _FIXTURE_STREAM])
    power = 1.0 + rng.uniform(-spread.power_spread, spread.power_spread, n_leds)
    m = rng.uniform(spread.m_min, spread.m_max, n_leds)
    for i in range(n_leds):
        if fixed_power is not None and fixed_power[i] is not None:
            power[i] = float(fixed_power[i])
        if fixed_m is not None and fixed_m[i] is not None:
            m[i] = float(fixed_m[i])
    return Fixtures(power_factor=power, lambertian_m=m)
