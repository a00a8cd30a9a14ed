"""Per-POI mean intensity of a frame, optionally linearised (paper Section 3.1 and 6.1).

The camera maps irradiance to pixel values through a tone curve (``cam0/sensor.yaml``
``tone_curve``: ``linear`` | ``srgb`` | ``gamma:<g>``, RECORDING.md: pixel = f(irradiance)).
The paper names this nonlinearity as an error source; its fix is to undo it before the DFT.
We undo it pixel by pixel (a look-up table over the bit depth) and then average each POI, so the
mean is proportional to the mean irradiance.  Values are returned normalised to [0, 1] of full
scale (linear tone curve: pixel / (2^bits - 1)).

``gamma:<g>`` means pixel = irradiance^(1/g) (display gamma g, e.g. 2.2), so the inverse is
pixel^g.  sRGB follows IEC 61966-2-1.
"""
from __future__ import annotations

import cv2
import numpy as np

from datasets import tonecurve
from datasets.errors import ConfigError

from .poi import PoiLayout


def inverse_tone_curve(pixel01: np.ndarray, tone_curve: str) -> np.ndarray:
    """Irradiance (relative, [0, 1]) from normalised pixel values for ``tone_curve``."""
    return tonecurve.decode(pixel01, tone_curve)


def tone_curve(irradiance01: np.ndarray, tone_curve_name: str) -> np.ndarray:
    """The forward curve pixel = f(irradiance), both in [0, 1] (for tests and synthetic frames)."""
    return tonecurve.encode(irradiance01, tone_curve_name)


def linearisation_lut(bit_depth: int, tone_curve_name: str) -> np.ndarray:
    """Table irradiance01[pixel] for every code of an 8- or 16-bit frame."""
    if bit_depth not in (8, 16):
        raise ConfigError(f"bit depth must be 8 or 16, got {bit_depth}")
    full = float(2**bit_depth - 1)
    return inverse_tone_curve(np.arange(2**bit_depth) / full, tone_curve_name)


def patch_index(layout: PoiLayout, width: int) -> np.ndarray:
    """(P, S*S) flat indices of every POI's pixels in a row-major frame of ``width`` columns."""
    idx = []
    for (v0, v1), (u0, u1) in zip(layout.rows, layout.cols):
        vv, uu = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
        idx.append((vv * width + uu).ravel())
    return np.array(idx)


def poi_means(frame: np.ndarray, layout: PoiLayout, lut: np.ndarray | None = None,
              index: np.ndarray | None = None) -> np.ndarray:
    """(P,) mean of each POI patch; through ``lut`` (pixel -> irradiance) when given.

    Without a LUT the means are in raw pixel units (not normalised).  ``index``: a cached
    ``patch_index`` (one gather instead of P slices).
    """
    if index is not None:
        px = np.ravel(frame).take(index)  # = np.ravel(frame)[index], a faster gather
        if lut is None:
            return px.mean(axis=1)
        if px.dtype == np.uint8 and lut.shape == (256,) and lut.dtype == np.float64:
            values = cv2.LUT(px, lut)  # the same table look-up, without numpy's index conversion
        else:
            values = lut[px]
        return np.add.reduce(values, axis=1) / px.shape[1]  # = values.mean(axis=1)
    out = np.empty(len(layout))
    for i, ((v0, v1), (u0, u1)) in enumerate(zip(layout.rows, layout.cols)):
        patch = frame[v0:v1, u0:u1]
        out[i] = (lut[patch] if lut is not None else patch).mean()
    return out


def poi_means_batch(frames: np.ndarray, layout: PoiLayout, lut: np.ndarray | None = None) -> np.ndarray:
    """(T, P) POI means of a stack of frames (T, H, W)."""
    frames = np.asarray(frames)
    out = np.empty((frames.shape[0], len(layout)))
    for i, ((v0, v1), (u0, u1)) in enumerate(zip(layout.rows, layout.cols)):
        patch = frames[:, v0:v1, u0:u1]
        out[:, i] = (lut[patch] if lut is not None else patch).mean(axis=(1, 2))
    return out
