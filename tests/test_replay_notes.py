"""What `refrec replay` tells the user about its PDR-only estimator (``tools.pipeline.replay`` notes)."""
from __future__ import annotations

import numpy as np
from test_live_pdr import walk

from datasets.records import ImuData, ImuModel, Recording, VlpFixes
from tools.pipeline import ReplayConfig, replay

IMU_MODEL = ImuModel(200.0, 1.2e-4, 2.0e-5, 1.6e-3, 3.0e-4)


def _recording(imu: ImuData) -> Recording:
    t_fix = imu.t_ns[::200]  # 1 Hz position fixes
    fixes = VlpFixes(t_fix, np.tile([1.0, 2.0, 0.3], (len(t_fix), 1)), np.full((len(t_fix), 3), 0.1))
    return Recording(None, IMU_MODEL, imu, vlp=fixes)


def _no_step_notes(res) -> list[str]:
    return [n for n in res.notes if n.startswith("pdr: no step detected")]


def test_a_still_imu_is_named_in_the_notes_and_its_track_stands():
    """20 s of a phone at rest (or a cart's smooth ride): no step, one note with the IMU's span,
    the PDR-only track at the first fix from start to end."""
    rng = np.random.default_rng(5)
    n = 4000
    t = 1_000_000_000 + 5_000_000 * np.arange(n, dtype=np.int64)
    imu = ImuData(t, rng.normal(0, 0.002, (n, 3)), rng.normal([0, 0, 9.81], 0.01, (n, 3)))
    res = replay(_recording(imu), ReplayConfig(estimators=("pdr",)))
    assert _no_step_notes(res) == ["pdr: no step detected in 20.0 s of IMU (a cart, or a phone at rest?): "
                                   "the PDR-only track stands at its start"]
    traj = res.trajectories["pdr"]
    assert len(traj) == 2 and traj.t_ns[-1] == t[-1]
    np.testing.assert_allclose(traj.p_m, [[1.0, 2.0, 0.3]] * 2)


def test_a_walk_has_no_such_note():
    imu, _, _ = walk("smooth")
    res = replay(_recording(imu), ReplayConfig(estimators=("pdr",)))
    assert _no_step_notes(res) == []
    assert len(res.trajectories["pdr"]) > 10  # the start, then one row per step (9 m walked)
