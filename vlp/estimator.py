"""The VLP pipeline: frames -> POI means -> sliding DFT -> amplitudes -> pose (paper Section 3).

Pure stages (``vlp.poi``, ``vlp.intensity``, ``vlp.spectrum``, ``vlp.ranging``,
``vlp.floorpoint``, ``vlp.pose``, ``vlp.joint``) under one thin stateful shell,
``VlpEstimator.push(t_ns, frame) -> VlpResult | None``.  ``estimate_from_amplitudes`` is the
stateless core on one window's (P, K) amplitudes (what the experiments call in batch), and
``run_vlp`` runs a whole recording.

Spectrum: with ``VlpConfig.timing_correction`` (default) each new frame's exposure-start offset
is estimated against the current window's spectrum and the window is fitted on the corrected
instants (``vlp.spectrum.SlidingTimedDft``, O(bins^2 + bins x POIs) per frame); without it, the
paper's eq. (3) by the sliding DFT (``vlp.spectrum.SlidingDft``).  ``batch_amplitudes`` does
the same for whole arrays of POI intensities.

Timing (CONVENTIONS.md "Time"): a result describes its window's centre,
    t_ns = (t_first + t_last) / 2 + exposure / 2 + mean POI row x line_time,
the mid-exposure instant halfway through the window (frame stamps mark the start of exposure;
a rolling shutter exposes row r later by r x line_time).  ``arrival_t_ns`` is the end of the last
frame's readout, t_last + exposure + height x line_time, on the recording clock (processing time
is not on that clock and is not added).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.frames import euler_ypr_from_matrix, xyzw_to_wxyz
from datasets.records import CameraModel, PoseMeasurement, Recording, Room, Trajectory

from .config import VlpConfig
from .floorpoint import FloorFit, FloorGrid, fit_calibration_free, make_floor_grid, solve_floor_points
from .intensity import linearisation_lut, patch_index, poi_means
from .joint import JointFit, fit_joint
from .poi import PoiLayout, layout_from_config
from .pose import PoseFit, pnp_setup, project_body, solve_pnp, undistort_pixels
from .ranging import LedModel, inflate_sigma, models_from_calibration, nominal_lambertian_model, uniform_model
from .synthetic import pose_from_ypr_deg
from .spectrum import (AmplitudeCorrection, SlidingDft, SlidingTimedDft, _timing_offset_one, amplitude_noise,
                       amplitudes, corrected_window_spectrum, led_bins_checked, envelope_timing_offsets, noise_bins_for,
                       oldest_first, window_end_indices, window_spectra)


@dataclass(frozen=True)
class VlpResult:
    """One estimate and every stage's output (arrays per POI (P, …) and LED (…, K))."""

    t_ns: int
    arrival_t_ns: int
    method: str
    amplitudes: np.ndarray  # (P, K) corrected amplitudes (vlp.spectrum)
    amplitude_sigma: np.ndarray  # (P, K)
    phases_rad: np.ndarray  # (P, K)
    floor_points_m: np.ndarray  # (P, 3) eq. (9) (paper) or the pose's rays (joint)
    floor_cov_xy: np.ndarray  # (P, 2, 2) eq. (9) covariance (two-stage)
    poi_valid: np.ndarray  # (P,) bool
    residuals: np.ndarray  # (P, K) whitened amplitude residuals of the final fit, NaN unused
    p_m: np.ndarray | None  # (3,) body origin in the room
    R_world_from_body: np.ndarray | None
    cov: np.ndarray | None  # (6, 6) [dp_world, dtheta_body]
    reprojection_rms_px: float
    accepted: bool
    shape_fit: float | None = None  # calibration-free spread, when fitted
    floor: FloorFit | None = field(default=None, repr=False)
    two_stage: PoseFit | None = field(default=None, repr=False)
    joint: JointFit | None = field(default=None, repr=False)

    @property
    def ranges_m(self) -> np.ndarray:
        """(P, K) eq. (7) ranges at each POI's fitted gain (``vlp.floorpoint``)."""
        return None if self.floor is None else self.floor.ranges_m

    @property
    def ypr_rad(self) -> np.ndarray | None:
        """(yaw, pitch, roll) per CONVENTIONS.md, or None without a pose."""
        return None if self.R_world_from_body is None else euler_ypr_from_matrix(self.R_world_from_body)

    @property
    def measurement(self) -> PoseMeasurement | None:
        """The fix for the filter, or None when the estimate was rejected / has no pose."""
        if self.p_m is None or not self.accepted:
            return None
        return PoseMeasurement(int(self.t_ns), int(self.arrival_t_ns), self.p_m.copy(),
                               self.R_world_from_body.copy(), self.cov.copy(), source="vlp")


def resolve_led_model(room: Room, config: VlpConfig) -> tuple[LedModel, bool]:
    """(model, calibration_free) for ``config.ranging`` / ``config.model`` (see ``VlpConfig``)."""
    ranging = config.ranging
    calibrated = models_from_calibration(room)
    if ranging == "auto":
        ranging = "calibrated" if calibrated is not None else "calibration_free"
    if ranging == "calibrated":
        if calibrated is None:
            raise ConfigError("ranging='calibrated' but room.yaml LEDs carry no `calibration` "
                              "(run `refrec calibrate` and pass --room)")
        model = calibrated[config.model]
        if not config.multipath_correction:
            model = replace(model, correction=None)
        if not config.model_error:
            model = replace(model, log_sigma_model=0.0)
        return model, False
    if ranging == "nominal":
        return nominal_lambertian_model(room), False
    init = config.sigma_init_per_m if config.model == "sech" else config.lambertian_m_init
    return uniform_model(room, config.model, init), True


def estimate_from_amplitudes(amp: np.ndarray, amp_sigma: np.ndarray, pixels_px: np.ndarray,
                             room: Room, camera: CameraModel, config: VlpConfig, *,
                             model: LedModel | None = None, calibration_free: bool | None = None,
                             t_ns: int = 0, arrival_t_ns: int = 0,
                             phases_rad: np.ndarray | None = None,
                             undistorted: bool = False, grid: FloorGrid | None = None,
                             xy_init: np.ndarray | None = None, shape_init: float | None = None,
                             up_in_body: np.ndarray | None = None, up_sigma_rad: float = 0.02,
                             pnp_setup: Any | None = None,
                             pnp_start: tuple[np.ndarray, np.ndarray] | None = None) -> VlpResult:
    """One window's (P, K) amplitudes -> pose, by ``config.method`` (stateless).

    ``pixels_px``: (P, 2) POI centres (raw pixels unless ``undistorted``).  ``grid`` and
    ``xy_init`` only speed up the floor-point start (``vlp.floorpoint.solve_floor_points``);
    ``shape_init`` (e.g. the previous window's fitted spread) narrows the calibration-free scan.

    Model error: a calibrated model carries ``log_sigma_model`` (the std of log A the learnt law,
    multipath correction included, leaves on the calibration walk, ``vlp.calibration``); the
    fits then weight each amplitude by sqrt(s^2 + (log_sigma_model A)^2) instead of s, so that
    floor-point and pose covariances include the model error (``vlp.ranging.inflate_sigma``).
    The result's ``amplitude_sigma`` stays the measured noise.  ``up_in_body`` (joint method
    only): the gravity prior of ``vlp.joint.fit_joint`` with std ``up_sigma_rad``.  ``pnp_setup``:
    ``vlp.pose.pnp_setup(camera)`` built once by the caller (only saves its construction);
    ``pnp_start``: (p, R) where the PnP refinement starts before SQPNP is tried
    (``vlp.pose.solve_pnp``'s ``start``).
    """
    if model is None:
        model, calibration_free = resolve_led_model(room, config)
    amp = np.asarray(amp, float)
    amp_sigma_measured = np.asarray(amp_sigma, float)
    amp_sigma = amp_sigma_measured if calibration_free else inflate_sigma(model, amp, amp_sigma_measured)
    uv = np.asarray(pixels_px, float) if undistorted else undistort_pixels(camera, pixels_px)
    bounds = room.floor_bounds_m
    if calibration_free:
        init = float(np.mean(model.shape)) if shape_init is None else float(shape_init)
        scan = None if shape_init is None else init * np.array([0.8, 1.0, 1.25])
        floor = fit_calibration_free(model, amp, amp_sigma, bounds, shape_init=init,
                                     min_snr=config.min_snr, iterations=config.floor_iterations, scan=scan)
        fit_model = floor.model
    else:
        floor = solve_floor_points(model, amp, amp_sigma, bounds, min_snr=config.min_snr,
                                   iterations=config.floor_iterations, grid=grid, xy_init=xy_init)
        fit_model = model
    valid = floor.valid
    pnp = None
    n_valid = int(np.count_nonzero(valid))
    floor_points = floor.points_m  # (a new array per access of the property)
    if n_valid >= 4:
        if n_valid == len(valid):  # every POI: no copies by mask
            pts, uv_v, cov_v = floor_points, uv, floor.cov_xy
        else:
            pts, uv_v, cov_v = floor_points[valid], uv[valid], floor.cov_xy[valid]
        pnp = solve_pnp(camera, pts, uv_v, floor_cov_xy=cov_v,
                        method=config.pnp_method, pixel_sigma_px=config.pixel_sigma_px,
                        max_rms_px=config.max_reprojection_rms_px, undistorted=True,
                        refine_iterations=config.pnp_refine_iterations, setup=pnp_setup,
                        start=pnp_start)
    phases = np.full(amp.shape, np.nan) if phases_rad is None else phases_rad
    common = dict(t_ns=int(t_ns), arrival_t_ns=int(arrival_t_ns), amplitudes=amp,
                  amplitude_sigma=amp_sigma_measured, phases_rad=phases,
                  floor_cov_xy=floor.cov_xy, poi_valid=valid, floor=floor, two_stage=pnp)
    if config.method == "paper":
        if pnp is None:
            return VlpResult(method="paper", floor_points_m=floor_points, residuals=floor.residuals,
                             p_m=None, R_world_from_body=None, cov=None, reprojection_rms_px=np.nan,
                             accepted=False, shape_fit=floor.shape_fit, **common)
        return VlpResult(method="paper", floor_points_m=floor_points, residuals=floor.residuals,
                         p_m=pnp.p_m, R_world_from_body=pnp.R_world_from_body, cov=pnp.cov,
                         reprojection_rms_px=pnp.reprojection_rms_px, accepted=pnp.accepted,
                         shape_fit=floor.shape_fit, **common)
    # joint
    if pnp is not None:
        starts = [(pnp.p_m, pnp.R_world_from_body)]
    else:
        xy = floor.xy_m[valid].mean(axis=0) if np.any(valid) else bounds.mean(axis=0)
        starts = [pose_from_ypr_deg([xy[0], xy[1], 1.2], yaw) for yaw in (0.0, 90.0, 180.0, 270.0)]
    shape_init = floor.shape_fit if calibration_free else None
    jf = fit_joint(fit_model if calibration_free else model, amp, amp_sigma, camera, uv, starts,
                   loss=config.joint_loss, f_scale=config.joint_f_scale, min_snr=config.min_snr,
                   free_shape=bool(calibration_free), shape_init=shape_init, n_starts=config.joint_starts,
                   up_in_body=up_in_body, up_sigma_rad=up_sigma_rad)
    if jf is None:
        return VlpResult(method="joint", floor_points_m=floor.points_m, residuals=floor.residuals,
                         p_m=None, R_world_from_body=None, cov=None, reprojection_rms_px=np.nan,
                         accepted=False, shape_fit=floor.shape_fit, **common)
    rms = np.nan
    if np.any(valid):
        res = project_body(camera, jf.p_m, jf.R_world_from_body, floor.points_m[valid]) - uv[valid]
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    ok = bool(jf.success and np.all(np.isfinite(jf.cov)))
    if ok and config.joint_max_chi2_reduced is not None:
        ok = jf.chi2_reduced is not None and jf.chi2_reduced <= config.joint_max_chi2_reduced
    return VlpResult(method="joint", floor_points_m=jf.floor_points_m, residuals=jf.residuals,
                     p_m=jf.p_m, R_world_from_body=jf.R_world_from_body, cov=jf.cov,
                     reprojection_rms_px=rms, accepted=ok, shape_fit=jf.shape_fit, joint=jf,
                     **common)


def window_setup(room: Room, camera: CameraModel, config: VlpConfig, n_frames: int, hop: int):
    """What every batch window fit shares: (N, LED frequencies, their aliased bins (eq. 3), the
    noise bins, the eq. (4, 6) amplitude correction, the last frame index of each window)."""
    N = config.window_frames
    f = room.led_frequencies_hz
    q = led_bins_checked(f, camera.rate_hz, N)
    qn = noise_bins_for(q, N, config.noise_bins)
    corr = AmplitudeCorrection.for_camera(f, camera.exposure_s, camera.line_time_s, config.poi_size_px,
                                          config.exposure_correction)
    return N, f, q, qn, corr, window_end_indices(n_frames, N, hop)


def batch_amplitudes(x: np.ndarray, t_ns: np.ndarray, room: Room, camera: CameraModel,
                     config: VlpConfig = VlpConfig(), hop: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amplitudes of every window of POI intensity sequences, as ``VlpEstimator`` computes them.

    ``x`` (T, P) POI means, ``t_ns`` (T,) frame stamps.  Returns (amplitudes (W, P, K),
    amplitude_sigma (W, P, K), index of each window's last frame (W,)); windows every ``hop``
    frames (default ``config.hop``).  With ``config.timing_correction`` each window is fitted on
    its own corrected instants (``vlp.spectrum.corrected_window_spectrum``), else eq. (3).
    """
    hop = hop or config.hop
    N, f, q, qn, corr, ends = window_setup(room, camera, config, len(x), hop)
    k = len(q)
    if config.timing_correction:
        t_s = (np.asarray(t_ns, np.int64) - int(t_ns[0])) * 1e-9
        fn = qn * camera.rate_hz / N
        B = np.array([corrected_window_spectrum(x[e - N + 1: e + 1], t_s[e - N + 1: e + 1], f, fn)[0]
                      for e in ends]).reshape(len(ends), x.shape[1], k + len(qn))
    else:
        B = window_spectra(np.asarray(x, float), np.concatenate([q, qn]), N, hop)
    return amplitudes(B[..., :k], corr), amplitude_noise(B[..., k:], corr), ends


def poi_grid_view(layout: PoiLayout, width: int, height: int) -> tuple[int, ...] | None:
    """(v0, rows, row pitch, patch rows, u0, cols, col pitch, patch cols) when the POIs are a
    regular grid in row-major order inside a ``width`` x ``height`` frame (the paper's 3 x 3,
    ``spread:<nu>x<nv>`` when its rounded pitches are equal), else None.  ``grid_patches`` then
    gathers the same (P, S*S) pixels as ``vlp.intensity.patch_index`` through one strided view
    and one copy instead of a fancy-index take (the latency bench's 9 POIs: ~2x faster)."""
    v0s, u0s = [r[0] for r in layout.rows], [c[0] for c in layout.cols]
    hv = {r[1] - r[0] for r in layout.rows}
    hu = {c[1] - c[0] for c in layout.cols}
    if len(hv) != 1 or len(hu) != 1:
        return None
    sv, su = hv.pop(), hu.pop()
    rs, cs = sorted(set(v0s)), sorted(set(u0s))

    def pitch(starts, size):
        steps = {b - a for a, b in zip(starts, starts[1:])}
        return size if not steps else (steps.pop() if len(steps) == 1 else None)
    pv, pu = pitch(rs, sv), pitch(cs, su)
    if pv is None or pu is None or sv < 1 or su < 1:
        return None
    if [(v, u) for v in rs for u in cs] != list(zip(v0s, u0s)):
        return None
    if rs[0] < 0 or cs[0] < 0 or rs[-1] + sv > height or cs[-1] + su > width:
        return None
    return rs[0], len(rs), pv, sv, cs[0], len(cs), pu, su


def grid_patches(frame: np.ndarray, grid: tuple[int, ...]) -> np.ndarray:
    """(P, S*S) pixels of each POI of a ``poi_grid_view`` layout, POI by POI and row by row as
    ``patch_index``; ``frame`` must be a C-contiguous 2-D array (its buffer is viewed)."""
    v0, nv, pv, sv, u0, nu, pu, su = grid
    w, b = frame.shape[1], frame.itemsize
    view = np.ndarray((nv, nu, sv, su), frame.dtype, frame, (v0 * w + u0) * b, (pv * w * b, pu * b, w * b, b))
    return np.ascontiguousarray(view).reshape(nv * nu, sv * su)


def window_amplitudes(B: np.ndarray, k: int, correction: AmplitudeCorrection
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(amplitudes, amplitude_sigma, phases) (P, K) of a window's spectrum ``B`` (P, K + noise
    bins): ``vlp.spectrum.amplitudes``, ``amplitude_noise`` and ``np.angle`` written out in one
    call (the same operations, without three calls' overhead)."""
    gain = correction.gain
    BL = B[:, :k]
    a = np.abs(B[:, k:])
    noise = np.sqrt(2.0 * (np.add.reduce(a * a, axis=-1) / a.shape[-1]))[..., None] / gain
    return 2.0 * np.abs(BL) / gain, noise, np.arctan2(BL.imag, BL.real)


def window_times_ns(t_first_ns: int, t_last_ns: int, camera: CameraModel, mean_row: float) -> tuple[int, int]:
    """(centre, arrival) of a window of frames stamped at exposure start (module docstring)."""
    exp_ns = int(round((camera.exposure_s or 0.0) * 1e9))
    lt_ns = camera.line_time_s * 1e9
    centre = (int(t_first_ns) + int(t_last_ns)) // 2 + exp_ns // 2 + int(round(mean_row * lt_ns))
    arrival = int(t_last_ns) + exp_ns + int(round(camera.height * lt_ns))
    return centre, arrival


def tilt_instants_ns(t_frame_ns, window_frames: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first, centre, end) instants of the window the frame at ``t_frame_ns`` closes, where the
    IMU's attitude enters the VLP (``window_tilt_inputs``): the window's first frame, its
    centre, and one frame period before the newest frame (an instant a live IMU stream has
    already passed when the frame arrives, so the live tracker and the replay use the same
    attitude samples).  Arrays (or scalars) of int64 ns."""
    period = 1e9 / float(rate_hz)
    t = np.asarray(t_frame_ns, dtype=np.int64)
    return (t - int(round((window_frames - 1) * period)), t - int(round(0.5 * (window_frames - 1) * period)),
            t - int(round(period)))


def window_tilt_inputs(R_first: np.ndarray, R_centre: np.ndarray, R_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``VlpEstimator.set_gravity``'s inputs from the attitude (R_world_from_body, (..., 3, 3))
    at ``tilt_instants_ns``: the world's up in the body frame at the centre (R^T e_z, the third
    row of R) and the angle (rad) the body turned from the first instant to the end one.  Both
    are independent of the attitude's yaw reference (an AHRS frame will do)."""
    up = np.array(np.asarray(R_centre, float)[..., 2, :])
    d = np.einsum("...ji,...jk->...ik", np.asarray(R_first, float), np.asarray(R_end, float))
    cos = np.clip(0.5 * (np.trace(d, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    return up, np.arccos(cos)


class VlpEstimator:
    """Streaming VLP: ``push(t_ns, frame)`` returns a ``VlpResult`` every ``hop`` frames once
    ``window_frames`` frames are in, else None."""

    def __init__(self, room: Room, camera: CameraModel, config: VlpConfig = VlpConfig(),
                 model: LedModel | None = None, *, pnp_warm_start: bool = False):
        """``pnp_warm_start``: start each window's PnP refinement at the previous accepted
        two-stage pose and skip SQPNP when that converges (``vlp.pose.solve_pnp``'s ``start``;
        for a static or slow receiver solving every frame: ``tools.bench_vlp``).  Off by default:
        the refinement's weights are frozen at its start, so the fixes then differ from a fresh
        solve of the window by a fraction of sigma (``vlp.pose``), and the live stage's worker
        copies carry back the floor warm start only."""
        self.room, self.camera, self.config = room, camera, config
        if model is None:
            self.model, self.calibration_free = resolve_led_model(room, config)
        else:
            self.model, self.calibration_free = model, False
        self.layout: PoiLayout = layout_from_config(config.poi_layout, config.poi_size_px, camera.resolution)
        self.pixels_px = self.layout.patch_centers_px
        self.pixels_undist_px = undistort_pixels(camera, self.pixels_px)
        f = room.led_frequencies_hz
        self.led_bins = led_bins_checked(f, camera.rate_hz, config.window_frames)
        self.noise_bins = noise_bins_for(self.led_bins, config.window_frames, config.noise_bins)
        self.correction = AmplitudeCorrection.for_camera(f, camera.exposure_s, camera.line_time_s,
                                                         config.poi_size_px, config.exposure_correction)
        self._freqs = f
        self._omega = 2.0 * np.pi * np.asarray(f, float)  # rad/s, of ``timing_offset``
        self._noise_freqs = self.noise_bins * camera.rate_hz / config.window_frames
        if config.timing_correction:
            self._sdft = SlidingTimedDft(config.window_frames, np.concatenate([f, self._noise_freqs]),
                                         len(self.layout))
        else:
            self._sdft = SlidingDft(config.window_frames, np.concatenate([self.led_bins, self.noise_bins]),
                                    len(self.layout))
        self._t0_ns: int | None = None
        self._retimed = True  # False: the window awaits its "envelope" re-timing (``estimate``)
        self.last_timing_offset_s = 0.0
        self._t = np.zeros(config.window_frames, dtype=np.int64)
        self._lut: np.ndarray | None = None
        self._mean_row = float(np.mean(self.pixels_px[:, 1]))
        self._grid = None if self.calibration_free else make_floor_grid(self.model, room.floor_bounds_m)
        self._prev_xy: np.ndarray | None = None
        self._index = patch_index(self.layout, camera.width)
        self._poi_grid = poi_grid_view(self.layout, camera.width, camera.height)
        self._frame_shape = (camera.height, camera.width)
        self._up_in_body: np.ndarray | None = None
        self.last_poi_means: np.ndarray | None = None  # (P,) of the last frame pushed
        self._up_sigma_rad = 0.02
        self._window_rotation_rad: float | None = None
        self._pnp_setup = pnp_setup(camera)  # the camera's constants of every PnP solve
        self.pnp_warm_start = bool(pnp_warm_start)
        self._prev_pose: tuple[np.ndarray, np.ndarray] | None = None  # last accepted two-stage pose

    @property
    def floor_warm_start_xy(self) -> np.ndarray | None:
        """(P, 2) floor points of the last accepted window, where the next floor fit starts when
        ``VlpConfig.floor_warm_start`` is on; None before one (or after a failed fit)."""
        return self._prev_xy

    @floor_warm_start_xy.setter
    def floor_warm_start_xy(self, xy_m: np.ndarray | None) -> None:
        self._prev_xy = None if xy_m is None else np.array(xy_m, dtype=float)

    def set_gravity(self, up_in_body: np.ndarray | None, sigma_rad: float = 0.02,
                    window_rotation_rad: float | None = None) -> None:
        """Gravity prior for the next joint estimates (``vlp.joint.fit_joint``): the world's up
        direction in the body frame (e.g. the low-passed accelerometer, or the AHRS at the
        window's centre: ``window_tilt_inputs``), or None to drop it.  ``window_rotation_rad``:
        how far the phone turned over the next window; its estimate is then not accepted above
        ``VlpConfig.max_window_rotation_rad`` (None: unknown, no test)."""
        self._up_in_body = None if up_in_body is None else np.asarray(up_in_body, float).copy()
        self._up_sigma_rad = float(sigma_rad)
        self._window_rotation_rad = None if window_rotation_rad is None else float(window_rotation_rad)

    def _intensities(self, frame: np.ndarray) -> np.ndarray:
        if self.config.linearize:
            if self._lut is None:
                bits = 8 if frame.dtype == np.uint8 else 16
                self._lut = linearisation_lut(bits, self.camera.tone_curve)
            lut = self._lut
            grid = self._poi_grid
            if (grid is not None and frame.dtype == np.uint8 and frame.shape == self._frame_shape
                    and frame.flags.c_contiguous and lut.shape == (256,) and lut.dtype == np.float64):
                # ``poi_means`` with the same (P, S*S) pixels gathered by views: the same sums
                px = grid_patches(frame, grid)
                return np.add.reduce(cv2.LUT(px, lut), axis=1) / px.shape[1]
            return poi_means(frame, self.layout, lut, self._index)
        return poi_means(frame, self.layout, index=self._index)

    def poi_means_of(self, frame: np.ndarray) -> np.ndarray:
        """The (P,) POI means ``push`` would take from ``frame`` (the estimator's state unchanged)."""
        return self._intensities(frame)

    def push(self, t_ns: int, frame: np.ndarray) -> VlpResult | None:
        """One camera frame: its POI means (``_intensities``), then ``push_intensities``."""
        return self.push_intensities(t_ns, self._intensities(frame))

    def push_intensities(self, t_ns: int, poi_means: np.ndarray) -> VlpResult | None:
        """One frame already reduced to its (P,) POI means (e.g. logged by a replay), the
        estimator's only per-frame input; kept as ``last_poi_means``."""
        n = self._sdft.count
        N = self.config.window_frames
        self._t[n % N] = t_ns
        x = self.last_poi_means = np.asarray(poi_means, dtype=float)
        if self.config.timing_correction:
            if self._t0_ns is None:
                self._t0_ns = int(t_ns)
            t_s = (int(t_ns) - self._t0_ns) * 1e-9
            delta = 0.0
            envelope = self.config.timing_model == "envelope"
            if self._sdft.full and not envelope:
                # ``timing_offset`` of one frame, its per-call set-up done once (same steps)
                B = self._sdft.spectrum_view()[:, : len(self._freqs)]
                w = self._omega
                C = np.concatenate([B, B * w], axis=0).T
                delta = _timing_offset_one(x - self._sdft.mean(), t_s, C, w, len(x), 2)
                lim = self.config.max_timing_offset_s
                delta = min(max(delta, -lim), lim)
            self.last_timing_offset_s = delta
            self._sdft.push(x, t_s + delta)
            if self._sdft.count == N and not envelope:  # first full window: correct all its instants at once
                xs, tau = self._sdft.window()
                _, d = corrected_window_spectrum(xs, tau, self._freqs)
                self._sdft.retime(tau + np.clip(d, -self.config.max_timing_offset_s, self.config.max_timing_offset_s))
            self._retimed = not envelope  # "envelope": re-timed in ``estimate``, before the solve
        else:
            self._sdft.push(x)
        if not self._sdft.full or (self._sdft.count - self.config.window_frames) % self.config.hop:
            return None
        return self.estimate()

    def _retime_envelope(self) -> None:
        """``VlpConfig.timing_model`` "envelope": the window's offsets from its frames' nominal
        instants (``vlp.spectrum.envelope_timing_offsets``), before the window is solved."""
        N = self.config.window_frames
        xs, _ = self._sdft.window()
        k = self._sdft.count % N
        t_nom = oldest_first((self._t - self._t0_ns) * 1e-9, k)  # the stamps, oldest first
        d = envelope_timing_offsets(xs, t_nom, self._freqs, rounds=self.config.timing_rounds,
                                    max_offset_s=self.config.max_timing_offset_s,
                                    prior_sigma_s=self.config.timing_prior_s)
        self.last_timing_offset_s = float(d[-1])
        self._sdft.retime(t_nom + d)

    def spectrum(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(amplitudes (P, K), amplitude_sigma (P, K), phases (P, K)) of the current window."""
        sd = self._sdft
        B = sd.spectrum_view() if hasattr(sd, "spectrum_view") else sd.spectrum()  # (read only here)
        return window_amplitudes(B, len(self.led_bins), self.correction)

    def _ensure_retimed(self) -> None:
        """The "envelope" re-timing of the current window, once, at the start of every
        ``estimate`` (a subclass's too), not in ``push``: so a copy solved elsewhere (the live
        VLP stage pickles the estimator and calls ``estimate`` on the copy) is re-timed as well;
        ``retime`` re-sums the whole window, so the result does not depend on where it ran."""
        if not self._retimed:
            self._retime_envelope()
            self._retimed = True

    def estimate(self) -> VlpResult:
        self._ensure_retimed()
        amp, sig, ph = self.spectrum()
        N = self.config.window_frames
        c = self._sdft.count
        t_first, t_last = self._t[c % N], self._t[(c - 1) % N]
        centre, arrival = window_times_ns(t_first, t_last, self.camera, self._mean_row)
        res = estimate_from_amplitudes(amp, sig, self.pixels_undist_px, self.room, self.camera,
                                       self.config, model=self.model,
                                       calibration_free=self.calibration_free, t_ns=centre,
                                       arrival_t_ns=arrival, phases_rad=ph, undistorted=True,
                                       grid=self._grid,
                                       xy_init=self._prev_xy if self.config.floor_warm_start else None,
                                       up_in_body=self._up_in_body, up_sigma_rad=self._up_sigma_rad,
                                       pnp_setup=self._pnp_setup,
                                       pnp_start=self._prev_pose if self.pnp_warm_start else None)
        self._prev_xy = res.floor.xy_m if res.floor is not None and res.floor.valid.all() else None
        if self.pnp_warm_start:
            ts = res.two_stage
            self._prev_pose = (ts.p_m, ts.R_world_from_body) if ts is not None and ts.accepted else None
        return window_checked(res, self.config, self.room, self._window_rotation_rad)


def window_checked(res: VlpResult, config: VlpConfig, room: Room, window_rotation_rad: float | None) -> VlpResult:
    """``res`` not accepted when the phone turned more than ``config.max_window_rotation_rad``
    over the window (one pose cannot describe a window spanning a turn) or its position is
    outside the room by more than ``config.max_outside_room_m`` (``within_room``: a failed
    solve, not a fix); otherwise ``res`` itself."""
    lim = config.max_window_rotation_rad
    if lim is not None and res.accepted and window_rotation_rad is not None and window_rotation_rad > lim:
        return replace(res, accepted=False)
    margin = config.max_outside_room_m
    if margin is not None and res.accepted and res.p_m is not None and not within_room(res.p_m, room, margin):
        return replace(res, accepted=False)
    return res


def within_room(p_m: np.ndarray, room: Room, margin_m: float) -> bool:
    """A position the room allows: finite, horizontally within ``margin_m`` of the floor bounds,
    0 < z < the ceiling (``VlpConfig.max_outside_room_m``, ``vlp.gated.plausible_fix``)."""
    p = np.asarray(p_m, float)
    b = np.asarray(room.floor_bounds_m, float)
    return bool(np.all(np.isfinite(p)) and np.all(p[:2] >= b[0] - margin_m) and np.all(p[:2] <= b[1] + margin_m)
                and 0.0 < p[2] < room.ceiling_height_m)


def trajectory_from_results(results: list[VlpResult], name: str = "vlp") -> Trajectory:
    """Accepted results as a ``Trajectory`` (positions, R_world_from_body as q_wxyz, cov_p)."""
    ok = [r for r in results if r.accepted and r.p_m is not None]
    if not ok:
        return Trajectory(name, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3, 3)))
    q = xyzw_to_wxyz(Rotation.from_matrix(np.stack([r.R_world_from_body for r in ok])).as_quat())
    return Trajectory(name, np.array([r.t_ns for r in ok], np.int64), np.stack([r.p_m for r in ok]),
                      q, np.stack([r.cov[:3, :3] for r in ok]))


def run_vlp(recording: Recording, room: Room | None = None, config: VlpConfig = VlpConfig(), *,
            progress: bool = False, observer: Any | None = None) -> tuple[Trajectory, list[VlpResult]]:
    """Every estimate over ``recording.frames`` (frames loaded one by one).

    ``progress`` shows a tqdm bar; ``observer.on_vlp_result(result)`` is called per result when
    the observer has that method (logging hangs off the pipeline, STYLE.md point 10).
    """
    room = room if room is not None else recording.room
    if room is None or recording.camera is None or recording.frames is None:
        raise ConfigError("run_vlp needs a recording with cam0 and a room (room.yaml or --room)")
    est = VlpEstimator(room, recording.camera, config)
    notify = getattr(observer, "on_vlp_result", None)
    indices = range(len(recording.frames))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="vlp", unit="frame")
    results = []
    for i in indices:
        r = est.push(int(recording.frames.t_ns[i]), recording.frames.load(i))
        if r is not None:
            results.append(r)
            if notify is not None:
                notify(r)
    return trajectory_from_results(results), results
