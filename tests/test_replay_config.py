"""`refrec replay --config FILE.json`: a partial override merged onto the preset."""
from __future__ import annotations

import math

import pytest

from datasets.errors import ConfigError
from tools.cmd_replay import merge_config, read_config_override
from tools.pipeline import HANDHELD_MAX_TILT_ERROR_DEG, ReplayConfig


def test_override_replaces_only_the_named_keys(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"pdr_filter": {"max_tilt_error_rad": null, "fix_sigma_floor_m": 0.5},\n'
                    ' "vlp": {"hop": 3}}\n', encoding="utf-8")
    base = ReplayConfig.preset("handheld")
    assert base.pdr_filter.max_tilt_error_rad == pytest.approx(math.radians(HANDHELD_MAX_TILT_ERROR_DEG))
    merged = ReplayConfig.from_dict(merge_config(base.to_dict(), read_config_override(str(path))))
    assert merged.pdr_filter.max_tilt_error_rad is None
    assert merged.pdr_filter.fix_sigma_floor_m == 0.5
    assert merged.pdr_filter.gate_probability == base.pdr_filter.gate_probability
    assert merged.vlp.hop == 3 and merged.vlp.poi_layout == base.vlp.poi_layout
    assert merged.fusion == base.fusion and merged.estimators == base.estimators


def test_bad_override_files_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"vlp": {"hop": 3},\n "pdr": }\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.json:2: not JSON"):
        read_config_override(str(bad))
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"list\.json:1: expected a JSON object"):
        read_config_override(str(lst))
    with pytest.raises(ConfigError, match="cannot read"):
        read_config_override(str(tmp_path / "missing.json"))
    unknown = tmp_path / "u.json"
    unknown.write_text('{"pdr_filter": {"no_such_key": 1}}', encoding="utf-8")
    with pytest.raises(ConfigError, match="unknown key"):
        ReplayConfig.from_dict(merge_config(ReplayConfig.preset("handheld").to_dict(),
                                            read_config_override(str(unknown))))


def test_refused_keys_and_values_name_the_file(tmp_path):
    """``apply_config_file`` (what `refrec replay` / `refrec sweep` do with --config): a key or
    value the configuration refuses is one ConfigError that starts with the file's path."""
    from tools.cmd_replay import apply_config_file

    base = ReplayConfig.preset("handheld")
    cases = {"unknown.json": ('{"fusion": {"nope": 1}}', "FusionConfig: unknown key"),
             "range.json": ('{"fusion": {"gate_probability": 2.0}}', "gate_probability"),
             "type.json": ('{"fusion": {"gate_probability": "high"}}', "wrong type or shape"),
             "shape.json": ('{"estimators": 5}', "wrong type or shape")}
    for name, (text, problem) in cases.items():
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError) as info:
            apply_config_file(base, str(path))
        assert str(info.value).startswith(f"{path}:1: ")  # (one-line files: the line of the key)
        assert problem in str(info.value)
    good = tmp_path / "good.json"
    good.write_text('{"vlp": {"hop": 4}}', encoding="utf-8")
    assert apply_config_file(base, str(good)).vlp.hop == 4
