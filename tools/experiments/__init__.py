"""The paper's experiments (RefRec+ Sections 5.1-5.3) reproduced on the simulator.

Each module has ``run(seed: int = 0, quick: bool = False) -> dict`` returning strict-JSON figures
(None with a reason where a value is unavailable) with the paper's own values beside ours under
``"paper"``.  ``refrec experiment NAME --json OUT`` (tools/cmd_experiment.py) runs one by name;
docs/experiments.md holds the tables.  Rendering goes through the simulator's physics without
writing recordings (``common.StaticScene``).
"""
from __future__ import annotations

import importlib

# CLI name -> module
EXPERIMENTS = {
    "ranging": "ranging",
    "poi-size": "poi_size",
    "exposure": "exposure",
    "ambient": "ambient",
    "multipath": "multipath",
    "static6dof": "static6dof",
    "combinations": "combinations",
}


def run_experiment(name: str, seed: int = 0, quick: bool = False) -> dict:
    """Run the experiment ``name`` (a key of ``EXPERIMENTS``) and return its JSON figures."""
    from datasets.errors import ConfigError

    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r} (one of {', '.join(EXPERIMENTS)})")
    module = importlib.import_module(f"{__name__}.{EXPERIMENTS[name]}")
    return module.run(seed=seed, quick=quick)
