"""MCAP bridge: topics, counts and log times read back with the mcap library itself; Foxglove
schema names; lossless round trip of a walk (IMU, frames, config, models); truncated files;
interrupted writing."""
from __future__ import annotations

import base64
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from datasets.errors import ConfigError
from datasets.recording import read_recording, write_recording
from test_logs_helpers import CONFIG, N_FRAMES, N_IMU, log_run, make_walk, read_walk, trajectories, vlp_results
from tools.logs.mcap_io import LogWarning, McapRunWriter, McapWriterConfig, read_run, recording_from_run
from tools.logs.observer import MultiObserver, to_jsonable
from tools.logs.schemas import schema

FRAME_EVERY = 4
RAW_EVERY = 5  # lossless frames decimated (issue 6: "frames (decimated, compressed)")


@pytest.fixture(scope="module")
def walk8(tmp_path_factory) -> Path:
    return make_walk(tmp_path_factory.mktemp("w8") / "walk", depth=8)


@pytest.fixture(scope="module")
def logged(walk8, tmp_path_factory) -> tuple[Path, object]:
    rec = read_walk(walk8)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    log_run(McapRunWriter(path, McapWriterConfig(frame_every=FRAME_EVERY, raw_every=RAW_EVERY)), rec)
    return path, rec


def _messages(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch.name, sch.encoding, ch.message_encoding, m.log_time, m.publish_time, m.data)
                for sch, ch, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


def test_every_topic_with_counts_and_log_times(logged):
    path, rec = logged
    summary, msgs = _messages(path)
    by_topic: dict[str, list] = {}
    for m in msgs:
        by_topic.setdefault(m[0], []).append(m)
    n_fused = len(trajectories(rec)["fused"])
    expected = {
        "/room/scene": 1, "/cam0/calibration": 1, "/imu": N_IMU, "/cam0/raw": math.ceil(N_FRAMES / RAW_EVERY),
        "/cam0/preview": math.ceil(N_FRAMES / FRAME_EVERY), "/truth/state": N_IMU, "/truth/path": 1,
        "/vlp0/fix": len(rec.vlp), "/waypoints": 2, "/vlp/result": 4, "/filter/update": 3, "/pdr/step": 2,
        "/estimate/fused": n_fused, "/estimate/fused/pose": n_fused, "/estimate/fused/path": 1,
        "/estimate/vlp": len(rec.vlp), "/estimate/vlp/pose": len(rec.vlp), "/estimate/vlp/path": 1,
        "/tf": 1 + N_IMU,  # static body->camera + room->body from the truth (truth drives the body)
    }
    assert {t: len(v) for t, v in by_topic.items()} == expected
    counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert counts == expected
    # log time = the sensor time each message describes
    assert [m[4] for m in by_topic["/imu"]] == rec.imu.t_ns.tolist()
    assert [m[4] for m in by_topic["/cam0/raw"]] == rec.frames.t_ns[::RAW_EVERY].tolist()
    assert [m[4] for m in by_topic["/cam0/preview"]] == rec.frames.t_ns[::FRAME_EVERY].tolist()
    assert [m[4] for m in by_topic["/truth/state"]] == rec.groundtruth.t_ns.tolist()
    results = vlp_results(rec)
    assert [(m[4], m[5]) for m in by_topic["/vlp/result"]] == [(r.t_ns, r.arrival_t_ns) for r in results]
    assert [m[4] for m in by_topic["/estimate/fused"]] == trajectories(rec)["fused"].t_ns.tolist()
    assert [m[4] for m in by_topic["/filter/update"]] == rec.imu.t_ns[5:35:10].tolist()
    assert [m[4] for m in by_topic["/pdr/step"]] == rec.imu.t_ns[10:60:25].tolist()
    assert summary.statistics.message_start_time == rec.t_start_ns == int(rec.frames.t_ns[0])
    # JSON messages, jsonschema schemas, zstd chunks
    assert {m[2] for m in msgs} == {"jsonschema"} and {m[3] for m in msgs} == {"json"}
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    vlp0 = json.loads(by_topic["/vlp/result"][1][6])
    assert vlp0["fields"]["amplitude"][0][0] is None and vlp0["fields"]["amplitude"][2][3] == 11.0 * 2
    gate = json.loads(by_topic["/filter/update"][1][6])
    assert gate["accepted"] is False and gate["reason"] == "chi2 gate" and gate["nis"] == 2.5
    assert gate["cov"] == [0.02] * 15 and gate["innovation"] == [0.1, -0.2, 0.05]


FOXGLOVE_TOPICS = {
    "/room/scene": "foxglove.SceneUpdate", "/cam0/calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransform", "/cam0/raw": "foxglove.CompressedImage",
    "/cam0/preview": "foxglove.CompressedImage", "/estimate/fused/pose": "foxglove.PoseInFrame",
    "/estimate/fused/path": "foxglove.PosesInFrame", "/truth/path": "foxglove.PosesInFrame",
}

# Foxglove's official PoseInFrame.json (@foxglove/schemas 2.1.0, MIT; tests/data/foxglove/README.md);
# every Foxglove schema and message is checked against its official file in test_logs_foxglove.py.
FOXGLOVE_POSE_IN_FRAME = json.loads((Path(__file__).resolve().parent / "data" / "foxglove" / "PoseInFrame.json")
                                    .read_text())


def test_foxglove_schema_names_on_the_right_channels(logged):
    path, rec = logged
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.id: s for s in summary.schemas.values()}
    topic_schema = {ch.topic: schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic, name in FOXGLOVE_TOPICS.items():
        assert topic_schema[topic].name == name
        assert json.loads(topic_schema[topic].data)["title"] == name
    assert json.loads(topic_schema["/estimate/fused/pose"].data) == FOXGLOVE_POSE_IN_FRAME
    assert topic_schema["/imu"].name == "refrec.Imu"
    image = schema("foxglove.CompressedImage")["properties"]
    assert image["data"]["contentEncoding"] == "base64" and image["format"]["type"] == "string"
    # the image messages follow the schema: base64 PNG/JPEG bytes that decode to the frames
    _, msgs = _messages(path)
    raw = [json.loads(m[6]) for m in msgs if m[0] == "/cam0/raw"]
    assert {r["format"] for r in raw} == {"png"} and raw[0]["frame_id"] == "camera"
    assert base64.b64decode(raw[1]["data"]) == (walk_png(rec, RAW_EVERY))
    jpg = [json.loads(m[6]) for m in msgs if m[0] == "/cam0/preview"]
    assert {j["format"] for j in jpg} == {"jpeg"} and base64.b64decode(jpg[0]["data"])[:2] == b"\xff\xd8"
    scene = json.loads(next(m[6] for m in msgs if m[0] == "/room/scene"))
    leds = next(e for e in scene["entities"] if e["id"] == "leds")
    assert [s["pose"]["position"]["x"] for s in leds["spheres"]] == [1.0, 1.0, 3.2, 3.2]
    assert leds["texts"][2]["text"] == "LED 2 (113 Hz)"
    calib = json.loads(next(m[6] for m in msgs if m[0] == "/cam0/calibration"))
    assert calib["K"] == [40.1, 0.0, 23.5, 0.0, 40.2, 15.5, 0.0, 0.0, 1.0] and calib["D"][:4] == [0.01, -0.002, 0.0001, 0.0]
    tf = [json.loads(m[6]) for m in msgs if m[0] == "/tf"]
    cam_tf = next(t for t in tf if t["child_frame_id"] == "camera")
    # diag(1, -1, -1) is a rotation of pi about x: quaternion (x, y, z, w) = (+-1, 0, 0, 0)
    assert abs(abs(cam_tf["rotation"]["x"]) - 1.0) < 1e-12 and cam_tf["translation"] == {"x": 0.01, "y": 0.02, "z": 0.0}


def walk_png(rec, i: int) -> bytes:
    return (Path(rec.frames.folder) / rec.frames.filenames[i]).read_bytes()


@pytest.mark.parametrize("depth", [8, 16])
def test_round_trip_identical_imu_frames_config(tmp_path, depth, walk8):
    root = walk8 if depth == 8 else make_walk(tmp_path / "walk16", depth=16)
    rec = read_walk(root)
    path = tmp_path / "run.mcap"
    log_run(McapRunWriter(path, McapWriterConfig(raw_every=1)), rec)  # every frame, lossless
    run = read_run(path)
    assert run.warnings == () and not run.truncated and run.raw_every == 1
    assert run.config == CONFIG
    assert np.array_equal(run.imu.t_ns, rec.imu.t_ns) and run.imu.t_ns.dtype == np.int64
    assert np.array_equal(run.imu.gyro_rad_s, rec.imu.gyro_rad_s)  # bit-exact, not approximately
    assert np.array_equal(run.imu.accel_m_s2, rec.imu.accel_m_s2)
    again = recording_from_run(run)
    assert np.array_equal(again.frames.t_ns, rec.frames.t_ns)
    for i in range(len(rec.frames)):
        a, b = again.frames.load(i), rec.frames.load(i)
        assert a.dtype == b.dtype == (np.uint8 if depth == 8 else np.uint16) and np.array_equal(a, b)
    assert run.camera.tone_curve == "srgb" and run.camera.resolution == rec.camera.resolution
    for key in ("intrinsics", "distortion", "T_body_from_camera"):
        assert np.array_equal(getattr(run.camera, key), getattr(rec.camera, key))
    assert (run.camera.rate_hz, run.camera.exposure_s, run.camera.line_time_s) == (50.0, 0.002, 2.0e-5)
    assert run.imu_model.__dict__.keys() == rec.imu_model.__dict__.keys()
    assert all(np.array_equal(v, getattr(run.imu_model, k)) for k, v in rec.imu_model.__dict__.items())
    assert [(l.id, l.frequency_hz, l.power, l.phase_rad) for l in run.room.leds] == \
           [(l.id, l.frequency_hz, l.power, l.phase_rad) for l in rec.room.leds]
    assert np.array_equal(run.room.led_positions_m, rec.room.led_positions_m)
    assert run.room.zones[0].material == "glossy_wood" and np.array_equal(run.room.zones[0].polygon_m, rec.room.zones[0].polygon_m)
    for key in ("t_ns", "p_m", "q_wxyz", "v_m_s", "bias_gyro_rad_s", "bias_accel_m_s2"):
        assert np.array_equal(getattr(run.groundtruth, key), getattr(rec.groundtruth, key))
    assert np.array_equal(run.vlp.sigma_m, rec.vlp.sigma_m, equal_nan=True) and np.array_equal(run.vlp.p_m, rec.vlp.p_m)
    assert np.array_equal(run.waypoints.p_m, rec.waypoints.p_m, equal_nan=True)
    want = trajectories(rec)
    assert set(run.trajectories) == {"fused", "vlp"}
    f = run.trajectories["fused"]
    assert np.array_equal(f.t_ns, want["fused"].t_ns) and np.array_equal(f.p_m, want["fused"].p_m)
    assert np.array_equal(f.q_wxyz, want["fused"].q_wxyz) and np.array_equal(f.cov_p, want["fused"].cov_p)
    assert run.trajectories["vlp"].q_wxyz is None  # position-only stays position-only
    assert [m["fields"]["reason"] for _, m in run.messages["/vlp/result"]][2] == "nis 31.2 > gate 11.3"
    # a log of the log holds the same frames byte for byte (PNG passed through, not re-encoded)
    path2 = tmp_path / "again.mcap"
    w = McapRunWriter(path2, McapWriterConfig(raw_every=1))
    w.on_config(run.config)
    w.on_recording(again)
    w.close()
    run2 = read_run(path2)
    assert run2.frame_png == run.frame_png and np.array_equal(run2.imu.accel_m_s2, rec.imu.accel_m_s2)
    # and the MCAP turns back into a recording folder that reads like the original
    out = write_recording(tmp_path / "from_mcap", again)
    back = read_recording(out, check_frames=True)
    assert np.array_equal(back.imu.gyro_rad_s, rec.imu.gyro_rad_s)
    assert np.array_equal(back.frames.load(N_FRAMES - 1), rec.frames.load(N_FRAMES - 1))


def _chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, messages) of each chunk, from the mcap stream reader."""
    out = []
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk):
                from mcap.stream_reader import breakup_chunk
                from mcap.records import Message

                n = sum(isinstance(r, Message) for r in breakup_chunk(record))
                out.append((f.tell(), n))
    return out


def test_truncated_mcap_is_read_up_to_its_last_whole_chunk(tmp_path, walk8):
    rec = read_walk(walk8)
    path = tmp_path / "run.mcap"
    log_run(McapRunWriter(path, McapWriterConfig(chunk_size_bytes=4096)), rec)
    data = path.read_bytes()
    chunks = _chunk_ends(path)
    assert len(chunks) >= 6
    cut = (chunks[3][0] + chunks[4][0]) // 2  # mid-way through the fifth chunk
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    with pytest.warns(LogWarning, match="truncated"):
        run = read_run(cut_path)
    assert run.truncated and "last whole chunk" in run.warnings[0]
    assert sum(run.counts.values()) == sum(n for _, n in chunks[:4])
    full = read_run(path)
    k = len(run.imu)
    assert 0 < k < N_IMU
    assert np.array_equal(run.imu.t_ns, full.imu.t_ns[:k]) and np.array_equal(run.imu.accel_m_s2, full.imu.accel_m_s2[:k])
    assert run.config == CONFIG and run.room is not None  # metadata sits before the chunks
    # a file cut inside the summary section still gives all data, with a note
    end_of_data = chunks[-1][0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        tail = read_run(_write(tmp_path / "tail.mcap", data[: len(data) - 20]))
    assert tail.counts == full.counts and end_of_data < len(data) - 20


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_interrupted_writing_leaves_a_readable_file(tmp_path, walk8):
    from tools.logs.rerun_io import RerunRunWriter

    rec = read_walk(walk8)
    mcap_path, rrd_path = tmp_path / "run.mcap", tmp_path / "run.rrd"
    observer = MultiObserver([McapRunWriter(mcap_path), RerunRunWriter(rrd_path, recording_id="interrupted")])
    with pytest.raises(KeyboardInterrupt):
        log_run(observer, rec, interrupt_after=7)  # Ctrl-C in the middle of the fused estimates
    with warnings.catch_warnings():
        warnings.simplefilter("error", LogWarning)  # a complete file: no truncation warning
        run = read_run(mcap_path)
    assert len(run.trajectories["fused"]) == 7 and "vlp" not in run.trajectories
    assert np.array_equal(run.imu.gyro_rad_s, rec.imu.gyro_rad_s)
    assert len(run.frame_png) == math.ceil(N_FRAMES / McapWriterConfig().raw_every)  # default: frame 0 of 13
    assert run.counts["/estimate/fused/path"] == 1
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd_path)
    assert [r.recording_id for r in reader.recordings()] == ["interrupted"]
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/est/fused/position"] == 7 and rows["/world/est/truth/position"] == N_IMU


def test_to_jsonable_and_config_checks():
    from test_logs_helpers import FakeStep

    value = {"a": np.array([[1.0, np.nan], [np.inf, -0.0]]), "b": np.int64(7), "c": (np.float32(0.5), True),
             "d": FakeStep(3, 0.75, float("nan")), "e": np.array([1 + 2j]), "f": np.bool_(False)}
    out = to_jsonable(value)
    assert out == {"a": [[1.0, None], [None, -0.0]], "b": 7, "c": [0.5, True],
                   "d": {"t_ns": 3, "length_m": 0.75, "heading_rad": None},
                   "e": {"real": [1.0], "imag": [2.0]}, "f": False}
    json.dumps(out, allow_nan=False)
    for bad in ({"frame_every": 0}, {"jpeg_quality": 0}, {"png_compression": 10}, {"chunk_size_bytes": 10},
                {"raw_every": 0}):
        with pytest.raises(ConfigError):
            McapWriterConfig(**bad)


def test_streamed_frames_give_the_same_previews_without_duplicates(tmp_path, walk8):
    rec = read_walk(walk8)
    paths = {"fallback": tmp_path / "a.mcap", "streamed": tmp_path / "b.mcap"}
    for how, path in paths.items():
        w = McapRunWriter(path, McapWriterConfig(frame_every=FRAME_EVERY, raw_every=3))
        try:
            w.on_recording(rec)
            if how == "streamed":  # what the VLP loop does with the frames it decodes anyway
                for i in range(len(rec.frames)):
                    w.on_frame(int(rec.frames.t_ns[i]), rec.frames.load(i))
        finally:
            w.close()
    got = {}
    for how, path in paths.items():
        _, msgs = _messages(path)
        got[how] = {topic: [(m[4], m[6]) for m in msgs if m[0] == topic] for topic in ("/cam0/raw", "/cam0/preview")}
    assert len(got["streamed"]["/cam0/raw"]) == math.ceil(N_FRAMES / 3)  # logged frames are not logged again
    assert got["streamed"] == got["fallback"]  # same frames previewed, byte-identical JPEGs
    assert [t for t, _ in got["streamed"]["/cam0/preview"]] == rec.frames.t_ns[::FRAME_EVERY].tolist()


def test_whole_stage_results_fan_out_to_both_writers(tmp_path, walk8):
    from rerun.chunk import RrdReader

    from test_logs_helpers import fused_result, pdr_result
    from tools.logs.rerun_io import RerunRunWriter

    rec = read_walk(walk8)
    mcap_path, rrd_path = tmp_path / "run.mcap", tmp_path / "run.rrd"
    fused, pdr = fused_result(rec), pdr_result(rec)
    obs = MultiObserver([McapRunWriter(mcap_path), RerunRunWriter(rrd_path)])
    try:
        obs.on_recording(rec)
        for r in vlp_results(rec):
            obs.on_vlp_result(r)  # the name vlp.estimator.run_vlp calls
        obs.on_fused_result(fused)
        obs.on_pdr_result(pdr)
    finally:
        obs.close()
    run = read_run(mcap_path)
    assert run.counts["/vlp/result"] == 4
    updates = [m for _, m in run.messages["/filter/update"]]
    assert [u["t_ns"] for u in updates] == [log.t_ns for log in fused.logs]  # the instant the fix describes
    assert [(u["nis"], u["accepted"], u["reason"]) for u in updates] == [(0.0, True, "init"), (4.25, True, "ok"),
                                                                        (40.5, False, "gate")]
    assert updates[0]["extra"]["fix"]["threshold"] is None  # inf -> null
    j = 9  # the rejected fix was applied at trajectory row 9: the state logged is that row's
    assert updates[2]["state"]["p_m"] == fused.trajectory.p_m[j].tolist()
    assert updates[2]["cov"] == fused.cov_diag[j].tolist()
    states = run.messages["/filter/state"]
    assert [t for t, _ in states] == fused.trajectory.t_ns.tolist()
    assert np.array_equal([m["velocity_m_s"] for _, m in states], fused.velocity_m_s)
    assert np.array_equal([m["cov_diag"] for _, m in states], fused.cov_diag)
    steps = [m["fields"] for _, m in run.messages["/pdr/step"]]
    assert [s["t_ns"] for s in steps] == pdr.log.t_ns.tolist()
    assert [s["length_m"] for s in steps] == [0.71, 0.69, 0.73] and steps[1]["accel_peak_to_peak"] == 2.5
    assert steps[2]["p_m"] == [6.0, 7.0, 8.0]
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd_path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/plots/filter/nis"] == 3 and rows["/plots/filter/gating"] == 2  # "init" and "gate", not "ok"
    assert rows["/plots/filter/sigma_p_m"] == len(fused.trajectory) and rows["/plots/pdr/step_length_m"] == 3
    assert rows["/plots/vlp/amplitude"] == 4


def test_without_raw_frames_the_log_keeps_previews_and_says_it_cannot_replay_frames(tmp_path, walk8):
    rec = read_walk(walk8)
    path = tmp_path / "small.mcap"
    w = McapRunWriter(path, McapWriterConfig(frame_every=FRAME_EVERY, raw_frames=False))
    try:
        w.on_recording(rec)
        w.on_frame(int(rec.frames.t_ns[0]), rec.frames.load(0))
    finally:
        w.close()
    run = read_run(path)
    assert "/cam0/raw" not in run.counts and run.counts["/cam0/preview"] == 1  # streamed: frame 0 only
    again = recording_from_run(run)
    assert again.frames is None and any("raw_frames=False" in w for w in again.warnings)
    assert np.array_equal(again.imu.gyro_rad_s, rec.imu.gyro_rad_s)


CHILD = r"""
import sys, time
sys.path.insert(0, {tests!r})
from test_logs_helpers import read_walk, trajectories
from tools.logs.mcap_io import McapRunWriter, McapWriterConfig
from tools.logs.observer import MultiObserver

rec = read_walk({walk!r})
writers = [McapRunWriter({mcap!r}, McapWriterConfig(chunk_size_bytes=4096))]
if {with_rrd!r}:
    from tools.logs.rerun_io import RerunRunWriter

    writers.append(RerunRunWriter({rrd!r}))
obs = MultiObserver(writers)
try:
    obs.on_recording(rec)
    fused = trajectories(rec)["fused"]
    for i in range(len(fused)):
        obs.on_estimate("fused", int(fused.t_ns[i]), fused.p_m[i], fused.q_wxyz[i])
        if i == 4:
            print("ready", flush=True)
            time.sleep(60)  # the parent interrupts us here
finally:
    obs.close()
"""


@pytest.mark.parametrize("sig", ["SIGINT", "SIGKILL"])
def test_a_real_process_stopped_mid_run_leaves_readable_logs(tmp_path, walk8, sig):
    import signal
    import subprocess
    import sys

    from rerun.chunk import RrdReader

    mcap_path, rrd_path = tmp_path / "run.mcap", tmp_path / "run.rrd"
    script = CHILD.format(tests=str(Path(__file__).resolve().parent), walk=str(walk8), mcap=str(mcap_path),
                          rrd=str(rrd_path), with_rrd=sig == "SIGINT")  # a kill runs no close: MCAP only
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        child.send_signal(getattr(signal, sig))  # Ctrl-C, or a kill that runs no finally
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    rec = read_walk(walk8)
    if sig == "SIGINT":
        assert child.returncode != 0 and "KeyboardInterrupt" in child.stderr.read()
        with warnings.catch_warnings():
            warnings.simplefilter("error", LogWarning)  # complete file, no truncation
            run = read_run(mcap_path)
        assert len(run.trajectories["fused"]) == 5 and np.array_equal(run.imu.accel_m_s2, rec.imu.accel_m_s2)
        rows = sum(c.num_rows for c in RrdReader(rrd_path).stream() if c.entity_path == "/world/est/fused/position")
        assert rows == 5
    else:
        with pytest.warns(LogWarning, match="truncated"):
            run = read_run(mcap_path)  # killed: no summary; whole chunks written so far are read
        assert run.truncated and 0 < len(run.imu) <= N_IMU
        assert np.array_equal(run.imu.t_ns, rec.imu.t_ns[: len(run.imu)])


_JSON_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _conforms(value, sch: dict, where: str) -> None:
    """A strict subset of JSON Schema: type, properties (no unknown keys unless
    additionalProperties), required, items, min/maxItems, minimum/maximum, oneOf-const, base64."""
    if "oneOf" in sch:
        assert any(value == o.get("const") for o in sch["oneOf"]), f"{where}: {value!r} not in oneOf"
    kinds = sch.get("type")
    if kinds is not None:
        kinds = kinds if isinstance(kinds, list) else [kinds]
        ok = False
        for k in kinds:
            if k == "number":
                ok |= isinstance(value, (int, float)) and not isinstance(value, bool)
            elif k == "integer":
                ok |= isinstance(value, int) and not isinstance(value, bool)
            else:
                ok |= isinstance(value, _JSON_TYPES[k])
        assert ok, f"{where}: {type(value).__name__} is not {kinds}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        assert value >= sch.get("minimum", -math.inf) and value <= sch.get("maximum", math.inf), where
    if isinstance(value, str) and sch.get("contentEncoding") == "base64":
        base64.b64decode(value, validate=True)
    if isinstance(value, dict) and "properties" in sch:
        props = sch["properties"]
        for key in sch.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, v in value.items():
            if key in props:
                _conforms(v, props[key], f"{where}.{key}")
            else:
                assert sch.get("additionalProperties") is True, f"{where}: {key!r} is not in the schema"
    if isinstance(value, list):
        assert sch.get("minItems", 0) <= len(value) <= sch.get("maxItems", math.inf), f"{where}: {len(value)} items"
        if "items" in sch:
            for i, v in enumerate(value):
                _conforms(v, sch["items"], f"{where}[{i}]")


def test_every_message_conforms_to_its_channel_schema(logged, tmp_path, walk8):
    from test_logs_helpers import fused_result, pdr_result

    path, rec = logged
    extra = tmp_path / "stages.mcap"
    w = McapRunWriter(extra)
    try:
        w.on_fused_result(fused_result(rec))
        w.on_pdr_result(pdr_result(rec))
    finally:
        w.close()
    topics = set()
    for p in (path, extra):
        with open(p, "rb") as f:
            for sch, ch, m in make_reader(f).iter_messages(log_time_order=False):
                _conforms(json.loads(m.data), json.loads(sch.data), f"{ch.topic}@{m.log_time}")
                topics.add(ch.topic)
    assert {"/room/scene", "/filter/state", "/filter/update", "/pdr/step", "/cam0/calibration"} <= topics
    with pytest.raises(AssertionError, match="not in the schema"):  # the checker does catch a typo
        pose = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        _conforms({"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "room", "pose": pose, "pos": {}},
                  schema("foxglove.PoseInFrame"), "x")


def test_non_finite_values_are_kept_as_null_and_skipped_on_display_topics(tmp_path):
    from datasets.records import Trajectory

    path = tmp_path / "nan.mcap"
    w = McapRunWriter(path)
    try:
        w.on_imu([5, 10], [[0.1, np.nan, 0.3], [0.4, 0.5, 0.6]], [[1.0, 2.0, 3.0], [np.inf, 5.0, 6.0]])
        w.on_trajectory("pdr", Trajectory("pdr", np.array([5, 10, 15]), np.array([[0, 0, 0], [np.nan, 1, 0], [2, 2, 0.0]])))
    finally:
        w.close()
    run = read_run(path)
    assert np.array_equal(run.imu.gyro_rad_s, [[0.1, np.nan, 0.3], [0.4, 0.5, 0.6]], equal_nan=True)
    assert np.isnan(run.imu.accel_m_s2[1, 0])  # inf is not JSON: stored as null, read as NaN
    pdr = run.trajectories["pdr"]
    assert np.array_equal(pdr.p_m, [[0, 0, 0], [np.nan, 1, 0], [2, 2, 0]], equal_nan=True) and pdr.q_wxyz is None
    assert run.counts["/estimate/pdr"] == 3 and run.counts["/estimate/pdr/pose"] == 2


def test_bench_logs_reports_sizes_per_minute(tmp_path, walk8):
    from tools.logs.bench import bench_logs

    rec = read_walk(walk8)
    results = {b.name: b for b in bench_logs(rec, tmp_path / "bench")}
    assert set(results) == {"mcap", "rrd"}
    for b in results.values():
        assert b.size_bytes == b.path.stat().st_size > 0 and b.duration_s == rec.duration_s
        assert b.mb_per_minute == pytest.approx(b.size_bytes / 1e6 * 60.0 / rec.duration_s, rel=1e-12)
    run = read_run(results["mcap"].path)
    defaults = McapWriterConfig()  # raw every 50th frame, preview every 10th: 1 and 2 of 13 frames
    assert run.counts["/cam0/raw"] == math.ceil(N_FRAMES / defaults.raw_every) == 1
    assert run.counts["/estimate/fused"] == N_IMU  # truth as fused
    assert run.counts["/cam0/preview"] == math.ceil(N_FRAMES / defaults.frame_every) == 2  # streamed frames


def test_paths_grow_every_second_for_the_playhead_and_end_with_the_whole_path(tmp_path):
    """3.5 s of poses at 100 Hz from t0 = 2 s: /estimate/NAME/path at t0 + 1, 2, 3 s with the
    poses up to then thinned to one per 0.1 s (11, 21, 31 poses), then the whole path (351) at
    the last pose; the final message is what a reader of the whole path needs."""
    from datasets.records import Trajectory

    t0 = 2_000_000_000
    t = t0 + np.arange(351, dtype=np.int64) * 10_000_000
    p = np.column_stack([np.arange(351) * 0.01, np.zeros(351), np.ones(351)])
    path = tmp_path / "grow.mcap"
    w = McapRunWriter(path)
    try:
        w.on_trajectory("pdr", Trajectory("pdr", t, p))
    finally:
        w.close()
    with path.open("rb") as f:
        msgs = [(m.log_time, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages(
            topics=["/estimate/pdr/path"], log_time_order=True)]
    assert [lt for lt, _ in msgs] == [t0 + 1_000_000_000, t0 + 2_000_000_000, t0 + 3_000_000_000, int(t[-1])]
    assert [len(d["poses"]) for _, d in msgs] == [11, 21, 31, 351]
    xs = [d["poses"][-1]["position"]["x"] for _, d in msgs]
    np.testing.assert_allclose(xs, [1.0, 2.0, 3.0, 3.5], atol=1e-12)  # each ends at the pose of its time
    assert all(d["timestamp"] == {"sec": lt // 1_000_000_000, "nsec": lt % 1_000_000_000} for lt, d in msgs)
