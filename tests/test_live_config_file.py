"""`refrec live --config FILE.json`: the replay's configuration override (its VLP, PDR and filter
parts) merged onto the motion's preset, as `refrec replay --config`; what live does not run is
refused with its line."""
from __future__ import annotations

import argparse
from dataclasses import replace

import pytest

from datasets.errors import ConfigError
from datasets.records import ImuModel
from tools import cmd_live
from tools.live.session import make_tracker
from tools.pipeline import ReplayConfig


def _config(argv):
    parser = argparse.ArgumentParser()
    cmd_live.add_arguments(parser)
    return cmd_live._session_config(parser.parse_args(argv))


def test_the_override_reaches_the_tracker_and_nothing_else_changes(tmp_path):
    path = tmp_path / "live.json"
    path.write_text('{"pdr_filter": {"position_only_start_m": 3.0, "fix_sigma_floor_m": 0.2},\n'
                    ' "pdr": {"heading_delay_s": 0.1}}\n', encoding="utf-8")
    cfg = _config(["--sim", "x", "--config", str(path)])
    preset = ReplayConfig.preset("handheld")
    parts = cfg.resolved()
    assert parts["pdr_filter"] == replace(preset.pdr_filter, position_only_start_m=3.0, fix_sigma_floor_m=0.2)
    assert parts["pdr"] == replace(preset.pdr, heading_delay_s=0.1) and parts["vlp"] == preset.vlp
    tracker = make_tracker(None, None, ImuModel(200.0, 1e-4, 1e-5, 1e-3, 1e-4), cfg)
    assert tracker.filter_config.position_only_start_m == 3.0 and tracker.filter_config.fix_sigma_floor_m == 0.2
    # the session's logged configuration says so too; without --config it is the preset's
    assert cfg.to_dict()["pdr_filter"]["position_only_start_m"] == 3.0
    assert _config(["--sim", "x"]).resolved()["pdr_filter"] == preset.pdr_filter


@pytest.mark.parametrize("text,message", [
    ('{\n  "pdr_filter": {"fix_sigma_floor_m": 0.2},\n  "estimators": ["vlp"]\n}\n',
     r"live\.json:3: 'estimators': not a part `refrec live` runs"),
    ('{\n  "pdr_filter": {\n    "fix_sigma_floor_m": -1\n  }\n}\n', r"live\.json:3: .*fix_sigma_floor_m must be > 0"),
])
def test_what_live_does_not_run_or_refuses_is_one_error_with_its_line(tmp_path, text, message):
    path = tmp_path / "live.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=message):
        _config(["--sim", "x", "--config", str(path)])
