"""2-D rigid alignment and the PDR-only figure on the real smartphone walks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tools.real_pdr_eval import HEADLINE_METHOD, evaluate_indoor_competition, rigid_align_2d, score_trace

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
COMPETITION = DATA / "indoor-location-competition-20"


def rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_rigid_alignment_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-20, 20, size=(rng.integers(3, 30), 2))
        a = rng.uniform(-np.pi, np.pi)
        t = rng.uniform(-50, 50, size=2)
        R, t_est = rigid_align_2d(x, x @ rot(a).T + t)
        np.testing.assert_allclose(R, rot(a), atol=1e-12)
        np.testing.assert_allclose(t_est, t, atol=1e-10)


def test_rigid_alignment_is_least_squares_and_never_reflects():
    rng = np.random.default_rng(1)
    x = rng.uniform(-5, 5, size=(12, 2))
    y = x @ rot(0.7).T + [3.0, -1.0] + 0.3 * rng.standard_normal((12, 2))
    R, t = rigid_align_2d(x, y)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    cost = lambda R_, t_: np.sum((x @ R_.T + t_ - y) ** 2)
    best = cost(R, t)
    for da in (-1e-3, 1e-3):  # any other rotation (with its best translation) costs more
        R2 = rot(np.arctan2(R[1, 0], R[0, 0]) + da)
        assert cost(R2, y.mean(0) - x.mean(0) @ R2.T) > best
    # A mirrored point set must still get a proper rotation, not a reflection.
    R_m, _ = rigid_align_2d(x, x * [-1.0, 1.0])
    assert np.linalg.det(R_m) == pytest.approx(1.0, abs=1e-12)


def test_score_trace_closed_form():
    # The track is the waypoint path rotated by 0.5 rad and shifted: zero error after alignment,
    # distance = 4 + 3 m, and the recovered rotation undoes the 0.5 rad.
    w = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    t_ns = np.array([0, 10, 20], dtype=np.int64) * 1_000_000_000
    track_t = np.array([0, 5, 10, 15, 20], dtype=np.int64) * 1_000_000_000
    track = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [4.0, 1.5], [4.0, 3.0]]) @ rot(0.5).T + [7.0, 1.0]
    f = score_trace(track_t, track, t_ns, w)
    assert f["distance_m"] == pytest.approx(7.0)
    assert f["mean_error_m"] < 1e-12 and f["error_pct"] < 1e-10
    assert f["rotation_deg"] == pytest.approx(-np.degrees(0.5))


@pytest.mark.skipif(not COMPETITION.is_dir(), reason=f"../shared/data not present: {COMPETITION}")
def test_real_smartphone_walks_pdr_figure():
    result = evaluate_indoor_competition(DATA)  # the headline: pendulum + turn term, rotation-vector heading
    assert result["method"] == HEADLINE_METHOD == "pendulum-turn-rv" and len(result["traces"]) == 15
    pct = np.array([f["error_pct"] for f in result["traces"].values()])
    split = np.array([f["split"] for f in result["traces"].values()])
    assert (split == "tune").sum() == 8 and (split[::2] == "tune").all()
    assert np.median(pct) == pytest.approx(result["median_error_pct"])
    assert np.median(pct[split == "test"]) == pytest.approx(result["test_median_error_pct"])
    # One K and one turn coefficient for every trace, from the tune half (c > 0: the term is used).
    ks = np.array(list(result["k_per_trace"].values()))
    assert np.ptp(ks) == 0.0 and 1.0 < ks[0] < 1.4
    assert 0.2 < result["rotation_coef_s_per_rad"] < 0.4
    assert all(f["rotation_coef_s_per_rad"] == result["rotation_coef_s_per_rad"] for f in result["traces"].values())
    # Measured figures (see the report): the target is <= 3 %, not met.
    assert result["median_error_pct"] <= MEASURED_MEDIAN_PCT + 0.05
    assert result["test_median_error_pct"] <= MEASURED_TEST_MEDIAN_PCT + 0.05
    assert result["tune_median_error_pct"] <= MEASURED_TUNE_MEDIAN_PCT + 0.05
    assert np.mean(pct[split == "tune"]) == pytest.approx(MEASURED_TUNE_MEAN_PCT, abs=0.01)
    # Better than session 2's pendulum on the held-out half, walk by walk on average too.
    assert result["test_median_error_pct"] < SESSION2_TEST_MEDIAN_PCT - 1.0
    assert result["mean_error_pct"] < SESSION2_MEAN_PCT - 1.5


@pytest.mark.skipif(not COMPETITION.is_dir(), reason=f"../shared/data not present: {COMPETITION}")
def test_real_walks_previous_weinberg_figure_is_reproduced():
    result = evaluate_indoor_competition(DATA, calibration="leave-one-out")
    assert result["method"] == "weinberg-loo"
    ks = np.array(list(result["k_per_trace"].values()))
    assert np.ptp(ks) < 0.05  # leave-one-out K stays close to one value for this one phone
    assert result["median_error_pct"] == pytest.approx(PREVIOUS_MEDIAN_PCT, abs=0.01)
    assert result["test_median_error_pct"] > MEASURED_TEST_MEDIAN_PCT + 0.5  # the headline is better on the test half


@pytest.mark.skipif(not COMPETITION.is_dir(), reason=f"../shared/data not present: {COMPETITION}")
def test_real_walks_session4_heading_methods_are_reproduced_and_not_better_on_the_tune_half():
    # PCA walking direction and magnetometer-aided gyro heading (session 4): each its own (K, c)
    # from the tune half; neither beats the rotation-vector headline on the tune half, so neither
    # is the headline (the rule of the module docstring).
    for method, (median, tune, test) in SESSION4_MEDIANS_PCT.items():
        result = evaluate_indoor_competition(DATA, method=method)
        assert result["fit_half"] == "tune" and 0.2 < result["rotation_coef_s_per_rad"] < 0.4
        assert (result["median_error_pct"], result["tune_median_error_pct"], result["test_median_error_pct"]) == pytest.approx(
            (median, tune, test), abs=0.01)
        assert result["tune_median_error_pct"] > MEASURED_TUNE_MEDIAN_PCT + 0.1  # the headline's (checked above)
        tune_mean = np.mean([f["error_pct"] for f in result["traces"].values() if f["split"] == "tune"])
        assert tune_mean > MEASURED_TUNE_MEAN_PCT + 0.02  # mag: 3.31 %, only just worse


SESSION4_MEDIANS_PCT = {"pendulum-turn-pca": (5.55, 4.61, 5.63), "pendulum-turn-mag": (4.25, 3.40, 4.45)}  # all / tune / test
MEASURED_MEDIAN_PCT = 4.06  # method "pendulum-turn-rv" (session 3), all 15 walks
MEASURED_TUNE_MEDIAN_PCT = 3.25  # ... the 8 walks of the tune half
MEASURED_TEST_MEDIAN_PCT = 4.24  # ... the 7 walks of the test half
MEASURED_TUNE_MEAN_PCT = 3.28  # ... mean over the tune half
SESSION2_TEST_MEDIAN_PCT = 5.37  # method "pendulum" (session 2), test half
SESSION2_MEAN_PCT = 5.48  # ... mean over the 15 walks
PREVIOUS_MEDIAN_PCT = 5.52  # Weinberg, leave-one-out K (session 1)


@pytest.mark.skipif(not COMPETITION.is_dir(), reason=f"../shared/data not present: {COMPETITION}")
def test_import_a_real_trace(tmp_path):
    from datasets.importers.indoor_competition import import_indoor_competition, read_indoor_competition
    from datasets.recording import read_recording

    src = COMPETITION / "site1" / "F1" / "path_data_files" / "5dd9e7aac5b77e0006b1732b.txt"
    rec = read_recording(import_indoor_competition(src, tmp_path / "rec"))
    trace = read_indoor_competition(src)
    assert len(rec.imu) == len(trace.imu) == 1579  # every TYPE_ACCELEROMETER row (gyro shares its times)
    assert rec.imu.t_ns[0] == 1574559495401 * 1_000_000  # the source clock, ms -> ns
    assert rec.imu_model.rate_hz == pytest.approx(50.0)
    assert len(rec.waypoints) == 7
    np.testing.assert_allclose(rec.waypoints.p_m[0, :2], [81.317215, 93.31349])
    # At the start the phone lies nearly flat: |a| close to g, mostly along +z.
    a0 = rec.imu.accel_m_s2[:25].mean(axis=0)
    assert 9.0 < np.linalg.norm(a0) < 10.6 and a0[2] > 9.0
