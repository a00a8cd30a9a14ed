"""Per-frame patch statistics of the floor-material tracker, for a stack of POI patches at once
(``vlp.materials``: what the measures are and what they are for).

``frame_patch_measures_batch`` computes the eight measures of ``vlp.materials.
frame_patch_measures`` for (P, h, w) equal-size patches with one numpy call per step instead
of one per patch (a plane detrend, 2 x 2 and n x n binning, a median, the 1.25 px Gaussian
along the last two axes only, central differences and the structure tensor's sums);
``frame_patch_measures`` is this function with P = 1.  ``texture_change_std`` is the
tracker's temporal measure for the same stack.

Exactness: every row is bit for bit what the same patch gives alone, and what the session-10
per-patch code gave, so that batching cannot flip a classification or an acceptance decision
on a last-bit difference (tests/test_material_batch.py checks it on random and simulated
patches; out/s11-materialspeed: 0 of 144,000 values differ on 400 materials-walk frames x 45
POIs, 0 of 191,280 on random stacks):
- the sums and means reduce over the last two axes of C-contiguous stacks, which numpy
  coalesces into one axis of h w elements summed pairwise, the order the whole-patch
  reduction of one (h, w) patch uses;
- the n x n block means add the block's pixels in the order numpy's reshape-mean does
  (``bin_mean``);
- ``gaussian_filter(..., axes=(1, 2))`` filters each patch's rows and columns in the order
  the 2-D filter does (axis 0, then axis 1 of each patch), with the same 1-D kernel;
- the squared anisotropy of the coherence, ``(jxx - jyy) ** 2``, is taken per patch on a
  Python float (the C library's ``pow``, as the per-patch code always did): numpy's
  ``d * d`` is the correctly rounded square and differs from ``pow(d, 2)`` in the last bit
  for about 0.1 % of doubles.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

N_MEASURES = 8  # per frame and POI: ``frame_patch_measures_batch``
TENSOR_SIGMA_PX = 1.25  # Gaussian of the structure tensor's gradients


def stack_patches(frame: np.ndarray, rows, cols) -> np.ndarray | None:
    """(P, h, w) float copies of the frame's patches ``frame[v0:v1, u0:u1]`` for ``rows`` /
    ``cols`` ((v0, v1), (u0, u1)) per POI (``vlp.poi.PoiLayout``), or None when the patches
    do not all have the same size inside a 2-D frame (the caller then goes patch by patch)."""
    img = np.asarray(frame)
    if img.ndim != 2 or not len(rows):
        return None
    r = np.asarray(rows, int).reshape(-1, 2)
    c = np.asarray(cols, int).reshape(-1, 2)
    h, w = r[0, 1] - r[0, 0], c[0, 1] - c[0, 0]
    if (h < 1 or w < 1 or np.any(r[:, 1] - r[:, 0] != h) or np.any(c[:, 1] - c[:, 0] != w)
            or np.any(r[:, 0] < 0) or np.any(c[:, 0] < 0) or np.any(r[:, 1] > img.shape[0])
            or np.any(c[:, 1] > img.shape[1])):
        return None
    return np.stack([img[v0:v1, u0:u1] for (v0, v1), (u0, u1) in zip(r.tolist(), c.tolist())]).astype(float)


def bin_mean(x: np.ndarray, n: int) -> np.ndarray:
    """(..., h // n, w // n) means of the n x n blocks of ``x`` (..., h, w) (the last rows /
    columns that do not fill a block are dropped).  Each block's rows are summed left to right,
    the row sums top to bottom, then divided by n^2: the order of numpy's
    ``x.reshape(h // n, n, w // n, n).mean(axis=(1, 3))`` (the per-patch code's until session
    10, the same bits; tests/test_material_batch.py), with one array add per pixel of the block
    instead of a strided reduction (5-10x faster on a frame's stack).  From n = 8 on numpy
    sums a block's rows pairwise, so there the reduction itself is used."""
    x = np.asarray(x, float)
    h, w = (x.shape[-2] // n) * n, (x.shape[-1] // n) * n
    x = x[..., :h, :w]
    if n >= 8:
        lead = x.shape[:-2]
        return x.reshape(*lead, h // n, n, w // n, n).mean(axis=(len(lead) + 1, len(lead) + 3))
    row = x[..., 0::n]
    for j in range(1, n):
        row = row + x[..., j::n]
    block = row[..., 0::n, :]
    for i in range(1, n):
        block = block + row[..., i::n, :]
    return block / (n * n)


def detrend_plane(x: np.ndarray) -> np.ndarray:
    """``x`` (..., h, w) minus the least-squares plane a + b u + c v of each (h, w) patch, plus
    its mean (closed form: the centred coordinates are orthogonal on a full grid)."""
    x = np.asarray(x, float)
    h, w = x.shape[-2:]
    v = np.arange(h, dtype=float)[:, None] - (h - 1) / 2.0
    u = np.arange(w, dtype=float)[None, :] - (w - 1) / 2.0
    bu = np.sum(x * u, axis=(-2, -1)) / (h * float(np.sum(u * u))) if w > 1 else np.zeros(x.shape[:-2])
    bv = np.sum(x * v, axis=(-2, -1)) / (w * float(np.sum(v * v))) if h > 1 else np.zeros(x.shape[:-2])
    return x - bu[..., None, None] * u - bv[..., None, None] * v


def frame_patch_measures_batch(patches: np.ndarray, bin_px: int = 4, sigma_px: float = TENSOR_SIGMA_PX) -> np.ndarray:
    """(P, 8) ``vlp.materials.frame_patch_measures`` of each of the P linear patches (P, h, w):
    contrast, noise-free binned contrast, hot-spot index, coherence, then the structure
    tensor's jxx - jyy, 2 jxy, jxx + jyy and n s2; a row of NaN where the patch's mean is not
    positive.  Each row equals the patch's own result bit for bit (module docstring)."""
    x = np.asarray(patches, float)
    if x.ndim != 3:
        raise ValueError(f"frame_patch_measures_batch needs (P, h, w) patches, got shape {x.shape}")
    out = np.full((x.shape[0], N_MEASURES), np.nan)
    m = x.mean(axis=(1, 2))
    ok = m > 0
    if not np.any(ok):
        return out
    if not np.all(ok):
        x, m = x[ok], m[ok]
    b = bin_mean(x, bin_px)
    med = np.median(b, axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        hot = np.where(med > 0, (b.max(axis=(1, 2)) - med) / med, np.nan)
    # the irradiance falls across the patch's ~0.1 m footprint (a few % per patch, oriented
    # along the LED's direction): a least-squares plane in (u, v) is removed before the
    # texture and orientation measures, so they see the floor and not the lighting
    x = detrend_plane(x)
    b = bin_mean(x, bin_px)
    b2 = bin_mean(x, 2)
    # white sensor noise of relative variance s2 adds s2 / n^2 after n x n binning; texture
    # smooth over 2 px does not change: s2 = (c1^2 - c2^2) 4 / 3, texture = c_n^2 - s2 / n^2
    c1, c2, cn = x.std(axis=(1, 2)) / m, b2.std(axis=(1, 2)) / m, b.std(axis=(1, 2)) / m
    s2 = np.maximum(c1 * c1 - c2 * c2, 0.0) * 4.0 / 3.0
    tex = np.sqrt(np.maximum(cn * cn - s2 / bin_px**2, 1e-8))
    # orientation at full resolution after a Gaussian of 1.25 px: it keeps wood grain (a period
    # of ~8 px at hand-held distances) and averages the sensor noise down; on the held-out
    # simulated patches it separates gray mat from matte wood by d' = 2.3 (the 2 x 2-binned
    # gradients of the first version: 1.2).  Coherence (l1 - l2) / (l1 + l2) of the structure
    # tensor summed over the patch (Bigun and Granlund 1987)
    g = gaussian_filter(x, sigma_px, mode="reflect", axes=(1, 2))
    gx = 0.5 * (g[:, 1:-1, 2:] - g[:, 1:-1, :-2])  # central differences: no pixel shared by gx, gy
    gy = 0.5 * (g[:, 2:, 1:-1] - g[:, :-2, 1:-1])
    jxx, jyy, jxy = np.sum(gx * gx, axis=(1, 2)), np.sum(gy * gy, axis=(1, 2)), np.sum(gx * gy, axis=(1, 2))
    tr = jxx + jyy
    d2 = np.array([d ** 2 for d in (jxx - jyy).tolist()])  # libm pow, as one patch's float (module doc)
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.where(tr > 0, np.sqrt(d2 + 4 * jxy * jxy) / tr, 0.0)
    n_px = gx.shape[1] * gx.shape[2]
    out[ok] = np.column_stack([c1, tex, hot, coh, jxx - jyy, 2.0 * jxy, tr, n_px * s2 * m * m])
    return out


def normalised_patches(patches: np.ndarray) -> np.ndarray:
    """(P, h, w) each patch over its mean (the texture pattern; zeros where the mean is not
    positive)."""
    x = np.asarray(patches, float)
    m = x.mean(axis=(1, 2))
    ok = m > 0
    out = np.zeros_like(x)
    out[ok] = x[ok] / m[ok, None, None]
    return out


def texture_change_std(norm: np.ndarray, prev_norm: np.ndarray) -> np.ndarray:
    """(P,) std of the frame-to-frame change of each patch's texture pattern
    (``normalised_patches`` of this frame and the previous one, (P, h, w) each): the
    tracker's ``temporal`` measure."""
    return np.std(np.asarray(norm, float) - np.asarray(prev_norm, float), axis=(1, 2))
