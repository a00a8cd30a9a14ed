"""simulate() end to end: reproducible bytes, shared fixtures, readable output, config errors."""
from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.recording import read_recording
from datasets.sim import World, list_scenarios, load_scenario, simulate
from datasets.sim.fixtures import draw_fixtures

NAMES = {"paper-static", "paper-ranging", "paper-walk", "materials-walk", "office-walk", "paper-calib", "office-calib"}


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path):
    a = simulate("paper-walk", tmp_path / "a", seed=5, duration_s=0.3)
    b = simulate("paper-walk", tmp_path / "b", seed=5, duration_s=0.3)
    c = simulate("paper-walk", tmp_path / "c", seed=6, duration_s=0.3)
    da, db, dc = _digest(a), _digest(b), _digest(c)
    assert len([k for k in da if k.endswith(".png")]) == 15
    assert da == db
    assert da["mav0/imu0/data.csv"] != dc["mav0/imu0/data.csv"]
    assert any(da[k] != dc[k] for k in da if k.endswith(".png"))
    assert da["room.yaml"] == dc["room.yaml"]
    rec = read_recording(a, check_frames=True)
    assert rec.warnings == () and rec.gaps == ()
    assert rec.camera.resolution == (640, 360) and rec.camera.line_time_s == pytest.approx(2e-5)
    assert len(rec.imu) == 61 and rec.groundtruth is not None
    assert np.allclose(rec.groundtruth.t_ns[:2] - 1_000_000_000, [0, 5_000_000])
    text = (a / "room.yaml").read_text()
    assert "power" not in text and "lambertian_m" not in text  # fixtures are not revealed


def test_fixtures_shared_by_calibration_and_walk_whatever_the_seed():
    walk, calib, office = load_scenario("paper-walk"), load_scenario("paper-calib"), load_scenario("office-walk")
    assert walk.room.seed == calib.room.seed and walk.room.leds == calib.room.leds
    w1 = World(walk, rng=np.random.default_rng(1))
    w2 = World(calib, rng=np.random.default_rng(2))
    assert [s.power_w for s in w1.sources] == [s.power_w for s in w2.sources]
    assert [s.lambertian_m for s in w1.sources] == [s.lambertian_m for s in w2.sources]
    assert [s.phase_rad for s in w1.sources] != [s.phase_rad for s in w2.sources]  # per recording
    f = w1.fixtures
    assert np.all(np.abs(f.power_factor - 1) <= 0.15) and np.all((f.lambertian_m >= 0.7) & (f.lambertian_m <= 1.3))
    assert np.ptp(f.power_factor) > 0.01  # they do differ between fixtures
    fo = draw_fixtures(office.room.seed, 4)
    assert not np.allclose(fo.lambertian_m, f.lambertian_m)
    fixed = draw_fixtures(walk.room.seed, 4, fixed_power=[1.0, None, None, None], fixed_m=[None, 1.0, None, None])
    assert fixed.power_factor[0] == 1.0 and fixed.lambertian_m[1] == 1.0
    assert fixed.power_factor[1] == f.power_factor[1]


def test_named_scenarios_load():
    names = {n for n, _ in list_scenarios()}
    assert NAMES <= names
    for name in NAMES:
        sc = load_scenario(name)
        assert sc.name == name and sc.description
    office = load_scenario("office-walk")
    bins = sorted(round(l.frequency_hz) % 50 for l in office.room.leds)
    assert 6 <= len(bins) <= 9 and len(set(bins)) == len(bins) and 0 not in bins and 25 not in bins
    assert load_scenario("paper-static").camera.resolution == (1920, 1080)
    assert load_scenario("paper-calib").body.shadow is False


BASE = Path(__file__).resolve().parents[1] / "datasets" / "sim" / "scenarios" / "paper-walk.yaml"


@pytest.mark.parametrize("old,new,key", [
    ("  seed: 4141", "  seedd: 4141", "room.seed: missing"),
    ("  wall_albedo: 0.4", "  wall_albedo: 0.4\n  wal_albedo: 0.4", "room.wal_albedo: unknown key"),
    ("  exposure_s: 0.002          # SS 1/500 s, ISO 500 (paper Section 5.2.1)", "  exposure_s: fast", "camera.exposure_s"),
    ("  exposure_s: 0.002          # SS 1/500 s, ISO 500 (paper Section 5.2.1)", "  exposure_s: 0.5", "exposure_s"),
    ("  floor: {default: white_mat}", "  floor: {default: lava}", "room.floor.default"),
    ("    - {position_m: [1.0, 0.5, 2.6], frequency_hz: 101}", "    - {position_m: [1.0, 0.5], frequency_hz: 101}",
     "room.leds[0].position_m"),
    ("imu: {preset: mid}", "imu: {preset: ultra}", "imu.preset"),
    ("  kind: walk", "  kind: fly", "trajectory.kind"),
    ("  speed_m_s: 1.1", "  speed_m_s: -1.1", "speed_m_s"),
])
def test_scenario_errors_name_file_and_key(tmp_path, old, new, key):
    text = BASE.read_text()
    assert old in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_scenario(str(bad))
    msg = str(info.value)
    assert msg.startswith(str(bad)) and key in msg and "\n" not in msg


def test_scenario_file_problems(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: x\ndescription: [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml:\d+: not valid YAML"):
        load_scenario(str(broken))
    with pytest.raises(ConfigError, match="no such scenario"):
        load_scenario("no-such-scenario")
    with pytest.raises(ConfigError, match="duration_s"):
        simulate("paper-walk", tmp_path / "x", duration_s=-1.0)
    sc = load_scenario("paper-walk")
    with pytest.raises(ConfigError, match="coarse_step_px"):
        replace(sc.camera, coarse_step_px=7)


def test_dropped_frames_are_gaps_not_errors(tmp_path):
    sc = load_scenario("paper-ranging")
    sc = replace(sc, camera=replace(sc.camera, drop_probability=0.3))
    rec = read_recording(simulate(sc, tmp_path / "d", seed=2, duration_s=0.6))
    assert 10 <= len(rec.frames) < 30
    steps = np.diff(rec.frames.t_ns)
    assert set(np.unique(steps % 20_000_000).tolist()) == {0} and steps.max() >= 40_000_000
    assert any(g.stream.startswith("cam") for g in rec.gaps)
    assert len(rec.imu) == 121  # the IMU keeps running


def test_simulated_walk_follows_recording_md_to_the_letter(tmp_path):
    from conformance import check_recording_folder

    root = simulate("paper-walk", tmp_path / "walk", seed=2, duration_s=0.2)
    assert check_recording_folder(root) == []
    files = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and p.suffix != ".png"}
    assert files == {"room.yaml", "mav0/cam0/sensor.yaml", "mav0/cam0/data.csv", "mav0/imu0/sensor.yaml",
                     "mav0/imu0/data.csv", "mav0/state_groundtruth_estimate0/data.csv", "mav0/waypoints0/data.csv"}
