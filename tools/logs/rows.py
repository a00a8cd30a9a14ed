"""JSON bodies of the high-rate MCAP messages, formatted row by row from arrays.

The IMU, ground truth, ``/tf`` and estimate topics carry thousands of messages per minute,
each the same few numbers.  Building a dict per message and running it through ``json`` (and
``to_jsonable``) cost more than the rest of the log; these functions print the same bytes from
one ``%``-template per topic instead.  Numbers are ``%r`` of Python floats, i.e. the shortest
round-trip ``repr`` that ``json`` itself writes, so the bytes equal
``json.dumps(payload, separators=(",", ":"))`` of the dict form (a test compares them) and read
back bit for bit.  A row with a non-finite number has no JSON form here: ``finite_rows`` tells
the caller to take the generic path (``null``) for it.
"""
from __future__ import annotations

import json
from typing import Any, Iterator

import numpy as np

_STAMP = '{"t_ns":%d,"timestamp":{"sec":%d,"nsec":%d},'
IMU = _STAMP + '"gyro_rad_s":[%r,%r,%r],"accel_m_s2":[%r,%r,%r]}'
TRUTH = (_STAMP + '"p_m":[%r,%r,%r],"q_wxyz":[%r,%r,%r,%r],"v_m_s":[%r,%r,%r],'
         '"bias_gyro_rad_s":[%r,%r,%r],"bias_accel_m_s2":[%r,%r,%r]}')
_XYZ = '{"x":%r,"y":%r,"z":%r}'
_XYZW = '{"x":%r,"y":%r,"z":%r,"w":%r}'
POSE = '{"position":' + _XYZ + ',"orientation":' + _XYZW + '}'
POSE_IN_FRAME = '{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","pose":' + POSE + '}'
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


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


def pose(p: Any, q_wxyz: Any | None) -> bytes:
    """foxglove.Pose of position ``p`` and ``q_wxyz`` (None: identity), as JSON bytes."""
    x, y, z = (float(c) for c in p)
    return (POSE % (x, y, z, *xyzw(q_wxyz))).encode("ascii")


def transform_template(parent: str, child: str) -> str:
    """``%``-template of a foxglove.FrameTransform from ``parent`` to ``child``: fill with
    (sec, nsec, x, y, z, qx, qy, qz, qw)."""
    names = (json.dumps(parent) + ',"child_frame_id":' + json.dumps(child)).replace("%", "%%")
    return ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":' + names + ',"translation":' + _XYZ
            + ',"rotation":' + _XYZW + "}")


def transform(t_ns: int, parent: str, child: str, p: Any, q_wxyz: Any | None) -> bytes:
    """foxglove.FrameTransform (child pose in the parent frame) as JSON bytes."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    x, y, z = (float(c) for c in p)
    return (transform_template(parent, child) % (sec, nsec, x, y, z, *xyzw(q_wxyz))).encode("ascii")


def estimate_template(name: str, with_q: bool, with_cov: bool) -> str:
    """``%``-template of a refrec.Estimate of estimator ``name``: fill with (t_ns, sec, nsec,
    p (3), [q_wxyz (4)], [cov_p (9)])."""
    out = _STAMP + '"name":' + json.dumps(name).replace("%", "%%") + ',"p_m":[%r,%r,%r],"q_wxyz":'
    out += "[%r,%r,%r,%r]" if with_q else "null"
    out += ',"cov_p":' + ("[" + ",".join(["%r"] * 9) + "]" if with_cov else "null") + "}"
    return out


def pose_in_frame(t_ns: int, pose_bytes: bytes) -> bytes:
    """foxglove.PoseInFrame in the room frame."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","pose":%s}' % (sec, nsec, pose_bytes)


def poses_in_frame(t_ns: int, poses: list[bytes]) -> bytes:
    """foxglove.PosesInFrame in the room frame."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"room","poses":[%s]}' % (sec, nsec, b",".join(poses))
