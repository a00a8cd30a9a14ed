"""A seeded simulated walk for tests that render frames in memory (test_gating_walk,
test_aided_loop): the walker's path, the world, the camera, the camera-noise generator and a
room whose LEDs carry the simulator's hidden fixture parameters (a stand-in for a calibrated
room)."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from datasets.records import CameraModel, Room
from datasets.sim import World, load_scenario
from datasets.sim.engine import camera_model
from datasets.sim.walker import WalkPath


@dataclass
class WalkWorld:
    path: WalkPath
    world: World
    cam: CameraModel
    room: Room  # LEDs with the fixtures' power / lambertian_m
    rng_cam: np.random.Generator
    scenario: Any


def seeded_walk_world(seed: int, scenario: str = "paper-walk") -> WalkWorld:
    sc = load_scenario(scenario)
    rng_walk, rng_phase, rng_cam = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    path = WalkPath(sc.trajectory, rng_walk)
    world = World(sc, rng=rng_phase)
    fx = world.fixtures
    room = replace(world.room, leds=tuple(replace(led, power=float(fx.power_factor[i]), lambertian_m=float(fx.lambertian_m[i]))
                                          for i, led in enumerate(world.room.leds)))
    return WalkWorld(path, world, camera_model(sc), room, rng_cam, sc)
