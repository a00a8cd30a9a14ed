"""Human-readable summary of a recording (used by `refrec info`)."""
from __future__ import annotations

import numpy as np

from datasets.csvio import increments_ns
from datasets.records import Recording


def _rate(t_ns: np.ndarray) -> str:
    if len(t_ns) < 2:
        return "n/a"
    return f"{1e9 / np.median(increments_ns(t_ns)):.2f} Hz"


def summarize(rec: Recording) -> str:
    lines = [f"recording: {rec.path}", f"duration: {rec.duration_s:.3f} s"]
    lines.append(f"imu0: {len(rec.imu)} samples at {_rate(rec.imu.t_ns)} (sensor.yaml: {rec.imu_model.rate_hz:g} Hz), "
                 f"gyro noise {rec.imu_model.gyroscope_noise_density:.3g} rad/s/sqrt(Hz), "
                 f"accel noise {rec.imu_model.accelerometer_noise_density:.3g} m/s^2/sqrt(Hz)")
    if rec.camera is not None and rec.frames is not None:
        cam = rec.camera
        fx, fy, cx, cy = cam.intrinsics
        depth = f", {rec.frames.bit_depth}-bit" if rec.frames.bit_depth else ""
        exposure = f", exposure {cam.exposure_s * 1e3:.3g} ms" if cam.exposure_s else ""
        shutter = "global shutter" if cam.line_time_s == 0 else f"rolling shutter {cam.line_time_s * 1e6:.3g} us/line"
        lines.append(f"cam0: {len(rec.frames)} frames at {_rate(rec.frames.t_ns)} (sensor.yaml: {cam.rate_hz:g} Hz), "
                     f"{cam.width}x{cam.height}{depth}, fx {fx:.1f} fy {fy:.1f} cx {cx:.2f} cy {cy:.2f}{exposure}, "
                     f"{shutter}, tone curve {cam.tone_curve}")
    else:
        lines.append("cam0: none")
    if rec.room is not None:
        room = rec.room
        (x0, y0), (x1, y1) = room.floor_bounds_m
        lines.append(f"room: {x1 - x0:g} m x {y1 - y0:g} m, ceiling {room.ceiling_height_m:g} m, "
                     f"floor {room.floor_default or 'white_mat'} + {len(room.zones)} zone(s)")
        for led in room.leds:
            x, y, z = led.position_m
            cal = " calibrated" if led.calibration else ""
            lines.append(f"  LED {led.id}: {led.frequency_hz:g} Hz at ({x:g}, {y:g}, {z:g}){cal}")
    for name, stream in (("state_groundtruth_estimate0", rec.groundtruth), ("vlp0", rec.vlp), ("waypoints0", rec.waypoints)):
        if stream is not None:
            lines.append(f"{name}: {len(stream)} rows at {_rate(stream.t_ns)}")
    if rec.gaps:
        lines.append(f"gaps: {len(rec.gaps)}")
        for gap in rec.gaps[:10]:
            lines.append(f"  {gap.stream}: {gap.missing} missing between {gap.start_ns} and {gap.end_ns} ns")
        if len(rec.gaps) > 10:
            lines.append(f"  ... {len(rec.gaps) - 10} more")
    else:
        lines.append("gaps: none")
    for warning in rec.warnings:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)
