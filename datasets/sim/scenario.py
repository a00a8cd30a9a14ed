"""Typed scenario configuration, parsed once from YAML and validated (ConfigError names the
file and the key).  The named scenarios live in ``datasets/sim/scenarios/*.yaml``.

A scenario names its room (with a room ``seed`` that fixes the fixtures and the floor texture,
shared by the room's calibration walk and its other walks), the camera, the IMU preset, the
trajectory and options (body shadow, ambient light, multipath).  See docs/simulator.md.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError
from ..records import MATERIALS
from .ambient import AmbientConfig
from .camera import CameraConfig
from .fixtures import FixtureSpread
from .imu import ImuConfig, imu_preset
from .walker import StaticPose, WalkConfig

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


@dataclass(frozen=True)
class LedConfig:
    position_m: tuple[float, float, float]
    frequency_hz: float
    power: float | None = None  # relative; None: drawn per room (fixtures.py)
    lambertian_m: float | None = None  # None: drawn per room
    phase_rad: float | None = None  # None: drawn per recording
    enabled: bool = True  # False: the fixture is off (paper-ranging uses LED 0 alone)


@dataclass(frozen=True)
class MovableWall:
    p0_xy_m: tuple[float, float]
    p1_xy_m: tuple[float, float]
    height_m: float = 2.0
    albedo: float = 0.85


@dataclass(frozen=True)
class Obstacle:
    kind: str  # box | cylinder
    min_m: tuple[float, float, float] | None = None
    max_m: tuple[float, float, float] | None = None
    center_xy_m: tuple[float, float] | None = None
    radius_m: float | None = None
    height_m: float | None = None


@dataclass(frozen=True)
class RoomConfig:
    id: str
    seed: int
    ceiling_height_m: float
    floor_bounds_m: tuple[tuple[float, float], tuple[float, float]]
    leds: tuple[LedConfig, ...]
    led_power_w: float = 4.0  # nominal radiant flux scale P of one fixture (W)
    fixtures: FixtureSpread = FixtureSpread()
    led_intensity_noise_rel: float = 0.0  # per-LED, per-frame rms intensity fluctuation
    floor_default: str = "white_mat"
    zones: tuple[tuple[str, tuple[tuple[float, float], ...]], ...] = ()
    wall_albedo: float | None = None  # None: no multipath
    movable_wall: MovableWall | None = None
    obstacles: tuple[Obstacle, ...] = ()


@dataclass(frozen=True)
class BodyConfig:
    shadow: bool = True
    radius_m: float = 0.2
    height_m: float = 1.8
    offset_m: float = 0.35  # behind the phone


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    room: RoomConfig
    camera: CameraConfig
    imu: ImuConfig
    imu_preset: str
    trajectory: WalkConfig | tuple[StaticPose, ...]
    body: BodyConfig
    ambient: AmbientConfig
    duration_s: float | None = None
    source: Path | None = None


class _Fields:
    """Checked access to one YAML mapping; every error names the file and the dotted key."""

    def __init__(self, path: Path, data: Any, prefix: str):
        self.path, self.prefix = path, prefix
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: {prefix or 'top level'}: expected a mapping, got {type(data).__name__}")
        self.data, self.used = data, set()

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.path}: {self.key(k)}: {problem}")

    def get(self, k: str, kind: type | tuple, default: Any = ..., *, shape: tuple | None = None):
        self.used.add(k)
        if k not in self.data or self.data[k] is None and default is not ...:
            if default is ...:
                raise self.fail(k, "missing required key")
            return default
        v = self.data[k]
        if kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise self.fail(k, f"expected a finite number, got {v!r}")
            return float(v)
        if kind is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.fail(k, f"expected an integer, got {v!r}")
            return int(v)
        if kind is bool:
            if not isinstance(v, bool):
                raise self.fail(k, f"expected true or false, got {v!r}")
            return v
        if kind is str:
            if not isinstance(v, str):
                raise self.fail(k, f"expected a string, got {v!r}")
            return v
        if kind == "vec":
            try:
                arr = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise self.fail(k, f"expected a list of numbers, got {v!r}") from None
            if shape is not None and (arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape))):
                raise self.fail(k, f"expected shape {shape}, got {list(arr.shape)}")
            if not np.all(np.isfinite(arr)):
                raise self.fail(k, "non-finite number")
            return arr
        if kind is list:
            if not isinstance(v, list):
                raise self.fail(k, f"expected a list, got {type(v).__name__}")
            return v
        if kind is dict:
            return _Fields(self.path, v, self.key(k))
        raise TypeError(kind)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


def _tuple(a: np.ndarray) -> tuple:
    return tuple(_tuple(x) for x in a) if np.ndim(a) > 1 else tuple(float(x) for x in a)


def _dataclass_from(f: _Fields, cls, skip=(), kinds: dict | None = None):
    """Fill a flat config dataclass from the mapping: numbers, strings, bools, vectors."""
    kinds = kinds or {}
    out = {}
    for fld in fields(cls):
        if fld.name in skip or fld.name not in f.data:
            continue
        kind = kinds.get(fld.name)
        if kind is None:
            default = getattr(cls, fld.name, None) if not callable(getattr(cls, fld.name, None)) else None
            kind = bool if isinstance(default, bool) else int if isinstance(default, int) else float if isinstance(
                default, float) else str if isinstance(default, str) else "vec"
        v = f.get(fld.name, kind)
        out[fld.name] = _tuple(v) if kind == "vec" else v
    return out


def _room(f: _Fields) -> RoomConfig:
    leds = []
    for i, item in enumerate(f.get("leds", list)):
        lf = _Fields(f.path, item, f.key(f"leds[{i}]"))
        leds.append(LedConfig(
            position_m=_tuple(lf.get("position_m", "vec", shape=(3,))),
            frequency_hz=lf.get("frequency_hz", float),
            power=lf.get("power", float, None),
            lambertian_m=lf.get("lambertian_m", float, None),
            phase_rad=lf.get("phase_rad", float, None),
            enabled=lf.get("enabled", bool, True),
        ))
        lf.done()
        if not leds[-1].frequency_hz > 0:
            raise lf.fail("frequency_hz", "must be > 0")
    if not leds:
        raise f.fail("leds", "needs at least one LED")
    spread = FixtureSpread()
    if "fixtures" in f.data:
        ff = f.get("fixtures", dict)
        spread = FixtureSpread(**_dataclass_from(ff, FixtureSpread))
        ff.done()
    zones = []
    floor_default = "white_mat"
    if "floor" in f.data:
        fl = f.get("floor", dict)
        floor_default = fl.get("default", str, "white_mat")
        if floor_default not in MATERIALS:
            raise fl.fail("default", f"unknown material {floor_default!r} (one of {', '.join(MATERIALS)})")
        for i, item in enumerate(fl.get("zones", list, [])):
            zf = _Fields(f.path, item, fl.key(f"zones[{i}]"))
            mat = zf.get("material", str)
            if mat not in MATERIALS:
                raise zf.fail("material", f"unknown material {mat!r} (one of {', '.join(MATERIALS)})")
            poly = zf.get("polygon_m", "vec", shape=(-1, 2))
            if len(poly) < 3:
                raise zf.fail("polygon_m", "needs at least three vertices")
            zf.done()
            zones.append((mat, _tuple(poly)))
        fl.done()
    movable = None
    if "movable_wall" in f.data and f.data["movable_wall"] is not None:
        mf = f.get("movable_wall", dict)
        movable = MovableWall(**_dataclass_from(mf, MovableWall, kinds={"p0_xy_m": "vec", "p1_xy_m": "vec"}))
        mf.done()
    obstacles = []
    for i, item in enumerate(f.get("obstacles", list, [])):
        of = _Fields(f.path, item, f.key(f"obstacles[{i}]"))
        kind = of.get("kind", str)
        if kind == "box":
            obstacles.append(Obstacle("box", min_m=_tuple(of.get("min_m", "vec", shape=(3,))),
                                      max_m=_tuple(of.get("max_m", "vec", shape=(3,)))))
        elif kind == "cylinder":
            obstacles.append(Obstacle("cylinder", center_xy_m=_tuple(of.get("center_xy_m", "vec", shape=(2,))),
                                      radius_m=of.get("radius_m", float), height_m=of.get("height_m", float)))
        else:
            raise of.fail("kind", f"must be box or cylinder, got {kind!r}")
        of.done()
    bounds = f.get("floor_bounds_m", "vec", shape=(2, 2))
    if not np.all(bounds[1] > bounds[0]):
        raise f.fail("floor_bounds_m", "max must exceed min")
    room = RoomConfig(
        id=f.get("id", str),
        seed=f.get("seed", int),
        ceiling_height_m=f.get("ceiling_height_m", float),
        floor_bounds_m=_tuple(bounds),
        leds=tuple(leds),
        led_power_w=f.get("led_power_w", float, 4.0),
        fixtures=spread,
        led_intensity_noise_rel=f.get("led_intensity_noise_rel", float, 0.0),
        floor_default=floor_default,
        zones=tuple(zones),
        wall_albedo=f.get("wall_albedo", float, None),
        movable_wall=movable,
        obstacles=tuple(obstacles),
    )
    f.done()
    if not room.ceiling_height_m > 0:
        raise f.fail("ceiling_height_m", "must be > 0")
    if room.wall_albedo is not None and not 0 <= room.wall_albedo <= 1:
        raise f.fail("wall_albedo", "must be in [0, 1]")
    if not 0 <= room.led_intensity_noise_rel < 0.5:
        raise f.fail("led_intensity_noise_rel", "must be in [0, 0.5)")
    return room


def _trajectory(f: _Fields) -> WalkConfig | tuple[StaticPose, ...]:
    kind = f.get("kind", str)
    if kind == "static":
        poses = []
        for i, item in enumerate(f.get("poses", list)):
            pf = _Fields(f.path, item, f.key(f"poses[{i}]"))
            poses.append(StaticPose(**_dataclass_from(pf, StaticPose, kinds={"position_m": "vec"})))
            pf.done()
        f.done()
        if not poses:
            raise f.fail("poses", "needs at least one pose")
        return tuple(poses)
    if kind != "walk":
        raise f.fail("kind", f"must be walk or static, got {kind!r}")
    wp = f.get("waypoints_m", "vec", shape=(-1, 2))
    values = _dataclass_from(f, WalkConfig, skip=("waypoints_m",))
    f.done()
    return WalkConfig(waypoints_m=_tuple(wp), **values)


def parse_scenario(data: Any, path: Path) -> Scenario:
    """Build a validated Scenario from parsed YAML ``data`` (``path`` is for the messages)."""
    top = _Fields(path, data, "")
    try:
        name = top.get("name", str)
        description = top.get("description", str)
        room = _room(top.get("room", dict))
        cf = top.get("camera", dict)
        cam_kw = _dataclass_from(cf, CameraConfig, kinds={"resolution": "vec", "intrinsics": "vec", "distortion": "vec",
                                                          "lever_arm_m": "vec", "lens_shading_residual": "vec",
                                                          "windows_px": "vec"})
        cf.done()
        if "resolution" in cam_kw:
            cam_kw["resolution"] = tuple(int(x) for x in cam_kw["resolution"])
        if "windows_px" in cam_kw:
            cam_kw["windows_px"] = tuple(tuple(int(v) for v in w) for w in cam_kw["windows_px"])
        camera = CameraConfig(**cam_kw)
        imf = top.get("imu", dict, _Fields(path, {}, "imu"))
        preset = imf.get("preset", str, "mid")
        overrides = _dataclass_from(imf, ImuConfig)
        imf.done()
        imu = imu_preset(preset, **overrides)
        trajectory = _trajectory(top.get("trajectory", dict))
        bf = top.get("body", dict, _Fields(path, {}, "body"))
        body = BodyConfig(**_dataclass_from(bf, BodyConfig))
        bf.done()
        af = top.get("ambient", dict, _Fields(path, {}, "ambient"))
        amb_kw = _dataclass_from(af, AmbientConfig, kinds={"fluorescent_mains_hz": float,
                                                           "fluorescent_positions_m": "vec"})
        af.done()
        ambient = AmbientConfig(**amb_kw)
        duration = top.get("duration_s", float, None)
        top.done()
    except ConfigError as err:
        msg = str(err)
        raise (err if msg.startswith(str(path)) else ConfigError(f"{path}: {msg}")) from None
    except TypeError as err:  # a wrong type reaching a dataclass constructor
        raise ConfigError(f"{path}: {err}") from None
    if duration is not None and not duration > 0:
        raise ConfigError(f"{path}: duration_s: must be > 0")
    return Scenario(name, description, room, camera, imu, preset, trajectory, body, ambient, duration, path)


def scenario_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return SCENARIO_DIR / f"{name_or_path}.yaml"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A named scenario (``paper-walk``) or a YAML file; ConfigError on any problem."""
    path = scenario_path(name_or_path)
    if not path.is_file():
        names = ", ".join(n for n, _ in list_scenarios())
        raise ConfigError(f"{path}: no such scenario file (named scenarios: {names})")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: not valid YAML ({getattr(err, 'problem', err)})") from None
    return parse_scenario(data, path)


def list_scenarios() -> list[tuple[str, str]]:
    """(name, one-line description) of every named scenario, sorted by name."""
    out = []
    for path in sorted(SCENARIO_DIR.glob("*.yaml")):
        try:
            desc = yaml.safe_load(path.read_text(encoding="utf-8")).get("description", "")
        except (yaml.YAMLError, AttributeError):
            desc = "(unreadable scenario file)"
        out.append((path.stem, str(desc).splitlines()[0] if desc else ""))
    return out
