"""Property tests of the live parsers on random corruptions, fed bytes directly (no socket):

- ``imu_stream.ImuGate.feed`` (the UDP datagram / WebSocket message parser of the IMU and fix
  JSON lines): a stream of good sample and fix lines, some of them corrupted (a number replaced
  by NaN / Infinity / 1e400 / an integer beyond float64 / a string / null / a list, the stamp
  replaced, a cut line, bytes that are not UTF-8, a BOM, a key added or dropped, a vector of the
  wrong length, a line over the limit, a Unicode line separator, CR line ends), packed into
  datagrams of 1-4 lines (some over the packet limit).  An oracle written from the module
  docstring's rules says which lines are taken and under which reason each other one is
  counted; the gate must agree exactly, never raise, take the good lines after bad ones, and
  pass on no NaN (a fix's sigma is NaN only where the sender gave none: the documented "use
  the default").
- ``sensor_logger_push.PushGate.feed_body`` (the HTTP push body): a good message with one entry
  corrupted, or the body cut / a byte changed (the 14 hand-written bad requests of
  test_live_sensor_logger_push.py are not repeated): a refused body is counted once under its
  reason and passes nothing on, never as "internal" (a 500); the next good body is taken.

The examples that failed before this session's fix are kept as explicit regression tests at
the end (test_regression_*).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from tools.live.imu_stream import (FixSample, ImuGate, ImuSample, ImuStreamConfig, REJECT_REASONS, format_fix_line,
                                   format_line)
from tools.live.sensor_logger_push import PUSH_REJECT_REASONS, PushGate

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CFG = ImuStreamConfig()
T0 = 1_700_000_000_000_000_000
BIG_INT = "1" + "0" * 310  # (a JSON integer float64 cannot hold: 1e310; a line stays within 512 bytes)
VALUE_TOKENS = ["NaN", "Infinity", "-Infinity", "1e400", "-1e999", BIG_INT, "-" + BIG_INT, '"1"', "true", "null",
                "[1]", "{}", "1e2", "150", "-2000", "-0.0", "0", "1e-320", "99.5", "1E1", "0.0e0"]
T_TOKENS = ["-1", str(2**63), "1.5", "1e18", '"5"', "true", "null", "NaN", "1e400", "[1]", "PREV", "PREV-1", "0"]
LINE_KINDS = ["good", "good", "good", "fix", "value", "value", "t_ns", "truncate", "not utf-8", "bom", "extra key",
              "drop key", "wrong length", "oversized", "cr", "line separator", "huge packet", "fix value"]


# ------------------------------------------------------------------------------ the oracle


class _Constant(Exception):
    """NaN / Infinity in a line (the oracle refuses them as JSON has none)."""


def _raise_constant(name):
    raise _Constant(name)


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _vector(obj, key, limit):
    """None when ``obj[key]`` is 3 finite numbers within ``limit``, else the reason."""
    v = obj[key]
    if not isinstance(v, list) or len(v) != 3 or not all(_number(x) for x in v):
        return "schema"
    try:
        values = [float(x) for x in v]
    except OverflowError:  # (an integer beyond float64 is no finite number)
        return "non_finite"
    if not all(math.isfinite(x) for x in values):
        return "non_finite"
    return "schema" if any(abs(x) > limit for x in values) else None


def expected_line(line: bytes):
    """(reason, None) or (None, ("imu" | "fix", t, values...)) by the module docstring's rules."""
    line = line.strip()
    if len(line) > CFG.max_line_bytes:
        return "oversized", None
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return "encoding", None
    try:
        obj = json.loads(text, parse_constant=_raise_constant)
    except _Constant:
        return "non_finite", None
    except ValueError:
        return "json", None
    if not isinstance(obj, dict):
        return "schema", None
    keys = set(obj)
    if keys not in ({"t_ns", "gyro", "accel"}, {"t_ns", "fix_m"}, {"t_ns", "fix_m", "sigma_m"}):
        return "schema", None
    t = obj["t_ns"]
    if isinstance(t, float) and not math.isfinite(t):
        return "non_finite", None
    if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < 2**63:
        return "schema", None
    if "fix_m" in keys:
        if "sigma_m" in keys:
            why = _vector(obj, "sigma_m", 1e4)
            if why is None and not all(float(x) > 0 for x in obj["sigma_m"]):
                why = "schema"
            if why:
                return why, None
        why = _vector(obj, "fix_m", 1e4)
        if why:
            return why, None
        sigma = [float(x) for x in obj["sigma_m"]] if "sigma_m" in keys else [math.nan] * 3
        return None, ("fix", t, [float(x) for x in obj["fix_m"]], sigma)
    for key, limit in (("gyro", CFG.max_abs_gyro_rad_s), ("accel", CFG.max_abs_accel_m_s2)):
        why = _vector(obj, key, limit)
        if why:
            return why, None
    return None, ("imu", t, [float(x) for x in obj["gyro"]], [float(x) for x in obj["accel"]])


def expected_stream(packets: list[bytes]):
    """(taken, rejected counts) of a packet sequence: whole packets over the limit, then each
    line; samples and fixes each strictly increasing in time on their own."""
    rejected = {r: 0 for r in REJECT_REASONS}
    taken, last = [], {"imu": None, "fix": None}
    for packet in packets:
        if len(packet) > CFG.max_packet_bytes:
            rejected["oversized"] += 1
            continue
        for line in packet.split(b"\n"):
            if not line.strip():
                continue
            reason, item = expected_line(line)
            if reason is None and last[item[0]] is not None and item[1] <= last[item[0]]:
                reason = "non_monotonic"
            if reason is not None:
                rejected[reason] += 1
                continue
            last[item[0]] = item[1]
            taken.append(item)
    return taken, rejected


# ------------------------------------------------------------------------------ the corruptions


def _replace_number(text: str, pick: int, token: str, skip_t: bool = True) -> str:
    """``text`` with the pick-th number of its vectors (or of t_ns, when ``skip_t`` is False)
    replaced by ``token``."""
    import re

    spans = [m.span() for m in re.finditer(r"-?[0-9][0-9.eE+-]*", text)]
    if skip_t:
        spans = spans[1:]  # (the first number is t_ns)
    a, b = spans[pick * len(spans) // 1000]
    return text[:a] + token + text[b:]


def make_line(kind: str, t: int, prev_t: int, draw_values, pick: int, token: str, t_token: str) -> bytes:
    gyro, accel, fix = draw_values
    if kind in ("fix", "fix value"):
        line = format_fix_line(t, fix, np.abs(gyro) + 0.01 if pick % 2 else None).decode()
        if kind == "fix value":
            line = _replace_number(line, pick, token)
        return line.encode()
    line = format_line(t, gyro, accel).decode()
    if kind == "value":
        line = _replace_number(line, pick, token)
    elif kind == "t_ns":
        token = {"PREV": str(prev_t), "PREV-1": str(prev_t - 1)}.get(t_token, t_token)
        line = _replace_number(line, 0, token, skip_t=False)
    elif kind == "truncate":
        line = line[:pick * (len(line) - 1) // 1000]
    elif kind == "not utf-8":
        k = pick * len(line) // 1000
        return line[:k].encode() + b"\xff" + line[k:].encode()
    elif kind == "bom":
        return b"\xef\xbb\xbf" + line.encode()
    elif kind == "extra key":
        line = line[:-1] + ',"q":1}'
    elif kind == "drop key":
        line = line.split(',"accel"')[0] + "}"
    elif kind == "wrong length":  # (four gyro values, or two)
        a = line.index('"gyro":[') + 8
        line = line[:a] + "0.5," + line[a:] if pick % 2 else line[:a] + line[line.index(",", a) + 1:]
    elif kind == "oversized":
        line = "{" + " " * (CFG.max_line_bytes + 1) + line[1:]
    elif kind == "cr":
        line = line + "\r"
    elif kind == "line separator":
        line = "{\u2028" + line[1:]
    elif kind == "huge packet":
        line = "{" + " " * (CFG.max_packet_bytes + 1) + line[1:]
    return line.encode()


floats = st.floats(-50.0, 50.0, allow_nan=False)
vec3 = st.lists(floats, min_size=3, max_size=3)


@settings(max_examples=300, **SETTINGS)
@given(items=st.lists(st.tuples(st.sampled_from(LINE_KINDS), st.integers(1, 5_000_000), vec3, vec3, vec3,
                                st.integers(0, 999), st.sampled_from(VALUE_TOKENS), st.sampled_from(T_TOKENS)),
                      min_size=1, max_size=24),
       cuts=st.lists(st.integers(1, 4), min_size=24, max_size=24), crlf=st.booleans())
def test_imu_stream_gate_takes_exactly_the_valid_lines_and_counts_the_rest(items, cuts, crlf):
    lines, t = [], T0
    for kind, step, gyro, accel, fix, pick, token, t_token in items:
        prev, t = t, t + step
        lines.append(make_line(kind, t, prev, (gyro, accel, fix), pick, token, t_token))
    packets, k = [], 0
    for n in cuts:
        if k >= len(lines):
            break
        packets.append((b"\r\n" if crlf else b"\n").join(lines[k:k + n]))
        k += n
    want, rejected = expected_stream(packets)
    got = []
    gate = ImuGate(got.append, CFG)
    for packet in packets:
        gate.feed(packet, arrival_ns=7)  # (never raises: a bad line is counted)
    stats = gate.stats()
    assert stats["rejected"] == rejected, (stats["rejected"], rejected)
    assert len(got) == len(want) and stats["accepted"] + stats["fixes"] == len(want)
    for sample, item in zip(got, want):
        if item[0] == "imu":
            assert isinstance(sample, ImuSample) and sample.t_ns == item[1]
            assert sample.gyro_rad_s.tolist() == item[2] and sample.accel_m_s2.tolist() == item[3]
            assert np.isfinite(sample.gyro_rad_s).all() and np.isfinite(sample.accel_m_s2).all()
        else:
            assert isinstance(sample, FixSample) and sample.t_ns == item[1] and sample.p_m.tolist() == item[2]
            assert np.isfinite(sample.p_m).all()
            sigma = sample.sigma_m
            assert (np.isfinite(sigma).all() and (sigma > 0).all()) or np.isnan(sigma).all()
            np.testing.assert_array_equal(sigma, item[3])
    for kind in {k for k, *_ in items}:
        event(kind)


# ------------------------------------------------------------------------------ HTTP push

PUSH_T0 = 1_700_000_000_123_456_789
G = 9.80665


def push_message(message_id: int, t0: int, n: int = 4) -> dict:
    """Gyro and total acceleration, 10 ms apart (the acceleration 1 ms later), Android."""
    payload = []
    for k in range(n):
        payload.append({"name": "gyroscope", "time": t0 + k * 10_000_000, "values": {"x": 0.1, "y": -0.2, "z": 0.3},
                        "accuracy": 3})
        payload.append({"name": "totalacceleration", "time": t0 + 1_000_000 + k * 10_000_000,
                        "values": {"x": 0.5, "y": 0.25, "z": G}})
    payload.append({"name": "battery", "time": t0, "values": {"batteryLevel": "NaN?"}})
    return {"messageId": message_id, "sessionId": "s", "deviceId": "phone", "payload": payload}


ENTRY_TOKENS = ["NaN", "Infinity", "1e400", BIG_INT, '"1"', "true", "null", "[]", "{}", "250", "-1e4", "1.5",
                str(2**63), "-1", "0.0", "1e2"]


def _entry_verdict(entry: dict, field: str, token: str) -> str | None:
    """The reason the docstring gives a body whose used entry has ``field`` (time, or values.x
    / .y / .z) replaced by the JSON ``token``; None when it is still good."""
    value = json.loads(token, parse_constant=lambda name: math.nan)
    limit = CFG.max_abs_gyro_rad_s if entry["name"] == "gyroscope" else CFG.max_abs_accel_m_s2
    if field == "time":
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            value = int(value)
        ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**63
        return None if ok else "schema"
    if not _number(value):
        return "schema"
    try:
        value = float(value)
    except OverflowError:
        return "non_finite"
    if not math.isfinite(value):
        return "non_finite"
    return "schema" if abs(value) > limit else None


@settings(max_examples=200, **SETTINGS)
@given(kind=st.sampled_from(["entry", "entry", "entry", "cut", "byte", "unused entry"]), pick=st.integers(0, 999),
       token=st.sampled_from(ENTRY_TOKENS), byte=st.integers(0, 255))
def test_push_body_is_taken_or_refused_whole_and_never_an_internal_error(kind, pick, token, byte):
    got = []
    gate = PushGate(got.append, "android")
    status, _ = gate.feed_body(json.dumps(push_message(0, PUSH_T0)).encode(), arrival_ns=1)
    assert status == 200 and len(got) == 3  # (gyro at 10, 20, 30 ms: covered by the acceleration)
    message = push_message(1, PUSH_T0 + 40_000_000)
    text = json.dumps(message)
    want = None  # None: decided by the rules below; else the reason
    if kind in ("entry", "unused entry"):
        entries = message["payload"]
        k = len(entries) - 1 if kind == "unused entry" else pick * (len(entries) - 1) // 1000
        field = ["time", "x", "y", "z"][pick % 4]
        entry = entries[k]
        marker = "__FUZZ__"
        if kind == "unused entry":
            entry["values"] = marker
        elif field == "time":
            entry["time"] = marker
        else:
            entry["values"][field] = marker
        text = json.dumps(message).replace(f'"{marker}"', token)
        want = "taken" if kind == "unused entry" else _entry_verdict(entry, field, token)
        if want is None:  # (a valid entry: taken, or, a time not after its sensor's last, dropped and counted)
            want = "reordered" if field == "time" else "taken"
    elif kind == "cut":
        text = text[:pick * (len(text) - 1) // 1000]
        want = "json"  # (a prefix of a JSON object is not one)
    body = text.encode()
    if kind == "byte":
        k = pick * len(body) // 1000
        body = body[:k] + bytes([byte]) + body[k + 1:]
        try:
            doc = json.loads(body.decode("utf-8"), parse_constant=lambda name: math.nan)
            want = None  # (still JSON: judged by what the gate did, below)
        except UnicodeDecodeError:
            want = "encoding"
        except ValueError:
            want = "json"
    before = dict(gate.rejected)
    n_before = len(got)
    status, answer = gate.feed_body(body, arrival_ns=2)
    assert status != 500 and gate.rejected["internal"] == 0, gate.internal_error
    new = {r: gate.rejected.get(r, 0) - before.get(r, 0) for r in PUSH_REJECT_REASONS}
    if want == "taken":
        assert status == 200 and len(got) == n_before + 4 and not any(new.values()), (status, answer, new)
    elif want == "reordered":
        assert status == 200 and len(got) - n_before in (3, 4), (status, answer)
        assert new == {r: int(r == "non_monotonic") for r in PUSH_REJECT_REASONS}, new
    elif want is not None:
        assert status == 400 and len(got) == n_before, (status, answer)
        assert new == {r: int(r == want) for r in PUSH_REJECT_REASONS}, (want, new)
    else:  # a changed byte that leaves JSON: refused whole under one reason, or taken
        assert (status == 400 and sum(new.values()) == 1 and len(got) == n_before) or status in (200, 409), answer
    for s in got:
        assert np.isfinite(s.gyro_rad_s).all() and np.isfinite(s.accel_m_s2).all()
    if want is not None:  # the next good message is still taken (its gyro at 80 .. 110 ms); (a changed byte
        # that stays JSON may have moved a stamp past it: then its samples are rightly out of order)
        status, _ = gate.feed_body(json.dumps(push_message(2, PUSH_T0 + 80_000_000)).encode(), arrival_ns=3)
        assert status == 200 and got[-1].t_ns == PUSH_T0 + 110_000_000
    assert [s.t_ns for s in got] == sorted({s.t_ns for s in got})  # (strictly increasing)
    event(f"push {kind}: {want}")


# ------------------------------------------------------------------------------ regressions


def test_regression_integer_beyond_float64_is_counted_not_raised():
    """``{"gyro": [1e310 written as an integer, ...]}``: ``float(int)`` raised OverflowError out of
    ``parse_line`` and ``ImuGate.feed``, which ended the UDP receiver's thread (and a WebSocket
    connection) -- every later sample lost -- and the good line after it in the same datagram
    was not taken.  Now the line is counted as non_finite and the next one is taken."""
    got = []
    gate = ImuGate(got.append, CFG)
    bad = f'{{"t_ns":{T0},"gyro":[{BIG_INT},0,0],"accel":[0,0,9.8]}}'.encode()
    fix = f'{{"t_ns":{T0},"fix_m":[1,2,{BIG_INT}]}}'.encode()
    assert len(bad) <= CFG.max_line_bytes and len(fix) <= CFG.max_line_bytes
    assert gate.feed(bad + b"\n" + fix + b"\n" + format_line(T0 + 1, [0.1, 0.2, 0.3], [0.0, 0.0, 9.8])) == 1
    stats = gate.stats()
    assert stats["rejected"]["non_finite"] == 2 and stats["rejected_total"] == 2 and stats["accepted"] == 1
    assert [s.t_ns for s in got] == [T0 + 1] and got[0].gyro_rad_s.tolist() == [0.1, 0.2, 0.3]
