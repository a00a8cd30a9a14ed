"""Evaluation metrics (tools/evaluation/metrics.py) against values computed independently here."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import GroundTruth, Recording, Trajectory, Waypoints, ImuData, ImuModel
from tools.evaluation.metrics import (
    EvalConfig,
    EvaluationError,
    coverage,
    error_stats,
    evaluate_run,
    interpolate_rotations,
    rpe_m_per_m,
)

NS = 1_000_000_000
T0 = 5 * NS  # recording clock does not start at 0


def _q_wxyz(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[:, [3, 0, 1, 2]]


def _linear_truth(duration_s: float = 10.0, rate_hz: float = 100.0, yaw_deg=None):
    """Truth moving at constant velocity (linear interpolation is then exact)."""
    t = T0 + np.arange(int(duration_s * rate_hz) + 1, dtype=np.int64) * int(NS / rate_hz)
    s = (t - T0) / NS
    p = np.column_stack([0.5 + 0.3 * s, 1.0 + 0.2 * s, np.full_like(s, 1.4)])
    yaw = np.full_like(s, 30.0) if yaw_deg is None else yaw_deg(s)
    rot = Rotation.from_euler("ZXY", np.column_stack([yaw, np.full_like(s, 4.0), np.full_like(s, -3.0)]), degrees=True)
    zeros = np.zeros_like(p)
    return GroundTruth(t, p, _q_wxyz(rot), zeros, zeros, zeros)


def _truth_at(t_ns: np.ndarray) -> np.ndarray:
    s = (t_ns - T0) / NS
    return np.column_stack([0.5 + 0.3 * s, 1.0 + 0.2 * s, np.full_like(s, 1.4)])


def _stat(values) -> dict:
    a = np.abs(np.asarray(values, dtype=float))
    return {"p50": np.percentile(a, 50), "p90": np.percentile(a, 90), "rmse": np.sqrt(np.mean(a * a)), "max": a.max()}


def _assert_stats(got: dict, expected: dict, atol: float = 1e-9) -> None:
    assert set(got) == {"p50", "p90", "rmse", "max"}
    for key in got:
        assert got[key] == pytest.approx(expected[key], abs=atol), key


def test_constant_offset_dense_truth_exact_values():
    gt = _linear_truth()
    # Estimates between truth samples (3.3 ms off the 10 ms grid), some outside the span.
    t_est = T0 - NS + np.arange(130, dtype=np.int64) * 100_000_000 + 3_300_000
    offset = np.array([0.3, -0.4, 0.12])
    p_est = _truth_at(t_est) + offset
    rot_true = Rotation.from_euler("ZXY", [30.0, 4.0, -3.0], degrees=True)
    q_est = np.tile(rot_true.as_quat()[[3, 0, 1, 2]], (len(t_est), 1))
    traj = Trajectory("fused", t_est, p_est, q_est)
    doc = evaluate_run(gt, {"fused": traj}, recording_name="lin")
    e = doc["estimators"]["fused"]
    inside = (t_est >= gt.t_ns[0]) & (t_est <= gt.t_ns[-1])
    assert doc["recording"] == "lin"
    assert e["count"] == int(inside.sum()) == 100
    for i, axis in enumerate("xyz"):
        _assert_stats(e["position_m"][axis], _stat([offset[i]] * 3))
    _assert_stats(e["position_m"]["horizontal"], _stat([0.5]))
    _assert_stats(e["position_m"]["3d"], _stat([np.linalg.norm(offset)]))
    assert e["ape_rmse_m"] == pytest.approx(np.linalg.norm(offset), abs=1e-9)
    assert e["rpe_m_per_m"] == pytest.approx(0.0, abs=1e-9)
    for key in ("yaw", "pitch", "roll", "total"):
        _assert_stats(e["attitude_deg"][key], _stat([0.0]), atol=1e-6)
    # Coverage by hand: estimate intervals (all 100 ms, no gap) clipped to the 10 s truth span:
    # the first estimate inside is at +3.3 ms, the one before it at -96.7 ms, the last at 9.9033 s,
    # the next at 10.0033 s, so the whole span is covered.
    assert e["coverage"] == pytest.approx(1.0, abs=1e-12)


def test_known_yaw_error_and_total_angle():
    gt = _linear_truth(yaw_deg=lambda s: 10.0 + 20.0 * s)  # yaw turns at 20 deg/s
    t_est = gt.t_ns[5:-5:7] + 1_234_567
    s = (t_est - T0) / NS
    delta = 7.5
    rot_true = Rotation.from_euler("ZXY", np.column_stack([10.0 + 20.0 * s, np.full_like(s, 4.0), np.full_like(s, -3.0)]), degrees=True)
    # Rz(delta) R_true = Rz(yaw + delta) Rx(pitch) Ry(roll): a pure yaw error of delta.
    rot_est = Rotation.from_euler("z", delta, degrees=True) * rot_true
    traj = Trajectory("fused", t_est, _truth_at(t_est), _q_wxyz(rot_est))
    e = evaluate_run(gt, {"fused": traj})["estimators"]["fused"]
    _assert_stats(e["attitude_deg"]["yaw"], _stat([delta]), atol=1e-6)
    _assert_stats(e["attitude_deg"]["pitch"], _stat([0.0]), atol=1e-6)
    _assert_stats(e["attitude_deg"]["roll"], _stat([0.0]), atol=1e-6)
    # |Log(R_true^T Rz(d) R_true)| = d for any R_true.
    _assert_stats(e["attitude_deg"]["total"], _stat([delta]), atol=1e-6)
    _assert_stats(e["position_m"]["3d"], _stat([0.0]), atol=1e-9)


def test_yaw_error_wraps_at_180_degrees():
    # Truth yaw sits near +-180 deg; the estimate is on the other side of the cut.
    true_yaw = np.array([179.0, -179.5, 178.0, -170.0])
    est_yaw = np.array([-179.0, 179.5, -177.0, 175.0])
    expected = np.array([2.0, -1.0, 5.0, -15.0])  # wrap(est - true) in (-180, 180]
    t = T0 + np.arange(4, dtype=np.int64) * NS
    p = np.zeros((4, 3))
    q_true = _q_wxyz(Rotation.from_euler("ZXY", np.column_stack([true_yaw, np.zeros(4), np.zeros(4)]), degrees=True))
    q_est = _q_wxyz(Rotation.from_euler("ZXY", np.column_stack([est_yaw, np.zeros(4), np.zeros(4)]), degrees=True))
    # Truth given as a trajectory sampled at the estimate times: no interpolation in between.
    truth = Trajectory("gt", t, p, q_true)
    e = evaluate_run(truth, {"est": Trajectory("est", t, p, q_est)})["estimators"]["est"]
    _assert_stats(e["attitude_deg"]["yaw"], _stat(expected), atol=1e-7)
    _assert_stats(e["attitude_deg"]["total"], _stat(expected), atol=1e-7)
    assert e["attitude_deg"]["yaw"]["max"] == pytest.approx(15.0, abs=1e-7)  # not 345


def test_seeded_noise_statistics_match_numpy():
    rng = np.random.default_rng(42)
    gt = _linear_truth()
    t_est = gt.t_ns[::4]
    noise = rng.normal(0.0, [0.05, 0.08, 0.02], (len(t_est), 3))
    traj = Trajectory("vlp", t_est, _truth_at(t_est) + noise, None)
    e = evaluate_run(gt, {"vlp": traj})["estimators"]["vlp"]
    assert "attitude_deg" not in e  # position-only estimator
    for i, axis in enumerate("xyz"):
        _assert_stats(e["position_m"][axis], _stat(noise[:, i]))
    _assert_stats(e["position_m"]["horizontal"], _stat(np.hypot(noise[:, 0], noise[:, 1])))
    _assert_stats(e["position_m"]["3d"], _stat(np.linalg.norm(noise, axis=1)))
    assert e["ape_rmse_m"] == pytest.approx(np.sqrt(np.mean(np.sum(noise**2, axis=1))), abs=1e-12)
    assert e["count"] == len(t_est)


def test_metrics_document_shape_is_exact_and_json_safe():
    gt = _linear_truth()
    t_est = gt.t_ns[::10]
    q = gt.q_wxyz[::10]
    doc = evaluate_run(gt, {"fused": Trajectory("fused", t_est, _truth_at(t_est), q),
                            "pdr": Trajectory("pdr", t_est, _truth_at(t_est) + 0.1, None)}, recording_name="r")
    assert set(doc) == {"recording", "estimators"}
    assert set(doc["estimators"]) == {"fused", "pdr"}
    stats = {"p50", "p90", "rmse", "max"}
    for name, e in doc["estimators"].items():
        want = {"count", "coverage", "position_m", "ape_rmse_m", "rpe_m_per_m"} | ({"attitude_deg"} if name == "fused" else set())
        assert set(e) == want
        assert isinstance(e["count"], int) and isinstance(e["coverage"], float)
        assert set(e["position_m"]) == {"x", "y", "z", "horizontal", "3d"}
        assert all(set(v) == stats and all(isinstance(x, float) for x in v.values()) for v in e["position_m"].values())
        if name == "fused":
            assert set(e["attitude_deg"]) == {"yaw", "pitch", "roll", "total"}
    json.dumps(doc, allow_nan=False)  # never NaN


def test_slerp_midpoint_is_exact_for_constant_rate():
    t = np.array([0, 2 * NS], dtype=np.int64)
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    r0 = Rotation.from_euler("ZXY", [40.0, 10.0, -20.0], degrees=True)
    r1 = r0 * Rotation.from_rotvec(axis * np.radians(60.0))
    q = _q_wxyz(Rotation.concatenate([r0, r1]))
    R = interpolate_rotations(t, q, np.array([NS // 2, NS], dtype=np.int64))
    for frac, Ri in zip((0.25, 0.5), R):
        expected = (r0 * Rotation.from_rotvec(axis * np.radians(60.0 * frac))).as_matrix()
        np.testing.assert_allclose(Ri, expected, atol=1e-12)


def test_coverage_counts_only_gap_free_intervals():
    # Estimates every 100 ms over [0, 10] s except a hole (5.0, 6.0) s; truth spans [1, 9] s.
    t = np.concatenate([np.arange(0, 51), np.arange(60, 101)]).astype(np.int64) * 100_000_000
    # Median period 100 ms: the 1 s step is a gap; covered = [1, 5] + [6, 9] = 7 s of 8 s.
    assert coverage(t, 1 * NS, 9 * NS) == pytest.approx(7.0 / 8.0, abs=1e-12)
    # With gap_factor 20 the hole is bridged: full coverage.
    assert coverage(t, 1 * NS, 9 * NS, gap_factor=20.0) == pytest.approx(1.0, abs=1e-12)
    # Estimates only in the second half of the span.
    assert coverage(t[t >= 5 * NS], 0, 10 * NS) == pytest.approx(0.4, abs=1e-12)  # [6, 10]
    assert coverage(t[:1], 0, 10 * NS) == 0.0


def test_rpe_closed_forms():
    s = np.linspace(0.0, 10.0, 1001)  # 1 cm steps along a straight line (not on the 1 m grid)
    p_true = np.column_stack([s * 0.8, s * 0.6, np.zeros_like(s)]) + 0.00123
    # Scale error 1.1 about a point: displacement error = 0.1 x travelled on a straight path.
    assert rpe_m_per_m(p_true, 1.1 * p_true, 1.0) == pytest.approx(0.1, abs=1e-9)
    # Constant offset: no drift.
    assert rpe_m_per_m(p_true, p_true + [1.0, -2.0, 0.5], 1.0) == pytest.approx(0.0, abs=1e-12)
    # Truth travels less than delta: undefined (None, omitted from metrics.json).
    assert rpe_m_per_m(p_true[:50], p_true[:50], 1.0) is None
    # Independent brute force on a curved path with noise.
    rng = np.random.default_rng(7)
    ang = np.linspace(0, 3, 300)
    curve = np.column_stack([2 * np.cos(ang), 2 * np.sin(ang), 0.1 * ang])
    est = curve + rng.normal(0, 0.03, curve.shape)
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    ratios = []
    for k in range(len(cum)):
        later = np.nonzero(cum - cum[k] >= 1.5)[0]
        later = later[later > k]
        if len(later):
            j = later[0]
            ratios.append(np.linalg.norm((est[j] - est[k]) - (curve[j] - curve[k])) / (cum[j] - cum[k]))
    assert rpe_m_per_m(curve, est, 1.5) == pytest.approx(np.mean(ratios), rel=1e-12)


def test_waypoint_truth_interpolates_the_estimate():
    # Estimate: constant velocity at 20 Hz with a gap (4.0, 6.0) s; waypoints sparse, z unknown.
    t_est = np.concatenate([np.arange(0, 81), np.arange(120, 201)]).astype(np.int64) * 50_000_000 + T0
    s = (t_est - T0) / NS
    p_est = np.column_stack([1.0 + 0.5 * s, 2.0 - 0.25 * s, np.full_like(s, 1.3)])
    q_est = np.tile([1.0, 0.0, 0.0, 0.0], (len(t_est), 1))
    t_wp = T0 + np.array([-1.0, 0.77, 2.5, 5.0, 7.31, 9.99, 12.0]) * NS
    t_wp = t_wp.astype(np.int64)
    sw = (t_wp - T0) / NS
    err_xy = np.array([[0.1, -0.2], [0.05, 0.0], [-0.3, 0.4], [0.7, -0.9], [0.2, 0.2], [0.0, -0.1], [5.0, 5.0]])
    p_wp = np.column_stack([1.0 + 0.5 * sw - err_xy[:, 0], 2.0 - 0.25 * sw - err_xy[:, 1], np.full(7, np.nan)])
    imu = ImuData(np.array([T0, T0 + NS]), np.zeros((2, 3)), np.zeros((2, 3)))
    rec = Recording(None, ImuModel(100.0, 0.0, 0.0, 0.0, 0.0), imu, waypoints=Waypoints(t_wp, p_wp))
    e = evaluate_run(rec, {"fused": Trajectory("fused", t_est, p_est, q_est)}, recording_name="walk")["estimators"]["fused"]
    # Scored: inside the estimate's span [0, 10] s -> waypoints 1 to 5; waypoint 3 (5.0 s) sits in
    # the estimate's gap, bridged by the interpolation (exact here: constant velocity).
    scored = err_xy[1:6]
    assert e["count"] == 5
    assert "attitude_deg" not in e  # position-only truth
    assert set(e["position_m"]) == {"x", "y", "horizontal"}  # truth z unknown: z and 3d omitted
    _assert_stats(e["position_m"]["x"], _stat(scored[:, 0]), atol=1e-9)
    _assert_stats(e["position_m"]["y"], _stat(scored[:, 1]), atol=1e-9)
    horiz = np.hypot(scored[:, 0], scored[:, 1])
    _assert_stats(e["position_m"]["horizontal"], _stat(horiz), atol=1e-9)
    assert e["ape_rmse_m"] == pytest.approx(np.sqrt(np.mean(horiz**2)), abs=1e-9)
    # Coverage over the waypoint span [-1, 12] s: covered [0, 4] + [6, 10] = 8 of 13 s.
    assert e["coverage"] == pytest.approx(8.0 / 13.0, abs=1e-12)


def test_waypoints_with_known_z_give_3d():
    t_est = T0 + np.arange(0, 101, dtype=np.int64) * 100_000_000
    p_est = np.column_stack([np.linspace(0, 5, 101), np.zeros(101), np.full(101, 1.0)])
    t_wp = T0 + np.array([1, 4, 9], dtype=np.int64) * NS
    p_wp = np.column_stack([np.array([0.5, 2.0, 4.5]) + [0.1, 0.0, -0.2], np.zeros(3), [0.9, np.nan, 1.3]])
    e = evaluate_run(Waypoints(t_wp, p_wp), {"pdr": Trajectory("pdr", t_est, p_est)})["estimators"]["pdr"]
    _assert_stats(e["position_m"]["z"], _stat([0.1, -0.3]))  # only the two waypoints with a z
    _assert_stats(e["position_m"]["3d"], _stat([np.hypot(0.1, 0.1), np.hypot(0.2, 0.3)]))
    assert e["ape_rmse_m"] == pytest.approx(np.sqrt((0.02 + 0.13) / 2), abs=1e-12)


def test_unscorable_inputs_raise_clear_errors():
    gt = _linear_truth(duration_s=1.0)
    late = gt.t_ns[-1] + NS + np.arange(5, dtype=np.int64) * NS
    with pytest.raises(EvaluationError, match="'late'.*no estimate"):
        evaluate_run(gt, {"late": Trajectory("late", late, np.zeros((5, 3)))})
    with pytest.raises(EvaluationError, match="no estimator"):
        evaluate_run(gt, {})
    with pytest.raises(EvaluationError, match="two samples"):
        evaluate_run(Waypoints(np.array([T0]), np.zeros((1, 3))), {"a": Trajectory("a", late, np.zeros((5, 3)))})
    with pytest.raises(EvaluationError, match="no errors"):
        error_stats(np.array([]))
    with pytest.raises(ConfigError):
        EvalConfig(gap_factor=1.0)
    with pytest.raises(ConfigError):
        EvalConfig(rpe_delta_m=0.0)


def test_skip_unscorable_leaves_the_estimator_out_with_its_reason():
    from tools.evaluation.metrics import evaluate_run_detailed

    gt = _linear_truth(duration_s=2.0)
    good = Trajectory("vlp", gt.t_ns[::10], _truth_at(gt.t_ns[::10]) + [0.1, 0.0, 0.0])
    late = Trajectory("pdr", gt.t_ns[-1] + NS + np.arange(3, dtype=np.int64) * NS, np.zeros((3, 3)))
    ev = evaluate_run_detailed(gt, {"vlp": good, "pdr": late}, skip_unscorable=True)
    assert list(ev.metrics["estimators"]) == ["vlp"] and list(ev.errors) == ["vlp"]
    assert "no estimate can be scored" in ev.skipped["pdr"]
    assert ev.metrics["estimators"]["vlp"]["position_m"]["x"]["max"] == pytest.approx(0.1, abs=1e-12)
    with pytest.raises(EvaluationError, match="no estimator could be scored"):
        evaluate_run_detailed(gt, {"pdr": late}, skip_unscorable=True)


def test_nees_horizontal_is_present_only_with_a_covariance_and_has_the_closed_form():
    """Errors (0.1, 0) and (0, 0.2) m against diag(0.01, 0.04) m^2: NEES 1 and 1 exactly; a
    conservative covariance (x4) gives 0.25; without cov_p the key is absent."""
    gt = _linear_truth()
    t_est = gt.t_ns[::10]
    m = len(t_est)
    offset = np.zeros((m, 3))
    offset[0::2, 0] = 0.1
    offset[1::2, 1] = 0.2
    cov = np.tile(np.diag([0.01, 0.04, 0.01]), (m, 1, 1))
    doc = evaluate_run(gt, {"fused": Trajectory("fused", t_est, _truth_at(t_est) + offset, None, cov),
                            "wide": Trajectory("wide", t_est, _truth_at(t_est) + offset, None, 4 * cov),
                            "pdr": Trajectory("pdr", t_est, _truth_at(t_est) + offset, None)}, recording_name="r")
    n = doc["estimators"]["fused"]["nees_horizontal"]
    assert n["mean"] == pytest.approx(1.0, rel=1e-9) and n["median"] == pytest.approx(1.0, rel=1e-9)
    assert n["inside_95"] == 1.0  # chi2(2) 95 % interval [0.0506, 7.38]
    w = doc["estimators"]["wide"]["nees_horizontal"]
    assert w["mean"] == pytest.approx(0.25, rel=1e-9) and w["inside_95"] == 1.0
    assert "nees_horizontal" not in doc["estimators"]["pdr"]
    cov_bad = cov.copy()
    cov_bad[:, 1, 1] = 0.0  # singular: no pair scored, key absent
    doc = evaluate_run(gt, {"fused": Trajectory("fused", t_est, _truth_at(t_est) + offset, None, cov_bad)},
                       recording_name="r")
    assert "nees_horizontal" not in doc["estimators"]["fused"]
