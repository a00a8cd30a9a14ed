"""tools.logs.rows: the hand-formatted JSON of the high-rate MCAP topics is byte for byte what
``json.dumps`` writes for the same message as a dict when the numbers are spelled by ``repr``,
and reads back bit for bit with either spelling (``repr`` or ``orjson``)."""
from __future__ import annotations

import json

import numpy as np

from tools.logs import rows
from tools.logs.codec import time_json
from tools.logs.scene import pose_json, transform_msg

DUMPS = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


def _floats(rng, n: int) -> list[float]:
    """Awkward doubles: tiny, huge, negative zero, integers, 17 significant digits."""
    pool = np.concatenate([rng.normal(0, 1, n), rng.normal(0, 1e-9, n), rng.normal(0, 1e12, n),
                           [-0.0, 0.0, 1.0, -3.0, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3]])
    return rng.choice(pool, n).tolist()


def _fill(template: bytes, head: tuple, numbers: list[float], fast: bool) -> bytes:
    return template % (*head, *rows.json_numbers(numbers, fast=fast))


def _bits(value):
    """Nested JSON value with every float replaced by its IEEE bits (so -0.0 != 0.0)."""
    if isinstance(value, float):
        return ("f", np.float64(value).view(np.int64).item())
    if isinstance(value, list):
        return [_bits(v) for v in value]
    if isinstance(value, dict):
        return {k: _bits(v) for k, v in value.items()}
    return value


def test_templates_equal_json_dumps_with_repr_and_read_back_bit_for_bit_with_either_spelling():
    rng = np.random.default_rng(8)
    for _ in range(200):
        t = int(rng.integers(0, 10**13))
        sec, nsec = divmod(t, 10**9)
        g, a, p, q, v, bg, ba, cov = (_floats(rng, k) for k in (3, 3, 3, 4, 3, 3, 3, 9))
        stamp = {"t_ns": t, "timestamp": time_json(t)}
        imu = {**stamp, "gyro_rad_s": g, "accel_m_s2": a}
        truth = {**stamp, "p_m": p, "q_wxyz": q, "v_m_s": v, "bias_gyro_rad_s": bg, "bias_accel_m_s2": ba}
        for fast in (False, True):
            same = (lambda got, want: got == DUMPS(want).encode()) if not fast else \
                (lambda got, want: _bits(json.loads(got)) == _bits(want))
            assert same(_fill(rows.IMU, (t, sec, nsec), g + a, fast), imu)
            assert same(_fill(rows.TRUTH, (t, sec, nsec), p + q + v + bg + ba, fast), truth)
            for with_q, with_cov in ((True, True), (False, False), (True, False)):
                values = p + (q if with_q else []) + (cov if with_cov else [])
                est = _fill(rows.estimate_template('fu"s%ed', with_q, with_cov), (t, sec, nsec), values, fast)
                assert same(est, {**stamp, "name": 'fu"s%ed', "p_m": p, "q_wxyz": q if with_q else None,
                                  "cov_p": cov if with_cov else None})
            assert same(rows.pose(p, q, fast=fast), pose_json(p, q))
            assert same(rows.pose(p, None, fast=fast), pose_json(p, None))
            assert same(rows.transform(t, "room", "body", p, q, fast=fast), transform_msg(t, "room", "body", p, None, q))
            assert same(rows.pose_in_frame(t, rows.pose(p, q, fast=fast)),
                        {"timestamp": time_json(t), "frame_id": "room", "pose": pose_json(p, q)})


def test_json_numbers_exact_and_null_for_non_finite():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(5000) * 10.0 ** rng.integers(-300, 300, 5000)
    x[:6] = [np.nan, np.inf, -np.inf, -0.0, 5e-324, 1.7976931348623157e308]
    for fast in (False, True):
        spelled = rows.json_numbers(x.reshape(50, 100), fast=fast)
        assert len(spelled) == 5000 and spelled[:3] == [b"null"] * 3
        back = np.array(json.loads(b"[" + b",".join(spelled[3:]) + b"]"), dtype=float)
        assert np.array_equal(back.view(np.int64), x[3:].view(np.int64))  # bit for bit, -0.0 included
    assert rows.json_numbers(np.zeros((0, 3))) == []


def test_to_json_bytes_reads_back_as_to_jsonable_does():
    """observer.to_json_bytes (orjson, with to_jsonable's rules as its fallback hook) gives the
    values of json.dumps(to_jsonable(x)): NaN -> null, float32 as its exact double, complex as
    real/imag, callables left out, enums by value, non-str keys through the slow path."""
    import dataclasses
    import enum
    from pathlib import Path

    from tools.logs.observer import to_json_bytes, to_jsonable

    class Kind(enum.Enum):
        A = 1

    @dataclasses.dataclass
    class Result:
        a: np.ndarray
        b: float
        c: object
        f: object = len  # a callable field: left out

    x = Result(np.array([[np.nan, 1.5], [np.inf, -0.0]]), float("nan"),
               {"k": np.float32(0.1), "c": np.array([1 + 2j]), "e": Kind.A, "p": Path("/x"), "by": b"ab", "s": {3},
                "i": np.int64(5), "bo": np.bool_(True), "f32": np.array([0.1], np.float32), "n": None, "t": (1, 2),
                "nested": Result(np.zeros(2), 1e-05, None), "nc": np.arange(10.0)[::2], "str": np.array(["a"]),
                "big": 10**15, "q": "x\"y"})
    slow = json.loads(json.dumps(to_jsonable(x)))
    fast = json.loads(to_json_bytes(x))
    assert _bits(fast) == _bits(slow) and "f" not in fast and fast["c"]["f32"] == [float(np.float32(0.1))]
    assert json.loads(to_json_bytes({1: 2.5, "t_ns": 10**20})) == {"1": 2.5, "t_ns": 10**20}  # orjson refuses: json


def test_finite_rows_and_stamps():
    a = np.array([[1.0, 2.0], [np.nan, 0.0], [3.0, np.inf], [0.0, 0.0]])
    b = np.array([1.0, 2.0, 3.0, -np.inf])
    assert rows.finite_rows(a, b).tolist() == [True, False, False, False]
    assert list(rows.stamps(np.array([0, 1_999_999_999, 2_000_000_000]))) == [
        (0, 0, 0), (1_999_999_999, 1, 999_999_999), (2_000_000_000, 2, 0)]


def test_finite_rows_of_empty_arrays_is_empty_and_flags_bad_rows():
    from tools.logs.rows import finite_rows

    assert finite_rows(np.zeros((0, 3)), np.zeros((0, 4))).shape == (0,)
    ok = finite_rows(np.array([[1.0, np.nan], [1.0, 2.0], [3.0, 4.0]]), np.array([1.0, 2.0, np.inf]))
    assert ok.tolist() == [False, True, False]
