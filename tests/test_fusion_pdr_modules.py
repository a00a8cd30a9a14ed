"""The split of fusion/pdr_filter.py (session 6): every public name is still importable from
``fusion.pdr_filter`` and is the same object as in the module that defines it now."""
from __future__ import annotations

import fusion.pdr_config as pdr_config
import fusion.pdr_filter as pdr_filter
import fusion.pdr_knots as pdr_knots
import fusion.pdr_model as pdr_model
import fusion.pdr_start as pdr_start


def test_public_names_are_re_exported_from_pdr_filter() -> None:
    homes = {"PdrFilterConfig": pdr_config, "interpolate_knots": pdr_knots, "start_pdr": pdr_start,
             "first_consistent_fix": pdr_start, "pdr_steps_after": pdr_start}
    for name in ("StateLayout", "state_layout", "initial_state", "predict_step", "step_jacobian", "update_position",
                 "update_heading", "fix_heading_offset", "apply_fix", "tilt_error_rad", "PdrStep"):
        homes[name] = pdr_model
    assert set(homes) < set(pdr_filter.__all__)
    for name in pdr_filter.__all__:
        obj = getattr(pdr_filter, name)
        if name in homes:
            assert obj is getattr(homes[name], name), name
    assert pdr_filter.PdrFilterConfig.__module__ == "fusion.pdr_config"
    assert pdr_filter.run_pdr_fused.__module__ == "fusion.pdr_filter"
    for module in (pdr_config, pdr_model, pdr_start, pdr_knots, pdr_filter):
        with open(module.__file__) as f:
            assert sum(1 for _ in f) <= 600, module.__name__  # STYLE.md: modules under ~600 lines
