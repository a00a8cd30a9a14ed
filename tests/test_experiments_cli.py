"""`refrec calibrate` and `refrec experiment` (tools/cmd_calibrate.py, tools/cmd_experiment.py)."""
from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from datasets.recording import read_room_yaml
from datasets.sim import load_scenario, simulate
from datasets.sim.walker import StaticPose
from tools import cmd_calibrate, cmd_experiment

CAL_KEYS = {"sech_c_rel", "sech_sigma_per_m", "lambertian_power_rel", "lambertian_m", "sech_rms",
            "lambertian_rms", "preferred_model", "samples", "multipath_origin_xy_m", "multipath_step_m",
            "sech_multipath_log_coef", "lambertian_multipath_log_coef", "sech_log_sigma_model",
            "lambertian_log_sigma_model"}


def _args(module, argv):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def calib_recording(tmp_path_factory):
    """Three 1.1 s static stops of the paper-calib room and camera, tilted differently."""
    sc = load_scenario("paper-calib")
    poses = (StaticPose((1.2, 1.0, 1.1), 30.0, 20.0, 5.0, 1.1), StaticPose((2.6, 2.4, 1.3), 200.0, 10.0, -10.0, 1.1),
             StaticPose((2.0, 1.2, 1.0), 100.0, 30.0, 0.0, 1.1))
    sc = replace(sc, trajectory=poses, duration_s=None)
    return simulate(sc, tmp_path_factory.mktemp("rec") / "calib", seed=3)


def test_calibrate_cli_writes_a_readable_calibrated_room(calib_recording, tmp_path, capsys):
    out = tmp_path / "room_cal.yaml"
    assert cmd_calibrate.run(_args(cmd_calibrate, [str(calib_recording), "--out", str(out)])) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["LED", "freq_Hz"] and [l.split()[0] for l in lines[1:5]] == ["0", "1", "2", "3"]
    assert any(l.startswith("the data support the ") for l in lines)
    room = read_room_yaml(out)
    assert len(room.leds) == 4
    for led in room.leds:
        assert set(led.calibration) == CAL_KEYS
    cal0 = room.leds[0].calibration
    assert cal0["sech_c_rel"] == 1.0 and cal0["lambertian_power_rel"] == 1.0  # relative to LED 0
    assert cal0["preferred_model"] in ("sech", "lambertian")
    assert all(0.5 < led.calibration["lambertian_power_rel"] < 1.6 for led in room.leds)
    assert "sech" in text and "lambertian" in text


def test_calibrate_cli_rejects_unknown_config_key(calib_recording, tmp_path):
    from datasets.errors import ConfigError

    cfg = tmp_path / "vlp.yaml"
    cfg.write_text("window_frames: 50\nno_such_knob: 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="no_such_knob"):
        cmd_calibrate.run(_args(cmd_calibrate, [str(calib_recording), "--out", str(tmp_path / "r.yaml"),
                                                "--config", str(cfg)]))


def test_experiment_cli_multipath_quick(tmp_path, capsys):
    out = tmp_path / "mp.json"
    assert cmd_experiment.run(_args(cmd_experiment, ["multipath", "--json", str(out), "--quick", "--seed", "1"])) == 0
    r = json.loads(out.read_text(encoding="utf-8"))
    assert "wall_m" in capsys.readouterr().out
    w = r["walls"]
    assert set(w) == {"0.5", "2.0"}
    assert w["0.5"]["normalised_at_0.5m"] == 1.0
    # a nearer white wall bounces more of LED 0's light onto the point (paper Fig. 10)
    assert w["2.0"]["normalised_at_0.5m"] < 0.97
    assert w["0.5"]["amplitude_over_no_wall"] > 1.05
    # and biases eq. (7) short when calibrated without the wall
    assert w["0.5"]["range_error_no_wall_calibration"]["mean_error_m"] < -0.1
    assert np.isfinite(r["no_wall"]["mean_amplitude"])
