"""The frame renderer: a ``World`` (room, lights, floor, camera) that renders one frame.

Per frame and tile (the whole image, or one window in the 1920x1080 mode):

1. Coarse grid (every ``coarse_step_px`` pixels): intersect the camera rays with the floor
   z = 0, and per light k compute the smooth geometric gains -- direct irradiance (leds.py) times
   the shadow test of that (floor point, light) segment (occlusion.py), grass depth shadowing,
   the one-bounce wall light (multipath.py) -- split into a diffuse gain Gd_k = E_k / pi and a
   specular gain Gs_k = E_k * lobe_k (floor.py).
2. Full resolution: bilinear upsampling of the coarse gains (cv2.resize, exact bilinear with
   the sample placement of camera.Tile), the per-pixel floor texture (albedo, ks, grass canopy)
   sampled with cv2.remap at the pixel's floor point, and the exposure integral of eq. (2) per
   (light, image row) in closed form (leds.exposure_integral; rolling shutter: row r starts
   r * line_time_s after the frame).
3. electrons = e_gain(px) [albedo(px) sum_k Gd_k W_k(row) + ks(px) sum_k Gs_k W_k(row)], then
   the sensor chain of camera.py.

The pose is held constant during a frame (no motion blur, no rolling-shutter warping of the
geometry: only the timing of the light signal follows the rows).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..records import FloorZone, Led, Room
from .ambient import fluorescent_sources
from .camera import Tile, make_tiles, normal_table, sensor_readout, tone_curve_lut
from .fixtures import draw_fixtures
from .floor import GRASS_BLADE_M, GRASS_SIGMA, blinn_phong_lobe, build_floor, grass_depth_shadow
from .leds import LightSource, exposure_integral, floor_irradiance, sinc_attenuation
from .multipath import Wall, bounce_map, room_walls
from .occlusion import Box, Cylinder, body_cylinder, visibility
from .scenario import Scenario

_PRNU_STREAM = (0xCA3E, 1)  # the phone's fixed pattern: same in every recording
PENUMBRA_M = 0.03  # soft shadow edge width at the occluder (a fixture of ~3 cm light-emitting area)


@dataclass(frozen=True)
class TileGains:
    """Noise-free per-pixel terms of one tile for one pose (float32, (h, w) each)."""

    albedo: np.ndarray
    ks: np.ndarray | None
    gd: list[np.ndarray]  # per source, diffuse gain (W/m^2/sr per unit waveform)
    gs: list[np.ndarray] | None  # per source, specular gain
    sun: np.ndarray | None  # sunlight radiance per unit albedo (W/m^2/sr)


class World:
    """Everything static about a scenario; ``render`` makes one frame.

    ``phases_rad`` fixes the LED phases (default: drawn from ``rng`` when given, else 0).  Sources
    are ``self.sources``: the enabled LEDs first (``led_id`` set), then fluorescent lamps.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None, phases_rad=None):
        self.scenario = sc = scenario
        rc = sc.room
        self.cam = sc.camera
        n = len(rc.leds)
        fx = draw_fixtures(rc.seed, n, rc.fixtures, [l.power for l in rc.leds], [l.lambertian_m for l in rc.leds])
        self.fixtures = fx
        if phases_rad is None:
            phases_rad = rng.uniform(0, 2 * np.pi, n) if rng is not None else np.zeros(n)
        sources = []
        for i, led in enumerate(rc.leds):
            if not led.enabled:
                continue
            phase = led.phase_rad if led.phase_rad is not None else float(phases_rad[i])
            sources.append(LightSource(np.asarray(led.position_m, float), led.frequency_hz,
                                       rc.led_power_w * fx.power_factor[i], float(fx.lambertian_m[i]), phase, led_id=i))
        self.n_leds_on = len(sources)
        sources += list(fluorescent_sources(sc.ambient))
        self.sources: tuple[LightSource, ...] = tuple(sources)
        self.room = Room(
            ceiling_height_m=rc.ceiling_height_m,
            floor_bounds_m=np.asarray(rc.floor_bounds_m, float),
            leds=tuple(Led(i, np.asarray(l.position_m, float), l.frequency_hz) for i, l in enumerate(rc.leds)),
            floor_default=rc.floor_default,
            zones=tuple(FloorZone(m, np.asarray(p, float)) for m, p in rc.zones),
        )
        self.floor = build_floor(self.room, rc.seed)
        props = self.floor.props
        self._albedo_map = np.ascontiguousarray(props[..., 0])
        self._ks_map = np.ascontiguousarray(props[..., 1]) if self.floor.has_specular else None
        self._coarse_props = np.ascontiguousarray(props[..., 2:4])  # g, shininess
        self._grass_map = (np.ascontiguousarray(props[..., 2] * GRASS_SIGMA * self.floor.grass_noise)
                           if self.floor.has_grass else None)
        walls: list[Wall] = []
        if rc.wall_albedo is not None:
            walls += list(room_walls(self.room.floor_bounds_m, rc.ceiling_height_m, rc.wall_albedo))
        occluders: list = []
        if rc.movable_wall is not None:
            mw = rc.movable_wall
            walls.append(Wall(np.asarray(mw.p0_xy_m, float), np.asarray(mw.p1_xy_m, float), mw.height_m, mw.albedo))
        for ob in rc.obstacles:
            if ob.kind == "box":
                occluders.append(Box(np.asarray(ob.min_m, float), np.asarray(ob.max_m, float)))
            else:
                occluders.append(Cylinder(np.asarray(ob.center_xy_m, float), float(ob.radius_m), float(ob.height_m)))
        self.walls = tuple(walls)
        self.static_occluders = tuple(occluders)
        self.bounce = [bounce_map(s, self.walls, self.room.floor_bounds_m) if walls else None for s in self.sources]
        self.tiles = make_tiles(self.cam, np.random.default_rng(list(_PRNU_STREAM)))
        self.R_body_from_cam = self.cam.T_body_from_camera[:3, :3]
        self.t_body_cam = self.cam.T_body_from_camera[:3, 3]
        self._normals = normal_table()
        self._lut = tone_curve_lut(self.cam.tone_curve)

    # ---------------------------------------------------------------------------------------
    def camera_pose(self, R_world_from_body: np.ndarray, p_body_in_world: np.ndarray):
        R_wc = R_world_from_body @ self.R_body_from_cam
        return R_wc, p_body_in_world + R_world_from_body @ self.t_body_cam

    def occluders(self, p_body_in_world: np.ndarray, heading_rad: float | None, body: bool | None = None) -> tuple:
        b = self.scenario.body
        use_body = b.shadow if body is None else body
        if not use_body or heading_rad is None:
            return self.static_occluders
        cyl = body_cylinder(p_body_in_world, heading_rad, offset_m=b.offset_m, radius_m=b.radius_m, height_m=b.height_m)
        return self.static_occluders + (cyl,)

    def tile_gains(self, tile: Tile, R_world_from_body, p_body_in_world, occluders: tuple) -> TileGains:
        """Steps 1-2 of the module docstring for one tile (noise-free, per unit waveform)."""
        R_wc, p_c = self.camera_pose(np.asarray(R_world_from_body, float), np.asarray(p_body_in_world, float))
        fl = self.floor
        d = tile.rays_coarse @ R_wc.T  # (gh, gw, 3) world directions
        hit = d[..., 2] < -1e-6
        s = np.minimum(np.where(hit, -p_c[2] / np.where(hit, d[..., 2], -1.0), 0.0), 50.0)
        fx = p_c[0] + s * d[..., 0]
        fy = p_c[1] + s * d[..., 1]
        F = np.stack([fx, fy, np.zeros_like(fx)], axis=-1)
        mx, my = fl.map_coords(F[..., :2])
        mx[~hit] = -1e5  # rays above the horizon: outside the texture (black)
        my[~hit] = -1e5
        to_cam = p_c - F
        to_cam /= np.linalg.norm(to_cam, axis=-1, keepdims=True)
        cos_v = np.clip(to_cam[..., 2], 1e-3, 1.0)
        tan_v = np.sqrt(1.0 - cos_v**2) / cos_v
        if fl.has_grass or fl.has_specular:
            cprops = cv2.remap(self._coarse_props, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            g, shin = cprops[..., 0].astype(float), cprops[..., 1].astype(float)
        up = tile.upsample
        gd, gs = [], [] if fl.has_specular else None
        for k, src in enumerate(self.sources):
            E = floor_irradiance(src.position_m, src.power_w, src.lambertian_m, fx, fy)
            if occluders:
                E = E * visibility(F, src.position_m, occluders, PENUMBRA_M)
            diffuse = E
            if fl.has_grass:
                vec = src.position_m - F
                cos_in = np.clip(vec[..., 2] / np.linalg.norm(vec, axis=-1), 1e-3, 1.0)
                diffuse = E * grass_depth_shadow(g, np.sqrt(1 - cos_in**2) / cos_in, tan_v)
            if self.bounce[k] is not None:
                bm = self.bounce[k]
                bx, by = bm.pixel_coords(F[..., :2])
                diffuse = diffuse + cv2.remap(bm.values, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            gd.append(up(diffuse * (1.0 / np.pi)))
            if gs is not None:
                to_l = src.position_m - F
                to_l /= np.linalg.norm(to_l, axis=-1, keepdims=True)
                gs.append(up(E * blinn_phong_lobe(to_l, to_cam, shin)))
        map_x, map_y = up(mx), up(my)
        albedo = cv2.remap(self._albedo_map, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if self._grass_map is not None:
            shift = -GRASS_BLADE_M / fl.step_m / np.maximum(-d[..., 2], 1e-3)
            gx = up(mx + shift * d[..., 0])
            gy = up(my + shift * d[..., 1])
            gn = cv2.remap(self._grass_map, gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            albedo = albedo * np.maximum(np.float32(0.05), 1.0 + gn)
        ks = None
        if self._ks_map is not None:
            ks = cv2.remap(self._ks_map, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        sun_e = self.scenario.ambient.sun_irradiance_w_m2
        sun = up(np.full(fx.shape, sun_e / np.pi)) if sun_e > 0 else None
        return TileGains(albedo, ks, gd, gs, sun)

    def row_weights(self, tile: Tile, t_exposure_start_s: float) -> np.ndarray:
        """(K, h) exact exposure integrals of each source's waveform per tile row (eq. 2)."""
        rows = tile.r0 + np.arange(tile.h)
        t = t_exposure_start_s + rows * self.cam.line_time_s
        return np.stack([exposure_integral(s, t, self.cam.exposure_s) for s in self.sources]).astype(np.float32)

    def tile_electrons(self, tile: Tile, gains: TileGains, weights: np.ndarray) -> np.ndarray:
        """Noise-free signal electrons of the tile for per-(source, row) weights (K, h)."""
        A = np.zeros((tile.h, tile.w), np.float32)
        tmp = np.empty_like(A)
        for k, gd in enumerate(gains.gd):
            np.multiply(gd, weights[k][:, None], out=tmp)
            A += tmp
        if gains.sun is not None:
            A += gains.sun * np.float32(self.cam.exposure_s)
        e = gains.albedo * A
        if gains.gs is not None and gains.ks is not None:
            S = np.zeros_like(A)
            for k, gsk in enumerate(gains.gs):
                S += gsk * weights[k][:, None]
            e += gains.ks * S
        return e * tile.static_e_gain

    def render(self, t_exposure_start_s: float, R_world_from_body, p_body_in_world, *, heading_rad: float | None = None,
               body: bool | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
        """One 8-bit frame (H, W); zeros outside the rendered windows.

        ``t_exposure_start_s`` is the true start of the exposure of row 0 on the light clock.
        ``rng`` draws the sensor noise and the per-frame LED intensity fluctuation; None (or a
        camera with ``noise: false``) gives the noise-free, quantised image.
        """
        w, h = self.cam.resolution
        img = np.zeros((h, w), np.uint8)
        occ = self.occluders(np.asarray(p_body_in_world, float), heading_rad, body)
        noise_rng = rng if (rng is not None and self.cam.noise) else None
        led_gain = np.ones(len(self.sources), np.float32)
        rin = self.scenario.room.led_intensity_noise_rel
        if noise_rng is not None and rin > 0:
            led_gain[: self.n_leds_on] += rin * noise_rng.standard_normal(self.n_leds_on).astype(np.float32)
        for tile in self.tiles:
            gains = self.tile_gains(tile, R_world_from_body, p_body_in_world, occ)
            weights = self.row_weights(tile, t_exposure_start_s) * led_gain[:, None]
            e = self.tile_electrons(tile, gains, weights)
            img[tile.r0:tile.r0 + tile.h, tile.c0:tile.c0 + tile.w] = sensor_readout(e, tile, self.cam, noise_rng,
                                                                                      self._normals, self._lut)
        return img

    # ---------------------------------------------------------------------------------------
    def source_gains_dn(self, R_world_from_body, p_body_in_world, *, heading_rad=None, body=None) -> list[list[np.ndarray]]:
        """Per tile, per source: linear DN per unit waveform integral at each pixel (noise-free).

        A pixel's linear value is sum_k gains[k](px) * W_k(row) with W_k the exposure integral.
        """
        occ = self.occluders(np.asarray(p_body_in_world, float), heading_rad, body)
        out = []
        for tile in self.tiles:
            g = self.tile_gains(tile, R_world_from_body, p_body_in_world, occ)
            per = []
            for k in range(len(self.sources)):
                v = g.albedo * g.gd[k]
                if g.gs is not None and g.ks is not None:
                    v = v + g.ks * g.gs[k]
                per.append(v * tile.static_e_gain * tile.dn_gain)
            out.append(per)
        return out


def true_amplitudes(world: World, R_world_from_body, p_body_in_world, window_px: tuple[int, int, int, int], *,
                    heading_rad: float | None = None, body: bool | None = None) -> np.ndarray:
    """Analytic |B_q| (eq. 3 normalisation 1/N) of each source at its aliased bin, in linear DN.

    ``window_px`` = (u0, v0, width, height) of the POI (inside one rendered tile).  For a static
    pose, with f_k N / f_c an integer and the bin neither 0 nor N/2, the POI mean's DFT at the bin
    has magnitude

        |B| = |mean_px G_k(px) exp(j 2 pi f_k r(px) line_time)| * T |sinc(pi f_k T)| / 2,

    (eq. 4 with eta T_c = T; the phasor mean accounts for the rolling shutter across the POI's
    rows).  Rectified (fluorescent) sources get the amplitude of their first tone, 2 f_mains:
    the cos(2x) coefficient 4/(3 pi) of |sin x| times depth pi/2, i.e. (2/3) depth.
    Linear tone curve and no clipping assumed.
    """
    u0, v0, ww, hh = window_px
    gains = world.source_gains_dn(R_world_from_body, p_body_in_world, heading_rad=heading_rad, body=body)
    T = world.cam.exposure_s
    for tile, per in zip(world.tiles, gains):
        if tile.c0 <= u0 and u0 + ww <= tile.c0 + tile.w and tile.r0 <= v0 and v0 + hh <= tile.r0 + tile.h:
            rows = np.arange(v0, v0 + hh)[:, None]
            out = []
            for src, g in zip(world.sources, per):
                patch = g[v0 - tile.r0:v0 - tile.r0 + hh, u0 - tile.c0:u0 - tile.c0 + ww].astype(float)
                f = src.frequency_hz if src.waveform == "sine" else 2.0 * src.frequency_hz
                amp = 1.0 if src.waveform == "sine" else (2.0 / 3.0) * src.flicker_depth
                ph = np.exp(2j * np.pi * f * rows * world.cam.line_time_s)
                out.append(abs(np.mean(patch * ph)) * T * sinc_attenuation(f, T) * amp / 2.0)
            return np.array(out)
    raise ValueError(f"window {window_px} is not inside a rendered tile")


def render_frames(world: World, t_start_s, R_world_from_body, p_body_in_world, *, heading_rad=None,
                  body: bool | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
    """(N, H, W) uint8 frames for N poses (R (N, 3, 3), p (N, 3)) and exposure starts (N,) in s.

    A convenience loop over ``World.render`` for code that wants frames without files (VLP
    tests); ``heading_rad`` (N,) places the body when the scenario has one.
    """
    t = np.atleast_1d(np.asarray(t_start_s, dtype=float))
    R = np.asarray(R_world_from_body, dtype=float).reshape(-1, 3, 3)
    p = np.asarray(p_body_in_world, dtype=float).reshape(-1, 3)
    head = [None] * len(t) if heading_rad is None else np.atleast_1d(heading_rad)
    return np.stack([world.render(float(t[i]), R[i % len(R)], p[i % len(p)], heading_rad=head[i], body=body, rng=rng)
                     for i in range(len(t))])
