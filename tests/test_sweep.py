"""`refrec sweep` (tools/sweep.py, tools/cmd_sweep.py): the grid, its validation, the scores, the
choice, the held-out split and the process pool, on two 3 s simulated walks."""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import tools.pipeline
from datasets.errors import ConfigError, RefrecError
from datasets.records import GroundTruth, Waypoints
from datasets.recording import read_recording, write_recording
from datasets.sim import simulate
from tools import cmd_sweep
from tools.cmd_replay import merge_config
from tools.evaluation.metrics import evaluate_run_detailed
from tools.pipeline import ReplayConfig, replay
from tools.sweep import (SweepRow, check_truth, choose, expand_grid, format_table, nested_override, run_sweep,
                         validate_points)

# the simulated walks' room.yaml is nominal, not the simulated LEDs: without the joint fit's
# chi-square test (as tests/test_replay_shared_ahrs.py) and the room check (session 16) the 3 s
# walks get 10+ fixes, some of them poor: what these tests of the sweep's machinery need
BASE_JSON = {"vlp": {"ranging": "nominal", "joint_max_chi2_reduced": None, "max_outside_room_m": None}}
IGNORE_FIXES = 1000.0  # a fix floor [m] so large that the fused track is PDR from its first fix


def _base() -> ReplayConfig:
    return ReplayConfig.from_dict(merge_config(ReplayConfig.preset("handheld", ("fused",)).to_dict(), BASE_JSON))


def _direct(rec_path: Path, config: ReplayConfig, metric_path=("position_m", "horizontal", "p90")) -> float:
    rec = read_recording(rec_path)
    traj = replay(rec, config).trajectories["fused"]
    doc = evaluate_run_detailed(rec, {"fused": traj}).metrics["estimators"]["fused"]
    for key in metric_path:
        doc = doc[key]
    return doc


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """Two short walks A, B (paper-walk seeds 4 and 5, 3 s), the base JSON file, and a copy of A
    whose ground truth is A's own fused estimate with the fixes ignored: on it that point scores
    (nearly) 0, so it prefers the bad point that A rejects."""
    root = tmp_path_factory.mktemp("sweep")
    a = simulate("paper-walk", root / "walk-a", seed=4, duration_s=3.0)
    b = simulate("paper-walk", root / "walk-b", seed=5, duration_s=3.0)
    base_file = root / "base.json"
    base_file.write_text(json.dumps(BASE_JSON))
    rec = read_recording(a)
    bad = replace(_base(), pdr_filter=replace(_base().pdr_filter, fix_sigma_floor_m=IGNORE_FIXES))
    traj = replay(rec, bad).trajectories["fused"]
    n = len(traj.t_ns)
    gt = GroundTruth(traj.t_ns, traj.p_m, traj.q_wxyz, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
    liar = write_recording(root / "walk-a-bad-truth", replace(rec, groundtruth=gt))
    return {"a": a, "b": b, "liar": liar, "base": base_file, "root": root}


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="refrec sweep")
    cmd_sweep.add_arguments(parser)
    return parser.parse_args(argv)


def _grid_file(root: Path, name: str, grid) -> str:
    path = root / name
    path.write_text(grid if isinstance(grid, str) else json.dumps(grid))
    return str(path)


def test_base_config_is_the_replay_preset_with_the_config_merged(walks):
    assert cmd_sweep.base_config(None, "fused", str(walks["base"])) == _base()
    assert cmd_sweep.base_config(None, "vlp", None) == ReplayConfig.preset("handheld", ("vlp",))
    assert cmd_sweep.base_config("cart", "fused", None) == ReplayConfig.preset("cart", ("fused",))


def test_grid_product_order_and_nesting():
    grid = {"pdr_filter.fix_sigma_floor_m": [0.1, 0.2], "vlp.hop": [5, 10, 20]}
    points = expand_grid(grid)
    assert [(p["pdr_filter.fix_sigma_floor_m"], p["vlp.hop"]) for p in points] == \
        [(0.1, 5), (0.1, 10), (0.1, 20), (0.2, 5), (0.2, 10), (0.2, 20)]
    assert list(points[0]) == list(grid)
    assert nested_override({"vlp.hop": 5, "vlp.min_snr": 2.0, "fused_vlp": "loop"}) == \
        {"vlp": {"hop": 5, "min_snr": 2.0}, "fused_vlp": "loop"}
    configs = validate_points(_base(), grid)
    assert [(c.pdr_filter.fix_sigma_floor_m, c.vlp.hop) for _, c in configs] == \
        [(p["pdr_filter.fix_sigma_floor_m"], p["vlp.hop"]) for p in points]
    untouched = replace(configs[4][1], pdr_filter=_base().pdr_filter, vlp=_base().vlp)
    assert untouched == _base()  # nothing but the two grid values differs from the base


@pytest.mark.parametrize("text, words", [
    ('{"pdr_filter.no_such_key": [1]}', ["'pdr_filter.no_such_key'", "not in the configuration"]),
    ('{"nope.hop": [1]}', ["'nope.hop'", "not in the configuration"]),
    ('{"pdr_filter.fix_sigma_floor_m.x": [1]}', ["'pdr_filter.fix_sigma_floor_m.x'", "is a value"]),
    ('{"vlp.hop": []}', ["'vlp.hop'", "empty"]),
    ('{"vlp.hop": 10}', ["'vlp.hop'", "expected a list"]),
    ('{"vlp.hop": [10,\n', [":2: not JSON"]),
    ('[{"vlp.hop": [10]}]', [":1: expected a JSON object"]),
    ('{}', ["names no configuration key"]),
    ('{"vlp.hop": [10, 0]}', ["point 1", "vlp.hop=0", "hop"]),
    ('{"pdr_filter.fix_sigma_floor_m": [0.3, -1]}', ["point 1", "fix_sigma_floor_m"]),
    ('{"vlp.hop": [10, "x"]}', ["point 1", 'vlp.hop="x"']),
    ('{"vlp": [{"hop": 5}], "vlp.hop": [1]}', ["'vlp.hop' lies inside key 'vlp'"]),
    ('{"estimators": [["vlp"]]}', ["--estimator"]),
])
def test_grid_errors_name_the_file_and_key_before_any_replay(walks, monkeypatch, capsys, text, words):
    def no_replay(*args, **kwargs):
        raise AssertionError("a replay ran before the grid was validated")

    monkeypatch.setattr(tools.pipeline, "replay", no_replay)
    grid = _grid_file(walks["root"], "bad-grid.json", text)
    with pytest.raises(ConfigError) as err:
        cmd_sweep.run(_args([str(walks["a"]), "--grid", grid, "--config", str(walks["base"]), "--no-progress"]))
    message = str(err.value)
    assert message.startswith(grid) and "\n" not in message
    for word in words:
        assert word in message


def test_run_main_prints_one_line(walks, capsys):
    from datasets.errors import run_main

    grid = _grid_file(walks["root"], "bad-key.json", {"pdr_filter.nope": [1]})
    code = run_main(lambda: cmd_sweep.run(_args([str(walks["a"]), "--grid", grid])), "refrec sweep")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"refrec sweep: error: {grid}: key 'pdr_filter.nope'")


def test_argument_errors(walks):
    grid = {"vlp.hop": [10]}
    with pytest.raises(ConfigError, match="both a tune and a held-out"):
        run_sweep([walks["a"]], grid, base_config=_base(), held_out=[walks["a"]])
    with pytest.raises(ConfigError, match="more than once"):
        run_sweep([walks["a"], walks["a"]], grid, base_config=_base())
    with pytest.raises(ConfigError, match="unknown metric"):
        run_sweep([walks["a"]], grid, base_config=_base(), metric="p90")
    with pytest.raises(ConfigError, match="jobs"):
        run_sweep([walks["a"]], grid, base_config=_base(), jobs=0)


def test_yaw_metric_needs_attitude_in_the_truth(walks):
    rec = read_recording(walks["a"])
    assert check_truth(rec, "A", "yaw_p90_deg").q_wxyz is not None
    gt = rec.groundtruth
    waypoints_only = replace(rec, groundtruth=None, waypoints=Waypoints(gt.t_ns[::100], gt.p_m[::100]))
    assert check_truth(waypoints_only, "A", "horizontal_p90_m").sparse
    with pytest.raises(ConfigError, match=r"^A: its truth \(waypoints0\) has no attitude, so yaw_p90_deg"):
        check_truth(waypoints_only, "A", "yaw_p90_deg")


@pytest.fixture(scope="module")
def swept(walks):
    """A sweep tuned on A and B over a good fix floor, the ignore-the-fixes floor, and a VLP with
    no fixes at all (every joint fix rejected by a chi-square limit of 1e-9: the fused filter has
    nothing to start from)."""
    grid = {"pdr_filter.fix_sigma_floor_m": [0.1, IGNORE_FIXES], "vlp.joint_max_chi2_reduced": [None, 1e-9]}
    return grid, run_sweep([walks["a"], walks["b"]], grid, base_config=_base())


def test_baseline_and_points_equal_direct_replays_to_the_bit(walks, swept):
    grid, result = swept
    a, b = str(walks["a"]), str(walks["b"])
    assert result.baseline.point == {} and result.baseline.failed == {}
    assert result.baseline.values[a] == _direct(walks["a"], _base())
    assert result.baseline.values[b] == _direct(walks["b"], _base())
    good = replace(_base(), pdr_filter=replace(_base().pdr_filter, fix_sigma_floor_m=0.1))
    assert result.rows[0].values[b] == _direct(walks["b"], good)
    assert result.rows[0].mean == (result.rows[0].values[a] + result.rows[0].values[b]) / 2


def test_bad_points_lose_and_failures_are_kept(walks, swept):
    grid, result = swept
    a, b = str(walks["a"]), str(walks["b"])
    assert [r.point for r in result.rows] == expand_grid(grid)
    ignore = result.rows[2]  # fix floor 1000 m, chi-square test off
    # PDR from the first fix drifts away: on A by 0.38 m, on B (whose first fixes are poor) by 0.002 m
    assert ignore.values[a] > result.baseline.values[a] + 0.2 and ignore.values[b] > result.baseline.values[b]
    for row in (result.rows[1], result.rows[3]):  # every fix rejected
        assert row.mean is None and row.values == {a: None, b: None}
        assert set(row.failed) == {a, b} and "no fused trajectory" in row.failed[a] and "no VLP fixes" in row.failed[a]
    assert result.chosen_index == 0 and result.chosen.mean < ignore.mean


def test_replay_error_is_a_failure_of_that_point(walks, monkeypatch):
    real = tools.pipeline.replay

    def fragile(rec, config, **kwargs):
        if config.pdr_filter.fix_sigma_floor_m == 0.2 and "walk-b" in str(rec.path):
            raise RefrecError("simulated breakdown")
        return real(rec, config, **kwargs)

    monkeypatch.setattr(tools.pipeline, "replay", fragile)
    grid = {"pdr_filter.fix_sigma_floor_m": [0.2, 0.5]}
    result = run_sweep([walks["a"], walks["b"]], grid, base_config=_base())
    a, b = str(walks["a"]), str(walks["b"])
    assert result.rows[0].failed == {b: "simulated breakdown"} and result.rows[0].values[b] is None
    assert result.rows[0].values[a] is not None and result.rows[0].mean is None
    assert result.chosen_index == 1  # the only point with a mean, whatever its value


def test_choose_lowest_mean_first_of_ties_and_never_a_failed_point():
    rows = [SweepRow({"k": 0}, {"r": None}, {"r": "x"}), SweepRow({"k": 1}, {"r": 0.5}),
            SweepRow({"k": 2}, {"r": 0.25}), SweepRow({"k": 3}, {"r": 0.25})]
    assert choose(rows) == 2
    assert choose(rows[:1]) is None
    assert choose([SweepRow({}, {"r": 0.1, "s": None}), SweepRow({}, {"r": 0.4, "s": 0.4})]) == 1


def test_held_out_recordings_do_not_change_the_choice(walks):
    grid = {"pdr_filter.fix_sigma_floor_m": [0.1, IGNORE_FIXES]}
    liar = str(walks["liar"])
    alone = run_sweep([walks["a"]], grid, base_config=_base())
    # the construction: the liar, as a tune recording, chooses the point A rejects
    liar_tune = run_sweep([liar], grid, base_config=_base())
    assert alone.chosen_index == 0 and liar_tune.chosen_index == 1
    assert liar_tune.rows[1].values[liar] < 1e-9 < 0.05 < liar_tune.rows[0].values[liar]
    with_held = run_sweep([walks["a"]], grid, base_config=_base(), held_out=[liar])
    assert with_held.chosen_index == 0 and with_held.rows == alone.rows and with_held.baseline == alone.baseline
    assert with_held.held_out_chosen.values == {liar: liar_tune.rows[0].values[liar]}
    assert with_held.held_out_baseline.values == {liar: liar_tune.baseline.values[liar]}
    assert "held out" in format_table(with_held) and Path(liar).name in format_table(with_held)


def test_cli_json_and_table_jobs_2_equals_jobs_1(walks, capsys):
    grid = _grid_file(walks["root"], "grid.json", {"pdr_filter.fix_sigma_floor_m": [0.1, IGNORE_FIXES],
                                                   "vlp.joint_max_chi2_reduced": [None, 1e-9]})
    docs, tables = [], []
    for jobs in (1, 2):
        out = walks["root"] / f"sweep-{jobs}.json"
        code = cmd_sweep.run(_args([str(walks["a"]), "--held-out", str(walks["b"]), "--grid", grid,
                                    "--config", str(walks["base"]), "--jobs", str(jobs), "--json", str(out),
                                    "--no-progress"]))
        assert code == 0
        tables.append(capsys.readouterr().out.replace(str(out), "OUT"))

        def no_nan(token):
            raise AssertionError(f"{token} in the JSON")

        docs.append(json.loads(out.read_text(), parse_constant=no_nan))
    assert docs[0] == docs[1]
    assert tables[0] == tables[1]
    doc = docs[0]
    a, b = str(walks["a"]), str(walks["b"])
    assert {"grid", "estimator", "metric", "recordings", "held_out", "rows", "baseline", "chosen",
            "held_out_scores"} <= set(doc)
    assert doc["grid"] == json.loads(Path(grid).read_text()) and doc["estimator"] == "fused"
    assert doc["metric"] == "horizontal_p90_m" and doc["recordings"] == [a] and doc["held_out"] == [b]
    assert len(doc["rows"]) == 4 and all(set(r) == {"point", "values", "mean", "failed"} for r in doc["rows"])
    assert doc["rows"][1]["values"] == {a: None} and doc["rows"][1]["mean"] is None and a in doc["rows"][1]["failed"]
    assert doc["chosen"] == doc["rows"][0] and doc["baseline"]["point"] == {}
    assert doc["baseline"]["values"][a] == _direct(walks["a"], _base())
    assert doc["held_out_scores"]["baseline"] == {b: _direct(walks["b"], _base())}
    chosen_cfg = replace(_base(), pdr_filter=replace(_base().pdr_filter, fix_sigma_floor_m=0.1))
    assert doc["held_out_scores"]["chosen"] == {b: _direct(walks["b"], chosen_cfg)}
    lines = tables[0].splitlines()
    assert sum(line.startswith("*") for line in lines) == 1 and any(line.lstrip().startswith("base") for line in lines)
    assert any(line.startswith("failed: point 1 on walk-a:") for line in lines)


def test_yaw_metric_equals_evaluate(walks):
    result = run_sweep([walks["a"]], {"pdr_filter.fix_sigma_floor_m": [0.1]}, base_config=_base(),
                       metric="yaw_p90_deg")
    assert result.baseline.values[str(walks["a"])] == _direct(walks["a"], _base(), ("attitude_deg", "yaw", "p90"))


def test_mcap_input_scores_as_its_folder_and_a_poi_change_fails_there(walks, capsys):
    from tools import cmd_replay

    mcap = walks["root"] / "walk-a.mcap"
    parser = argparse.ArgumentParser()
    cmd_replay.add_arguments(parser)
    cmd_replay.run(parser.parse_args([str(walks["a"]), "--estimators", "fused", "--config", str(walks["base"]),
                                      "--out", str(mcap), "--no-progress", "--preview-every", "1000"]))
    capsys.readouterr()
    grid = {"pdr_filter.fix_sigma_floor_m": [0.1], "vlp.poi_size_px": [32, 16]}
    result = run_sweep([mcap, walks["a"]], grid, base_config=_base())
    m, a = str(mcap), str(walks["a"])
    assert result.baseline.values[m] == result.baseline.values[a]
    assert result.rows[0].values[m] == result.rows[0].values[a]
    assert result.rows[1].values[m] is None and result.rows[1].values[a] is not None
    assert list(result.rows[1].failed) == [m]
    reason = result.rows[1].failed[m]  # the log's POI means are for 32 px POIs
    assert "poi_size_px=16" in reason and "replay it with the logged VLP POI settings" in reason


def test_replay_vlp_cache_reuses_the_camera_vlp_only_for_the_same_inputs(walks, monkeypatch):
    """``replay(..., vlp_cache=)``: a second replay that differs only in the filter reuses the
    VLP results (``run_camera_vlp`` runs once) and gives a fresh replay's trajectory bit for bit;
    another VLP configuration, another room object or an observer runs the VLP again."""
    rec = read_recording(walks["a"])
    calls = []
    real = tools.pipeline.run_camera_vlp
    monkeypatch.setattr(tools.pipeline, "run_camera_vlp", lambda *a, **k: calls.append(1) or real(*a, **k))
    base = _base()
    other_filter = replace(base, pdr_filter=replace(base.pdr_filter, fix_sigma_floor_m=0.2))
    cache: dict = {}
    first = replay(rec, base, vlp_cache=cache)
    second = replay(rec, other_filter, vlp_cache=cache)
    assert len(calls) == 1 and len(cache) == 1
    fresh = replay(rec, other_filter)
    assert len(calls) == 2
    np.testing.assert_array_equal(second.trajectories["fused"].p_m, fresh.trajectories["fused"].p_m)
    assert [r.t_ns for r in second.vlp_results] == [r.t_ns for r in fresh.vlp_results]
    assert not np.array_equal(first.trajectories["fused"].p_m, second.trajectories["fused"].p_m)
    replay(rec, replace(base, vlp=replace(base.vlp, hop=5)), vlp_cache=cache)  # another VLP: runs
    assert len(calls) == 3 and len(cache) == 2
    replay(rec, base, room=replace(rec.room), vlp_cache=cache)  # another room object: runs
    assert len(calls) == 4
    replay(read_recording(walks["a"]), base, vlp_cache=cache)  # another recording object: runs
    assert len(calls) == 5

    class Quiet:
        def __getattr__(self, name):
            return lambda *a, **k: None

    replay(rec, base, observer=Quiet(), vlp_cache=cache)  # an observer wants every frame: runs
    assert len(calls) == 6


def test_sweep_runs_the_vlp_once_per_recording_over_filter_points(walks, tmp_path, monkeypatch):
    calls = []
    real = tools.pipeline.run_camera_vlp
    monkeypatch.setattr(tools.pipeline, "run_camera_vlp", lambda *a, **k: calls.append(1) or real(*a, **k))
    grid = {"pdr_filter.fix_sigma_floor_m": [0.2, 0.3, 0.5]}
    res = run_sweep([str(walks["a"]), str(walks["b"])], grid, base_config=_base())
    assert len(calls) == 2  # 3 points + the baseline on 2 walks: one VLP run each
    direct = _direct(walks["b"], replace(_base(), pdr_filter=replace(_base().pdr_filter, fix_sigma_floor_m=0.5)))
    assert res.rows[2].values[str(walks["b"])] == direct
