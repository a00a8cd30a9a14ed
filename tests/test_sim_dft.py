"""DFT amplitudes of simulated static recordings against the analytic prediction (eq. 3-4)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from datasets.frames import matrix_from_euler_ypr
from datasets.recording import read_recording
from datasets.sim import World, load_scenario, simulate, true_amplitudes
from datasets.sim.leds import aliased_bin


def _poi_spectrum(frames: np.ndarray, u0: int, v0: int, n: int = 32) -> np.ndarray:
    vals = frames[:, v0:v0 + n, u0:u0 + n].reshape(len(frames), -1).mean(axis=1)
    return np.fft.fft(vals) / len(vals)  # eq. (3): 1/N normalisation


def test_static_recording_dft_matches_analytic_amplitudes(tmp_path):
    """paper-static (1920x1080, nine POI windows, rolling shutter, sensor noise on): the DFT
    amplitude of every LED at every POI is within 2 % of the closed form (frame-level noise
    off so that one 1-s window suffices; ISO 350 instead of 500 so that no pixel clips)."""
    sc = load_scenario("paper-static")
    sc = replace(sc, camera=replace(sc.camera, frame_jitter_s=0.0, iso=350.0),
                 room=replace(sc.room, led_intensity_noise_rel=0.0))
    rec = read_recording(simulate(sc, tmp_path / "rec", seed=11, duration_s=1.0))
    frames = np.stack([rec.frames.load(i) for i in range(len(rec.frames))])
    assert frames.shape == (50, 1080, 1920)
    world = World(sc)
    R = matrix_from_euler_ypr(np.radians(45.0), 0.0, 0.0)
    p = np.array([1.0, 0.5, 1.15])
    bins = [aliased_bin(s.frequency_hz, 50.0, 50) for s in world.sources]
    assert bins == [1, 6, 13, 20]
    checked = 0
    for k in range(3):
        for j in range(3):
            u0, v0 = 300 * j + 200 - 16, 300 * k + 200 - 16
            assert frames[:, v0:v0 + 32, u0:u0 + 32].max() < 255  # no clipping: the premise
            B = np.abs(_poi_spectrum(frames, u0, v0))
            expect = true_amplitudes(world, R, p, (u0, v0, 32, 32))
            np.testing.assert_allclose(B[bins], expect, rtol=0.02)
            # the other bins hold only noise: far below the weakest LED
            others = np.delete(B[1:25], np.array(bins) - 1)
            assert others.max() < 0.1 * expect.min()
            checked += 1
    assert checked == 9
    # outside the windows nothing is rendered
    assert frames[:, 500:540, 0:100].max() == 0


def _fluorescent_world(mains_hz: float | None, led3_on: bool) -> World:
    sc = load_scenario("paper-ranging")
    leds = tuple(replace(l, enabled=(i == 3 and led3_on)) for i, l in enumerate(sc.room.leds))
    assert leds[3].frequency_hz == 120.0
    room = replace(sc.room, leds=leds, wall_albedo=None, led_intensity_noise_rel=0.0)
    cam = replace(sc.camera, noise=False, frame_jitter_s=0.0, windows_px=((320, 180),), window_half_px=24)
    amb = replace(sc.ambient, fluorescent_mains_hz=mains_hz, fluorescent_positions_m=((2.1, 1.75, 2.6),))
    return World(replace(sc, room=room, camera=cam, ambient=amb), phases_rad=np.array([0.0, 0.0, 0.0, 0.7]))


def _render_series(world: World, p: np.ndarray) -> np.ndarray:
    return np.stack([world.render(n / 50.0, np.eye(3), p) for n in range(50)]).astype(float)


def test_fluorescent_120hz_lands_on_led3_bin():
    p = np.array([2.6, 2.4, 1.15])
    u0, v0 = 320 - 16, 180 - 16
    lamp60 = _render_series(_fluorescent_world(60.0, led3_on=False), p)
    lamp50 = _render_series(_fluorescent_world(50.0, led3_on=False), p)
    led3 = _render_series(_fluorescent_world(None, led3_on=True), p)
    both = _render_series(_fluorescent_world(60.0, led3_on=True), p)
    B60, B50 = _poi_spectrum(lamp60, u0, v0), _poi_spectrum(lamp50, u0, v0)
    B_led, B_both = _poi_spectrum(led3, u0, v0), _poi_spectrum(both, u0, v0)
    # 60 Hz mains -> 120 Hz flicker -> bin 20, with the analytic first-tone amplitude
    world60 = _fluorescent_world(60.0, led3_on=False)
    expect = true_amplitudes(world60, np.eye(3), p, (u0, v0, 32, 32))[-1]
    assert abs(B60[20]) == pytest.approx(expect, rel=0.03)
    assert np.argmax(np.abs(B60[1:26])) + 1 == 20
    assert np.abs(B60[[1, 6, 13]]).max() < 0.05 * abs(B60[20])
    # 50 Hz mains -> 100 Hz flicker -> DC only (every frame sees the same flicker phase):
    # bin 20 stays empty and the POI level is constant over the frames
    assert abs(B50[20]) < 0.05 * abs(B60[20])
    poi50 = lamp50[:, v0:v0 + 32, u0:u0 + 32].mean(axis=(1, 2))
    assert poi50.std() < 0.01 * poi50.mean() and poi50.mean() > 20
    # the collision: with LED 3 and the 60 Hz lamp, bin 20 holds their complex sum
    assert abs(B_both[20]) == pytest.approx(abs(B_led[20] + B60[20]), rel=0.02, abs=0.05)
    assert abs(B60[20]) > 0.3 * abs(B_led[20])  # the lamp's phasor is no small perturbation
    assert abs(B_both[20] - B_led[20]) == pytest.approx(abs(B60[20]), rel=0.02)
