"""Session 6 additions to the bounce calibration: the wall-albedo prior (BounceFitConfig.albedo_prior)
and the model-based weights (model_weights, vlp.calibration.predicted_amplitudes)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.errors import ConfigError
from vlp.calibration import CalibrationSamples, _fit_law, fit_models, predicted_amplitudes
from vlp.multipath import BounceFitConfig, bounce_map
from vlp.ranging import LedModel, log_model
from vlp.synthetic import paper_room

ROOM = replace(paper_room(), floor_bounds_m=np.array([[-0.5, -0.5], [4.5, 4.5]]))
LEDS = ROOM.led_positions_m
BOUNDS = np.asarray(ROOM.floor_bounds_m, float)
CFG = BounceFitConfig(patch_m=0.5, map_step_m=0.25, spline_step_m=0.5)
LAW = LedModel("lambertian", np.array([1.0, 0.9, 0.8, 1.05]), np.array([0.75, 0.9, 1.0, 1.2]), LEDS[:, 2], LEDS[:, :2])


@pytest.fixture(scope="module")
def noiseless():
    rng = np.random.default_rng(5)
    xy = rng.uniform(BOUNDS[0] + 0.2, BOUNDS[1] - 0.2, (60, 2))
    d = np.linalg.norm(xy[:, None] - LEDS[None, :, :2], axis=-1)
    bm = bounce_map(LEDS, LAW.shape, BOUNDS, float(ROOM.ceiling_height_m), CFG.map_step_m, CFG.patch_m)
    off = np.log1p(0.4 * bm(xy))
    a = np.exp(log_model(LAW, d) + off + np.log(rng.uniform(0.5, 2.0, (60, 1))))
    return CalibrationSamples(a, 1e-3 * a, xy[:, None], d[:, None], np.zeros(60), np.arange(60)), off


def test_albedo_prior_is_validated():
    with pytest.raises(ConfigError, match="albedo_prior"):
        BounceFitConfig(albedo_prior=(0.99, 0.1))
    with pytest.raises(ConfigError, match="albedo_prior"):
        BounceFitConfig(albedo_prior=(0.5, 0.0))


def test_predicted_amplitudes_equal_noiseless_measurements(noiseless):
    samples, off = noiseless
    pred = predicted_amplitudes("lambertian", samples, LAW.scale, LAW.shape, LAW.height_m, off[:, None], 2.0)
    np.testing.assert_allclose(pred, samples.amplitude, rtol=1e-10)


def test_prior_at_the_truth_and_model_weights_keep_the_exact_fit(noiseless):
    samples, _ = noiseless
    cal = fit_models(samples, ROOM, multipath=replace(CFG, albedo_prior=(0.4, 0.05), model_weights=True), rounds=2)
    assert cal.info["bounce"]["wall_albedo"] == pytest.approx(0.4, abs=3e-3)
    np.testing.assert_allclose(cal.lambertian_m, LAW.shape, atol=3e-3)
    np.testing.assert_allclose(cal.lambertian_power_rel, LAW.scale, rtol=2e-3)
    assert cal.info["bounce"]["albedo_prior"] == [0.4, 0.05]


def test_a_tight_prior_wins_against_the_data_and_moves_the_orders_with_it(noiseless):
    """rho and m are partly degenerate: held at 0.8 by a tight prior, rho sits at the prior and
    the orders rise (steeper direct falloff against the larger bounce), as on the walks."""
    samples, _ = noiseless
    bm = bounce_map(LEDS, LAW.shape, BOUNDS, float(ROOM.ceiling_height_m), CFG.map_step_m, CFG.patch_m)
    kw = dict(min_snr=2.0, loss="linear", f_scale=3.0, offset=None, log_sigma_floor=0.0, bounce=bm(samples.path_xy_m))
    _, m_free, _, rho_free = _fit_law(samples.amplitude, samples.amplitude_sigma, samples.path_d_m, LAW.height_m,
                                      "lambertian", **kw)
    _, m_held, _, rho_held = _fit_law(samples.amplitude, samples.amplitude_sigma, samples.path_d_m, LAW.height_m,
                                      "lambertian", albedo_prior=(0.8, 1e-4), **kw)
    assert rho_free == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(m_free, LAW.shape, atol=1e-6)
    assert rho_held == pytest.approx(0.8, abs=2e-3)
    assert np.all(m_held > LAW.shape + 0.05)


def test_calibrate_cli_checks_the_prior_before_reading_the_recording(tmp_path):
    import argparse

    from tools import cmd_calibrate

    p = argparse.ArgumentParser()
    cmd_calibrate.add_arguments(p)
    missing = str(tmp_path / "no-such-recording")
    with pytest.raises(ConfigError, match="needs --bounce"):
        cmd_calibrate.run(p.parse_args([missing, "--out", "r.yaml", "--wall-albedo-prior", "0.5,0.1"]))
    with pytest.raises(ConfigError, match="MEAN,STD"):
        cmd_calibrate.run(p.parse_args([missing, "--out", "r.yaml", "--bounce", "--wall-albedo-prior", "0.5"]))
    assert cmd_calibrate.parse_prior("0.5,0.025") == (0.5, 0.025)
    args = p.parse_args([missing, "--out", "r.yaml", "--saturation-mask"])
    assert args.saturation_mask and not args.bounce
