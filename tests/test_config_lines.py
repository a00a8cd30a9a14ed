"""A bad value in a `--config FILE.json` names the file, the LINE of its key and the problem
(``tools.cmd_replay.apply_config_file``, ``tools.json_lines.json_key_lines``); configurations
that come from no file line by line (a sweep grid point, the configuration an MCAP logs) are
named as before, without a line.  Each CLI case asserts the one stderr line exactly
(``test_bad_input._cli_error``: exit status 2, nothing else printed, no traceback)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from datasets.errors import ConfigError
from test_bad_input import _cli_error
from test_datasets_recording import make_recording
from tools.cmd_replay import apply_config_file, read_json_object
from tools.pipeline import ReplayConfig
from tools.json_lines import json_key_lines
from tools.replay_config import ConfigKeyError, config_line


@pytest.fixture(scope="module")
def rec_dir(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("lines") / "walk")


def _replay_error(capfd, rec_dir: Path, cfg: Path, text: str) -> str:
    cfg.write_text(text, encoding="utf-8")
    return _cli_error(capfd, ["replay", str(rec_dir), "--estimators", "pdr", "--no-progress", "--config", str(cfg)])


# each: the file's text, the line named, the problem after "FILE:LINE: "
CASES = {
    "nested wrong type": (
        '{\n  "vlp": {\n    "hop": 5\n  },\n  "pdr_filter": {\n    "sigma_length_rel": 0.05,\n'
        '    "fix_sigma_floor_m": "0.2"\n  }\n}\n', 7,
        "'pdr_filter.fix_sigma_floor_m': a value of the wrong type or shape (expected a number, got \"0.2\")"),
    "unknown nested key": (
        '{\n  "fusion": {\n    "zero_velocity": {\n      "enabled": true,\n      "enabld": true\n'
        '    }\n  }\n}\n', 5, "ZeroVelocityConfig: unknown key(s) enabld"),
    "unknown top-level key": ('{\n  "vlp": {},\n  "vlp.hop": 3\n}\n', 3,
                              "replay configuration: unknown key(s) vlp.hop"),
    "out of range": ('{"vlp": {"hop": 5},\n "pdr_filter": {\n   "fix_sigma_floor_m": -0.3}}\n', 3,
                     "PdrFilterConfig.fix_sigma_floor_m must be > 0, got -0.3"),
    # the range check of a nested part names it from its parent: the resolver follows the dots
    "out of range, dotted": ('{"fusion": {\n "nonholonomic": {\n  "lever_forward_m": 20.0}}}\n', 3,
                             "FusionConfig.nonholonomic.lever_forward_m must lie in (-10, 10) m, got 20.0"),
    # a mapping field's own keys ("covariance_analysis" is a dict of noise values)
    "inside a mapping field": ('{"pdr_filter": {"covariance_analysis": {\n  "sigma_length_rel": 0.02,\n'
                               '  "fix_sigma_floor_m": 0}}}', 3,
                               "PdrFilterConfig.covariance_analysis.fix_sigma_floor_m must be a number > 0, got 0"),
    # a TypeError of the dataclass's own code, whose text names no field: the field is found by
    # putting back each field's default
    "shape the dataclass cannot take": ('{"fusion": {"init": {\n\n  "initial_position_m": 2.5}}}', 3,
                                        "'fusion.init.initial_position_m': a value of the wrong type or shape "
                                        "(object of type 'float' has no len())"),
    "a part that is not an object": ('{"fusion": {\n "zero_velocity": 5}}', 2,
                                     "'fusion.zero_velocity': a value of the wrong type or shape "
                                     "(expected an object, got 5)"),
    "estimators as text": ('{\n "estimators": "fused"}', 2,
                           "'estimators': a value of the wrong type or shape (expected a list of estimator "
                           "names, got \"fused\")"),
    "top-level choice": ('{\n "fused_vlp": "gated",\n "gate": "nope"\n}', 3,
                         "gate must be one of tracker, shadow-refit, materials, placement, specular, got 'nope'"),
    # 1e400 reads as inf in Python's json; a NaN after the word "NaN" in a string is found as
    # the value (a text search named line 1, the string's)
    "too large": ('{"vlp": {\n "min_snr": 1e400}}', 2,
                  "the number 1e400 is too large (it reads as infinity; numbers must be finite)"),
    "NaN after a string NaN": ('{"gate": "NaN",\n "vlp": {"min_snr": NaN}}', 2,
                               "not JSON (NaN is not a JSON number; numbers must be finite)"),
    "syntax: line and column": ('{\n  "vlp": {\n    "hop": 5,\n  }\n}\n', 4,
                                "not JSON (Expecting property name enclosed in double quotes at column 3)"),
    "syntax: missing comma": ('{"vlp": {"hop": 5}\n  "pdr": {}}', 2,
                              "not JSON (Expecting ',' delimiter at column 3)"),
    # json keeps the last of a repeated key without a word: refused, naming both lines
    "duplicate nested key": ('{\n  "vlp": {\n    "hop": 5,\n    "min_snr": 2.0,\n    "hop": 10\n  }\n}\n', 5,
                             "key 'vlp.hop' repeats the one on line 3 (JSON would keep the last value without a word)"),
    "duplicate part": ('{"vlp": {"hop": 5},\n "pdr": {},\n "vlp": {"min_snr": 2.0}}\n', 3,
                       "key 'vlp' repeats the one on line 1 (JSON would keep the last value without a word)"),
    # what the YAML composer refuses as such: tabs between tokens (pure-Python PyYAML), escaped
    # surrogate pairs (libyaml), "\/", a line break between a key and its ':'; CRLF line ends
    "tabs": ('{\n\t"gate": "tracker",\n\t"vlp": {\n\t\t"poi_layout": "paper3x3",\n\t\t"hop": 0\n\t}\n}\n', 5,
             "hop must be >= 1, got 0"),
    "tabs, emoji, \\/ in a key": ('{\n\t"vlp": {\n\t\t"poi_layout": "paper3x3",\n\t\t"\\ud83d\\ude00 a\\/b": 0\n'
                                 '\t}\n}', 4, "VlpConfig: unknown key(s) \U0001f600 a/b"),
    "key, newline, colon": ('{"vlp"\n:\n{"hop"\n:\n0}}', 3, "hop must be >= 1, got 0"),
    "CRLF": ('{\r\n "vlp": {\r\n  "hop": 0}}\r\n', 3, "hop must be >= 1, got 0"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_cli_names_the_file_line_and_problem(rec_dir, tmp_path, capfd, name) -> None:
    text, line, problem = CASES[name]
    cfg = tmp_path / "cfg.json"
    assert _replay_error(capfd, rec_dir, cfg, text) == f"refrec replay: error: {cfg}:{line}: {problem}"


def test_the_same_line_through_the_library(tmp_path) -> None:
    """``apply_config_file`` (`refrec replay` and `refrec sweep --config`) gives the same text."""
    base = ReplayConfig.preset("handheld")
    for name, (text, line, problem) in CASES.items():
        path = tmp_path / "c.json"
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError) as err:
            apply_config_file(base, str(path))
        assert str(err.value) == f"{path}:{line}: {problem}", name


def test_json_keeps_the_last_of_a_repeated_key() -> None:
    """Why a repeated key is refused: Python's json keeps the last value and says nothing, so the
    first line would look applied."""
    assert json.loads('{"vlp": {"hop": 5, "hop": 10}}') == {"vlp": {"hop": 10}}
    found = json_key_lines('{"vlp": {"hop": 5,\n "hop": 10}}')
    assert found.duplicates == [(("vlp", "hop"), 2, 1)]
    assert found.lines[("vlp", "hop")] == 2  # the line of the value json keeps


def test_key_lines_count_as_json_counts() -> None:
    """Lines are json's (newlines only): YAML also breaks lines at a lone CR and at U+2028 /
    U+0085, which JSON allows raw inside strings, and refuses U+007F and U+FFFE there."""
    text = '{"a": "x\u2028y\u0085z\x7f\ufffe",\r "b": {\n  "c": [1,\n   {"d": 2}]}}'
    found = json_key_lines(text)
    assert found.lines == {(): 1, ("a",): 1, ("b",): 1, ("b", "c"): 2, ("b", "c", 0): 2, ("b", "c", 1): 3,
                           ("b", "c", 1, "d"): 3}
    assert json.loads(text)["b"]["c"][1]["d"] == 2
    for n, key in enumerate(("a", "b"), start=1):  # each key's line is the line json itself gives for it
        with pytest.raises(json.JSONDecodeError) as err:
            json.loads(text.replace(f'"{key}"', key))
        assert err.value.lineno == found.lines[(key,)] == 1, n


def test_what_the_composer_cannot_read_has_no_line(rec_dir, tmp_path, capfd) -> None:
    """A key longer than 1024 characters is past PyYAML's limit for a key: no lines at all, so
    the message names the file alone rather than a wrong line."""
    long_key = "k" * 1100
    text = '{\n "vlp": {"hop": 4},\n "' + long_key + '": 1}\n'
    assert json_key_lines(text) is None
    cfg = tmp_path / "long.json"
    assert _replay_error(capfd, rec_dir, cfg, text) == \
        f"refrec replay: error: {cfg}: replay configuration: unknown key(s) {long_key}"
    # and the line is of the key the error is about, not of a key of the same name elsewhere
    lines = json_key_lines('{"pdr": {"hop": 1},\n "vlp": {\n "hop": 0}}').lines
    assert config_line([("vlp", "hop")], lines) == 3
    assert config_line([("vlp", "min_snr")], lines) == 2  # not in the file: its enclosing object
    assert config_line([("fusion", "x")], lines) is None


def test_a_sweep_grid_value_is_named_without_a_line(rec_dir, tmp_path, capfd) -> None:
    """A grid point is a product of values on several lines: it is named by its index and
    values, as before; the sweep's --config base file gets its lines; a repeated grid key is
    refused with its line (it would have dropped a grid axis silently)."""
    grid = tmp_path / "grid.json"
    grid.write_text('{\n  "vlp.hop": [\n    10,\n    0\n  ]\n}\n', encoding="utf-8")
    argv = ["sweep", str(rec_dir), "--grid", str(grid), "--no-progress"]
    assert _cli_error(capfd, argv) == f"refrec sweep: error: {grid}: point 1 (vlp.hop=0): hop must be >= 1, got 0"
    base = tmp_path / "base.json"
    base.write_text('{"pdr_filter": {\n  "fix_sigma_floor_m": true}}', encoding="utf-8")
    assert _cli_error(capfd, [*argv, "--config", str(base)]) == (
        f"refrec sweep: error: {base}:2: 'pdr_filter.fix_sigma_floor_m': a value of the wrong type or shape "
        f"(expected a number, got true)")
    grid.write_text('{"vlp.hop": [5],\n "vlp.hop": [10]}', encoding="utf-8")
    assert _cli_error(capfd, argv) == (f"refrec sweep: error: {grid}:2: key 'vlp.hop' repeats the one on line 1 "
                                       f"(JSON would keep the last value without a word)")


def test_a_logged_configuration_is_named_by_its_log(rec_dir, capfd, monkeypatch) -> None:
    """The configuration an MCAP logs is one JSON string: the message names the log and the
    key, no line; ``from_dict`` itself says what it said before (no file, no line)."""
    logged = ReplayConfig().to_dict()
    logged["fusion"]["gate_probabilty"] = 0.9
    with pytest.raises(ConfigKeyError) as err:
        ReplayConfig.from_dict(logged)
    assert str(err.value) == "FusionConfig: unknown key(s) gate_probabilty"
    assert err.value.paths == (("fusion", "gate_probabilty"),)
    import tools.cmd_replay

    run_mcap = str(rec_dir.parent / "run.mcap")
    rec = tools.cmd_replay.load_input(str(rec_dir))[0]
    monkeypatch.setattr(tools.cmd_replay, "load_input", lambda path: (rec, logged))
    assert _cli_error(capfd, ["replay", run_mcap, "--no-progress"]) == \
        f"refrec replay: error: {run_mcap}: the logged configuration: FusionConfig: unknown key(s) gate_probabilty"


def test_a_good_file_still_applies(tmp_path) -> None:
    """Tabs, CRLF and a BOM read as before: the values land (the line lookup changes nothing)."""
    path = tmp_path / "ok.json"
    path.write_bytes(b'\xef\xbb\xbf{\r\n\t"vlp": {"hop": 4},\r\n\t"pdr_filter": {"fix_sigma_floor_m": 0.25}\r\n}')
    config = apply_config_file(ReplayConfig.preset("handheld"), str(path))
    assert config.vlp.hop == 4 and config.pdr_filter.fix_sigma_floor_m == 0.25
    assert read_json_object(str(path), "configuration", "") == {"vlp": {"hop": 4},
                                                                 "pdr_filter": {"fix_sigma_floor_m": 0.25}}
