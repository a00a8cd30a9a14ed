"""The phone camera: geometry (pinhole + OpenCV distortion) and the sensor chain.

Geometry: a pixel (u, v) (distorted image coordinates, CONVENTIONS.md) is undistorted with
OpenCV's radial-tangential model (cv2.undistortPoints with a convergence criterion) to the normalised ray (x_n, y_n, 1)
in the camera frame; rays are precomputed once per camera.

Radiometry (camera equation, e.g. Horn, "Robot Vision", 10.3; Janesick, "Photon Transfer"):
a floor patch of radiance L gives the pixel the irradiance E_px = L (pi/4) (1/N^2) cos^4(theta)
(natural vignetting, theta the ray's angle to the optical axis), so the signal in electrons is

    e = QE * E_px * A_px * T_exp * lambda / (h c) * (1 + PRNU(px))

with A_px the pixel area and lambda = 550 nm.  Shot noise (Poisson, in its Gaussian limit with
variance e) and read noise add in electrons; the well clips at ``full_well_e``.  The ISP then
applies the ISO gain (DN per electron = ISO / ``iso_unity``) and a lens-shading correction that
divides by cos^4(theta) but leaves a residual 1 + c2 r^2 + c4 r^4 (r = radius / half diagonal),
the tone curve (linear, sRGB, or gamma:g) and 8-bit quantisation with clipping.

Default constants are an iPhone-7-class module (paper Section 4.2): f/1.8, 1.22 um pixels,
QE 0.6, full well 4500 e-, read noise 2.5 e- rms; base ISO 25 maps the full well to 255 DN, so
the gain is ISO / 440 DN per electron.  With the paper's settings (ISO 500, 1/500 s) and the
nominal 4 W fixture the white mat 1 m from LED 0's foot sits near 50 DN (mean over the cycle).

Frame-level noise (see docs/simulator.md, "Noise profile"): the true start of each exposure
jitters by ``frame_jitter_s`` (rms) around the written timestamp.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from .. import tonecurve
from ..errors import ConfigError

H_PLANCK = 6.62607015e-34
C_LIGHT = 2.99792458e8
LAMBDA_M = 550e-9


@dataclass(frozen=True)
class CameraConfig:
    resolution: tuple[int, int] = (640, 360)  # (width, height)
    rate_hz: float = 50.0
    intrinsics: tuple[float, float, float, float] | None = None  # fx, fy, cx, cy; None: from hfov
    hfov_deg: float = 64.0
    distortion: tuple[float, ...] = (0.05, -0.08, 3e-4, -2e-4)
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # camera origin in the body frame
    exposure_s: float = 0.002
    line_time_s: float = 2.0e-5
    iso: float = 500.0
    tone_curve: str = "linear"
    f_number: float = 1.8
    pixel_pitch_m: float = 1.22e-6
    quantum_efficiency: float = 0.6
    full_well_e: float = 4500.0
    read_noise_e: float = 2.5
    iso_unity: float = 440.0  # ISO of 1 DN/e-: base ISO 25 maps the 4500 e- well to 255 DN
    prnu_rel: float = 0.01
    lens_shading_residual: tuple[float, float] = (0.06, -0.02)  # c2, c4
    drop_probability: float = 0.0
    frame_jitter_s: float = 0.0
    coarse_step_px: int = 8
    windows_px: tuple[tuple[int, int], ...] = ()  # render only these window centres (u, v)
    window_half_px: int = 32
    noise: bool = True  # False: noise-free sensor (tests, analytic checks)

    def __post_init__(self) -> None:
        w, h = self.resolution
        checks = [
            (w > 0 and h > 0, "resolution must be positive"),
            (self.rate_hz > 0, "rate_hz must be > 0"),
            (0 < self.exposure_s < 1.0 / self.rate_hz, "exposure_s must be in (0, 1/rate_hz)"),
            (self.line_time_s >= 0 and self.line_time_s * h < 1.0 / self.rate_hz, "line_time_s * height must be < 1/rate_hz"),
            (self.iso > 0 and self.iso_unity > 0, "iso must be > 0"),
            (self.f_number > 0 and self.pixel_pitch_m > 0, "f_number and pixel_pitch_m must be > 0"),
            (0 < self.quantum_efficiency <= 1, "quantum_efficiency must be in (0, 1]"),
            (self.full_well_e > 0 and self.read_noise_e >= 0, "full_well_e > 0 and read_noise_e >= 0"),
            (0 <= self.prnu_rel < 0.5, "prnu_rel must be in [0, 0.5)"),
            (0 <= self.drop_probability < 1, "drop_probability must be in [0, 1)"),
            (self.frame_jitter_s >= 0, "frame_jitter_s must be >= 0"),
            (self.coarse_step_px >= 1 and w % self.coarse_step_px == 0 and h % self.coarse_step_px == 0,
             "coarse_step_px must divide the resolution"),
            (2 * self.window_half_px % self.coarse_step_px == 0, "2 * window_half_px must be a multiple of coarse_step_px"),
            (0 < self.hfov_deg < 170, "hfov_deg must be in (0, 170)"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"camera: {msg}")
        tone_curve_lut(self.tone_curve)  # validates the name

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics_vec
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def intrinsics_vec(self) -> np.ndarray:
        if self.intrinsics is not None:
            return np.asarray(self.intrinsics, dtype=float)
        w, h = self.resolution
        f = (w / 2.0) / np.tan(np.radians(self.hfov_deg) / 2.0)
        return np.array([f, f, (w - 1) / 2.0, (h - 1) / 2.0])

    @property
    def T_body_from_camera(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # rear camera, portrait (CONVENTIONS.md)
        T[:3, 3] = self.lever_arm_m
        return T

    @property
    def electrons_per_radiance_s(self) -> float:
        """e- per (W m^-2 sr^-1 * s) at the image centre (camera equation above)."""
        photons_per_joule = LAMBDA_M / (H_PLANCK * C_LIGHT)
        return (np.pi / 4.0) / self.f_number**2 * self.pixel_pitch_m**2 * self.quantum_efficiency * photons_per_joule

    @property
    def gain_dn_per_e(self) -> float:
        return self.iso / self.iso_unity


def tone_curve_lut(name: str, size: int = 4096, top: float = 256.0) -> np.ndarray | None:
    """8-bit output for linear DN in [0, top) sampled at ``size`` steps (None for linear)."""
    x = (np.arange(size) + 0.5) * (top / size) / 255.0
    x = np.clip(x, 0.0, 1.0)
    if tonecurve.check(name) == "linear":
        return None
    y = tonecurve.encode(x, name)
    return np.clip(np.rint(255.0 * y), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Tile:
    """A rectangle of the image rendered at full resolution with a coarse grid for smooth terms.

    The coarse grid has one sample of margin on each side: sample j (j = 0 .. w/step + 1) sits at
    tile column (j - 0.5) step - 0.5.  Resizing it by ``step`` with cv2.resize(INTER_LINEAR)
    (whose sample convention is exactly this) and cropping ``step`` pixels on each side is exact
    bilinear interpolation everywhere in the tile, borders included (``Tile.upsample``).
    """

    r0: int
    c0: int
    h: int
    w: int
    step: int
    rays_full: np.ndarray  # (h, w, 2) normalised (x_n, y_n), z_n = 1
    rays_coarse: np.ndarray  # (h/step + 2, w/step + 2, 3) unit-free (x_n, y_n, 1)
    static_e_gain: np.ndarray  # (h, w) float32: e- per (radiance * s), incl. cos^4 and PRNU
    dn_gain: np.ndarray  # (h, w) float32: ISO gain * lens-shading correction

    def upsample(self, coarse: np.ndarray) -> np.ndarray:
        """Exact bilinear interpolation of a coarse-grid field to the tile's pixels (float32)."""
        s = self.step
        big = cv2.resize(np.asarray(coarse, dtype=np.float32), (self.w + 2 * s, self.h + 2 * s),
                         interpolation=cv2.INTER_LINEAR)
        return big[s:s + self.h, s:s + self.w]


def _undistort(cfg: CameraConfig, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    pts = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    und = cv2.undistortPoints(pts, cfg.K, np.asarray(cfg.distortion, dtype=float), None, None, None, crit)
    return und.reshape(u.shape + (2,))


def make_tiles(cfg: CameraConfig, rng_prnu: np.random.Generator) -> tuple[Tile, ...]:
    """The full frame as one tile, or one tile per requested window (1920x1080 mode)."""
    w, h = cfg.resolution
    if cfg.windows_px:
        s = cfg.window_half_px
        rects = []
        for (u, v) in cfg.windows_px:
            c0 = int(np.clip(int(round(u)) - s, 0, w - 2 * s))
            r0 = int(np.clip(int(round(v)) - s, 0, h - 2 * s))
            rects.append((r0, c0, 2 * s, 2 * s))
    else:
        rects = [(0, 0, h, w)]
    prnu_full = None
    if cfg.prnu_rel > 0:  # one fixed pattern per camera, drawn for the whole sensor
        prnu_full = (1.0 + cfg.prnu_rel * rng_prnu.standard_normal((h, w))).astype(np.float32)
    half_diag = 0.5 * np.hypot(w, h)
    c2, c4 = cfg.lens_shading_residual
    cx, cy = cfg.intrinsics_vec[2:]
    tiles = []
    for r0, c0, th, tw in rects:
        step = cfg.coarse_step_px
        vv, uu = np.mgrid[r0:r0 + th, c0:c0 + tw].astype(float)
        rays_full = _undistort(cfg, uu, vv).astype(np.float32)
        gv = r0 + (np.arange(th // step + 2) - 0.5) * step - 0.5
        gu = c0 + (np.arange(tw // step + 2) - 0.5) * step - 0.5
        guu, gvv = np.meshgrid(gu, gv)
        rc = _undistort(cfg, guu, gvv)
        rays_coarse = np.concatenate([rc, np.ones(rc.shape[:2] + (1,))], axis=-1)
        cos_theta = 1.0 / np.sqrt(1.0 + rays_full[..., 0].astype(float) ** 2 + rays_full[..., 1].astype(float) ** 2)
        cos4 = cos_theta**4
        e_gain = cfg.electrons_per_radiance_s * cos4
        if prnu_full is not None:
            e_gain = e_gain * prnu_full[r0:r0 + th, c0:c0 + tw]
        r = np.hypot(uu - cx, vv - cy) / half_diag
        lsc = (1.0 + c2 * r**2 + c4 * r**4) / cos4
        tiles.append(Tile(r0, c0, th, tw, step, rays_full, rays_coarse,
                          e_gain.astype(np.float32), (cfg.gain_dn_per_e * lsc).astype(np.float32)))
    return tuple(tiles)


def normal_table(bits: int = 16) -> np.ndarray:
    """Inverse normal CDF at (i + 0.5) / 2^bits: a fast seeded Gaussian via integer draws."""
    n = 1 << bits
    return ndtri((np.arange(n) + 0.5) / n).astype(np.float32)


def sensor_readout(electrons: np.ndarray, tile: Tile, cfg: CameraConfig, rng: np.random.Generator | None,
                   normals: np.ndarray, lut: np.ndarray | None) -> np.ndarray:
    """Electrons -> 8-bit pixels: shot + read noise, full well, ISO gain x LSC, tone curve."""
    e = electrons
    if cfg.noise and rng is not None:
        sigma = np.sqrt(np.maximum(e, 0.0) + np.float32(cfg.read_noise_e**2))
        z = np.take(normals, rng.integers(0, len(normals), e.shape, dtype=np.uint16))
        e = e + sigma * z
    np.clip(e, 0.0, np.float32(cfg.full_well_e), out=e)
    dn = e * tile.dn_gain
    if lut is None:  # saturate_cast: round to nearest and clip to [0, 255] (dn >= 0 here)
        return cv2.convertScaleAbs(dn)
    idx = np.clip(dn * np.float32(len(lut) / 256.0), 0, len(lut) - 1).astype(np.int32)
    return np.take(lut, idx)
