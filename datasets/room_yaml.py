"""room.yaml (../shared/docs/RECORDING.md, "room.yaml"): the lights and the floor, read and written.

Split out of ``datasets.recording`` (which re-exports the public functions)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from datasets.records import MATERIALS, FloorZone, Led, Room
from datasets.yamlio import Fields, as_vector, flow_list, load_yaml, yaml_float, yaml_number


def read_room_yaml(path: str | Path, warnings: list[str] | None = None) -> Room:
    path = Path(path)
    warnings = [] if warnings is None else warnings
    top = Fields(path, load_yaml(path), "", warnings)
    frame = top.string("frame", "room")
    if frame != "room":
        raise top.error("frame", f"only the room frame of CONVENTIONS.md is supported, got {frame!r}")
    ceiling = top.number("ceiling_height_m", positive=True)
    bounds_raw = top.raw("floor_bounds_m")
    if not isinstance(bounds_raw, list) or len(bounds_raw) != 2:
        raise top.error("floor_bounds_m", "expected [[min_x, min_y], [max_x, max_y]]")
    bounds = np.array([as_vector(path, b, "floor_bounds_m", top._line("floor_bounds_m"), 2) for b in bounds_raw])
    if np.any(bounds[1] <= bounds[0]):
        raise top.error("floor_bounds_m", "max_xy must exceed min_xy")
    leds_raw = top.raw("leds")
    if not isinstance(leds_raw, list) or not leds_raw:
        raise top.error("leds", "expected a non-empty list of LEDs")
    leds = []
    for i, entry in enumerate(leds_raw):
        f = Fields(path, entry, f"leds[{i}]", warnings, getattr(leds_raw, "line", None))
        calibration = f.raw("calibration", None)
        if calibration is not None and not isinstance(calibration, dict):
            raise f.error("calibration", "expected a mapping")
        led = Led(
            id=f.integer("id"),
            position_m=f.vector("position_m", 3),
            frequency_hz=f.number("frequency_hz", positive=True),
            power=f.number("power", None, positive=True),
            lambertian_m=f.number("lambertian_m", None, nonneg=True),
            phase_rad=f.number("phase_rad", None),
            calibration=None if calibration is None else _plain(calibration),
        )
        f.warn_unknown()
        if not led.position_m[2] > 0:
            raise f.error("position_m", f"LED height z = {led.position_m[2]:g} m is not above the floor (z = 0)")
        if led.position_m[2] > ceiling:
            warnings.append(f"{path}:{f._line('position_m')}: '{f._name('position_m')}': LED height "
                            f"z = {led.position_m[2]:g} m is above ceiling_height_m = {ceiling:g} m")
        if any(other.id == led.id for other in leds):
            raise f.error("id", f"duplicate LED id {led.id}")
        if any(other.frequency_hz == led.frequency_hz for other in leds):
            raise f.error("frequency_hz", f"frequency {led.frequency_hz} Hz used by two LEDs")
        leds.append(led)
    floor_default, zones = None, []
    floor = top.mapping("floor", None)
    if floor is not None:
        floor_default = floor.string("default", None)
        if floor_default is not None:
            _check_material(floor, "default", floor_default)
        zones_raw = floor.raw("zones", [])
        if not isinstance(zones_raw, list):
            raise floor.error("zones", "expected a list")
        for i, entry in enumerate(zones_raw):
            z = Fields(path, entry, f"floor.zones[{i}]", warnings, getattr(zones_raw, "line", None))
            material = z.string("material")
            _check_material(z, "material", material)
            poly_raw = z.raw("polygon_m")
            if not isinstance(poly_raw, list) or len(poly_raw) < 3:
                raise z.error("polygon_m", "expected at least 3 [x, y] vertices")
            poly = np.array([as_vector(path, p, z._name("polygon_m"), z._line("polygon_m"), 2) for p in poly_raw])
            z.warn_unknown()
            zones.append(FloorZone(material, poly))
        floor.warn_unknown()
    top.warn_unknown()
    return Room(
        ceiling_height_m=ceiling,
        floor_bounds_m=bounds,
        leds=tuple(leds),
        floor_default=floor_default,
        zones=tuple(zones),
        frame=frame,
        extra=top.unknown(),
    )


def _check_material(fields: Fields, key: str, name: str) -> None:
    if name not in MATERIALS:
        fields.warnings.append(
            f"{fields.path}:{fields._line(key)}: material '{name}' is not one of the paper's seven "
            f"({', '.join(MATERIALS)}); treated as unknown"
        )


def _plain(value):
    """Strip the line-number subclasses so records hold plain dicts and lists."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def room_yaml_text(room: Room) -> str:
    lines = [
        "frame: room                 # world frame of CONVENTIONS.md, metres",
        f"ceiling_height_m: {yaml_float(room.ceiling_height_m)}",
        f"floor_bounds_m: {flow_list(room.floor_bounds_m.tolist())}   # [min_xy, max_xy]",
        "leds:",
    ]
    for led in room.leds:
        parts = [f"id: {led.id}", f"position_m: {flow_list(led.position_m.tolist())}", f"frequency_hz: {yaml_number(led.frequency_hz)}"]
        for key in ("power", "lambertian_m", "phase_rad"):
            value = getattr(led, key)
            if value is not None:
                parts.append(f"{key}: {yaml_float(value)}")
        if led.calibration:
            parts.append("calibration: " + _flow_mapping(led.calibration))
        lines.append("  - {" + ", ".join(parts) + "}")
    if room.floor_default is not None or room.zones:
        lines.append("floor:")
        if room.floor_default is not None:
            lines.append(f"  default: {room.floor_default}")
        if room.zones:
            lines.append("  zones:")
            for zone in room.zones:
                lines.append(f"    - {{material: {zone.material}, polygon_m: {flow_list(zone.polygon_m.tolist())}}}")
    return "\n".join(lines) + "\n"


def _flow_mapping(mapping) -> str:
    import yaml

    return yaml.safe_dump(_plain(dict(mapping)), default_flow_style=True, sort_keys=True, width=10_000).strip()


def write_room_yaml(path: str | Path, room: Room) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(room_yaml_text(room), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# sensor.yaml files
