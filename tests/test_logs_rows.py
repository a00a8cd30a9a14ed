"""tools.logs.rows: the hand-formatted JSON of the high-rate MCAP topics is byte for byte what
``json.dumps`` writes for the same message as a dict, and reads back bit for bit."""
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


def test_templates_equal_json_dumps_and_round_trip():
    rng = np.random.default_rng(8)
    for _ in range(200):
        t = int(rng.integers(0, 10**13))
        sec, nsec = divmod(t, 10**9)
        g, a, p, q, v, bg, ba, cov = (_floats(rng, k) for k in (3, 3, 3, 4, 3, 3, 3, 9))
        stamp = {"t_ns": t, "timestamp": time_json(t)}
        imu = (rows.IMU % (t, sec, nsec, *g, *a)).encode()
        assert imu == DUMPS({**stamp, "gyro_rad_s": g, "accel_m_s2": a}).encode()
        truth = (rows.TRUTH % (t, sec, nsec, *p, *q, *v, *bg, *ba)).encode()
        assert truth == DUMPS({**stamp, "p_m": p, "q_wxyz": q, "v_m_s": v, "bias_gyro_rad_s": bg,
                               "bias_accel_m_s2": ba}).encode()
        assert json.loads(truth)["q_wxyz"] == q  # exact: float repr round-trips
        for with_q, with_cov in ((True, True), (False, False), (True, False)):
            values = p + (q if with_q else []) + (cov if with_cov else [])
            est = (rows.estimate_template('fu"s%ed', with_q, with_cov) % (t, sec, nsec, *values)).encode()
            assert est == DUMPS({**stamp, "name": 'fu"s%ed', "p_m": p, "q_wxyz": q if with_q else None,
                                 "cov_p": cov if with_cov else None}).encode()
        assert rows.pose(p, q) == DUMPS(pose_json(p, q)).encode()
        assert rows.pose(p, None) == DUMPS(pose_json(p, None)).encode()
        assert rows.transform(t, "room", "body", p, q) == DUMPS(transform_msg(t, "room", "body", p, None, q)).encode()
        assert rows.pose_in_frame(t, rows.pose(p, q)) == DUMPS(
            {"timestamp": time_json(t), "frame_id": "room", "pose": pose_json(p, q)}).encode()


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
