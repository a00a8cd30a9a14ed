"""A VLP estimate outside the room is not a fix (``VlpConfig.max_outside_room_m``,
``vlp.estimator.window_checked``; the tracker's joint preset sets 0.5 m, ``tools.vlp_presets``)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.config import VlpConfig
from vlp.estimator import VlpResult, window_checked, within_room
from vlp.synthetic import paper_room

ROOM = paper_room()


def _result(p):
    P, K = 2, len(ROOM.leds)
    z = np.zeros((P, K))
    return VlpResult(1_000_000_000, 1_100_000_000, "joint", z, z, z, np.zeros((P, 3)), np.zeros((P, 2, 2)),
                     np.ones(P, bool), z, np.asarray(p, float), np.eye(3), np.eye(6) * 1e-4, 0.5, True)


def test_the_room_bounds_with_their_margin():
    (x0, y0), (x1, y1) = np.asarray(ROOM.floor_bounds_m, float)
    h = ROOM.ceiling_height_m
    assert within_room([x0 - 0.49, y1 + 0.49, 1.2], ROOM, 0.5)
    assert not within_room([x0 - 0.51, 1.0, 1.2], ROOM, 0.5)
    assert not within_room([1.0, y1 + 0.51, 1.2], ROOM, 0.5)
    assert not within_room([1.0, 1.0, h], ROOM, 0.5)  # at the ceiling: the fit's bound, no pose
    assert not within_room([1.0, 1.0, 0.0], ROOM, 0.5)
    assert not within_room([np.nan, 1.0, 1.2], ROOM, 0.5)


def test_window_checked_rejects_only_what_is_outside():
    cfg = VlpConfig(max_outside_room_m=0.5)
    inside = _result([1.0, 1.0, 1.2])
    assert window_checked(inside, cfg, ROOM, None) is inside
    far = _result([19.0, 1.0, 1.2])  # the office room's replay fed fixes like this (session 16)
    assert window_checked(far, cfg, ROOM, None).accepted is False
    assert far.measurement is not None and window_checked(far, cfg, ROOM, None).measurement is None
    assert window_checked(far, VlpConfig(), ROOM, None) is far  # None: no test (the library default)
    turned = window_checked(inside, replace(cfg, max_window_rotation_rad=0.35), ROOM, 0.5)
    assert turned.accepted is False  # the turn test as before


def test_the_tracker_preset_sets_the_margin():
    from tools.pipeline import tracker_vlp_config

    assert tracker_vlp_config().max_outside_room_m == 0.5
    assert tracker_vlp_config("paper").max_outside_room_m is None  # (sessions 4-8's acceptance)
    with pytest.raises(ConfigError, match="max_outside_room_m"):
        VlpConfig(max_outside_room_m=-1.0)
