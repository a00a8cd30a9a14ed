"""JSON bodies of the high-rate MCAP messages, formatted row by row from arrays.

The IMU, ground truth, ``/tf`` and estimate topics carry thousands of messages per minute,
each the same few numbers.  Building a dict per message and running it through ``json`` (and
``to_jsonable``) cost more than the rest of the log; these templates (bytes, ``%``-formatted)
print the same messages from one template per topic instead.  The numbers come from
``json_numbers``, which formats a whole array at once: with ``orjson`` (when installed; about
20x faster than Python's float ``repr``, which costs ~1 us a number here) or with ``repr``.
Either writes the shortest string that reads back as the same double (round trip exact, a test
checks both); they differ only in spelling (``1e-05`` / ``0.00001``), and with ``repr`` the
bytes equal ``json.dumps(payload, separators=(",", ":"))`` of the dict form (a test compares
them).  Non-finite numbers are written ``null`` (JSON has no NaN), as the generic path does.
"""
from __future__ import annotations

import json
import math
from typing import Any, Iterator

import numpy as np

_STAMP = b'{"t_ns":%d,"timestamp":{"sec":%d,"nsec":%d},'
IMU = _STAMP + b'"gyro_rad_s":[%s,%s,%s],"accel_m_s2":[%s,%s,%s]}'
TRUTH = (_STAMP + b'"p_m":[%s,%s,%s],"q_wxyz":[%s,%s,%s,%s],"v_m_s":[%s,%s,%s],'
         b'"bias_gyro_rad_s":[%s,%s,%s],"bias_accel_m_s2":[%s,%s,%s]}')
_XYZ = b'{"x":%s,"y":%s,"z":%s}'
_XYZW = b'{"x":%s,"y":%s,"z":%s,"w":%s}'
POSE = b'{"position":' + _XYZ + b',"orientation":' + _XYZW + b'}'
POSE_IN_FRAME = b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","pose":' + POSE + b'}'
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


def _orjson():
    try:
        import orjson
    except ImportError:
        return None
    return orjson


def json_numbers(values: Any, *, fast: bool = True) -> list[bytes]:
    """The JSON spelling of every number of ``values`` (any shape, row-major order), each the
    shortest string that reads back as the same double; non-finite -> ``null``.  ``fast``:
    use ``orjson`` when installed (else, or with ``fast=False``, Python's ``repr``, the bytes
    ``json.dumps`` writes)."""
    a = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if not len(a):
        return []
    orjson = _orjson() if fast else None
    if orjson is not None:  # OPT_SERIALIZE_NUMPY writes NaN/inf as null
        return orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
    if np.all(np.isfinite(a)):
        return ",".join(map(repr, a.tolist())).encode("ascii").split(b",")
    return [repr(v).encode("ascii") if math.isfinite(v) else b"null" for v in a.tolist()]


def finite_rows(*arrays: np.ndarray) -> np.ndarray:
    """(N,) bool: every number of row i is finite in every (N, ...) array."""
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        a = np.asarray(a, dtype=float)
        if len(a):  # reshape(0, -1) is ambiguous: an empty array has no bad rows
            ok &= np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    return ok


def stamps(t_ns: np.ndarray) -> Iterator[tuple[int, int, int]]:
    """(t_ns, sec, nsec) per timestamp (Foxglove ``time`` of non-negative ns)."""
    for t in np.asarray(t_ns, dtype=np.int64).tolist():
        sec, nsec = divmod(t, 1_000_000_000)
        yield t, sec, nsec


def xyzw(q_wxyz: Any | None) -> tuple[float, float, float, float]:
    """Foxglove quaternion order of our scalar-first ``q_wxyz`` (None: identity)."""
    if q_wxyz is None:
        return _IDENTITY_Q
    w, x, y, z = (float(c) for c in q_wxyz)
    return x, y, z, w


def pose(p: Any, q_wxyz: Any | None, *, fast: bool = True) -> bytes:
    """foxglove.Pose of position ``p`` and ``q_wxyz`` (None: identity), as JSON bytes."""
    return POSE % tuple(json_numbers([*(float(c) for c in p), *xyzw(q_wxyz)], fast=fast))


def transform_template(parent: str, child: str) -> bytes:
    """``%``-template of a foxglove.FrameTransform from ``parent`` to ``child``: fill with
    (sec, nsec, x, y, z, qx, qy, qz, qw), the numbers as ``json_numbers`` strings."""
    names = (json.dumps(parent) + ',"child_frame_id":' + json.dumps(child)).replace("%", "%%").encode("utf-8")
    return (b'{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":' + names + b',"translation":' + _XYZ
            + b',"rotation":' + _XYZW + b"}")


def transform(t_ns: int, parent: str, child: str, p: Any, q_wxyz: Any | None, *, fast: bool = True) -> bytes:
    """foxglove.FrameTransform (child pose in the parent frame) as JSON bytes."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    numbers = json_numbers([*(float(c) for c in p), *xyzw(q_wxyz)], fast=fast)
    return transform_template(parent, child) % (sec, nsec, *numbers)


def estimate_template(name: str, with_q: bool, with_cov: bool) -> bytes:
    """``%``-template of a refrec.Estimate of estimator ``name``: fill with (t_ns, sec, nsec,
    p (3), [q_wxyz (4)], [cov_p (9)]), the numbers as ``json_numbers`` strings."""
    out = _STAMP + b'"name":' + json.dumps(name).replace("%", "%%").encode("utf-8") + b',"p_m":[%s,%s,%s],"q_wxyz":'
    out += b"[%s,%s,%s,%s]" if with_q else b"null"
    out += b',"cov_p":' + (b"[" + b",".join([b"%s"] * 9) + b"]" if with_cov else b"null") + b"}"
    return out


def pose_in_frame(t_ns: int, pose_bytes: bytes) -> bytes:
    """foxglove.PoseInFrame in the room frame."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","pose":%s}' % (sec, nsec, pose_bytes)


def poses_in_frame(t_ns: int, poses: list[bytes]) -> bytes:
    """foxglove.PosesInFrame in the room frame."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","poses":[%s]}' % (sec, nsec, b",".join(poses))
