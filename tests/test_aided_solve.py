"""``vlp.aided.fit_aided``: the tracker-aided, motion-aware window solve on synthetic windows.

The amplitudes are made here, independently of the module's batched model: each of 11 instants
of a 1-s window puts every POI's ray on the floor with ``vlp.joint.floor_points_from_pose``,
the nominal Lambertian law gives each LED's light there, and a POI's amplitude is its (random)
gain times the mean over the instants (the phone walks 1.2 m through the window, turns 8 deg
and bobs 3 cm, as a hand-held phone does).  The paper room and camera of ``paper-walk``.
"""
from __future__ import annotations

import numpy as np
import pytest

from datasets.errors import ConfigError
from datasets.frames import matrix_from_euler_ypr, rotation_error_deg
from datasets.sim import World, load_scenario
from datasets.sim.engine import camera_model
from vlp.aided import AidedConfig, PosePrior, WindowMotion, fit_aided, floor_points_batch, window_log_model
from vlp.joint import fit_joint, floor_points_from_pose
from vlp.poi import layout_from_config
from vlp.pose import undistort_pixels
from vlp.ranging import log_model, nominal_lambertian_model

NOISE = 0.1
YAW = np.radians(100.0)
P_C = np.array([2.1, 1.7, 1.15])
R_C = matrix_from_euler_ypr(YAW, np.radians(25.0), np.radians(3.0))


@pytest.fixture(scope="module")
def setup():
    sc = load_scenario("paper-walk")
    cam = camera_model(sc)
    model = nominal_lambertian_model(World(sc).room)
    uv = {name: undistort_pixels(cam, layout_from_config(name, 32, cam.resolution).patch_centers_px)
          for name in ("spread:5x3", "paper3x3")}
    return cam, model, uv


def _moving_window(cam, model, uv, gain):
    T = 11
    tau = np.linspace(-0.5, 0.5, T)
    dp = 1.2 * tau[:, None] * np.array([np.cos(YAW), np.sin(YAW), 0.0])
    dp[:, 2] = 0.03 * np.sin(2 * np.pi * tau)
    dR = np.array([matrix_from_euler_ypr(np.radians(8.0) * t, np.radians(2.0) * np.sin(2 * np.pi * t), 0.0)
                   for t in tau])
    A = np.zeros((len(uv), len(model)))
    for j in range(T):
        F, hits = floor_points_from_pose(cam, P_C + dp[j], R_C @ dR[j], uv)
        assert hits.all()
        A += np.exp(log_model(model, np.linalg.norm(F[:, None, :2] - model.led_xy_m[None], axis=-1))) / T
    return gain[:, None] * A, dp, dR


def test_moving_window_recovered_where_the_static_model_is_biased(setup):
    cam, model, uvs = setup
    uv = uvs["spread:5x3"]
    gain = np.exp(np.random.default_rng(7).normal(0.0, 0.3, len(uv)))
    A, dp, dR = _moving_window(cam, model, uv, gain)
    # the filter's prediction: 0.19 m and 4 deg off; its displacements are in its own heading frame
    R_pred = matrix_from_euler_ypr(YAW + np.radians(4.0), np.radians(25.0), np.radians(3.0))
    Rz = matrix_from_euler_ypr(np.radians(4.0), 0.0, 0.0)
    prior = PosePrior(P_C + np.array([0.15, -0.1, 0.05]), R_pred, np.eye(3) * 0.09, R_C[2].copy())
    cfg = AidedConfig(loss="linear", max_nfev=200)
    aided = fit_aided(model, A, 1e-3 * A, cam, uv, prior, WindowMotion(dp @ Rz.T, dR, np.full(11, 1 / 11)), cfg)
    static = fit_aided(model, A, 1e-3 * A, cam, uv, prior, WindowMotion.static(), cfg)
    e_aided = float(np.linalg.norm(aided.p_m - P_C))
    e_static = float(np.linalg.norm(static.p_m - P_C))
    # measured: aided 5e-16 m / 1e-14 deg, static 0.120 m / 3.60 deg
    assert aided.accepted and aided.reason == "accepted"
    assert e_aided < 1e-6 and rotation_error_deg(R_C, aided.R_world_from_body) < 1e-4
    assert e_static > 0.08 and rotation_error_deg(R_C, static.R_world_from_body) > 2.0
    assert np.all(np.isfinite(aided.cov)) and np.allclose(aided.cov, aided.cov.T)
    assert np.all(np.linalg.eigvalsh(aided.cov) > 0)
    # the whitened residuals vanish at the solution; the gains are recovered up to one common factor
    assert np.nanmax(np.abs(aided.residuals)) < 1e-6
    ratio = np.exp(aided.log_gain) / gain
    assert np.ptp(np.log(ratio)) < 1e-6


def test_window_log_model_matches_per_instant_floor_points(setup):
    cam, model, uvs = setup
    uv = uvs["paper3x3"]
    A, dp, dR = _moving_window(cam, model, uv, np.ones(len(uv)))
    f, hits, centre = window_log_model(model, cam, uv, P_C, R_C, WindowMotion(dp, dR, np.full(11, 1 / 11)))
    assert hits.all()
    np.testing.assert_allclose(f, np.log(A), rtol=0, atol=1e-12)
    np.testing.assert_allclose(centre, floor_points_from_pose(cam, P_C, R_C, uv)[0], atol=1e-12)
    pts, h = floor_points_batch(cam, P_C[None] + dp, np.einsum("ij,tjk->tik", R_C, dR), uv)
    np.testing.assert_allclose(pts[3], floor_points_from_pose(cam, P_C + dp[3], R_C @ dR[3], uv)[0], atol=1e-12)


def test_prior_keeps_the_fit_out_of_the_mirror_solution(setup):
    """10 % amplitude noise, the paper's 3 x 3 POIs, a static window: the unaided joint fit (its
    own starts: the true pose, its mirror, level and yaw-rotated copies, lowest cost; no gravity)
    ends in the mirror (tilt > 40 deg off, > 1 m) for 2 of 10 noise draws (measured); the aided
    fit from a prediction 0.25 m / 5 deg off with the gravity direction stays near the truth in
    all 10."""
    cam, model, uvs = setup
    uv = uvs["paper3x3"]
    F = floor_points_from_pose(cam, P_C, R_C, uv)[0]
    gain = np.exp(np.random.default_rng(7).normal(0.0, 0.3, len(uv)))
    A0 = gain[:, None] * np.exp(log_model(model, np.linalg.norm(F[:, None, :2] - model.led_xy_m[None], axis=-1)))
    prior = PosePrior(P_C + np.array([0.2, 0.15, 0.0]), matrix_from_euler_ypr(YAW - np.radians(5.0), np.radians(25.0),
                                                                              np.radians(3.0)),
                      np.eye(3) * 0.09, R_C[2].copy())
    mirrored, aided_err, aided_tilt = 0, [], []
    noise = NOISE
    for s in range(10):
        A = A0 * np.exp(np.random.default_rng(100 + s).normal(0.0, noise, A0.shape))
        jf = fit_joint(model, A, noise * A, cam, uv, [(P_C, R_C)], loss="linear", n_starts=4)
        if np.linalg.norm(jf.p_m - P_C) > 1.0 and rotation_error_deg(R_C, jf.R_world_from_body) > 40.0:
            mirrored += 1
        fa = fit_aided(model, A, noise * A, cam, uv, prior, WindowMotion.static(), AidedConfig(loss="linear"))
        aided_err.append(np.linalg.norm(fa.p_m - P_C))
        aided_tilt.append(np.degrees(np.arccos(np.clip(fa.R_world_from_body[2] @ R_C[2], -1, 1))))
    assert mirrored >= 2
    assert max(aided_err) < 0.5  # measured 0.42 m (the 3 x 3 grid with 10 % noise is weak)
    assert max(aided_tilt) < 1.0  # measured 0.38 deg: the gravity prior (sigma 0.03 rad) holds it


def test_innovation_gate_and_sigma_limit(setup):
    cam, model, uvs = setup
    uv = uvs["spread:5x3"]
    F = floor_points_from_pose(cam, P_C, R_C, uv)[0]
    A = np.exp(log_model(model, np.linalg.norm(F[:, None, :2] - model.led_xy_m[None], axis=-1)))
    far = PosePrior(P_C + np.array([0.5, 0.0, 0.0]), R_C, np.eye(3) * 0.01, R_C[2].copy())  # 5 sigma off
    gated = AidedConfig(loss="linear", gate_probability=0.999)
    fit = fit_aided(model, A, 1e-3 * A, cam, uv, far, WindowMotion.static(), gated)
    assert np.linalg.norm(fit.p_m - P_C) < 1e-6  # the data still win (no position prior in the fit)
    assert fit.nis > fit.threshold and fit.reason == "innovation" and not fit.accepted
    # 0.5 m against a 0.1 m prior std and a mm-sigma fit: NIS = 0.25 / (0.01 + cov_xx)
    assert fit.nis == pytest.approx(0.25 / (0.01 + fit.cov[0, 0]), rel=1e-3)
    ungated = fit_aided(model, A, 1e-3 * A, cam, uv, far, WindowMotion.static(), AidedConfig(loss="linear"))
    assert ungated.accepted and ungated.nis == pytest.approx(fit.nis, rel=1e-6)  # default: NIS reported only
    assert fit.measurement(1, 2) is None
    near = PosePrior(P_C + np.array([0.05, 0.0, 0.0]), R_C, np.eye(3) * 0.01, R_C[2].copy())
    tight = AidedConfig(loss="linear", max_sigma_m=1e-5)
    assert fit_aided(model, A, 1e-3 * A, cam, uv, near, WindowMotion.static(), tight).reason == "sigma"
    ok = fit_aided(model, A, 1e-3 * A, cam, uv, near, WindowMotion.static(), AidedConfig(loss="linear"))
    m = ok.measurement(10, 20)
    assert ok.accepted and m.t_ns == 10 and m.arrival_t_ns == 20 and m.source == "vlp_aided"
    # the position prior in the fit: the equivalent measurement equals the data-only fit here
    withp = fit_aided(model, A, 1e-3 * A, cam, uv, near, WindowMotion.static(),
                      AidedConfig(loss="linear", position_prior=True, max_nfev=200))
    assert np.linalg.norm(withp.p_m - P_C) < 1e-3


def test_config_is_validated():
    with pytest.raises(ConfigError):
        AidedConfig(path_samples=0)
    with pytest.raises(ConfigError):
        AidedConfig(up_sigma_rad=0.0)
    with pytest.raises(ConfigError):
        AidedConfig(gate_probability=1.0)
    with pytest.raises(ConfigError):
        AidedConfig(loss="l2")
    with pytest.raises(ConfigError):
        AidedConfig(max_sigma_m=-1.0)
