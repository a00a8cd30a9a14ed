"""The ob-gins-vlp importer's room frame checked against the LEDs (real data).

The importer swaps the source's x and y (NED -> ENU) on the evidence of the gyroscope and the
upstream start heading.  The ground-truth files carry an independent witness: their RSS
columns are the upstream LED model evaluated at the true position.  The model reproduces them
only in the importer's frame, with the LED positions as ../shared/data/README.md lists them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datasets.importers.ob_gins_vlp import led_rss_model, read_groundtruth

RUN_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ob-gins-vlp" / "1203"
TRUTH = ["ground_truth_2022123_171728.txt", "ground_truth_2022123_185427.txt",
         "ground_truth_2022123_190349.txt"]


def truth_and_rss(name: str) -> tuple[np.ndarray, np.ndarray]:
    if not RUN_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {RUN_DIR} is missing")
    p_room = read_groundtruth(RUN_DIR / name).p_m
    rss = np.loadtxt(RUN_DIR / name)[:, 4:9]
    return p_room, rss


def at_rest(p: np.ndarray) -> np.ndarray:
    """Rows whose truth has not moved since the row before (the cart's stops)."""
    step = np.r_[np.inf, np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)]
    return step < 1e-3


@pytest.mark.parametrize("name", TRUTH)
def test_truth_rss_is_the_led_model_in_the_importers_frame(name):
    p_room, rss = truth_and_rss(name)
    rest = at_rest(p_room) & (rss > 0).all(axis=1)  # (each file's last row has RSS 0)
    assert rest.sum() >= 10
    ratio = rss[rest] / led_rss_model(p_room[rest])
    # at rest the file's RSS is the model at the truth, to its printed 3 decimals; run B's
    # file has LED 0 at 2.4 % less power than the README lists
    assert np.abs(ratio[:, 1:] - 1.0).max() < 5e-3
    assert np.abs(ratio[:, 0] - 1.0).max() < 0.03


@pytest.mark.parametrize("name", [TRUTH[0], TRUTH[2]])
def test_runs_a_and_c_match_on_every_row(name):
    p_room, rss = truth_and_rss(name)
    rows = (rss > 0).all(axis=1)
    assert rows.sum() == len(rss) - 1
    assert np.abs(rss[rows] / led_rss_model(p_room[rows]) - 1.0).max() < 5e-3


@pytest.mark.parametrize("name", TRUTH)
def test_the_unswapped_left_handed_frame_does_not_fit(name):
    p_room, rss = truth_and_rss(name)
    moving = ~at_rest(p_room) & (rss > 0).all(axis=1)
    assert moving.sum() >= 30
    p_source = p_room[:, [1, 0, 2]]  # the file's own (north, east, up) columns
    # in the source's own axes the LEDs are metres off while the cart moves: the model is out
    # by a factor of two for a typical row (0.56-0.72 in |log|), ten times what it is in the
    # room frame even on run B (0.11; its moving rows fit positions 1 s earlier better)
    off_source = np.median(np.abs(np.log(rss[moving] / led_rss_model(p_source[moving]))))
    off_room = np.median(np.abs(np.log(rss[moving] / led_rss_model(p_room[moving]))))
    assert off_source > 0.5
    assert off_room < 0.12
