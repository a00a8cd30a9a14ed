"""POI layouts: the paper's grid and the whole-image spread grid."""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.config import VlpConfig
from vlp.poi import layout_from_config, paper_grid_px, spread_grid_px


def test_paper_grid_is_the_papers_pixels_at_1920x1080() -> None:
    grid = paper_grid_px((1920, 1080))
    assert grid.tolist()[:3] == [[200.0, 200.0], [500.0, 200.0], [800.0, 200.0]]


def test_spread_grid_covers_the_image_with_margins() -> None:
    c = spread_grid_px((640, 360), 5, 3, 32)
    assert c.shape == (15, 2)
    assert c[:, 0].min() == 40.0 and c[:, 0].max() == 639 - 40.0
    assert c[:, 1].min() == 40.0 and c[:, 1].max() == 359 - 40.0
    layout = layout_from_config("spread:5x3", 32, (640, 360))
    assert len(layout) == 15


@pytest.mark.parametrize("bad", ["spread:5", "spread:1x3", "spread:ax3", "ring:4"])
def test_bad_layouts_are_config_errors(bad: str) -> None:
    with pytest.raises(ConfigError):
        VlpConfig(poi_layout=bad)
    assert np.isfinite(VlpConfig(poi_layout="spread:4x3").sigma_init_per_m)
