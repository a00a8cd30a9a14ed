"""PDR on walks from the project's simulator (datasets.sim): steps, calibrated lengths, track.

The simulator's hand-held walker bounces once per ``step_length_m`` of path (0.62 m), so a walk
of length D has D / 0.62 steps; its IMU has the paper-walk scenario's noise, biases and scale
errors.  Reference distances for the online Weinberg calibration are the true displacements
between every second step plus 5 cm noise per axis, as a VLP receiver would give.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.sim.imu import simulate_imu
from datasets.sim.scenario import load_scenario
from datasets.sim.walker import WalkConfig, WalkPath
from pdr.config import PdrConfig, StepLengthConfig
from pdr.heading import heading_from_attitude
from pdr.length import StepLengthModel
from pdr.tracker import run_pdr

RECTANGLE = ((0.0, 0.0), (12.0, 0.0), (12.0, 8.0), (0.0, 8.0), (0.0, 1.0))


def simulated_walk(seed: int, turns: str):
    rng = np.random.default_rng(seed)
    cfg = WalkConfig(waypoints_m=RECTANGLE, turns=turns, speed_m_s=1.0 + 0.1 * seed, start_pause_s=2.0, end_pause_s=2.0)
    path = WalkPath(cfg, rng)
    kin = path.kinematics(np.arange(0.0, path.duration_s, 0.01))
    imu_cfg = replace(load_scenario("paper-walk").imu, rate_hz=100.0)
    sim = simulate_imu(kin, imu_cfg, 1_000_000_000, rng)
    return cfg, path, sim, rng


@pytest.mark.parametrize("turns", ["smooth", "stop"])
@pytest.mark.parametrize("seed", [0, 1])
def test_simulated_walk_pdr(seed, turns):
    cfg, path, sim, rng = simulated_walk(seed, turns)
    gt = sim.groundtruth
    n_true = path.length_m / cfg.step_length_m
    assert n_true == pytest.approx(62.9, abs=0.05)

    psi_true = np.unwrap(heading_from_attitude(Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()))
    config = PdrConfig(gyro_bias_from_standing=True)  # the simulated phone stands still at both ends
    first = run_pdr(sim.imu, gt.p_m[0], psi_true[0], config)
    steps = first.steps
    assert abs(len(steps) - n_true) <= 0.02 * n_true

    def p_true(t_ns):
        return np.array([np.interp(t_ns, gt.t_ns, gt.p_m[:, k]) for k in range(2)])

    model = StepLengthModel(StepLengthConfig())
    for i in range(0, len(steps) - 2, 2):
        a, b = int(steps.t_ns[i]), int(steps.t_ns[i + 2])
        reference = np.linalg.norm(p_true(b) - p_true(a) + 0.05 * rng.standard_normal(2))
        model.update(float(reference), steps.between(a, b))
    assert model.estimate.n_updates >= 28
    result = run_pdr(sim.imu, gt.p_m[0], psi_true[0], config, length_model=model)

    # Length: uncalibrated K (0.37) is far off for this walker, the calibrated one is not.  The
    # true distance is summed between step instants (the smooth walk's spline is parameterised
    # by chord length, so its real path differs from ``path.length_m``).
    walked_true = float(np.sum(np.linalg.norm(np.diff(p_true(steps.t_ns).T, axis=0), axis=1)))
    assert abs(np.sum(first.log.length_m) / walked_true - 1.0) > 0.08
    assert abs(np.sum(result.log.length_m) / walked_true - 1.0) < 0.025
    # Direction of each step against the true displacement between step instants.
    p_steps = p_true(result.log.t_ns).T
    d_true = np.diff(p_steps, axis=0)
    d_est = result.log.displacement_m[1:]
    cross = d_true[:, 0] * d_est[:, 1] - d_true[:, 1] * d_est[:, 0]
    angle = np.degrees(np.arctan2(cross, np.sum(d_true * d_est, axis=1)))
    assert np.percentile(np.abs(angle), 90) < 4.5
    # The PDR-only track stays within 1.4 m of the truth over the ~39 m walk.
    p_gt = p_true(result.trajectory.t_ns).T
    err = np.linalg.norm(result.trajectory.p_m[:, :2] - p_gt, axis=1)
    assert err.max() < 1.4
