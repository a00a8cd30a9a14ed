"""vlp on the project simulator (datasets.sim): a short paper-static recording (Section 5.3)."""
from __future__ import annotations

import numpy as np
import pytest

sim = pytest.importorskip("datasets.sim", reason="the project simulator (datasets/sim) is not in this build")
from datasets.frames import rotation_from_wxyz  # noqa: E402
from datasets.recording import read_recording  # noqa: E402
from vlp.config import VlpConfig  # noqa: E402
from vlp.estimator import VlpEstimator  # noqa: E402


@pytest.fixture(scope="module")
def paper_static(tmp_path_factory):
    path = sim.simulate("paper-static", tmp_path_factory.mktemp("sim") / "paper-static", seed=1, duration_s=1.2)
    return read_recording(path)


def run(rec, **cfg):
    est = VlpEstimator(rec.room, rec.camera, VlpConfig(ranging="calibration_free", **cfg))
    out = [(i, est.push(int(rec.frames.t_ns[i]), rec.frames.load(i))) for i in range(len(rec.frames))]
    return est, [(i, r) for i, r in out if r is not None]


def test_amplitudes_match_the_simulators_truth_and_timing_correction_halves_the_noise(paper_static):
    rec = paper_static
    world = sim.World(sim.load_scenario("paper-static"))
    p = rec.groundtruth.p_m[0]
    R = rotation_from_wxyz(rec.groundtruth.q_wxyz[0]).as_matrix()
    noise = {}
    for tc in (False, True):
        est, results = run(rec, timing_correction=tc, hop=5)
        assert [j for j, _ in results] == [49, 54, 59]
        i, r = results[0]
        t = rec.frames.t_ns
        row_ns = int(round(np.mean(est.pixels_px[:, 1]) * 7e-6 * 1e9))  # rolling shutter, 7 us per row
        assert r.t_ns == (int(t[0]) + int(t[49])) // 2 + 1_000_000 + row_ns
        truth = np.array([sim.true_amplitudes(world, R, p, (c0, r0, 32, 32))[:4]
                          for (r0, _), (c0, _) in zip(est.layout.rows, est.layout.cols)])
        ratio = r.amplitudes / truth  # one common scale (DN normalisation, exposure) if all is right
        assert np.abs(ratio / ratio.mean() - 1).max() < 0.3  # measured 0.21 (plain), 0.11 (corrected)
        assert ratio[:, 0].std() / ratio[:, 0].mean() < 0.05  # the strong LED: measured 0.8 %, 2.8 %
        noise[tc] = float(np.mean(r.amplitude_sigma))
    # 0.22 ms frame jitter spreads LED 0 over every bin; correcting it: 0.0050 -> 0.0023 (LED 0)
    assert noise[True] < 0.7 * noise[False]


def test_estimates_are_produced_with_their_covariances(paper_static):
    _, results = run(paper_static, method="paper", hop=2)
    r = results[-1][1]
    assert r.floor is not None and r.amplitudes.shape == (9, 4) and np.all(np.isfinite(r.amplitude_sigma))
    poses = [x for _, x in results if x.p_m is not None]
    assert poses, "no PnP solution on the simulated recording"
    for x in poses:
        assert 0.0 < x.p_m[2] < 2.6 and np.all(np.linalg.eigvalsh(x.cov) > 0)
