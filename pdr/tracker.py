"""Standalone PDR tracker and the standing (zero-velocity) detector (issue 4, item 2).

``run_pdr`` chains the pieces: attitude (``pdr.heading.run_ahrs``), steps
(``pdr.steps.detect_steps``), lengths (``pdr.length``), and adds one displacement per step,
p_k = p_{k-1} + L_k (-sin psi_k, cos psi_k), with psi_k the circular mean of the heading over the
step plus ``heading_offset_rad``.

For the filter (issue 4: PDR as motion model and as pseudo-measurements) the pieces are used one
by one: ``detect_steps`` once over the recording, ``StepLengthModel.lengths`` (and ``update``
when a VLP displacement is available), the heading of the FILTER's attitude through
``pdr.heading.heading_from_attitude``, ``step_displacements`` and ``displacement_covariance`` for
the measurement p(t_k) - p(t_k-1) = d_k between consecutive step instants, and ``zero_velocity``
for the standing samples (v = 0 pseudo-measurements).  The standing detector looks at the spread
of |a| and the rotation rate only: a wheeled cart rolling smoothly can look "standing" too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_closing, uniform_filter1d
from scipy.spatial.transform import Rotation

from datasets.records import ImuData, Trajectory
from pdr.config import PdrConfig, ZeroVelocityConfig
from pdr.hde import HdeResult, apply_hde
from pdr.heading import Attitude, heading_from_attitude, heading_to_direction, pca_walking_heading, run_ahrs, tilt_from_accel
from pdr.length import StepLengthModel, step_rotation_rate, vertical_bounce_m
from pdr.steps import StepEvents, detect_steps, sample_rate_hz

@dataclass(frozen=True)
class StepLog:
    """One row per step: when, how long, which way, and where the walker was after it."""

    t_ns: np.ndarray  # (K,) step instants (magnitude peaks)
    length_m: np.ndarray  # (K,)
    heading_rad: np.ndarray  # (K,) walking direction, (-sin, cos) convention of pdr.heading
    displacement_m: np.ndarray  # (K, 2) world-frame xy displacement of the step
    p_m: np.ndarray  # (K, 3) position after the step

    def __len__(self) -> int:
        return len(self.t_ns)

@dataclass(frozen=True)
class PdrResult:
    """``trajectory``: the start pose then one row per step (attitude from the AHRS)."""

    trajectory: Trajectory
    steps: StepEvents
    log: StepLog
    attitude: Attitude
    standing: np.ndarray  # (N,) bool per IMU sample
    hde: HdeResult | None = None  # heuristic drift elimination of the headings (``config.hde.enabled``)

def step_headings(attitude: Attitude, steps: StepEvents, config: PdrConfig) -> np.ndarray:
    """Walking direction per step: circular mean of the phone heading over the step, plus offset.

    The window is [start_t_ns, t_ns] shifted by ``config.heading_delay_s`` (clamped to the record).
    """
    psi = heading_from_attitude(attitude.R_world_from_body, config.right_axis_body)
    c, s = np.cos(psi), np.sin(psi)
    # Cumulative sums give every step's window mean in O(N).
    cc = np.concatenate([[0.0], np.cumsum(c)])
    cs = np.concatenate([[0.0], np.cumsum(s)])
    delay_ns = int(round(config.heading_delay_s * 1e9))
    lo = np.searchsorted(attitude.t_ns, steps.start_t_ns + delay_ns, side="left")
    hi = np.searchsorted(attitude.t_ns, steps.t_ns + delay_ns, side="right")
    hi = np.maximum(hi, lo + 1)
    hi = np.minimum(hi, len(psi))
    lo = np.minimum(lo, hi - 1)
    mean = np.arctan2(cs[hi] - cs[lo], cc[hi] - cc[lo])
    return mean + config.heading_offset_rad

def pca_step_headings(imu: ImuData, attitude: Attitude, steps: StepEvents, config: PdrConfig,
                      reference_heading_rad: np.ndarray) -> np.ndarray:
    """Walking direction per step from the horizontal acceleration (``PdrConfig.heading_source="accel-pca"``).

    Step k's window runs from the start of step max(k - pca_window_steps + 1, first step of its
    walking bout) to its peak, shifted by ``heading_delay_s``; ``pdr.heading.pca_walking_heading``
    on ``attitude`` (world frame) with ``reference_heading_rad`` (the phone heading) for the sign.
    """
    if len(steps) == 0:
        return np.zeros(0)
    k = np.arange(len(steps))
    new_bout = np.ones(len(steps), dtype=bool)
    new_bout[1:] = steps.start_t_ns[1:] != steps.t_ns[:-1]
    bout_first = np.maximum.accumulate(np.where(new_bout, k, 0))
    first = np.maximum(k - config.pca_window_steps + 1, bout_first)
    delay_ns = int(round(config.heading_delay_s * 1e9))
    return pca_walking_heading(imu.t_ns, imu.accel_m_s2, attitude.R_world_from_body, steps.start_t_ns[first] + delay_ns,
                               steps.t_ns + delay_ns, reference_heading_rad)

def step_displacements(lengths_m: np.ndarray, headings_rad: np.ndarray) -> np.ndarray:
    """(K, 2) world xy displacement per step: L (-sin psi, cos psi)."""
    return np.asarray(lengths_m, dtype=float)[:, None] * heading_to_direction(headings_rad)

def displacement_covariance(lengths_m: np.ndarray, headings_rad: np.ndarray, length_sigma_m: np.ndarray | float,
                            heading_sigma_rad: np.ndarray | float) -> np.ndarray:
    """(K, 2, 2) first-order covariance of the step displacements d = L u(psi).

    With u = (-sin psi, cos psi) and u' = du/dpsi = (-cos psi, -sin psi), the Jacobian of d with
    respect to (L, psi) is [u, L u'], so Sigma = sigma_L^2 u u^T + L^2 sigma_psi^2 u' u'^T
    (independent length and heading errors).  For the filter's step pseudo-measurement.
    """
    L = np.asarray(lengths_m, dtype=float)
    psi = np.asarray(headings_rad, dtype=float)
    sl = np.broadcast_to(np.asarray(length_sigma_m, dtype=float), L.shape)
    sp = np.broadcast_to(np.asarray(heading_sigma_rad, dtype=float), L.shape)
    u = heading_to_direction(psi)
    du = np.stack([-np.cos(psi), -np.sin(psi)], axis=-1)
    return (sl**2)[:, None, None] * u[:, :, None] * u[:, None, :] + ((L * sp) ** 2)[:, None, None] * du[:, :, None] * du[:, None, :]

def zero_velocity(imu: ImuData, config: ZeroVelocityConfig | None = None) -> np.ndarray:
    """Standing detector: True per IMU sample where the phone (and walker) stand still.

    Over a centred window: std(|a|) < accel_std_max_m_s2 and mean |w| < gyro_max_rad_s; gaps
    shorter than half a window are closed, standing stretches shorter than min_duration_s are
    dropped.
    """
    config = config or ZeroVelocityConfig()
    n = len(imu)
    if n < 2:
        return np.zeros(n, dtype=bool)
    rate = sample_rate_hz(imu.t_ns)
    window = max(3, int(round(config.window_s * rate)))
    mag = np.linalg.norm(imu.accel_m_s2, axis=1)
    mean = uniform_filter1d(mag, window, mode="nearest")
    var = uniform_filter1d(mag * mag, window, mode="nearest") - mean * mean
    std = np.sqrt(np.maximum(var, 0.0))
    gyro = uniform_filter1d(np.linalg.norm(imu.gyro_rad_s, axis=1), window, mode="nearest")
    still = (std < config.accel_std_max_m_s2) & (gyro < config.gyro_max_rad_s)
    close = max(1, window // 2)
    still = binary_closing(np.pad(still, close, mode="edge"), structure=np.ones(close, dtype=bool))[close:-close]
    return _drop_short(still, imu.t_ns, int(config.min_duration_s * 1e9))

def gyro_bias_from_standing(imu: ImuData, standing: np.ndarray, min_duration_s: float = 0.5,
                            max_bias_rad_s: float = 0.05) -> np.ndarray:
    """(3,) gyro bias: the mean rate over all usable standing stretches (offline, whole walk).

    While the walker stands the phone does not rotate on average, so the gyro reads its bias.
    A stretch is usable when it lasts at least ``min_duration_s`` and its mean rate is below
    ``max_bias_rad_s`` (a larger mean means the walker turned slowly on the spot).  The stretches
    are pooled, weighted by their duration: hand tremor (8-12 Hz) leaves a residual mean of about
    A / (pi f T) per stretch, which pooling reduces; a bias that drifts over minutes is not
    followed.  Zero when no stretch is usable.
    """
    total = np.zeros(3)
    count = 0
    for a, b in standing_intervals(imu.t_ns, standing):
        if (b - a) < min_duration_s * 1e9:
            continue
        sel = (imu.t_ns >= a) & (imu.t_ns <= b)
        mean = imu.gyro_rad_s[sel].mean(axis=0)
        if np.linalg.norm(mean) < max_bias_rad_s:
            total += imu.gyro_rad_s[sel].sum(axis=0)
            count += int(sel.sum())
    return total / count if count else total

def standing_intervals(t_ns: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """(M, 2) int64 [start_ns, end_ns] of each standing stretch."""
    s = np.asarray(standing, dtype=bool)
    edges = np.diff(np.concatenate([[0], s.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return np.stack([t_ns[starts], t_ns[ends]], axis=1).astype(np.int64) if len(starts) else np.zeros((0, 2), dtype=np.int64)

def _drop_short(mask: np.ndarray, t_ns: np.ndarray, min_ns: int) -> np.ndarray:
    out = mask.copy()
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if t_ns[b - 1] - t_ns[a] < min_ns:
            out[a:b] = False
    return out

def _attitude_on(attitude: Attitude, t_ns: np.ndarray, start_yaw_rad: float,
                 right_axis_body: tuple[float, float, float]) -> Attitude:
    """An external attitude resampled at ``t_ns`` (slerp) and yawed to ``start_yaw_rad`` at t_ns[0]."""
    R = attitude.at(t_ns)
    psi0 = float(heading_from_attitude(R[0], right_axis_body))
    R = Rotation.from_euler("z", start_yaw_rad - psi0).as_matrix()[None] @ R
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    return Attitude(np.asarray(t_ns, dtype=np.int64), q)

def _start_attitude(imu: ImuData, config: PdrConfig, start_yaw_rad: float) -> np.ndarray:
    """The AHRS's start: the tilt of the mean specific force over ``ahrs.init_window_s``, its
    heading turned to ``start_yaw_rad``."""
    n_init = max(1, int(np.searchsorted(imu.t_ns, imu.t_ns[0] + int(config.ahrs.init_window_s * 1e9))))
    R0 = tilt_from_accel(imu.accel_m_s2[:n_init].mean(axis=0))
    psi0 = float(heading_from_attitude(R0, config.right_axis_body))
    return Rotation.from_euler("z", start_yaw_rad - psi0).as_matrix() @ R0


def _pdr_gyro(imu: ImuData, config: PdrConfig, standing: np.ndarray | None = None) -> np.ndarray:
    """The gyro rates the PDR integrates: minus the standing bias with ``gyro_bias_from_standing``."""
    if not config.gyro_bias_from_standing:
        return imu.gyro_rad_s
    standing = zero_velocity(imu, config.zupt) if standing is None else standing
    return imu.gyro_rad_s - gyro_bias_from_standing(imu, standing, config.gyro_bias_min_standing_s,
                                                    config.gyro_bias_max_rad_s)


def ahrs_attitude(imu: ImuData, config: PdrConfig | None = None, start_yaw_rad: float = 0.0) -> Attitude:
    """The attitude ``run_pdr`` integrates (same start tilt, gyro and AHRS), its heading started
    at ``start_yaw_rad``: e.g. the gravity direction the replay gives the VLP
    (``tools.pipeline.run_camera_vlp``) before any fix has fixed the heading."""
    config = config or PdrConfig()
    return run_ahrs(imu.t_ns, _pdr_gyro(imu, config), imu.accel_m_s2, config.ahrs,
                    R0_world_from_body=_start_attitude(imu, config, start_yaw_rad))


def run_pdr(
    imu: ImuData,
    start_p_m: np.ndarray,
    start_yaw_rad: float,
    config: PdrConfig | None = None,
    *,
    length_model: StepLengthModel | None = None,
    attitude: Attitude | None = None,
) -> PdrResult:
    """PDR-only track of a walk from its IMU stream.

    ``start_p_m``: (2,) or (3,) start position in the room (z is kept constant);
    ``start_yaw_rad``: initial heading of the phone (pdr.heading convention; for a phone held
    flat this is the yaw of CONVENTIONS.md).  ``length_model`` defaults to an uncalibrated
    Weinberg model with ``config.length``; pass a calibrated one to reuse K.
    Steps detected while the standing detector fires are dropped.  With
    ``config.gyro_bias_from_standing`` the gyro bias measured while standing
    (``gyro_bias_from_standing``) is subtracted before the attitude is integrated.
    ``attitude``: an external R_world_from_body (e.g. the phone's own magnetometer-aided
    rotation vector) used instead of the AHRS, turned about the vertical so that its heading
    at the first IMU sample is ``start_yaw_rad``.  With ``config.length.model ==
    "inverted-pendulum"`` every step carries its vertical bounce (``pdr.length.vertical_bounce_m``
    on the attitude used).  Every step carries its mean gyro norm (``pdr.length.step_rotation_rate``,
    on the bias-corrected gyro), the input of the step length's turn term.  With
    ``config.heading_source == "accel-pca"`` the step headings are ``pca_step_headings``.  With
    ``config.hde.enabled`` they then pass through ``pdr.hde.apply_hde`` (heuristic drift
    elimination, weighted by the step lengths; the result is kept in ``PdrResult.hde``).
    """
    config = config or PdrConfig()
    start = np.zeros(3)
    p0 = np.asarray(start_p_m, dtype=float).ravel()
    start[: len(p0)] = p0[:3]
    if len(imu) < 2:
        raise ValueError("run_pdr needs at least two IMU samples")
    standing = zero_velocity(imu, config.zupt)
    gyro = _pdr_gyro(imu, config, standing)
    if attitude is None:
        attitude = run_ahrs(imu.t_ns, gyro, imu.accel_m_s2, config.ahrs,
                            R0_world_from_body=_start_attitude(imu, config, start_yaw_rad))
    else:
        attitude = _attitude_on(attitude, imu.t_ns, start_yaw_rad, config.right_axis_body)

    steps = detect_steps(imu.t_ns, imu.accel_m_s2, config.steps)
    if len(steps):
        idx = np.clip(np.searchsorted(imu.t_ns, steps.t_ns), 0, len(imu) - 1)
        steps = steps.select(~standing[idx])
    if config.length.model == "inverted-pendulum":
        steps = steps.with_bounce(vertical_bounce_m(imu.t_ns, imu.accel_m_s2, attitude.R_world_from_body, steps,
                                                    config.length.bounce_band_hz))
    steps = steps.with_rotation_rate(step_rotation_rate(imu.t_ns, gyro, steps))
    model = length_model or StepLengthModel(config.length)
    lengths = model.lengths(steps)
    headings = step_headings(attitude, steps, config)
    if config.heading_source == "accel-pca":
        headings = pca_step_headings(imu, attitude, steps, config, headings)
    hde = apply_hde(headings, lengths, config.hde) if config.hde.enabled else None
    if hde is not None:
        headings = hde.headings_rad
    disp = step_displacements(lengths, headings)
    p = np.empty((len(steps), 3))
    p[:, :2] = start[:2] + np.cumsum(disp, axis=0)
    p[:, 2] = start[2]
    log = StepLog(steps.t_ns, lengths, headings, disp, p)

    t_out = np.concatenate([[imu.t_ns[0]], steps.t_ns]).astype(np.int64)
    p_out = np.vstack([start[None, :], p])
    idx = np.clip(np.searchsorted(imu.t_ns, t_out), 0, len(imu) - 1)
    trajectory = Trajectory(name="pdr", t_ns=t_out, p_m=p_out, q_wxyz=attitude.q_wxyz[idx])
    return PdrResult(trajectory=trajectory, steps=steps, log=log, attitude=attitude, standing=standing, hde=hde)

