"""Per-LED parameters from a calibration walk with known poses (issue 3, Build item 4).

The true pose of every window (ground truth, interpolated to the window centre) puts each
POI's pixel ray on the floor, hence gives the true horizontal distance d_i^k to each LED.  With
the POI gain of every (window, POI) free (projected out in closed form: the gain is linear in
log A), the per-LED parameters of both attenuation models are fitted by least squares on the
whitened log amplitudes (``vlp.floorpoint``'s residual):

- sech (eq. 5):   log A = log g + log C'_k - log(2 cosh(pi sigma_k d / 2))
- lambertian:     log A = log g + log P_k + log((m_k + 1) / 2 pi) + (m_k + 1) log h_k
                          - (m_k + 3) / 2 log(d^2 + h_k^2)

The parameters describe the fixtures, not the camera: exposure, ISO, resolution, POI size,
albedo and lens shading all multiply every LED at a POI alike and are absorbed by the free
gains, and the per-LED exposure sinc is removed beforehand (``vlp.spectrum``).  So scales are
stored relative to LED 0 (``*_rel``: LED 0 is 1).

room.yaml: each LED's ``calibration`` mapping holds
    sech_c_rel            C'_k / C'_0 of eq. (5, 7)          (dimensionless)
    sech_sigma_per_m      sigma_k of eq. (5)                 (1/m)
    lambertian_power_rel  P_k / P_0                          (dimensionless)
    lambertian_m          generalised Lambertian order m_k   (dimensionless)
    sech_rms              RMS whitened residual of the sech fit over the walk
    lambertian_rms        RMS whitened residual of the Lambertian fit
    preferred_model       the model with the smaller RMS ("sech" | "lambertian")
    samples               (window, POI) samples used
``vlp.ranging.models_from_calibration`` reads them back.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from datasets.errors import ConfigError
from datasets.records import CameraModel, Recording, Room

from .config import VlpConfig
from .estimator import batch_amplitudes, window_times_ns
from .floorpoint import amplitude_weights
from .intensity import linearisation_lut, poi_means
from .joint import floor_points_from_pose
from .poi import layout_from_config
from .pose import undistort_pixels
from .ranging import LOG_2PI

_TINY = 1e-300


@dataclass(frozen=True)
class LedCalibration:
    """Fitted per-LED parameters of both models (arrays (K,), LED order of room.leds)."""

    sech_c_rel: np.ndarray
    sech_sigma_per_m: np.ndarray
    lambertian_power_rel: np.ndarray
    lambertian_m: np.ndarray
    sech_rms: float
    lambertian_rms: float
    samples: int

    @property
    def preferred_model(self) -> str:
        return "sech" if self.sech_rms <= self.lambertian_rms else "lambertian"


def true_distances(camera: CameraModel, poses: list[tuple[np.ndarray, np.ndarray]],
                   pixels_undist_px: np.ndarray, room: Room) -> tuple[np.ndarray, np.ndarray]:
    """(W, P, K) horizontal distances POI floor point -> LED foot, and (W, P) ray hits floor."""
    led_xy = room.led_positions_m[:, :2]
    d, ok = [], []
    for p, R in poses:
        pts, hits = floor_points_from_pose(camera, p, R, pixels_undist_px)
        d.append(np.linalg.norm(pts[:, None, :2] - led_xy[None], axis=-1))
        ok.append(hits)
    return np.array(d), np.array(ok)


def _log_sech(d, c_log, sigma):
    x = np.abs(0.5 * np.pi * sigma * d)
    return c_log - np.log(2.0) - (x + np.log1p(np.exp(-2.0 * x)) - np.log(2.0))


def _log_lamb(d, p_log, m, h):
    return p_log + np.log(m + 1.0) - LOG_2PI + (m + 1.0) * np.log(h) - 0.5 * (m + 3.0) * np.log(d * d + h * h)


def fit_led_parameters(amp: np.ndarray, amp_sigma: np.ndarray, d_m: np.ndarray, height_m: np.ndarray,
                       kind: str, *, min_snr: float = 2.0, loss: str = "linear", f_scale: float = 3.0
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """(scale_rel (K,), shape (K,), rms) of one model from (S, K) samples, one free gain per row.

    ``loss``/``f_scale``: scipy ``least_squares`` robust loss on the whitened residuals
    (``"soft_l1"`` for real walks with shadows and smeared windows; ``"linear"`` is exact on
    noiseless data).
    """
    a = np.asarray(amp, float)
    w = amplitude_weights(a, amp_sigma, min_snr)
    y = np.log(np.maximum(a, _TINY))
    d = np.asarray(d_m, float)
    h = np.asarray(height_m, float)
    K = a.shape[1]
    keep = np.sum(w > 0, axis=1) >= 2
    a, w, y, d = a[keep], w[keep], y[keep], d[keep]
    if len(a) < K:
        raise ConfigError(f"calibration needs more samples: {len(a)} usable (window, POI) pairs")
    w2 = w * w

    def unpack(x):
        scale_log = np.concatenate([[0.0], x[: K - 1]])
        return scale_log, np.exp(x[K - 1:])

    def fun(x):
        scale_log, shape = unpack(x)
        f = _log_sech(d, scale_log, shape) if kind == "sech" else _log_lamb(d, scale_log, shape, h)
        e = y - f
        lg = (w2 * e).sum(1) / np.maximum(w2.sum(1), _TINY)
        return (w * (e - lg[:, None])).ravel()

    best = None
    scan = np.geomspace(0.1, 5.0, 15) if kind == "sech" else np.geomspace(0.3, 20.0, 15)
    for s in scan:  # common spread first: the cost is not convex in it
        x0 = np.concatenate([np.zeros(K - 1), np.full(K, np.log(s))])
        c = float(np.sum(fun(x0) ** 2))
        if best is None or c < best[0]:
            best = (c, x0)
    sol = least_squares(fun, best[1], method="trf", x_scale="jac", loss=loss, f_scale=f_scale,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    scale_log, shape = unpack(sol.x)
    n_used = max(int(np.sum(w > 0)) - len(a) - (2 * K - 1), 1)
    rms = float(np.sqrt(np.sum(sol.fun**2) / n_used))
    return np.exp(scale_log), shape, rms


def calibrate_from_amplitudes(amp: np.ndarray, amp_sigma: np.ndarray,
                              poses: list[tuple[np.ndarray, np.ndarray]], camera: CameraModel,
                              pixels_undist_px: np.ndarray, room: Room, *, min_snr: float = 2.0,
                              sample_mask: np.ndarray | None = None, loss: str = "linear") -> LedCalibration:
    """Both models' per-LED parameters from (W, P, K) amplitudes at W known body poses."""
    d, hits = true_distances(camera, poses, pixels_undist_px, room)
    mask = hits if sample_mask is None else hits & sample_mask
    a = np.asarray(amp, float)[mask]
    s = np.asarray(amp_sigma, float)[mask]
    dd = d[mask]
    h = room.led_positions_m[:, 2]
    c, sig, rs = fit_led_parameters(a, s, dd, h, "sech", min_snr=min_snr, loss=loss)
    pw, m, rl = fit_led_parameters(a, s, dd, h, "lambertian", min_snr=min_snr, loss=loss)
    return LedCalibration(c, sig, pw, m, rs, rl, int(len(a)))


def calibrated_room(room: Room, cal: LedCalibration) -> Room:
    """A copy of ``room`` whose LEDs carry ``cal`` under their ``calibration`` key."""
    leds = []
    for k, led in enumerate(room.leds):
        entry = {
            "sech_c_rel": float(cal.sech_c_rel[k]),
            "sech_sigma_per_m": float(cal.sech_sigma_per_m[k]),
            "lambertian_power_rel": float(cal.lambertian_power_rel[k]),
            "lambertian_m": float(cal.lambertian_m[k]),
            "sech_rms": float(cal.sech_rms),
            "lambertian_rms": float(cal.lambertian_rms),
            "preferred_model": cal.preferred_model,
            "samples": int(cal.samples),
        }
        leds.append(replace(led, calibration=entry))
    return replace(room, leds=tuple(leds))


def _interpolate_poses(gt, t_ns: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    t = gt.t_ns.astype(float)
    tq = np.clip(np.asarray(t_ns, float), t[0], t[-1])
    p = np.column_stack([np.interp(tq, t, gt.p_m[:, i]) for i in range(3)])
    rots = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]])
    R = Slerp(t, rots)(tq).as_matrix()
    return [(p[i], R[i]) for i in range(len(tq))]


def calibrate_recording(recording: Recording, config: VlpConfig = VlpConfig(), *,
                        room: Room | None = None, hop: int | None = None,
                        max_motion_m: float = 0.05, loss: str = "soft_l1") -> LedCalibration:
    """``refrec calibrate``: per-LED parameters from a walk with ground truth.

    Windows every ``hop`` frames (default N / 2); a (window, POI) sample is used only when that
    POI's true floor point moves less than ``max_motion_m`` over the window (a moving footprint
    smears the DFT amplitude).
    """
    room = room if room is not None else recording.room
    cam, frames, gt = recording.camera, recording.frames, recording.groundtruth
    if room is None or cam is None or frames is None:
        raise ConfigError("calibration needs cam0 and a room")
    if gt is None or len(gt) < 2:
        raise ConfigError("calibration needs state_groundtruth_estimate0 (known poses)")
    N = config.window_frames
    hop = hop or max(1, N // 2)
    layout = layout_from_config(config.poi_layout, config.poi_size_px, cam.resolution)
    lut = None
    x = np.empty((len(frames), len(layout)))
    for i in range(len(frames)):
        fr = frames.load(i)
        if config.linearize and lut is None:
            lut = linearisation_lut(8 if fr.dtype == np.uint8 else 16, cam.tone_curve)
        x[i] = poi_means(fr, layout, lut if config.linearize else None)
    amp, sig, ends = batch_amplitudes(x, frames.t_ns, room, cam, config, hop)
    t = frames.t_ns
    mean_row = float(np.mean(layout.patch_centers_px[:, 1]))
    centres = np.array([window_times_ns(t[e - N + 1], t[e], cam, mean_row)[0] for e in ends])
    uv = undistort_pixels(cam, layout.patch_centers_px)
    poses = _interpolate_poses(gt, centres)
    first = _interpolate_poses(gt, t[ends - N + 1])
    last = _interpolate_poses(gt, t[ends])
    f0 = [floor_points_from_pose(cam, p, R, uv) for p, R in first]
    f1 = [floor_points_from_pose(cam, p, R, uv) for p, R in last]
    pts0, h0 = np.array([a for a, _ in f0]), np.array([b for _, b in f0])
    pts1, h1 = np.array([a for a, _ in f1]), np.array([b for _, b in f1])
    still = (np.linalg.norm(pts1 - pts0, axis=-1) < max_motion_m) & h0 & h1
    return calibrate_from_amplitudes(amp, sig, poses, cam, uv, room, min_snr=config.min_snr,
                                     sample_mask=still, loss=loss)


def write_calibrated_room(path: str | Path, room: Room, cal: LedCalibration) -> Path:
    """Write ``calibrated_room(room, cal)`` as room.yaml (``datasets.recording.write_room_yaml``)."""
    from datasets.recording import write_room_yaml  # the I/O edge; imported only when writing

    out = Path(path)
    write_room_yaml(out, calibrated_room(room, cal))
    return out
