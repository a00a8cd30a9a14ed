"""Lossless JSON forms of the static records a log carries (room, camera and IMU models).

JSON numbers written by ``json.dumps`` are Python's shortest round-trip ``repr`` of each float,
so ``room_from_json(json.loads(json.dumps(room_to_json(room))))`` rebuilds the same values bit
for bit.  Non-finite numbers become ``null`` (JSON has none); these records hold none.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from datasets.records import CameraModel, FloorZone, ImuModel, Led, Room
from tools.logs.observer import to_jsonable


def _opt_float(value: Any) -> float | None:
    return None if value is None else float(value)


def room_to_json(room: Room) -> dict[str, Any]:
    return {
        "frame": room.frame,
        "ceiling_height_m": float(room.ceiling_height_m),
        "floor_bounds_m": np.asarray(room.floor_bounds_m, dtype=float).tolist(),
        "leds": [
            {
                "id": int(led.id),
                "position_m": np.asarray(led.position_m, dtype=float).tolist(),
                "frequency_hz": float(led.frequency_hz),
                "power": _opt_float(led.power),
                "lambertian_m": _opt_float(led.lambertian_m),
                "phase_rad": _opt_float(led.phase_rad),
                "calibration": to_jsonable(led.calibration),
                "extra": to_jsonable(dict(led.extra)),
            }
            for led in room.leds
        ],
        "floor_default": room.floor_default,
        "zones": [{"material": z.material, "polygon_m": np.asarray(z.polygon_m, dtype=float).tolist()} for z in room.zones],
        "extra": to_jsonable(dict(room.extra)),
    }


def room_from_json(d: Mapping[str, Any]) -> Room:
    leds = tuple(
        Led(
            id=int(e["id"]),
            position_m=np.array(e["position_m"], dtype=float),
            frequency_hz=float(e["frequency_hz"]),
            power=_opt_float(e.get("power")),
            lambertian_m=_opt_float(e.get("lambertian_m")),
            phase_rad=_opt_float(e.get("phase_rad")),
            calibration=e.get("calibration"),
            extra=dict(e.get("extra") or {}),
        )
        for e in d["leds"]
    )
    zones = tuple(FloorZone(z["material"], np.array(z["polygon_m"], dtype=float).reshape(-1, 2)) for z in d.get("zones", []))
    return Room(
        ceiling_height_m=float(d["ceiling_height_m"]),
        floor_bounds_m=np.array(d["floor_bounds_m"], dtype=float).reshape(2, 2),
        leds=leds,
        floor_default=d.get("floor_default"),
        zones=zones,
        frame=d.get("frame", "room"),
        extra=dict(d.get("extra") or {}),
    )


def camera_to_json(cam: CameraModel) -> dict[str, Any]:
    return {
        "rate_hz": float(cam.rate_hz),
        "resolution": [int(cam.resolution[0]), int(cam.resolution[1])],
        "intrinsics": np.asarray(cam.intrinsics, dtype=float).tolist(),
        "distortion": np.asarray(cam.distortion, dtype=float).tolist(),
        "T_body_from_camera": np.asarray(cam.T_body_from_camera, dtype=float).tolist(),
        "exposure_s": _opt_float(cam.exposure_s),
        "line_time_s": float(cam.line_time_s),
        "tone_curve": cam.tone_curve,
        "extra": to_jsonable(dict(cam.extra)),
    }


def camera_from_json(d: Mapping[str, Any]) -> CameraModel:
    return CameraModel(
        rate_hz=float(d["rate_hz"]),
        resolution=(int(d["resolution"][0]), int(d["resolution"][1])),
        intrinsics=np.array(d["intrinsics"], dtype=float),
        distortion=np.array(d["distortion"], dtype=float),
        T_body_from_camera=np.array(d["T_body_from_camera"], dtype=float).reshape(4, 4),
        exposure_s=_opt_float(d.get("exposure_s")),
        line_time_s=float(d.get("line_time_s", 0.0)),
        tone_curve=d.get("tone_curve", "linear"),
        extra=dict(d.get("extra") or {}),
    )


IMU_NOISE_FIELDS = ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
                    "accelerometer_random_walk")


def imu_model_to_json(m: ImuModel) -> dict[str, Any]:
    out: dict[str, Any] = {"rate_hz": float(m.rate_hz)}
    out.update({k: float(getattr(m, k)) for k in IMU_NOISE_FIELDS})
    out["T_body_from_imu"] = np.asarray(m.T_body_from_imu, dtype=float).tolist()
    out["extra"] = to_jsonable(dict(m.extra))
    return out


def imu_model_from_json(d: Mapping[str, Any]) -> ImuModel:
    return ImuModel(
        rate_hz=float(d["rate_hz"]),
        **{k: float(d[k]) for k in IMU_NOISE_FIELDS},
        T_body_from_imu=np.array(d["T_body_from_imu"], dtype=float).reshape(4, 4),
        extra=dict(d.get("extra") or {}),
    )


def time_json(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` {sec, nsec} of a non-negative ns timestamp."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def vec_json(v: Any) -> list:
    """(n,) floats as a list with NaN/inf as null."""
    return to_jsonable(np.asarray(v, dtype=float))
