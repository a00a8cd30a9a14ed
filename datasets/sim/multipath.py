"""Multipath: one diffuse bounce off the walls (the paper's Section 5.2.4 effect).

Each wall is a vertical Lambertian reflector of albedo rho cut into square patches of area A.
A patch at W receives E_W from source k (generalized Lambertian law, leds.py, with the wall
normal) and re-emits radiance rho E_W / pi; a floor point F then receives, summed over patches,

    E_bounce(F) = sum_W (rho E_W / pi) A cos(theta_W) cos(theta_F) / |F - W|^2

(the radiosity form factor of a small patch, Cohen and Wallace, "Radiosity and Realistic Image
Synthesis", eq. 4.6; the same one-bounce model as Barry et al. 1993 for indoor optical
channels).  Walls are two-sided: a patch contributes when the source and the floor point are on
the same side.  The walls do not move, so E_bounce is a fixed map over the floor, computed once
per room and source and sampled bilinearly while rendering.  Simplifications: the walker and the
obstacles do not shadow bounced light; the bounce is diffuse only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .leds import LightSource, lambertian_irradiance


@dataclass(frozen=True)
class Wall:
    """A vertical rectangle from ``p0_xy`` to ``p1_xy`` (room frame), from z = 0 to ``height_m``."""

    p0_xy_m: np.ndarray
    p1_xy_m: np.ndarray
    height_m: float
    albedo: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.albedo <= 1.0:
            raise ConfigError(f"wall albedo must be in [0, 1], got {self.albedo}")
        if not self.height_m > 0 or np.allclose(self.p0_xy_m, self.p1_xy_m):
            raise ConfigError("a wall needs height_m > 0 and two distinct end points")


def room_walls(floor_bounds_m: np.ndarray, height_m: float, albedo: float) -> tuple[Wall, ...]:
    (x0, y0), (x1, y1) = np.asarray(floor_bounds_m, dtype=float)
    corners = [np.array(c) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    return tuple(Wall(corners[i], corners[(i + 1) % 4], height_m, albedo) for i in range(4))


def _patches(wall: Wall, patch_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Patch centres (P, 3), the wall's unit normal (3,) and the patch area."""
    along = wall.p1_xy_m - wall.p0_xy_m
    length = float(np.linalg.norm(along))
    nu = max(1, int(np.ceil(length / patch_m)))
    nz = max(1, int(np.ceil(wall.height_m / patch_m)))
    du, dz = length / nu, wall.height_m / nz
    u = (np.arange(nu) + 0.5) / nu
    z = (np.arange(nz) + 0.5) * dz
    uu, zz = np.meshgrid(u, z, indexing="ij")
    xy = wall.p0_xy_m + uu.reshape(-1, 1) * along
    centres = np.column_stack([xy, zz.reshape(-1)])
    normal = np.array([-along[1], along[0], 0.0]) / length
    return centres, normal, du * dz


def bounce_irradiance(src: LightSource, walls: tuple[Wall, ...], p_floor: np.ndarray, patch_m: float = 0.25) -> np.ndarray:
    """One-bounce irradiance (W/m^2) at floor points ``p_floor`` (N, 3), z = 0, from ``src``."""
    F = np.asarray(p_floor, dtype=float).reshape(-1, 3)
    total = np.zeros(len(F))
    for wall in walls:
        W, n, area = _patches(wall, patch_m)
        side_src = np.sign((src.position_m - W) @ n)  # (P,)
        n_toward_src = side_src[:, None] * n  # two-sided wall: the face the source sees
        E_w = lambertian_irradiance(src.position_m, src.power_w, src.lambertian_m, W, n_toward_src)
        flux = wall.albedo * E_w / np.pi * area  # radiance * area, (P,)
        rx = F[:, 0:1] - W[None, :, 0]
        ry = F[:, 1:2] - W[None, :, 1]
        wz = W[None, :, 2]
        r2 = rx * rx + ry * ry + wz * wz
        cos_w_r = rx * n_toward_src[None, :, 0] + ry * n_toward_src[None, :, 1]  # = r cos(theta_W)
        # cos(theta_W) cos(theta_F) / r^2 = (cos_w_r / r) (wz / r) / r^2 = cos_w_r wz / r^4
        total += (np.where(cos_w_r > 0, cos_w_r, 0.0) * wz / (r2 * r2)) @ flux
    return total


@dataclass(frozen=True)
class FloorMap:
    """A scalar field on a regular floor grid, sampled bilinearly (cv2.remap)."""

    origin_xy_m: np.ndarray  # (2,) centre of cell [0, 0]
    step_m: float
    values: np.ndarray  # (ny, nx) float32

    def pixel_coords(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        map_x = ((xy[..., 0] - self.origin_xy_m[0]) / self.step_m).astype(np.float32)
        map_y = ((xy[..., 1] - self.origin_xy_m[1]) / self.step_m).astype(np.float32)
        return map_x, map_y


def bounce_map(src: LightSource, walls: tuple[Wall, ...], floor_bounds_m: np.ndarray, step_m: float = 0.1,
               patch_m: float = 0.25, chunk: int = 2048) -> FloorMap:
    """Precompute ``bounce_irradiance`` on a floor grid covering the room (one cell of margin)."""
    (x0, y0), (x1, y1) = np.asarray(floor_bounds_m, dtype=float)
    xs = np.arange(x0 - step_m, x1 + 1.5 * step_m, step_m)
    ys = np.arange(y0 - step_m, y1 + 1.5 * step_m, step_m)
    xx, yy = np.meshgrid(xs, ys)
    pts = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])
    vals = np.concatenate([bounce_irradiance(src, walls, pts[i:i + chunk], patch_m) for i in range(0, len(pts), chunk)])
    return FloorMap(np.array([xs[0], ys[0]]), step_m, vals.reshape(xx.shape).astype(np.float32))
