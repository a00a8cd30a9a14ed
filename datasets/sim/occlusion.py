"""Shadows: each (floor point, light) segment is tested against the occluders.

Occluders are vertical cylinders standing on the floor (the walker's body, pillars) and
axis-aligned boxes (furniture).  A light is removed from a floor point exactly when the segment
from the point to the light crosses an occluder, so a shadow removes only the lights it blocks.

Cylinder test: with the segment S(t) = F + t (L - F), t in [0, 1], its height z(t) = F_z + t
(L_z - F_z) stays below the cylinder top while t <= t_top; the horizontal distance to the axis
|F_xy - c + t d_xy| is a quadratic in t whose minimum over [0, t_top] is checked against the
radius (closest point of a segment to a point, Ericson, "Real-Time Collision Detection", 5.1.2).
Box test: the slab method (Kay and Kajiya 1986) on [0, 1].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class Cylinder:
    center_xy_m: np.ndarray  # (2,)
    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.height_m > 0):
            raise ConfigError(f"cylinder needs radius_m > 0 and height_m > 0, got {self.radius_m}, {self.height_m}")


@dataclass(frozen=True)
class Box:
    min_m: np.ndarray  # (3,)
    max_m: np.ndarray  # (3,)

    def __post_init__(self) -> None:
        if not np.all(np.asarray(self.max_m) > np.asarray(self.min_m)):
            raise ConfigError(f"box needs max_m > min_m on every axis, got {self.min_m}, {self.max_m}")


def segment_hits_cylinder(p_from: np.ndarray, p_to: np.ndarray, cyl: Cylinder) -> np.ndarray:
    """(N,) bool: does the segment from ``p_from`` (N, 3) to ``p_to`` (3,) cross ``cyl``?"""
    F = np.asarray(p_from, dtype=float)
    L = np.asarray(p_to, dtype=float)
    dz = L[2] - F[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_top = np.where(dz > 0, (cyl.height_m - F[..., 2]) / dz, np.where(F[..., 2] <= cyl.height_m, 1.0, -1.0))
    t_top = np.minimum(t_top, 1.0)
    rel = F[..., :2] - cyl.center_xy_m
    d = L[:2] - F[..., :2]
    dd = np.einsum("...i,...i->...", d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_min = np.where(dd > 0, -np.einsum("...i,...i->...", rel, d) / dd, 0.0)
    t = np.clip(t_min, 0.0, np.maximum(t_top, 0.0))
    closest = rel + t[..., None] * d
    dist2 = np.einsum("...i,...i->...", closest, closest)
    return (t_top >= 0.0) & (dist2 < cyl.radius_m**2)


def segment_hits_box(p_from: np.ndarray, p_to: np.ndarray, box: Box) -> np.ndarray:
    """(N,) bool: slab test of the segments from ``p_from`` (N, 3) to ``p_to`` (3,)."""
    F = np.asarray(p_from, dtype=float)
    d = np.asarray(p_to, dtype=float) - F
    t_lo = np.zeros(F.shape[:-1])
    t_hi = np.ones(F.shape[:-1])
    for ax in range(3):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (box.min_m[ax] - F[..., ax]) / d[..., ax]
            t2 = (box.max_m[ax] - F[..., ax]) / d[..., ax]
        parallel = d[..., ax] == 0
        inside = (F[..., ax] >= box.min_m[ax]) & (F[..., ax] <= box.max_m[ax])
        lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        t_lo = np.maximum(t_lo, lo)
        t_hi = np.minimum(t_hi, hi)
    return t_lo <= t_hi


def floor_cylinder_visibility(fx: np.ndarray, fy: np.ndarray, p_light: np.ndarray, cyl: Cylinder,
                              penumbra_m: float = 0.0) -> np.ndarray:
    """Visibility in [0, 1] of ``p_light`` from floor points (fx, fy, 0) past a vertical cylinder.

    Same test as ``segment_hits_cylinder`` (floor points, z = 0), written on components for
    speed.  With ``penumbra_m`` > 0 the edge is a linear ramp of that width in the distance from
    the segment to the axis (the light's finite size); inside r - penumbra/2 it is exactly 0.
    """
    dz = p_light[2]
    t_top = min(1.0, cyl.height_m / dz) if dz > 0 else 1.0
    rx = fx - cyl.center_xy_m[0]
    ry = fy - cyl.center_xy_m[1]
    ddx = p_light[0] - fx
    ddy = p_light[1] - fy
    dd = ddx * ddx + ddy * ddy
    t = np.clip(-(rx * ddx + ry * ddy) / np.maximum(dd, 1e-18), 0.0, t_top)
    cx = rx + t * ddx
    cy = ry + t * ddy
    dist = np.sqrt(cx * cx + cy * cy)
    if penumbra_m <= 0:
        return (dist >= cyl.radius_m).astype(float)
    return np.clip(0.5 + (dist - cyl.radius_m) / penumbra_m, 0.0, 1.0)


def visibility(p_floor: np.ndarray, p_light: np.ndarray, occluders: tuple, penumbra_m: float = 0.0) -> np.ndarray:
    """(N,) visibility of the light from the floor points: 1 seen, 0 blocked (soft edge for
    cylinders when ``penumbra_m`` > 0).  Floor points must have z = 0 for the soft path."""
    P = np.asarray(p_floor, dtype=float)
    vis = np.ones(P.shape[:-1], dtype=float)
    for occ in occluders:
        if isinstance(occ, Cylinder):
            if np.all(P[..., 2] == 0.0):
                vis *= floor_cylinder_visibility(P[..., 0], P[..., 1], np.asarray(p_light, float), occ, penumbra_m)
            else:
                vis *= ~segment_hits_cylinder(P, p_light, occ)
        else:
            vis *= ~segment_hits_box(P, p_light, occ)
    return vis


def body_cylinder(p_phone_in_world: np.ndarray, heading_rad: float, *, offset_m: float = 0.35,
                  radius_m: float = 0.2, height_m: float = 1.8) -> Cylinder:
    """The walker's body: a vertical cylinder ``offset_m`` behind the phone along the heading."""
    back = -np.array([np.cos(heading_rad), np.sin(heading_rad)])
    return Cylinder(np.asarray(p_phone_in_world, dtype=float)[:2] + offset_m * back, radius_m, height_m)
