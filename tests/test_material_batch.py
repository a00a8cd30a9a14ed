"""vlp.material_batch: the floor-material tracker's per-frame patch statistics for all POIs of a
frame at once, bit for bit what each patch gives alone (session 11, helper materialspeed)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from vlp.material_batch import (N_MEASURES, bin_mean, detrend_plane, frame_patch_measures_batch, normalised_patches,
                                stack_patches, texture_change_std)
from vlp.materials import MaterialConfig, MaterialTracker, frame_patch_measures
from vlp.poi import PoiLayout, layout_from_config


def _random_stack(rng: np.random.Generator, P: int, h: int, w: int) -> np.ndarray:
    """Integer-valued floor-like patches: a level, a ramp (the illumination's fall), stripes (wood
    grain) and noise, each patch its own mix."""
    v, u = np.mgrid[0:h, 0:w]
    level = rng.uniform(20, 3000, (P, 1, 1))
    ramp = rng.uniform(-2, 2, (P, 1, 1)) * u + rng.uniform(-2, 2, (P, 1, 1)) * v
    period = rng.uniform(4, 12, (P, 1, 1))
    stripes = rng.uniform(0, 0.2, (P, 1, 1)) * level * np.sin(2 * np.pi * (u + rng.uniform(-1, 1, (P, 1, 1)) * v) / period)
    noise = rng.uniform(0, 0.1, (P, 1, 1)) * level * rng.standard_normal((P, h, w))
    return np.round(np.clip(level + ramp + stripes + noise, 0, 4095))


def _assert_same_bits(a: np.ndarray, b: np.ndarray) -> None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    assert same.all(), f"{int((~same).sum())} values differ, first at {np.argwhere(~same)[0]}"


@pytest.mark.parametrize("shape,bin_px", [((32, 32), 4), ((16, 16), 4), ((30, 34), 4), ((33, 31), 3), ((32, 32), 2)])
def test_batch_rows_equal_single_patches(shape, bin_px):
    """Each row of a stack's measures is the patch's own result bit for bit, with a flat patch, an
    all-zero one (NaN row) and a negative-mean one (NaN row) among them, and sizes the bins do
    not divide."""
    rng = np.random.default_rng(sum(shape) + bin_px)
    x = _random_stack(rng, 23, *shape)
    x[3] = 0.0
    x[7] = 417.0
    x[11] = -np.abs(x[11])
    got = frame_patch_measures_batch(x, bin_px)
    assert got.shape == (23, N_MEASURES)
    _assert_same_bits(got, np.array([frame_patch_measures(p, bin_px) for p in x]))
    assert np.isnan(got[3]).all() and np.isnan(got[11]).all()
    # a flat patch: no contrast (the floor 1e-8 of the binned variance), no hot spot, no tensor
    np.testing.assert_array_equal(got[7], [0.0, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert np.isfinite(np.delete(got, [3, 11], axis=0)).all()
    # row k does not depend on the other rows of the stack
    _assert_same_bits(frame_patch_measures_batch(x[::-1], bin_px), got[::-1])


def test_pinned_session10_values():
    """The eight measures of a seeded wood-like patch, as the session-10 per-patch code gave them
    (out/s11-materialspeed/orig, float.hex): the default classifier was fitted on these."""
    rng = np.random.default_rng(11)
    v, u = np.mgrid[0:32, 0:32]
    patch = np.round(500.0 + 0.8 * u - 0.5 * v + 60.0 * np.sin(2 * np.pi * (u + 0.3 * v) / 8.0)
                     + 25.0 * rng.standard_normal((32, 32)))
    want = ['0x1.92863b81c5fa0p-4', '0x1.c503a36276476p-5', '0x1.a72b2832fa017p-4', '0x1.e7a8f1aedfb95p-1',
            '0x1.f225f9bc3d4e0p+17', '0x1.695a5442ae66ap+17', '0x1.430ff8683a446p+18', '0x1.cd18034f2e087p+19']
    assert [float(x).hex() for x in frame_patch_measures(patch)] == want
    want_cut = ['0x1.9159281880685p-4', '0x1.b3402bab3c634p-5', '0x1.6cf47c038b12ap-4', '0x1.e7c2fedf47221p-1',
                '0x1.c2ecf442dbbc7p+17', '0x1.4752d1fe30f1bp+17', '0x1.24721bce49d64p+18', '0x1.8e254780e21f4p+19']
    assert [float(x).hex() for x in frame_patch_measures(patch[:30, 1:], 4)] == want_cut


def test_steps_equal_their_per_patch_forms():
    """The building blocks on a stack against the per-patch operations they replace: the n x n
    block means against numpy's reshape-mean (n = 1..9, sizes not divisible), the plane detrend
    against one patch's, the Gaussian along the last two axes against the 2-D filter."""
    rng = np.random.default_rng(5)
    for shape in ((7, 32, 32), (5, 30, 34), (4, 33, 31), (3, 64, 64)):
        x = rng.standard_normal(shape) * 1e3 + 1e4
        for n in range(1, 10):
            h, w = (shape[1] // n) * n, (shape[2] // n) * n
            ref = np.array([p[:h, :w].reshape(h // n, n, w // n, n).mean(axis=(1, 3)) for p in x])
            _assert_same_bits(bin_mean(x, n), ref)
        _assert_same_bits(detrend_plane(x), np.array([detrend_plane(p) for p in x]))
        _assert_same_bits(gaussian_filter(x, 1.25, mode="reflect", axes=(1, 2)),
                          np.array([gaussian_filter(p, 1.25, mode="reflect") for p in x]))
    # the detrended patch has no plane left: its centred-coordinate moments vanish
    x = rng.standard_normal((2, 16, 24)) + np.arange(24)[None, None, :] * 3.0 - np.arange(16)[None, :, None]
    d = detrend_plane(x)
    u = np.arange(24) - 11.5
    v = np.arange(16)[:, None] - 7.5
    np.testing.assert_allclose(np.sum(d * u, axis=(1, 2)), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(d * v, axis=(1, 2)), 0.0, atol=1e-9)
    np.testing.assert_allclose(d.mean(axis=(1, 2)), x.mean(axis=(1, 2)), rtol=1e-14)


def test_stack_patches_and_fallback():
    img = np.arange(60 * 80, dtype=np.uint16).reshape(60, 80)
    rows, cols = ((0, 16), (40, 56)), ((10, 26), (64, 80))
    st = stack_patches(img, rows, cols)
    assert st.dtype == float and st.shape == (2, 16, 16)
    np.testing.assert_array_equal(st[1], img[40:56, 64:80])
    assert stack_patches(img, ((0, 16), (40, 48)), cols) is None  # sizes differ
    assert stack_patches(img, ((50, 66), (0, 16)), cols) is None  # a patch leaves the frame
    assert stack_patches(img[None], rows, cols) is None  # not a 2-D frame


def _materials_frames(n_frames: int, layout: str):
    """``n_frames`` rendered frames of materials-walk (no body) at a slowly moving hand-held
    pose, its room and camera, and the candidate layout."""
    from datasets.frames import matrix_from_euler_ypr
    from datasets.sim import World, load_scenario
    from datasets.sim.engine import camera_model

    sc = load_scenario("materials-walk")
    rng = np.random.default_rng(3)
    world = World(replace(sc, body=replace(sc.body, shadow=False)), rng=rng)
    cam = camera_model(sc)
    frames = []
    for k in range(n_frames):
        R = matrix_from_euler_ypr(0.4 + 0.02 * k, np.radians(28.0), 0.01 * k)
        p = np.array([1.2 + 0.03 * k, 2.1 + 0.02 * k, 1.15])
        frames.append(world.render(k / cam.rate_hz, R, p, body=False, rng=rng))
    return frames, world.room, cam, layout_from_config(layout, 32, cam.resolution)


@pytest.fixture(scope="module")
def walk_frames():
    return _materials_frames(12, "spread:9x5")


def test_simulated_frames_batch_equals_per_patch(walk_frames):
    frames, _, _, lay = walk_frames
    for img in frames[:4]:
        st = stack_patches(img, lay.rows, lay.cols)
        ref = np.array([frame_patch_measures(img[v0:v1, u0:u1].astype(float)) for (v0, v1), (u0, u1) in zip(lay.rows, lay.cols)])
        assert np.isfinite(ref).all()
        _assert_same_bits(frame_patch_measures_batch(st), ref)


def _reference_push(frames, lay, bin_px, window):
    """The session-10 tracker loop: per POI, ``frame_patch_measures`` and the std of the change of
    patch / mean since the previous frame, into (window, P, 8) / (window, P) ring buffers."""
    stats = np.full((window, len(lay), N_MEASURES), np.nan)
    temporal = np.full((window, len(lay)), np.nan)
    prev = None
    for j, img in enumerate(frames):
        cur = []
        for i, ((v0, v1), (u0, u1)) in enumerate(zip(lay.rows, lay.cols)):
            patch = img[v0:v1, u0:u1].astype(float)
            stats[j % window, i] = frame_patch_measures(patch, bin_px)
            m = patch.mean()
            norm = patch / m if m > 0 else np.zeros_like(patch)
            cur.append(norm)
            if prev is not None:
                temporal[j % window, i] = float(np.std(norm - prev[i]))
        prev = cur
    return stats, temporal


def test_tracker_push_equals_reference_loop(walk_frames):
    """``MaterialTracker.push`` (batched) fills the same ring buffers as the per-POI loop over 12
    frames of a 10-frame window (so the ring wraps), and ``assess`` then gives the same
    assessment as a tracker holding the loop's buffers."""
    frames, room, cam, lay = walk_frames
    cfg = MaterialConfig(kappa=900.0)
    tr = MaterialTracker(room, cam, lay, cfg, window_frames=10)
    for img in frames:
        tr.push(img, np.array([img[v0:v1, u0:u1].mean() for (v0, v1), (u0, u1) in zip(lay.rows, lay.cols)]))
    stats, temporal = _reference_push(frames, lay, cfg.bin_px, 10)
    _assert_same_bits(tr._stats, stats)
    _assert_same_bits(tr._temporal, temporal)
    assert np.isfinite(temporal).all() and np.all(temporal > 0)
    ref = MaterialTracker(room, cam, lay, cfg, window_frames=10, classifier=tr.classifier)
    ref._stats, ref._temporal, ref._dc, ref._count = stats, temporal, tr._dc.copy(), tr._count
    rng = np.random.default_rng(2)
    p_floor = np.column_stack([rng.uniform(0.2, 3.8, (len(lay), 2)), np.zeros(len(lay))])
    a, b = tr.assess(p_floor), ref.assess(p_floor)
    for name in ("label", "map_label", "used", "disagree", "gate"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in ("sigma_inflation", "features", "temporal"):
        _assert_same_bits(getattr(a, name), getattr(b, name))
    assert np.isfinite(a.features[:, 1:]).all()


def test_tracker_ragged_layout_falls_back_patch_by_patch(walk_frames):
    """A layout whose patches differ in size takes the per-patch path, with the same numbers."""
    frames, room, cam, lay = walk_frames
    rows = tuple((v0, v1 - 8) if i % 2 else (v0, v1) for i, (v0, v1) in enumerate(lay.rows[:6]))
    ragged = PoiLayout(lay.centers_px[:6], lay.size_px, lay.resolution, rows, lay.cols[:6])
    assert stack_patches(frames[0], ragged.rows, ragged.cols) is None
    tr = MaterialTracker(room, cam, ragged, MaterialConfig(kappa=900.0), window_frames=5)
    for img in frames[:5]:
        tr.push(img, np.zeros(6))
    stats, temporal = _reference_push(frames[:5], ragged, 4, 5)
    _assert_same_bits(tr._stats, stats)
    _assert_same_bits(tr._temporal, temporal)


def test_texture_change_closed_form():
    """std of (x / mean(x) - y / mean(y)): a patch against itself scaled is 0 (the LEDs' common
    modulation cancels), against a shifted copy of a two-level pattern a closed form."""
    x = np.tile(np.array([100.0, 300.0]), (1, 8, 4))  # columns alternate 100, 300: mean 200
    y = x[:, :, ::-1]  # 300, 100
    nx, ny = normalised_patches(x), normalised_patches(3.0 * x)
    np.testing.assert_allclose(texture_change_std(nx, ny), 0.0, atol=1e-15)
    # x / 200 - y / 200 alternates -1, +1: std 1
    np.testing.assert_allclose(texture_change_std(nx, normalised_patches(y)), 1.0, rtol=1e-15)
    z = np.zeros((1, 4, 4))
    np.testing.assert_array_equal(normalised_patches(z), 0.0)


def test_coherence_keeps_the_per_patch_float_formula():
    """Coherence sqrt((jxx - jyy) ** 2 + 4 jxy jxy) / tr with the square taken by Python's float
    power (libm ``pow``), as the per-patch code always did: numpy's ``d * d`` is the correctly
    rounded square, which differs from ``pow`` in the last bit for ~0.1 % of doubles and turns
    ~0.02 % of the coherences (4 of these 20000 patches) by one bit."""
    import math

    rng = np.random.default_rng(8)
    got = frame_patch_measures_batch(_random_stack(rng, 20000, 8, 8), 2)
    d, jxy, tr = got[:, 4], got[:, 5] / 2.0, got[:, 6]
    want = [math.sqrt(a ** 2 + 4 * j * j) / t if t > 0 else 0.0 for a, j, t in zip(d.tolist(), jxy.tolist(), tr.tolist())]
    assert got[:, 3].tolist() == want  # with numpy's d * d, 4 of these coherences fail (glibc pow)
