"""docs/python-api.md runs as written: every ```python block, in order, in one namespace, in a
temp directory (later blocks use the names of earlier ones); each prints the ```text block that
follows it in the guide (exactly, but for a last printed digit: ``same_printout``); and what the
blocks print or leave behind is checked against figures computed here independently.

A block that raises fails the tests (the fixture runs them without catching anything).  The
block whose first line is ``# needs ../shared`` (the real cart run) runs only when
``../shared/data/ob-gins-vlp`` sits beside the repository, else its test is skipped with the
reason, as the other real-data tests do (tests/test_fusion_real.py).
"""
from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "python-api.md"
CART_DIR = ROOT.parent / "shared" / "data" / "ob-gins-vlp" / "1203"
SHARED_MARK = "# needs ../shared"

_BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*\n(?:\s*^```text[ \t]*\n(.*?)^```[ \t]*$)?",
                    re.DOTALL | re.MULTILINE)


def guide_blocks(text: str) -> list[tuple[str, str | None]]:
    """(source, the output block that follows it or None) of every python block, in order."""
    return [(m.group(1), m.group(2)) for m in _BLOCK.finditer(text)]


def python_blocks(text: str) -> list[str]:
    return [source for source, _ in guide_blocks(text)]


def _run(source: str, name: str, namespace: dict) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(source, name, "exec"), namespace)
    return out.getvalue()


@pytest.fixture(scope="module")
def guide(tmp_path_factory):
    """(namespace, {block index: printed text}, work dir, the shared blocks not yet run); the
    work dir (about 270 MB of frames) is removed after the module's tests."""
    blocks = python_blocks(GUIDE.read_text(encoding="utf-8"))
    work = tmp_path_factory.mktemp("python-api")
    namespace: dict = {"__name__": "python_api_guide"}
    printed: dict[int, str] = {}
    shared: list[tuple[int, str]] = []
    cwd = os.getcwd()
    os.chdir(work)
    try:
        for i, source in enumerate(blocks):
            if source.lstrip().startswith(SHARED_MARK):
                shared.append((i, source))
                continue
            printed[i] = _run(source, f"{GUIDE.name}:block{i}", namespace)
    finally:
        os.chdir(cwd)
    yield namespace, printed, work, shared
    shutil.rmtree(work, ignore_errors=True)


def _lines(printed: dict[int, str]) -> list[str]:
    return [line for i in sorted(printed) for line in printed[i].splitlines()]


def _truth_xy_at(gt, t_ns) -> np.ndarray:
    t = np.asarray(t_ns, dtype=np.int64)
    return np.stack([np.interp(t, gt.t_ns, gt.p_m[:, k]) for k in (0, 1)], axis=1)


def test_the_guide_has_small_blocks_and_one_needs_shared():
    text = GUIDE.read_text(encoding="utf-8")
    blocks = python_blocks(text)
    assert len(blocks) == 10 == text.count("```python")
    assert max(len(b.splitlines()) for b in blocks) <= 25
    assert [b.lstrip().startswith(SHARED_MARK) for b in blocks] == [False] * 9 + [True]
    assert all(output is not None for _, output in guide_blocks(text))


_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def same_printout(got: str, shown: str) -> bool:
    """``got`` reads as ``shown``: the same text between the numbers, the same count of numbers,
    each within one unit of the shown one's last printed decimal (or 1e-6 relative; integers
    exactly but for that): another CPU's
    last-ulp differences in libm or BLAS may flip a rounded digit, nothing more."""
    if _NUMBER.sub("#", got) != _NUMBER.sub("#", shown):
        return False
    a, b = _NUMBER.findall(got), _NUMBER.findall(shown)
    for x, y in zip(a, b):
        digits = len(y.split(".")[1].split("e")[0].split("E")[0]) if "." in y else 0
        if abs(float(x) - float(y)) > max(1e-6 * abs(float(y)), 1.000001 * 10.0 ** -digits if digits else 0.0):
            return False
    return len(a) == len(b)


def test_printout_comparison_allows_a_last_digit_only():
    assert same_printout("NIS 16.5 against 13.8\n", "NIS 16.5 against 13.8\n")
    assert same_printout("NIS 16.4 against 13.8\n", "NIS 16.5 against 13.8\n")  # a rounding flip
    assert not same_printout("NIS 16.3 against 13.8\n", "NIS 16.5 against 13.8\n")
    assert not same_printout("NIS 16.5 against 13.8 m\n", "NIS 16.5 against 13.8\n")
    assert not same_printout("[0.07811087 4.63668406]", "[0.07811087 4.63658406]")
    assert same_printout("[0.07811087 4.63658407]", "[0.07811087 4.63658406]")
    assert not same_printout("11 windows", "12 windows")


def test_every_block_prints_its_output_block(guide):
    _, printed, _, _ = guide
    expected = guide_blocks(GUIDE.read_text(encoding="utf-8"))
    for i, text in printed.items():
        assert same_printout(text, expected[i][1]), f"block {i} printed something else than the guide shows:\n{text}"


def test_simulated_recording_reads_back(guide):
    ns, printed, work, _ = guide
    rec = ns["rec"]
    assert (work / "walk" / "mav0" / "imu0" / "data.csv").is_file()
    assert len(rec.imu) == 1601 and len(rec.frames) == 400 and len(rec.groundtruth) == 1601
    assert rec.imu_model.rate_hz == 200.0 and rec.camera.rate_hz == 50.0
    assert np.all(np.diff(rec.frames.t_ns) == 20_000_000)  # 50 fps on the integer-ns clock
    lines = _lines(printed)
    assert "8.00 s: 1601 IMU samples at 200 Hz, 400 frames at 50 fps, 1601 truth rows" in lines
    assert "error: no-such-walk: not a recording folder (no such directory)" in lines
    # at rest the accelerometer reads the specific force, about +9.81 m/s^2 up
    assert np.linalg.norm(rec.imu.accel_m_s2[0]) == pytest.approx(9.80665, abs=0.1)


def test_pdr_track_is_the_start_plus_its_steps(guide):
    ns, printed, _, _ = guide
    pdr, gt = ns["pdr"], ns["gt"]
    assert len(pdr.log) == 8 and len(pdr.trajectory) == 9
    np.testing.assert_allclose(pdr.trajectory.p_m[0], gt.p_m[0], atol=0)
    end = gt.p_m[0, :2] + pdr.log.displacement_m.sum(axis=0)
    np.testing.assert_allclose(pdr.trajectory.p_m[-1, :2], end, atol=1e-12)
    # forward = (-sin psi, cos psi): each step's displacement points along its heading
    h = pdr.log.heading_rad
    unit = np.stack([-np.sin(h), np.cos(h)], axis=1)
    np.testing.assert_allclose(pdr.log.displacement_m, unit * pdr.log.length_m[:, None], atol=1e-12)
    # the first lane runs towards -x (yaw 90 deg): the first five steps head that way
    assert np.all(np.abs(np.degrees(h[:5]) - 90.0) < 5.0)
    assert ns["yaw0"] == pytest.approx(np.radians(90.2), abs=np.radians(0.1))
    assert np.all((pdr.log.length_m > 0.3) & (pdr.log.length_m < 0.8))


def test_pdr_filter_gates_the_outlier_and_beats_its_fixes(guide):
    ns, printed, _, _ = guide
    fused, fixes, outlier, imu = ns["fused"], ns["fixes"], ns["outlier"], ns["imu"]
    assert len(fixes) == 41
    threshold = chi2.ppf(ns["handheld"].gate_probability, df=2)
    bad = [log for log in fused.logs if not log.accepted]
    assert len(bad) == 1 and bad[0].t_ns == outlier.t_ns and bad[0].reason == "gated"
    assert bad[0].nis > bad[0].threshold == pytest.approx(threshold, rel=1e-12)
    assert sum(log.accepted for log in fused.logs) == 41  # the init fix and the 40 others
    # output at the IMU rate from the first fix on
    assert np.array_equal(fused.trajectory.t_ns, imu.t_ns[imu.t_ns >= fixes[0].t_ns])
    assert f"outlier: NIS {bad[0].nis:.1f} against {threshold:.1f}: gated" in _lines(printed)
    est = ns["metrics"]["estimators"]
    fused_p90 = est["my_fused"]["position_m"]["horizontal"]["p90"]
    fixes_p90 = est["my_fixes"]["position_m"]["horizontal"]["p90"]
    assert fused_p90 < 0.85 * fixes_p90


def test_eskf_gates_the_outlier_and_beats_its_fixes(guide):
    ns, _, _, _ = guide
    eskf, pose_fixes = ns["eskf"], ns["pose_fixes"]
    assert len(pose_fixes) == 81 and len(eskf.logs) == 82
    assert [log.index for log in eskf.logs] == list(range(82))
    last = eskf.logs[-1]
    assert (last.index, last.accepted, last.reason, last.kind) == (81, False, "gate", "position")
    assert last.threshold == pytest.approx(chi2.ppf(0.999, df=3), rel=1e-9)
    assert last.nis > last.threshold
    assert eskf.n_rejected == 1 and eskf.logs[0].reason == "init"
    est = ns["metrics"]["estimators"]
    assert (est["my_eskf"]["position_m"]["horizontal"]["p90"]
            < 0.6 * est["my_pose_fixes"]["position_m"]["horizontal"]["p90"])
    assert est["my_eskf"]["attitude_deg"]["yaw"]["p90"] < est["my_pose_fixes"]["attitude_deg"]["yaw"]["p90"]


def test_calibrated_room_carries_the_fit(guide):
    ns, printed, _, _ = guide
    cal, room, rec = ns["cal"], ns["room"], ns["rec"]
    assert cal.samples > 20
    assert all(led.calibration is None for led in rec.room.leds)
    assert all(led.calibration is not None for led in room.leds)
    np.testing.assert_allclose(room.led_positions_m, rec.room.led_positions_m, atol=0)
    assert cal.preferred_model in ("sech", "lambertian") and ns["vlp_config"].model == "lambertian"


def test_vlp_windows_are_stamped_at_their_centre(guide):
    ns, printed, _, _ = guide
    results, rec, cfg, gt = ns["results"], ns["rec"], ns["vlp_config"], ns["gt"]
    # a result every hop = 10 frames once 50 are in: frames 49, 59, ..., 149
    assert len(results) == (150 - cfg.window_frames) // cfg.hop + 1 == 11
    cam, t = rec.camera, rec.frames.t_ns
    mean_row = float(np.mean(ns["estimator"].pixels_px[:, 1]))
    for k, r in enumerate(results):
        last = cfg.window_frames - 1 + k * cfg.hop
        first = last - cfg.window_frames + 1
        centre = (t[first] + t[last]) / 2 + cam.exposure_s / 2 * 1e9 + mean_row * cam.line_time_s * 1e9
        assert abs(r.t_ns - centre) <= 1
        assert r.arrival_t_ns == pytest.approx(t[last] + (cam.exposure_s + cam.height * cam.line_time_s) * 1e9, abs=1)
        assert (r.measurement is None) == (not r.accepted)
    accepted = [r for r in results if r.accepted]
    assert len(accepted) >= 6
    err = np.linalg.norm(np.array([r.p_m[:2] for r in accepted]) - _truth_xy_at(gt, [r.t_ns for r in accepted]), axis=1)
    assert np.max(err) < 0.4 and np.median(err) < 0.25


def test_replay_logs_what_it_returns(guide):
    ns, printed, work, _ = guide
    replayed, log = ns["replayed"], ns["log"]
    assert set(replayed.trajectories) == {"fused", "vlp", "pdr"} == set(log.trajectories)
    assert (work / "run.mcap").stat().st_size > 0
    n = len(replayed.measurements)
    assert n == len(replayed.trajectories["vlp"]) and n >= 10
    assert f"VLP fixes from cam0: {n}" in replayed.notes
    for name, traj in replayed.trajectories.items():
        np.testing.assert_array_equal(log.trajectories[name].t_ns, traj.t_ns)
        np.testing.assert_array_equal(log.trajectories[name].p_m, traj.p_m)
    assert np.array_equal(log.imu.t_ns, ns["imu"].t_ns)
    assert _lines(printed).count("True") == 1


def test_metrics_have_the_documented_shape_and_values(guide):
    ns, printed, work, _ = guide
    metrics, gt = ns["metrics"], ns["gt"]
    est = metrics["estimators"]
    assert metrics["recording"] == "walk"
    assert set(est) == {"fused", "vlp", "pdr", "my_fixes", "my_fused", "my_pose_fixes", "my_eskf"}
    for name, entry in est.items():
        assert {"count", "coverage", "position_m", "ape_rmse_m"} <= set(entry)
        assert list(entry["position_m"]) == ["x", "y", "z", "horizontal", "3d"]
        assert all(list(s) == ["p50", "p90", "rmse", "max"] for s in entry["position_m"].values())
        assert ("attitude_deg" in entry) == (name != "my_fixes")  # position-only fixes have none
    # the fixes' horizontal errors, computed here from the truth interpolated at their instants
    fixes = ns["fixes"]
    t = np.array([f.t_ns for f in fixes])
    p = np.array([f.p_m for f in fixes])
    h = np.linalg.norm(p[:, :2] - _truth_xy_at(gt, t), axis=1)
    assert est["my_fixes"]["count"] == len(fixes)
    assert est["my_fixes"]["position_m"]["horizontal"]["p90"] == pytest.approx(np.percentile(h, 90), abs=1e-12)
    assert est["my_fixes"]["position_m"]["horizontal"]["rmse"] == pytest.approx(np.sqrt(np.mean(h**2)), abs=1e-12)
    # the filter's track on the truth's span: APE rmse over the 3-D errors
    traj = ns["fused"].trajectory
    keep = traj.t_ns <= gt.t_ns[-1]
    p_true = np.stack([np.interp(traj.t_ns[keep], gt.t_ns, gt.p_m[:, k]) for k in range(3)], axis=1)
    ape = np.sqrt(np.mean(np.sum((traj.p_m[keep] - p_true) ** 2, axis=1)))
    assert est["my_fused"]["count"] == int(keep.sum())
    assert est["my_fused"]["ape_rmse_m"] == pytest.approx(ape, rel=1e-9)
    # the replay's fused track beats its own VLP fixes and PDR
    p90 = {k: est[k]["position_m"]["horizontal"]["p90"] for k in est}
    assert p90["fused"] < 0.6 * p90["vlp"] and p90["fused"] < p90["pdr"]
    # what the block printed, and the files it left
    lines = _lines(printed)
    assert any(line.startswith("my_fused ") and f"p90 {p90['my_fused']:.3f} m" in line for line in lines)
    assert (work / "report" / "metrics.json").is_file() and (work / "report" / "report.html").is_file()
    back = ns["back"]
    np.testing.assert_array_equal(back.t_ns, traj.t_ns)
    np.testing.assert_array_equal(back.p_m, traj.p_m)
    assert f"{len(traj)} rows read back from report/tum/my_fused.tum" in lines


def test_real_cart_run(guide):
    ns, _, work, shared = guide
    if not CART_DIR.is_dir():
        pytest.skip(f"../shared/data not present: {CART_DIR} is missing")
    (i, source), = shared
    cwd = os.getcwd()
    os.chdir(work)
    try:
        text = _run(source, f"{GUIDE.name}:block{i}", ns)
    finally:
        os.chdir(cwd)
    assert text == guide_blocks(GUIDE.read_text(encoding="utf-8"))[i][1]
    scores = ns["cart_scores"]
    assert set(scores) == {"fused", "vlp"}
    assert scores["vlp"]["count"] == 59 and scores["fused"]["count"] == 58
    # docs/real-data.md: fused 0.105 m from the first fix against VLP-only 0.136 m (run C)
    assert scores["fused"]["position_m"]["horizontal"]["p90"] == pytest.approx(0.105, abs=0.003)
    assert scores["vlp"]["position_m"]["horizontal"]["p90"] == pytest.approx(0.136, abs=0.003)
    assert "fused: 58 scored, horizontal p90 0.105 m" in text.splitlines()
