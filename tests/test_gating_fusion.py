"""``vlp.gated.run_gated_fusion``: VLP and the ESKF in one loop, the filter feeding the gate."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from vlp.config import VlpConfig
from vlp.gated import GatingConfig, _History, run_gated_fusion


def test_history_interpolates_and_refuses_unsure_or_outside_poses():
    h = _History(max_sigma_m=0.5, bounds_m=np.array([[0.0, 0.0], [4.0, 4.0]]))
    assert h(5) is None
    R0 = np.eye(3)
    R1 = Rotation.from_rotvec([0, 0, 0.2]).as_matrix()
    h.add(1_000_000_000, np.array([1.0, 1.0, 1.0]), R0, np.eye(3) * 0.01)
    h.add(1_100_000_000, np.array([2.0, 1.0, 1.0]), R1, np.eye(3) * 0.01)
    p, R = h(1_025_000_000)
    np.testing.assert_allclose(p, [1.25, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(R).as_rotvec(), [0, 0, 0.05], atol=1e-12)
    h.add(1_200_000_000, np.array([2.0, 1.0, 1.0]), R1, np.eye(3) * 1.0)  # sigma 1.4 m: unsure
    assert h(1_200_000_000) is None
    h.add(1_300_000_000, np.array([5.0, 1.0, 1.0]), R1, np.eye(3) * 0.01)  # off the floor
    assert h(1_300_000_000) is None


def test_gating_config_is_validated():
    with pytest.raises(ConfigError):
        GatingConfig(n_select=3)
    with pytest.raises(ConfigError):
        GatingConfig(candidate_layout="hexagon:7")
    with pytest.raises(ConfigError):
        GatingConfig(detrend_order=5)


def test_run_gated_fusion_on_a_short_recording(tmp_path):
    from datasets.recording import read_recording
    from datasets.sim import simulate

    rec = read_recording(simulate("paper-walk", tmp_path / "pw", seed=2, duration_s=2.4))
    vcfg = VlpConfig(hop=10)
    run = run_gated_fusion(rec, rec.room, vcfg, None, GatingConfig())
    n_frames = len(rec.frames)
    assert len(run.results) == len(run.logs) == 1 + (n_frames - 50) // 10
    # every log holds a reason for each gated pair and nothing else
    for log in run.logs:
        assert np.array_equal(log.gated, log.reason != "")
        assert log.gated.shape == (9, 4)
    # before the first fix there is no prediction; the fused trajectory starts at that fix's
    # arrival and then follows every IMU sample
    assert run.logs[0].predicted_fraction is None
    assert run.n_fixes >= 1
    t_imu = np.asarray(rec.imu.t_ns)
    first = next(r for r in run.results if r.measurement is not None)
    k0 = int(np.searchsorted(t_imu, max(first.arrival_t_ns, first.t_ns)))
    np.testing.assert_array_equal(run.fused.t_ns, t_imu[k0:])
    assert np.all(np.isfinite(run.fused.p_m))
    assert len(run.vlp.t_ns) == sum(r.accepted and r.p_m is not None for r in run.results)
