"""Foxglove message bodies (JSON dicts) for the room, the camera and poses.

Conversions happen here, at the edge (STYLE.md point 2): our quaternions are ``q_wxyz``
(scalar first), Foxglove's are ``{x, y, z, w}``; our matrices are ``R_a_from_b``.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.records import CameraModel, Room
from tools.logs.codec import time_json

MATERIAL_RGBA = {
    "white_mat": (0.95, 0.95, 0.95, 0.6),
    "gray_mat": (0.55, 0.55, 0.55, 0.6),
    "black_mat": (0.1, 0.1, 0.1, 0.6),
    "matte_wood": (0.6, 0.45, 0.3, 0.6),
    "glossy_wood": (0.75, 0.5, 0.25, 0.6),
    "marble": (0.85, 0.85, 0.8, 0.6),
    "artificial_grass": (0.2, 0.7, 0.2, 0.6),
}
LED_RGBA = (1.0, 0.85, 0.2, 1.0)
ROOM_RGBA = (0.4, 0.6, 1.0, 1.0)


def _vec3(v: Any) -> dict[str, float]:
    x, y, z = (float(c) for c in v)
    return {"x": x, "y": y, "z": z}


def _quat(q_wxyz: Any | None) -> dict[str, float]:
    if q_wxyz is None:
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    w, x, y, z = (float(c) for c in q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def _color(rgba: tuple[float, float, float, float]) -> dict[str, float]:
    r, g, b, a = rgba
    return {"r": r, "g": g, "b": b, "a": a}


def pose_json(p_m: Any, q_wxyz: Any | None = None) -> dict[str, Any]:
    """foxglove.Pose; ``q_wxyz`` None (position-only) becomes the identity."""
    return {"position": _vec3(p_m), "orientation": _quat(q_wxyz)}


def q_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_quat()[[3, 0, 1, 2]]  # scipy is xyzw


def transform_msg(t_ns: int, parent: str, child: str, translation: Any, R_parent_from_child: np.ndarray | None = None,
                  q_wxyz: Any | None = None) -> dict[str, Any]:
    """foxglove.FrameTransform: the child frame's pose in the parent frame."""
    if R_parent_from_child is not None:
        q_wxyz = q_wxyz_from_matrix(np.asarray(R_parent_from_child, dtype=float))
    return {"timestamp": time_json(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec3(translation), "rotation": _quat(q_wxyz)}


def _identity_pose() -> dict[str, Any]:
    return pose_json(np.zeros(3))


def _line(points: list, rgba, kind: int = 1, thickness: float = 0.02) -> dict[str, Any]:
    """foxglove.LinePrimitive; kind 0 strip, 1 loop, 2 list."""
    return {"type": kind, "pose": _identity_pose(), "thickness": thickness, "scale_invariant": False,
            "points": [_vec3(p) for p in points], "color": _color(rgba), "colors": [], "indices": []}


def _entity(t_ns: int, entity_id: str, **primitives: list) -> dict[str, Any]:
    """foxglove.SceneEntity; every primitive list is present (Foxglove's schema requires them all)."""
    out = {"timestamp": time_json(t_ns), "frame_id": "room", "id": entity_id,
           "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
           "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": [],
           "models": []}
    unknown = set(primitives) - set(out)
    if unknown:
        raise KeyError(f"not a foxglove.SceneEntity primitive list: {sorted(unknown)}")
    out.update(primitives)
    return out


def room_scene_msg(room: Room, t_ns: int) -> dict[str, Any]:
    """foxglove.SceneUpdate: room box (floor and ceiling outlines, vertical edges), zones, LEDs."""
    (x0, y0), (x1, y1) = np.asarray(room.floor_bounds_m, dtype=float)
    h = float(room.ceiling_height_m)
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    floor = [(x, y, 0.0) for x, y in corners]
    ceiling = [(x, y, h) for x, y in corners]
    edges = [p for x, y in corners for p in ((x, y, 0.0), (x, y, h))]
    room_entity = _entity(t_ns, "room", lines=[_line(floor, ROOM_RGBA), _line(ceiling, ROOM_RGBA),
                                               _line(edges, ROOM_RGBA, kind=2)])
    zone_lines = []
    default = room.floor_default or "white_mat"
    slab = {"pose": pose_json(((x0 + x1) / 2, (y0 + y1) / 2, -0.005)), "size": _vec3((x1 - x0, y1 - y0, 0.01)),
            "color": _color(MATERIAL_RGBA.get(default, (0.8, 0.8, 0.8, 0.5)))}
    for zone in room.zones:
        pts = [(x, y, 0.002) for x, y in np.asarray(zone.polygon_m, dtype=float)]
        zone_lines.append(_line(pts, MATERIAL_RGBA.get(zone.material, (1.0, 0.0, 1.0, 0.8)), thickness=0.03))
    floor_entity = _entity(t_ns, "floor", cubes=[slab], lines=zone_lines)
    spheres, texts = [], []
    for led in room.leds:
        p = np.asarray(led.position_m, dtype=float)
        spheres.append({"pose": pose_json(p), "size": _vec3((0.12, 0.12, 0.04)), "color": _color(LED_RGBA)})
        texts.append({"pose": pose_json(p - np.array([0.0, 0.0, 0.15])), "billboard": True, "font_size": 14.0,
                      "scale_invariant": True, "color": _color((1.0, 1.0, 1.0, 1.0)),
                      "text": f"LED {led.id} ({led.frequency_hz:g} Hz)"})
    led_entity = _entity(t_ns, "leds", spheres=spheres, texts=texts)
    return {"deletions": [], "entities": [room_entity, floor_entity, led_entity]}


def camera_calibration_msg(cam: CameraModel, t_ns: int) -> dict[str, Any]:
    """foxglove.CameraCalibration (plumb_bob = OpenCV k1 k2 p1 p2 k3)."""
    K = cam.K
    D = [float(v) for v in cam.distortion] + [0.0] * (5 - len(cam.distortion))
    P = np.hstack([K, np.zeros((3, 1))])
    return {"timestamp": time_json(t_ns), "frame_id": "camera", "width": cam.width, "height": cam.height,
            "distortion_model": "plumb_bob", "D": D, "K": K.ravel().tolist(), "R": np.eye(3).ravel().tolist(),
            "P": P.ravel().tolist()}
