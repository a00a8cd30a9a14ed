"""The floor: materials of the paper's Figure 6, a texture fixed to the floor, zones.

Reflectance (radiance L toward the camera per unit irradiance E from a source):

    L = E [ albedo(F) / pi  +  ks(F) (n + 8) / (8 pi) (N . H)^n ]

the Lambertian term plus an energy-normalised Blinn-Phong lobe (Blinn 1977; normalisation of
Akenine-Moller et al., "Real-Time Rendering", 3rd ed., eq. 7.49), with N the floor normal and
H the half vector between the directions to the source and to the camera, so the hot spots of
glossy wood and marble move with the camera.  ``albedo(F)`` and ``ks(F)`` carry a procedural
texture fixed to floor coordinates (seeded by the room), so the pattern slides through the image
as the phone moves, exactly as a real floor does.

Artificial grass (Section 5.2.2: "diffusely reflects light... the signal is not received
correctly"): blades of height h_g above the backing.  (a) A per-pixel random attenuation
max(0.05, 1 + g sigma_g n(F_top)), n a unit-variance noise fixed to the floor and sampled where the
camera ray enters the canopy, F_top = F - d_xy h_g / |d_z| (so it changes with the view
direction: parallax), and (b) depth shadowing exp(-g kappa (tan psi + tan theta_v)) for light
arriving at incidence psi and leaving at view angle theta_v.

Albedo values are broadband diffuse reflectances typical of the surfaces (white synthetic mat
~0.8, grey ~0.4, black ~0.06, oiled wood ~0.3-0.35, polished marble ~0.65, green turf ~0.12);
they are plausible figures, not measurements of the paper's samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError
from ..records import MATERIALS, Room


@dataclass(frozen=True)
class Material:
    albedo: float  # diffuse reflectance
    ks: float = 0.0  # specular weight of the Blinn-Phong lobe
    shininess: float = 1.0  # Blinn-Phong exponent n
    texture: str = "mat"  # mat | wood | marble | grass
    texture_contrast: float = 0.05
    grass: float = 0.0  # grass strength g (0 = no canopy)


MATERIAL_TABLE: dict[str, Material] = {
    "white_mat": Material(0.80, texture="mat", texture_contrast=0.04),
    "gray_mat": Material(0.40, texture="mat", texture_contrast=0.06),
    "black_mat": Material(0.06, texture="mat", texture_contrast=0.10),
    "matte_wood": Material(0.35, ks=0.01, shininess=12.0, texture="wood", texture_contrast=0.12),
    "glossy_wood": Material(0.30, ks=0.08, shininess=400.0, texture="wood", texture_contrast=0.12),
    "marble": Material(0.65, ks=0.04, shininess=150.0, texture="marble", texture_contrast=0.15),
    "artificial_grass": Material(0.12, texture="grass", texture_contrast=0.25, grass=0.7),
}
assert set(MATERIAL_TABLE) == set(MATERIALS)

GRASS_BLADE_M = 0.025  # h_g
GRASS_SIGMA = 1.0  # sigma_g: per-pixel attenuation spread at g = 1
GRASS_KAPPA = 0.6  # depth-shadowing coefficient
_TEXTURE_STREAM = 0x7E47


@dataclass(frozen=True)
class FloorAppearance:
    """Per-floor-cell properties on a regular grid (sampled with cv2.remap).

    ``props`` channels: 0 textured albedo, 1 textured ks, 2 grass strength g, 3 shininess n.
    ``grass_noise`` is the unit-variance canopy noise n (zeros when the room has no grass).
    """

    origin_xy_m: np.ndarray  # (2,) centre of cell [0, 0]
    step_m: float
    props: np.ndarray  # (ny, nx, 4) float32
    grass_noise: np.ndarray  # (ny, nx) float32
    bounds_m: np.ndarray  # (2, 2) floor bounds; outside them the floor is not rendered
    has_specular: bool
    has_grass: bool

    def map_coords(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        map_x = ((xy[..., 0] - self.origin_xy_m[0]) * (1.0 / self.step_m)).astype(np.float32)
        map_y = ((xy[..., 1] - self.origin_xy_m[1]) * (1.0 / self.step_m)).astype(np.float32)
        return map_x, map_y


def _noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """Unit-variance smooth value noise with correlation length ``cell`` grid cells."""
    ny, nx = shape
    gy, gx = max(2, int(np.ceil(ny / cell)) + 2), max(2, int(np.ceil(nx / cell)) + 2)
    coarse = rng.standard_normal((gy, gx)).astype(np.float32)
    out = cv2.resize(coarse, (int(gx * cell), int(gy * cell)), interpolation=cv2.INTER_CUBIC)[:ny, :nx]
    return (out - out.mean()) / (out.std() + 1e-12)


def _texture(kind: str, rng: np.random.Generator, xx: np.ndarray, yy: np.ndarray, step_m: float) -> np.ndarray:
    """Zero-mean, roughly unit-amplitude texture pattern for one material kind."""
    shape = xx.shape
    fine = _noise(rng, shape, max(1.0, 0.006 / step_m))
    if kind in ("mat", "grass"):
        return 0.8 * fine + 0.6 * _noise(rng, shape, max(1.0, 0.05 / step_m))
    if kind == "wood":
        plank_w = 0.14
        plank = np.floor(yy / plank_w).astype(int)
        levels = rng.uniform(-1.0, 1.0, plank.max() - plank.min() + 1)
        warp = 3.0 * _noise(rng, shape, max(1.0, 0.2 / step_m))
        grain = np.sin(2.0 * np.pi * (yy / 0.025 + warp))  # ring spacing well above the 4 mm grid
        return 0.6 * levels[plank - plank.min()] + 0.5 * grain + 0.3 * fine
    if kind == "marble":
        turb = _noise(rng, shape, max(1.0, 0.15 / step_m)) + 0.5 * _noise(rng, shape, max(1.0, 0.04 / step_m))
        veins = np.abs(np.sin(2.0 * np.pi * (xx + 0.6 * yy) / 0.5 + 2.5 * turb))
        return 0.8 * (veins - 0.64) / 0.3 + 0.2 * fine
    raise ConfigError(f"unknown texture kind {kind!r}")


def build_floor(room: Room, room_seed: int, step_m: float | None = None) -> FloorAppearance:
    """Rasterise the room's material zones and the seeded texture onto a floor grid."""
    bounds = np.asarray(room.floor_bounds_m, dtype=float)
    extent = float(np.max(bounds[1] - bounds[0]))
    if step_m is None:
        step_m = max(0.004, extent / 1600.0)
    margin = 0.05
    xs = np.arange(bounds[0, 0] - margin, bounds[1, 0] + margin + step_m / 2, step_m)
    ys = np.arange(bounds[0, 1] - margin, bounds[1, 1] + margin + step_m / 2, step_m)
    xx, yy = np.meshgrid(xs, ys)
    code = np.full(xx.shape, MATERIALS.index(room.floor_default or "white_mat"), dtype=np.int8)
    xy = np.stack([xx, yy], axis=-1)
    for zone in room.zones:  # later zones win, as Room.material_at
        (zx0, zy0), (zx1, zy1) = zone.polygon_m.min(axis=0), zone.polygon_m.max(axis=0)
        iy = slice(int(np.searchsorted(ys, zy0)), int(np.searchsorted(ys, zy1, side="right")))
        ix = slice(int(np.searchsorted(xs, zx0)), int(np.searchsorted(xs, zx1, side="right")))
        sub = code[iy, ix]
        sub[zone.contains(xy[iy, ix])] = MATERIALS.index(zone.material)
    rng = np.random.default_rng([int(room_seed), _TEXTURE_STREAM])
    props = np.zeros(xx.shape + (4,), dtype=np.float32)
    grass_noise = np.zeros(xx.shape, dtype=np.float32)
    present = set(np.unique(code).tolist())
    for i, name in enumerate(MATERIALS):  # fixed order: the rng stream does not depend on zone order
        if i not in present:
            continue
        mat = MATERIAL_TABLE[name]
        mask = code == i
        tex = _texture(mat.texture, rng, xx, yy, step_m)
        mult = np.clip(1.0 + mat.texture_contrast * tex, 0.05, None)
        props[..., 0][mask] = (mat.albedo * mult)[mask]
        props[..., 1][mask] = (mat.ks * mult)[mask]
        props[..., 2][mask] = mat.grass
        props[..., 3][mask] = mat.shininess
        if mat.grass > 0:
            grass_noise[mask] = _noise(rng, xx.shape, max(1.0, 0.003 / step_m))[mask]
    inside = (xx >= bounds[0, 0]) & (xx <= bounds[1, 0]) & (yy >= bounds[0, 1]) & (yy <= bounds[1, 1])
    props[..., 0][~inside] = 0.0  # beyond the walls: not rendered (black)
    props[..., 1][~inside] = 0.0
    has_spec = bool(np.any(props[..., 1] > 0))
    has_grass = bool(np.any(props[..., 2] > 0))
    return FloorAppearance(np.array([xs[0], ys[0]]), step_m, props, grass_noise, bounds, has_spec, has_grass)


def blinn_phong_lobe(to_light: np.ndarray, to_camera: np.ndarray, shininess: np.ndarray) -> np.ndarray:
    """(n + 8)/(8 pi) (N . H)^n with N = +z; inputs (..., 3) unit vectors, ``shininess`` (...)."""
    h = to_light + to_camera
    n_dot_h = np.clip(h[..., 2] / np.linalg.norm(h, axis=-1), 0.0, 1.0)
    return (shininess + 8.0) / (8.0 * np.pi) * n_dot_h**shininess


def grass_depth_shadow(g: np.ndarray, tan_in: np.ndarray, tan_view: np.ndarray) -> np.ndarray:
    """exp(-g kappa (tan psi + tan theta_v)): light lost inside the canopy."""
    return np.exp(-g * GRASS_KAPPA * (np.minimum(tan_in, 10.0) + np.minimum(tan_view, 10.0)))
