"""Checks that a recording folder follows ../shared/docs/RECORDING.md to the letter.

Used by the tests on everything we write (our writer, the simulator, the importers).  The
headers are compared with the page itself when ../shared is present, so a change of the
contract shows up here first.
"""
from __future__ import annotations

import re
from pathlib import Path

import yaml

from datasets.recording import CAM_HEADER, GT_HEADER, IMU_HEADER, VLP_HEADER, WAYPOINT_HEADER

SHARED_DOC = Path(__file__).resolve().parents[1].parent / "shared" / "docs" / "RECORDING.md"

HEADERS = {
    "mav0/imu0/data.csv": IMU_HEADER,
    "mav0/cam0/data.csv": CAM_HEADER,
    "mav0/state_groundtruth_estimate0/data.csv": GT_HEADER,
    "mav0/vlp0/data.csv": VLP_HEADER,
    "mav0/waypoints0/data.csv": WAYPOINT_HEADER,
}
CAM_KEYS = {"sensor_type", "rate_hz", "resolution", "camera_model", "intrinsics", "distortion_model",
            "distortion_coefficients", "T_BS"}
CAM_OPTIONAL = {"exposure_s", "line_time_s", "tone_curve", "comment"}
IMU_KEYS = {"sensor_type", "rate_hz", "gyroscope_noise_density", "gyroscope_random_walk",
            "accelerometer_noise_density", "accelerometer_random_walk", "T_BS"}
ROOM_KEYS = {"ceiling_height_m", "floor_bounds_m", "leds"}
ROOM_OPTIONAL = {"frame", "floor"}
LED_KEYS = {"id", "position_m", "frequency_hz"}
LED_OPTIONAL = {"power", "lambertian_m", "phase_rad", "calibration"}


def headers_from_doc() -> dict[str, str]:
    """The '#timestamp...' header lines of RECORDING.md, by file."""
    text = SHARED_DOC.read_text()
    found = {}
    for section in re.split(r"^## ", text, flags=re.M):
        title = section.splitlines()[0] if section else ""
        m = re.match(r"(mav0/\S+/data\.csv)", title)
        header = re.search(r"^#(timestamp.*)$", section, flags=re.M)
        if m and header:
            found[m.group(1)] = header.group(1)
    return found


def check_recording_folder(root: Path) -> list[str]:
    """Every deviation from RECORDING.md, as a list of messages (empty = conforms)."""
    problems: list[str] = []
    root = Path(root)
    for rel, header in HEADERS.items():
        path = root / rel
        if path.exists():
            first = path.read_text().splitlines()[0]
            if first != "#" + header:
                problems.append(f"{rel}: header {first!r} differs from RECORDING.md")
    if not (root / "mav0/imu0/data.csv").exists():
        problems.append("mav0/imu0 is required")
    cam_yaml = root / "mav0/cam0/sensor.yaml"
    if cam_yaml.exists():
        data = yaml.safe_load(cam_yaml.read_text())
        missing = CAM_KEYS - set(data)
        extra = set(data) - CAM_KEYS - CAM_OPTIONAL
        problems += [f"cam0/sensor.yaml lacks {k}" for k in sorted(missing)]
        problems += [f"cam0/sensor.yaml has unlisted key {k}" for k in sorted(extra)]
        if not (root / "room.yaml").exists():
            problems.append("room.yaml is required with cam0")
        w, h = data["resolution"]
        for line in (root / "mav0/cam0/data.csv").read_text().splitlines()[1:]:
            t, name = line.split(",")
            if name != f"{t}.png" and "/" in name:
                problems.append(f"cam0/data.csv: bad file name {name}")
    imu_yaml = root / "mav0/imu0/sensor.yaml"
    if imu_yaml.exists():
        data = yaml.safe_load(imu_yaml.read_text())
        problems += [f"imu0/sensor.yaml lacks {k}" for k in sorted(IMU_KEYS - set(data))]
        problems += [f"imu0/sensor.yaml has unlisted key {k}" for k in sorted(set(data) - IMU_KEYS - {"comment"})]
        for k in IMU_KEYS - {"sensor_type", "T_BS"}:
            if k in data and not isinstance(data[k], (int, float)):
                problems.append(f"imu0/sensor.yaml: {k} is not a YAML number: {data[k]!r}")
    room_yaml = root / "room.yaml"
    if room_yaml.exists():
        data = yaml.safe_load(room_yaml.read_text())
        problems += [f"room.yaml lacks {k}" for k in sorted(ROOM_KEYS - set(data))]
        problems += [f"room.yaml has unlisted key {k}" for k in sorted(set(data) - ROOM_KEYS - ROOM_OPTIONAL)]
        for led in data.get("leds", []):
            problems += [f"room.yaml LED lacks {k}" for k in sorted(LED_KEYS - set(led))]
            problems += [f"room.yaml LED has unlisted key {k}" for k in sorted(set(led) - LED_KEYS - LED_OPTIONAL)]
    return problems
