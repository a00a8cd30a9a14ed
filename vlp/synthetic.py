"""Small synthetic inputs for tests and ``tools.bench_vlp`` (not the project simulator).

- ``paper_room``: the paper's room (Section 4.1): four LEDs at 2.6 m, 101/106/113/120 Hz.
- ``paper_camera``: a pinhole scaled from the paper's 1920 x 1080 stream (principal point
  (959.07, 524.86), Section 5.3; focal length of a ~65 deg horizontal field of view), rear camera
  T_body_from_camera = diag(1, -1, -1) (CONVENTIONS.md).
- ``render_frames``: frames of a static pose lit by generalised-Lambertian point sources
  (cos^m(phi) cos(psi) / D^2 per LED, NOT the sech model), each LED emitting
  P_k (1 + depth sin(2 pi f_k t + phase_k)), integrated over the exposure (rolling shutter: row
  r starts r * line_time later), times a per-pixel floor albedo, through the tone curve, plus
  Gaussian noise, quantised to 8 or 16 bits.
"""
from __future__ import annotations

import numpy as np

from datasets.frames import R_BODY_FROM_REAR_CAMERA, matrix_from_euler_ypr
from datasets.records import CameraModel, Led, Room

from .intensity import tone_curve as forward_tone_curve
from .joint import floor_points_from_pose
from .pose import undistort_pixels

PAPER_LEDS_M = ((1.0, 0.5, 2.6), (1.0, 3.0, 2.6), (3.2, 0.5, 2.6), (3.2, 3.0, 2.6))
PAPER_FREQUENCIES_HZ = (101.0, 106.0, 113.0, 120.0)


def paper_room(power=(1.0, 1.0, 1.0, 1.0), lambertian_m=(1.0, 1.0, 1.0, 1.0), phase_rad=(0.0, 0.7, 1.9, 2.8)) -> Room:
    leds = tuple(Led(i, np.array(p), f, power=pw, lambertian_m=m, phase_rad=ph)
                 for i, (p, f, pw, m, ph) in enumerate(zip(PAPER_LEDS_M, PAPER_FREQUENCIES_HZ, power,
                                                            lambertian_m, phase_rad)))
    return Room(2.6, np.array([[0.0, 0.0], [4.0, 4.0]]), leds, floor_default="white_mat")


def paper_camera(resolution=(640, 360), rate_hz: float = 50.0, exposure_s: float | None = 0.002,
                 line_time_s: float = 0.0, distortion=(0.0, 0.0, 0.0, 0.0), tone_curve: str = "linear",
                 lever_arm_m=(0.0, 0.0, 0.0)) -> CameraModel:
    w, h = resolution
    s = w / 1920.0
    f = 960.0 / np.tan(np.radians(32.5)) * s
    T = np.eye(4)
    T[:3, :3] = R_BODY_FROM_REAR_CAMERA
    T[:3, 3] = lever_arm_m
    return CameraModel(rate_hz, (w, h), np.array([f, f, 959.07 * s, 524.86 * h / 1080.0]),
                       np.array(distortion, float), T, exposure_s, line_time_s, tone_curve)


def pose_from_ypr_deg(p_m, yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0):
    return np.asarray(p_m, float), matrix_from_euler_ypr(*np.radians([yaw_deg, pitch_deg, roll_deg]))


def lambertian_irradiance(room: Room, floor_xy: np.ndarray) -> np.ndarray:
    """(…, K) irradiance P (m+1)/(2 pi) cos^m(phi) cos(psi) / D^2 at floor points (…, 2)."""
    pos = room.led_positions_m
    power = np.array([1.0 if l.power is None else l.power for l in room.leds])
    m = np.array([1.0 if l.lambertian_m is None else l.lambertian_m for l in room.leds])
    dxy = np.asarray(floor_xy, float)[..., None, :] - pos[:, :2]
    h = pos[:, 2]
    D2 = np.sum(dxy**2, axis=-1) + h * h
    cos = h / np.sqrt(D2)
    return power * (m + 1.0) / (2.0 * np.pi) * cos**m * cos / D2


def _modulation(room: Room, camera: CameraModel, pix: np.ndarray, n_frames: int, t0_ns: int):
    """What both renderers share: LED frequencies and phases, the exposure time and its sinc
    (eq. 4), each pixel's rolling-shutter row delay, and the frame stamps."""
    f = room.led_frequencies_hz
    ph = np.array([0.0 if l.phase_rad is None else l.phase_rad for l in room.leds])
    tau = camera.exposure_s or 0.0
    row_delay = pix[:, 1] * camera.line_time_s
    t_ns = t0_ns + np.round(np.arange(n_frames) * 1e9 / camera.rate_hz).astype(np.int64)
    return f, ph, tau, np.sinc(f * tau), row_delay, t_ns


def render_frames(room: Room, camera: CameraModel, p_m, R_world_from_body, n_frames: int,
                  rng: np.random.Generator, *, t0_ns: int = 1_000_000_000, depth: float = 0.5,
                  full_scale: float = 1.2, noise_std: float = 0.0, albedo_texture: float = 0.0,
                  bit_depth: int = 8, shading: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns (T,), frames (T, H, W) uint8/uint16) of a static pose (see module docstring).

    ``full_scale``: irradiance mapped to the top code; ``noise_std`` in codes; ``albedo_texture``:
    relative std of a per-pixel albedo; ``shading``: lens shading depth (cos^4-like falloff).
    """
    w, h = camera.width, camera.height
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    pix = np.column_stack([uu.ravel(), vv.ravel()])
    pts, hits = floor_points_from_pose(camera, p_m, R_world_from_body, undistort_pixels(camera, pix))
    E = lambertian_irradiance(room, pts[:, :2])  # (HW, K)
    E[~hits] = 0.0
    albedo = 0.8 * (1.0 + albedo_texture * rng.standard_normal(len(pix)))
    fx, fy, cx, cy = camera.intrinsics
    r2 = ((pix[:, 0] - cx) / fx) ** 2 + ((pix[:, 1] - cy) / fy) ** 2
    vign = 1.0 - shading * (1.0 - 1.0 / (1.0 + r2) ** 2)
    gain = albedo * vign
    f, ph, tau, sinc, row_delay, t_ns = _modulation(room, camera, pix, n_frames, t0_ns)
    top = float(2**bit_depth - 1)
    frames = np.empty((n_frames, h, w), dtype=np.uint8 if bit_depth == 8 else np.uint16)
    for n in range(n_frames):
        t_mid = t_ns[n] * 1e-9 + row_delay[:, None] + tau / 2.0  # (HW, 1)
        mod = 1.0 + depth * sinc * np.sin(2.0 * np.pi * f * t_mid + ph)
        irr = gain * np.sum(E * mod, axis=1) / full_scale
        code = forward_tone_curve(np.clip(irr, 0.0, 1.0), camera.tone_curve) * top
        if noise_std:
            code = code + noise_std * rng.standard_normal(code.shape)
        frames[n] = np.clip(np.round(code), 0, top).reshape(h, w)
    return t_ns, frames


def render_poi_series(room: Room, camera: CameraModel, p_m, R_world_from_body, layout, n_frames: int,
                      rng: np.random.Generator, *, t0_ns: int = 1_000_000_000, depth: float = 0.5,
                      full_scale: float = 1.2, albedo_texture: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns (T,), (T, P) noiseless linear POI means) with the physics of ``render_frames``,
    evaluated on the POI pixels only (fast: for Monte-Carlo studies that add noise afterwards)."""
    from .intensity import patch_index

    idx = patch_index(layout, camera.width)  # (P, S*S)
    pix = np.column_stack([idx.ravel() % camera.width, idx.ravel() // camera.width]).astype(float)
    pts, hits = floor_points_from_pose(camera, p_m, R_world_from_body, undistort_pixels(camera, pix))
    E = lambertian_irradiance(room, pts[:, :2])
    E[~hits] = 0.0
    gain = 0.8 * (1.0 + albedo_texture * rng.standard_normal(len(pix)))
    f, ph, tau, sinc, row_delay, t_ns = _modulation(room, camera, pix, n_frames, t0_ns)
    out = np.empty((n_frames, idx.shape[0]))
    for n in range(n_frames):
        t_mid = t_ns[n] * 1e-9 + row_delay[:, None] + tau / 2.0
        irr = gain * np.sum(E * (1.0 + depth * sinc * np.sin(2.0 * np.pi * f * t_mid + ph)), axis=1) / full_scale
        out[n] = irr.reshape(idx.shape).mean(axis=1)
    return t_ns, out
