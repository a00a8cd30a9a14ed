"""Physically based simulator of floor-reflected LED light, a phone camera and an IMU.

Public API (see docs/simulator.md):

- ``list_scenarios() -> list[(name, description)]``, ``load_scenario(name_or_path) -> Scenario``
- ``simulate(scenario, out_dir, *, seed=0, duration_s=None, progress=False) -> Path``
- ``World(scenario, rng=None)`` with ``render(t_start_s, R_world_from_body, p_body_in_world, ...)``
  and ``true_amplitudes(world, R, p, window_px)`` for analytic checks without writing files;
  ``render_frames(world, t_start_s, R, p)`` stacks frames for many poses.
"""
from .engine import simulate
from .render import World, render_frames, true_amplitudes
from .scenario import Scenario, list_scenarios, load_scenario

__all__ = ["Scenario", "World", "list_scenarios", "load_scenario", "render_frames", "simulate", "true_amplitudes"]
