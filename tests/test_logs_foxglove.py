"""A replay's MCAP opens in Foxglove without set-up (issue 6): every message on a ``foxglove.*``
channel is valid against Foxglove's OFFICIAL JSON schema of that name (vendored in
tests/data/foxglove/, @foxglove/schemas 2.1.0, see its README), the registered schema is that
file byte for byte, and the 3-D panel finds what it needs: one /tf tree rooted at ``room`` that
reaches every frame a message uses by the time it is used, images in a format Foxglove decodes,
and a calibration in the images' frame."""
from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from datasets.recording import read_recording
from datasets.sim import simulate
from tools import cli
from tools.logs.foxglove_layout import layout_path_for
from tools.logs.mcap_io import McapWriterConfig
from tools.logs.schemas import schema_bytes

OFFICIAL = Path(__file__).resolve().parent / "data" / "foxglove"
NAMES = ("PoseInFrame", "PosesInFrame", "FrameTransform", "CompressedImage", "CameraCalibration", "SceneUpdate")
RAW_EVERY, PREVIEW_EVERY = 20, 10


def _official(name: str) -> dict:
    return json.loads((OFFICIAL / f"{name.removeprefix('foxglove.')}.json").read_text())


def _validator(name: str) -> jsonschema.Draft202012Validator:
    sch = _official(name)
    jsonschema.Draft202012Validator.check_schema(sch)  # the files declare no $schema: the newest draft
    return jsonschema.Draft202012Validator(sch)


def _strict_json(data: bytes):
    """JSON as Foxglove's JSON.parse reads it: NaN / Infinity tokens are errors, not numbers."""
    def reject(token: str):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(data, parse_constant=reject)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """`refrec replay WALK --out RUN.mcap` on a seeded 1.2 s simulated walk, with its ground truth
    (room->body from the truth) and without (as the real walks: room->body from the fused estimate)."""
    root = tmp_path_factory.mktemp("foxglove")
    walk = Path(simulate("paper-walk", root / "walk", seed=3, duration_s=1.2))
    bare = root / "bare"
    (bare / "mav0").mkdir(parents=True)
    os.symlink(walk / "room.yaml", bare / "room.yaml")
    for sensor in ("cam0", "imu0", "waypoints0"):
        os.symlink(walk / "mav0" / sensor, bare / "mav0" / sensor)
    out = {"walk": walk}
    for name, folder in (("truth", walk), ("bare", bare)):
        path = root / f"{name}.mcap"
        code = cli.main(["replay", str(folder), "--out", str(path), "--raw-every", str(RAW_EVERY),
                         "--preview-every", str(PREVIEW_EVERY), "--no-progress"])
        assert code == 0
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            msgs, first = [], {}
            for sch, ch, m in reader.iter_messages(log_time_order=True):
                if sch.name.startswith("foxglove."):
                    msgs.append((sch.name, ch.topic, m.log_time, _strict_json(m.data)))
                if ch.topic not in first:
                    first[ch.topic] = json.loads(m.data)
        out[name] = (summary, msgs)
        out[f"{name}_first"] = first
        out[f"{name}_layout"] = json.loads(layout_path_for(path).read_text())
    return out


def _topics(msgs) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, topic, _, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def test_registered_schemas_are_the_official_files_byte_for_byte(runs):
    for name in NAMES:
        official = (OFFICIAL / f"{name}.json").read_bytes()
        assert json.loads(official)["title"] == f"foxglove.{name}"
        assert schema_bytes(f"foxglove.{name}") == official
    for run in ("truth", "bare"):
        summary, _ = runs[run]
        fox = {s.id: s for s in summary.schemas.values() if s.name.startswith("foxglove.")}
        assert sorted(s.name for s in fox.values()) == sorted(f"foxglove.{n}" for n in NAMES)
        for s in fox.values():
            assert s.encoding == "jsonschema" and s.data == (OFFICIAL / f"{s.name[9:]}.json").read_bytes()
        channels = [c for c in summary.channels.values() if c.schema_id in fox]
        assert {c.message_encoding for c in channels} == {"json"}


def test_every_foxglove_message_is_valid_against_its_official_schema(runs):
    validators = {f"foxglove.{n}": _validator(f"foxglove.{n}") for n in NAMES}
    for run in ("truth", "bare"):
        _, msgs = runs[run]
        counts = _topics(msgs)
        expected = {"/room/scene", "/cam0/calibration", "/tf", "/cam0/raw", "/cam0/preview"} | {
            f"/estimate/{e}/{k}" for e in ("fused", "vlp", "pdr") for k in ("pose", "path")}
        assert set(counts) == expected | ({"/truth/path"} if run == "truth" else set())
        errors = [(topic, t, e.json_path, e.message[:120]) for name, topic, t, msg in msgs
                  for e in validators[name].iter_errors(msg)]
        assert errors == []
        for name, topic, t, msg in msgs:
            # time as {sec, nsec} = the log time; bytes as base64 (contentEncoding is only an annotation)
            stamps = [e["timestamp"] for e in msg["entities"]] if name == "foxglove.SceneUpdate" else [msg["timestamp"]]
            assert all(s["sec"] * 1_000_000_000 + s["nsec"] == t for s in stamps), (topic, t)
            if name == "foxglove.CompressedImage":
                base64.b64decode(msg["data"], validate=True)
        assert counts["/tf"] > 100 and counts["/cam0/preview"] >= 6 and counts["/estimate/vlp/pose"] >= 1


def test_the_validator_rejects_what_foxglove_would_not_read(tmp_path):
    """Negative controls: the layout refrec wrote before (entities without the primitive lists
    Foxglove 2.x requires), a bad time, bytes not as a string, a missing image format."""
    from tools.logs.scene import room_scene_msg
    from test_logs_helpers import make_walk, read_walk

    scene = _validator("foxglove.SceneUpdate")
    ok = room_scene_msg(read_walk(make_walk(tmp_path / "walk")).room, 7)
    assert list(scene.iter_errors(ok)) == []
    old = json.loads(json.dumps(ok))
    for entity in old["entities"]:
        for key in ("arrows", "cylinders", "triangles", "models"):
            del entity[key]
    assert sorted(e.message for e in scene.iter_errors(old)) == sorted(
        f"'{k}' is a required property" for k in ("arrows", "cylinders", "triangles", "models") for _ in range(3))
    image = _validator("foxglove.CompressedImage")
    good = {"timestamp": {"sec": 1, "nsec": 5}, "frame_id": "camera", "format": "png", "data": "iVBORw0KGgo="}
    assert list(image.iter_errors(good)) == []
    for bad, where in (({**good, "timestamp": {"sec": 1, "nsec": 1_000_000_000}}, "$.timestamp.nsec"),
                       ({**good, "data": [137, 80, 78, 71]}, "$.data"),
                       ({k: v for k, v in good.items() if k != "format"}, "$")):
        assert [e.json_path for e in image.iter_errors(bad)] == [where]


def _chain(parents: dict[str, str], frame: str) -> list[tuple[str, str]]:
    edges, seen = [], {frame}
    while frame in parents:
        edges.append((parents[frame], frame))
        frame = parents[frame]
        assert frame not in seen, f"/tf has a cycle through {frame}"
        seen.add(frame)
    return edges


def _tf_and_uses(msgs):
    first_tf: dict[tuple[str, str], int] = {}
    parents: dict[str, set[str]] = {}
    first_use: dict[str, int] = {}
    quats = []
    for name, topic, t, msg in msgs:
        if name == "foxglove.FrameTransform":
            first_tf.setdefault((msg["parent_frame_id"], msg["child_frame_id"]), t)
            parents.setdefault(msg["child_frame_id"], set()).add(msg["parent_frame_id"])
            quats.append(msg["rotation"])
            continue
        if name == "foxglove.SceneUpdate":
            frames = [e["frame_id"] for e in msg["entities"]]
        else:
            frames = [msg["frame_id"]]
            if name == "foxglove.PoseInFrame":
                quats.append(msg["pose"]["orientation"])
            elif name == "foxglove.PosesInFrame":
                quats.extend(p["orientation"] for p in msg["poses"])
        for frame in frames:
            first_use.setdefault(frame, t)
    assert all(len(p) == 1 for p in parents.values()), parents  # one parent per frame: a tree
    q = np.array([[r["x"], r["y"], r["z"], r["w"]] for r in quats])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)  # Foxglove does not normalise
    return first_tf, {c: next(iter(p)) for c, p in parents.items()}, first_use


def _assert_tree_reaches_every_frame_by_its_first_use(summary, msgs):
    first_tf, parents, first_use = _tf_and_uses(msgs)
    assert parents == {"camera": "body", "body": "room"}
    roots = set(parents.values()) - set(parents)
    assert roots == {"room"}  # the 3-D panel's display frame, picked without set-up
    assert set(first_use) == {"room", "camera"}  # poses, paths and the scene in the room; images in the camera
    for frame, t in first_use.items():
        for edge in _chain(parents, frame):
            assert first_tf[edge] <= t, (frame, edge, first_tf[edge], t)
    assert first_tf[("body", "camera")] == summary.statistics.message_start_time  # the static extrinsic first
    return first_tf, first_use


def test_tf_tree_reaches_every_frame_by_its_first_use(runs):
    summary, msgs = runs["truth"]
    first_tf, first_use = _assert_tree_reaches_every_frame_by_its_first_use(summary, msgs)
    images = [t for name, _, t, _ in msgs if name == "foxglove.CompressedImage"]
    assert first_use["camera"] == min(images) == next(t for n, _, t, _ in msgs if n == "foxglove.CameraCalibration")
    n_body = sum(1 for name, _, _, m in msgs if name == "foxglove.FrameTransform" and m["child_frame_id"] == "body")
    truth = read_recording(runs["walk"]).groundtruth
    assert n_body == len(truth) and first_tf[("room", "body")] == int(truth.t_ns[0])


def test_an_imu_starting_before_the_frames_does_not_stamp_the_calibration_before_the_body(runs, tmp_path):
    """The IMU's timestamps jitter around the frames' (the sim: 50 us rms), so a walk may start
    with an IMU sample before the first frame and the first true pose: the camera's calibration
    is stamped with its first frame, when /tf already places the camera in the room."""
    from dataclasses import replace

    from datasets.records import ImuData
    from tools.logs.mcap_io import McapRunWriter

    rec = read_recording(runs["walk"])
    imu = ImuData(rec.imu.t_ns - 60_000, rec.imu.gyro_rad_s, rec.imu.accel_m_s2)
    early = replace(rec, imu=imu)
    assert early.t_start_ns == int(rec.imu.t_ns[0]) - 60_000 < int(rec.frames.t_ns[0]) == int(rec.groundtruth.t_ns[0])
    path = tmp_path / "early.mcap"
    writer = McapRunWriter(path, McapWriterConfig(raw_every=RAW_EVERY, frame_every=PREVIEW_EVERY))
    try:
        writer.on_recording(early)
    finally:
        writer.close()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(sch.name, ch.topic, m.log_time, _strict_json(m.data))
                for sch, ch, m in reader.iter_messages(log_time_order=True) if sch.name.startswith("foxglove.")]
    assert summary.statistics.message_start_time == early.t_start_ns
    first_tf, first_use = _assert_tree_reaches_every_frame_by_its_first_use(summary, msgs)
    assert first_use["camera"] == int(rec.frames.t_ns[0]) == first_tf[("room", "body")]


def test_without_truth_the_fused_estimate_places_the_body(runs):
    _, msgs = runs["bare"]
    first_tf, parents, first_use = _tf_and_uses(msgs)
    assert parents == {"camera": "body", "body": "room"} and set(parents.values()) - set(parents) == {"room"}
    for name, _, t, msg in msgs:  # poses and the scene are in the root frame: shown from their first message
        if name in ("foxglove.PoseInFrame", "foxglove.PosesInFrame"):
            assert msg["frame_id"] == "room"
        if name == "foxglove.SceneUpdate":
            assert {e["frame_id"] for e in msg["entities"]} == {"room"}
    fused = [(t, m) for name, topic, t, m in msgs if topic == "/estimate/fused/pose"]
    body = [(t, m) for name, _, t, m in msgs if name == "foxglove.FrameTransform" and m["child_frame_id"] == "body"]
    assert [t for t, _ in body] == [t for t, _ in fused]  # room->body is the fused pose, row for row
    assert [m["translation"] for _, m in body] == [m["pose"]["position"] for _, m in fused]
    assert [m["rotation"] for _, m in body] == [m["pose"]["orientation"] for _, m in fused]
    # the camera is placed in the room from the first fused pose on (before it, no pose is known:
    # Foxglove's image panel shows those frames, its 3-D panel cannot place them)
    assert first_tf[("body", "camera")] <= first_use["camera"]
    assert first_tf[("room", "body")] == fused[0][0]


def test_images_decode_as_declared_and_match_the_calibration(runs):
    rec = read_recording(runs["walk"])
    cam = rec.camera
    assert rec.frames.load(0).dtype == np.uint8
    _, msgs = runs["truth"]
    (calib,) = [m for name, _, _, m in msgs if name == "foxglove.CameraCalibration"]
    assert calib["frame_id"] == "camera" and (calib["width"], calib["height"]) == tuple(cam.resolution)
    K = np.array(calib["K"]).reshape(3, 3)
    np.testing.assert_array_equal(K, cam.K)
    np.testing.assert_array_equal(np.array(calib["P"]).reshape(3, 4), np.hstack([cam.K, np.zeros((3, 1))]))
    np.testing.assert_array_equal(np.array(calib["R"]).reshape(3, 3), np.eye(3))
    assert calib["distortion_model"] == "plumb_bob" and len(calib["D"]) == 5  # k1 k2 p1 p2 k3
    np.testing.assert_array_equal(calib["D"][:len(cam.distortion)], cam.distortion)
    index = {int(t): i for i, t in enumerate(rec.frames.t_ns)}
    seen = {"/cam0/raw": 0, "/cam0/preview": 0}
    for name, topic, t, msg in msgs:
        if name != "foxglove.CompressedImage":
            continue
        data = base64.b64decode(msg["data"])
        fmt = {"/cam0/raw": "png", "/cam0/preview": "jpeg"}[topic]
        assert msg["format"] == fmt and msg["frame_id"] == calib["frame_id"]
        assert data[:8] == b"\x89PNG\r\n\x1a\n" if fmt == "png" else data[:3] == b"\xff\xd8\xff"
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert image.shape == (calib["height"], calib["width"])
        i = index[t]
        if fmt == "png":  # lossless: the walk's own frame
            np.testing.assert_array_equal(image, rec.frames.load(i))
            assert i % RAW_EVERY == 0
        else:
            assert i % PREVIEW_EVERY == 0
            quality = McapWriterConfig().jpeg_quality
            ok, jpg = cv2.imencode(".jpg", rec.frames.load(i), [cv2.IMWRITE_JPEG_QUALITY, quality])
            assert ok
            np.testing.assert_array_equal(image, cv2.imdecode(jpg, cv2.IMREAD_UNCHANGED))  # that frame, as JPEG
        seen[topic] += 1
    n = len(rec.frames)
    assert seen == {"/cam0/raw": -(-n // RAW_EVERY), "/cam0/preview": -(-n // PREVIEW_EVERY)}


def _resolve(message: dict, field_path: str):
    """A Foxglove message path's field part (``a.b[2]``) in a decoded JSON message."""
    value = message
    for part in field_path.split("."):
        name, _, index = part.partition("[")
        value = value[name]
        if index:
            value = value[int(index.rstrip("]"))]
    return value


def test_the_layout_written_beside_the_mcap_names_only_what_the_log_holds(runs):
    """``RUN.foxglove-layout.json``: every panel of the split tree is configured, every topic the
    3-D and image panels show is a channel of the run, every plotted field resolves to a number
    in that topic's first message (topics without messages in this short walk: their channel
    exists), and the truth is shown only where the log has it."""
    for run in ("truth", "bare"):
        summary, _ = runs[run]
        first, layout = runs[f"{run}_first"], runs[f"{run}_layout"]
        channels = {c.topic for c in summary.channels.values()}

        def leaves(node):
            return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

        assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
        scene = layout["configById"]["3D!scene"]
        assert scene["followTf"] == "room"
        shown = [t for t, v in scene["topics"].items() if v["visible"]]
        assert {"/room/scene", "/cam0/calibration", "/estimate/fused/path", "/estimate/vlp/pose"} <= set(shown)
        assert set(shown) <= channels
        assert ("/truth/path" in shown) == (run == "truth")
        image = layout["configById"]["Image!cam0"]["imageMode"]
        assert {image["imageTopic"], image["calibrationTopic"]} <= channels
        resolved = 0
        for key in ("Plot!nis", "Plot!xy"):
            for series in layout["configById"][key]["paths"]:
                topic, _, field = series["value"].partition(".")
                assert topic in channels, series["value"]
                if topic in first:
                    assert isinstance(_resolve(first[topic], field), float), series["value"]
                    resolved += 1
        assert resolved >= 6  # fused, vlp, pdr x and y at least
