"""A logged walk replays from its own MCAP and gives the same estimates (issue 6)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from datasets.recording import read_recording
from datasets.sim import simulate
from tools.logs.mcap_io import McapRunWriter, read_run, recording_from_run
from tools.pipeline import ReplayConfig, replay, tracker_vlp_config


def test_replay_from_mcap_equals_replay_from_folder_with_room_override(tmp_path: Path) -> None:
    rec = read_recording(simulate("paper-walk", tmp_path / "walk", seed=4, duration_s=2.0))
    leds = tuple(replace(led, power=1.0, lambertian_m=1.0) for led in rec.room.leds)
    room = replace(rec.room, leds=leds)  # an override the folder does not carry
    # the nominal fixtures are not the simulated ones, so the joint fit's chi-square test would
    # leave two fixes here: off, the replay's gravity feed is still exercised on every window
    config = ReplayConfig(estimators=("vlp", "pdr"), vlp=replace(tracker_vlp_config(), ranging="nominal", hop=5,
                                                                 joint_max_chi2_reduced=None))
    writer = McapRunWriter(tmp_path / "run.mcap")
    try:
        first = replay(rec, config, room=room, observer=writer)
    finally:
        writer.close()
    assert len(first.trajectories["vlp"]) >= 5
    run = read_run(tmp_path / "run.mcap")
    assert [led.power for led in run.room.leds] == [1.0] * 4  # the log holds the room actually used
    again = replay(recording_from_run(run), config)
    for name in ("vlp", "pdr"):
        a, b = first.trajectories[name], again.trajectories[name]
        np.testing.assert_array_equal(a.t_ns, b.t_ns)
        np.testing.assert_array_equal(a.p_m, b.p_m)


def test_replay_config_round_trips_through_its_dict() -> None:
    import json

    for motion in ("handheld", "handheld-imu", "cart"):
        config = ReplayConfig.preset(motion, ("fused", "vlp"))
        logged = json.loads(json.dumps(config.to_dict()))  # as stored in the MCAP
        assert ReplayConfig.from_dict(logged) == config


def test_replay_config_rejects_unknown_keys() -> None:
    import pytest

    from datasets.errors import ConfigError

    logged = ReplayConfig().to_dict()
    logged["fusion"]["gate_probabilty"] = 0.9
    with pytest.raises(ConfigError, match="gate_probabilty"):
        ReplayConfig.from_dict(logged)
