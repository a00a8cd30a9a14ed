"""The IMU's part in the tracker's VLP (session 8): the gravity prior at the window's centre, the
rotation test over the window, the joint fit's chi-square test, and the replay's feed.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.recording import read_recording
from datasets.sim import simulate
from pdr.config import PdrConfig
from pdr.heading import Attitude
from pdr.tracker import ahrs_attitude, run_pdr
from test_vlp_estimator import static_frames
from tools import pipeline
from vlp.config import VlpConfig
from vlp.estimator import VlpEstimator, tilt_instants_ns, window_tilt_inputs
from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg


def test_tilt_instants_are_the_window_first_centre_and_one_period_back():
    first, centre, end = tilt_instants_ns(np.array([10_000_000_000, 10_020_000_000]), 50, 50.0)
    np.testing.assert_array_equal(first, [10_000_000_000 - 980_000_000, 10_020_000_000 - 980_000_000])
    np.testing.assert_array_equal(centre, [10_000_000_000 - 490_000_000, 10_020_000_000 - 490_000_000])
    np.testing.assert_array_equal(end, [10_000_000_000 - 20_000_000, 10_020_000_000 - 20_000_000])


def test_window_tilt_inputs_closed_form():
    R_c = Rotation.from_euler("zyx", [0.7, 0.2, -0.1]).as_matrix()
    R_a = Rotation.from_euler("zyx", [0.3, 0.1, 0.05]).as_matrix()
    turn = Rotation.from_rotvec([0.1, -0.2, 0.25]).as_matrix()
    up, turned = window_tilt_inputs(R_a, R_c, R_a @ turn)
    np.testing.assert_allclose(up, R_c.T @ [0.0, 0.0, 1.0], atol=1e-15)
    assert turned == pytest.approx(np.linalg.norm([0.1, -0.2, 0.25]), abs=1e-9)
    # a yaw reference common to all three changes neither
    Z = Rotation.from_euler("z", 1.3).as_matrix()
    up2, turned2 = window_tilt_inputs(Z @ R_a, Z @ R_c, Z @ R_a @ turn)
    np.testing.assert_allclose(up2, up, atol=1e-14)
    assert turned2 == pytest.approx(float(turned), abs=1e-9)
    # batched
    ups, turns = window_tilt_inputs(np.stack([R_a, R_a]), np.stack([R_c, R_a]), np.stack([R_a @ turn, R_a]))
    assert ups.shape == (2, 3) and turns.shape == (2,)
    assert turns[1] == pytest.approx(0.0, abs=1e-7)


def test_attitude_at_sample_takes_the_first_sample_at_or_after():
    t = np.array([0, 10, 20], np.int64)
    q = Rotation.from_euler("z", [[0.0], [0.5], [1.0]]).as_quat()[:, [3, 0, 1, 2]]
    att = Attitude(t, q)
    yaws = Rotation.from_matrix(att.at_sample(np.array([-5, 0, 1, 10, 11, 25]))).as_euler("zyx")[:, 0]
    np.testing.assert_allclose(yaws, [0.0, 0.0, 0.5, 0.5, 1.0, 1.0], atol=1e-12)


@pytest.fixture(scope="module")
def short_walk(tmp_path_factory):
    return read_recording(simulate("paper-walk", tmp_path_factory.mktemp("tilt") / "walk", seed=3, duration_s=3.0))


def test_ahrs_attitude_is_run_pdrs_attitude(short_walk):
    imu = short_walk.imu
    for cfg in (PdrConfig(), replace(PdrConfig(), gyro_bias_from_standing=True)):
        att = ahrs_attitude(imu, cfg, start_yaw_rad=0.4)
        ref = run_pdr(imu, np.zeros(3), 0.4, cfg).attitude
        np.testing.assert_array_equal(att.t_ns, ref.t_ns)
        np.testing.assert_array_equal(att.q_wxyz, ref.q_wxyz)


def test_the_replay_feeds_the_ahrs_tilt_and_turn_of_each_window(short_walk, monkeypatch):
    rec = short_walk
    calls: list[tuple] = []

    class Spy(VlpEstimator):
        def set_gravity(self, up_in_body, sigma_rad=0.02, window_rotation_rad=None):
            calls.append((np.array(up_in_body), sigma_rad, window_rotation_rad))
            super().set_gravity(up_in_body, sigma_rad, window_rotation_rad)

    monkeypatch.setattr(pipeline, "_vlp_estimator", lambda room, camera, cfg: Spy(room, camera, cfg))
    cfg = replace(pipeline.tracker_vlp_config(), ranging="nominal")
    att = ahrs_attitude(rec.imu, PdrConfig())
    _, results = pipeline.run_camera_vlp(rec, rec.room, cfg, attitude=att)
    assert len(calls) == len(rec.frames)
    first, centre, end = tilt_instants_ns(rec.frames.t_ns, cfg.window_frames, rec.camera.rate_hz)
    up, turned = window_tilt_inputs(att.at_sample(first), att.at_sample(centre), att.at_sample(end))
    np.testing.assert_array_equal(np.stack([c[0] for c in calls]), up)
    np.testing.assert_array_equal([c[2] for c in calls], turned)
    assert {c[1] for c in calls} == {0.02}
    # the AHRS up is the true up at the window centre to within its tilt error (a few tenths of a degree)
    gt = rec.groundtruth
    i = np.clip(np.searchsorted(gt.t_ns, centre), 0, len(gt.t_ns) - 1)
    R_true = Rotation.from_quat(gt.q_wxyz[i][:, [1, 2, 3, 0]]).as_matrix()
    ang = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", up, R_true[:, 2, :]), -1, 1)))
    assert np.percentile(ang[first >= rec.imu.t_ns[0] + 500_000_000], 90) < 2.0
    # without an attitude (or with the prior off) nothing is fed
    calls.clear()
    pipeline.run_camera_vlp(rec, rec.room, cfg)
    pipeline.run_camera_vlp(rec, rec.room, replace(cfg, gravity_sigma_rad=None), attitude=att)
    assert calls == []


def _static_estimator(**cfg):
    cam = paper_camera((320, 180), exposure_s=0.002, line_time_s=2e-5)
    p, R = pose_from_ypr_deg([1.0, 0.5, 1.15], 45.0, 5.0, -3.0)
    t, frames = static_frames(cam, p, R, n=50, bit_depth=16)
    est = VlpEstimator(paper_room(), cam, VlpConfig(ranging="nominal", model="lambertian", poi_size_px=8,
                                                    method="joint", **cfg))
    for ti, f in zip(t, frames):
        est.push(int(ti), f)
    return est, p, R


def test_the_window_rotation_test_rejects_a_turning_window_only():
    est, p, R = _static_estimator(max_window_rotation_rad=0.35)
    est.set_gravity(R.T @ [0.0, 0.0, 1.0], 0.02, 0.34)
    kept = est.estimate()
    est.set_gravity(R.T @ [0.0, 0.0, 1.0], 0.02, 0.36)
    dropped = est.estimate()
    est.set_gravity(R.T @ [0.0, 0.0, 1.0], 0.02, None)
    unknown = est.estimate()
    assert kept.accepted and unknown.accepted and not dropped.accepted
    np.testing.assert_array_equal(dropped.p_m, kept.p_m)  # same fit, only the decision differs
    assert dropped.measurement is None and np.linalg.norm(kept.p_m - p) < 5e-3


def test_the_joint_chi2_test_uses_the_fits_reduced_chi_square():
    est, _, R = _static_estimator()
    est.set_gravity(R.T @ [0.0, 0.0, 1.0])
    free = est.estimate()
    chi2 = free.joint.chi2_reduced
    assert free.accepted and chi2 is not None and chi2 > 0
    for limit, accepted in ((chi2 * 1.01, True), (chi2 * 0.99, False)):
        est.config = replace(est.config, joint_max_chi2_reduced=limit)
        assert est.estimate().accepted is accepted


@pytest.mark.parametrize("field", ["gravity_sigma_rad", "joint_max_chi2_reduced", "max_window_rotation_rad"])
def test_the_new_vlp_fields_must_be_positive(field):
    with pytest.raises(ConfigError, match=field):
        VlpConfig(**{field: 0.0})
    assert getattr(VlpConfig(**{field: 0.5}), field) == 0.5


def test_the_tracker_presets():
    joint, paper = pipeline.tracker_vlp_config(), pipeline.tracker_vlp_config("paper")
    assert joint.method == "joint" and joint.gravity_sigma_rad == 0.02 and joint.joint_starts == 1
    assert paper.method == "paper" and paper.gravity_sigma_rad is None and paper.max_window_rotation_rad is None
    assert (joint.hop, paper.hop) == (10, 5)
    assert replace(joint, method="paper", hop=paper.hop, joint_starts=paper.joint_starts, gravity_sigma_rad=None,
                   joint_max_chi2_reduced=None, max_window_rotation_rad=None, max_outside_room_m=None) == paper
    assert joint.max_outside_room_m == 0.5  # (the joint fit's room check, session 16)
    with pytest.raises(ConfigError, match="method"):
        pipeline.tracker_vlp_config("sech")
