"""One AHRS pass for the replay's `pdr` estimator and the `fused` filter (issue 6, replay speed).

``replay`` runs ``run_pdr`` from the first fix once (``tools.pipeline._first_fix_pdr``) and hands
it to ``run_pdr_fused(pdr_run=...)``: its attitude serves the filter's tilt check and, when the
earliest fix passes it, it is the filter's start run.  The estimates must equal the old path
(``run_pdr_fused`` without ``pdr_run``, then its own ``run_pdr`` for the `pdr` estimator) bit for
bit, including when the first fix fails the tilt check or is not the earliest.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from datasets.recording import read_recording
from datasets.sim import simulate
from fusion.pdr_filter import run_pdr_fused
from pdr.tracker import run_pdr
from tools.pipeline import ReplayConfig, _first_fix_pdr, _pdr_start, held_to_imu_end, replay, tracker_vlp_config

# nominal fixtures (not the simulated ones): the joint fit's chi-square test is off, else too few fixes
CONFIG = ReplayConfig(estimators=("fused", "vlp", "pdr"),
                      vlp=replace(tracker_vlp_config(), ranging="nominal", joint_max_chi2_reduced=None))


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    root = simulate("paper-walk", tmp_path_factory.mktemp("ahrs") / "walk", seed=4, duration_s=3.0)
    rec = read_recording(root)
    return rec, replay(rec, CONFIG)


def _equal(a, b) -> None:
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.p_m, b.p_m)
    np.testing.assert_array_equal(a.q_wxyz, b.q_wxyz)


def _old_path(rec, fixes):
    fused = run_pdr_fused(rec.imu, fixes, CONFIG.pdr, CONFIG.pdr_filter)
    start_p, start_yaw = _pdr_start(rec, fixes, [])
    return fused, run_pdr(rec.imu, start_p, start_yaw, CONFIG.pdr)


def test_replay_estimates_equal_the_unshared_path(replayed):
    rec, result = replayed
    fixes = result.measurements
    assert len(fixes) >= 5
    fused, pdr = _old_path(rec, fixes)
    assert fused.logs[0].t_ns == fixes[0].t_ns  # the earliest fix started the filter: the shared run did
    _equal(result.trajectories["fused"], fused.trajectory)
    _equal(result.trajectories["pdr"], held_to_imu_end(pdr, rec.imu.t_ns))
    assert [(log.t_ns, log.nis, log.accepted, log.reason) for log in result.fused.logs] == \
        [(log.t_ns, log.nis, log.accepted, log.reason) for log in fused.logs]


def _tilted(fix, deg: float):
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("x", deg, degrees=True).as_matrix() @ fix.R_world_from_body
    return replace(fix, R_world_from_body=R)


def test_shared_run_equals_own_runs_when_the_first_fix_fails_the_tilt_check(replayed):
    rec, result = replayed
    fixes = list(result.measurements)
    fixes[0] = _tilted(fixes[0], 35.0)  # fails the 20 deg tilt check: the filter starts at the second fix
    shared = _first_fix_pdr(rec, fixes, CONFIG)
    fused, pdr = _old_path(rec, fixes)
    new = run_pdr_fused(rec.imu, fixes, CONFIG.pdr, CONFIG.pdr_filter, pdr_run=shared)
    assert new.logs[0].t_ns == fixes[1].t_ns  # (the tilted first fix was skipped)
    _equal(new.trajectory, fused.trajectory)
    _equal(shared.trajectory, pdr.trajectory)


def test_no_shared_run_unless_the_first_fix_is_the_earliest(replayed):
    rec, result = replayed
    fixes = list(result.measurements)
    assert _first_fix_pdr(rec, [fixes[1], fixes[0]] + fixes[2:], CONFIG) is None
    assert _first_fix_pdr(rec, [], CONFIG) is None
