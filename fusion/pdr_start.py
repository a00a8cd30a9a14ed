"""Starting the PDR filter (``fusion.pdr_filter``): the PDR run from the first fix
(``start_pdr``), the first fix whose tilt agrees with the AHRS (``first_consistent_fix``), the
steps after an instant (``pdr_steps_after``) and, for fixes without attitude, the start after a
walk with the heading from it (``position_only_start``, ``start_after_walk``).  Split out of
fusion/pdr_filter.py (session 6); the names are importable from ``fusion.pdr_filter`` too."""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.frames import euler_ypr_from_matrix, wrap_angle_rad
from datasets.records import ImuData, PoseMeasurement
from fusion.pdr_model import PdrStep, tilt_error_rad


def pdr_steps_after(log, t_ns: int) -> list[PdrStep]:
    """The steps of a ``pdr.tracker.StepLog`` strictly after ``t_ns`` as ``PdrStep``s."""
    step_t = np.asarray(log.t_ns, dtype=np.int64)
    keep = np.nonzero(step_t > int(t_ns))[0]
    return [PdrStep(int(step_t[i]), float(log.length_m[i]), float(log.heading_rad[i])) for i in keep]


def start_pdr(imu: ImuData, first: PoseMeasurement, pdr_config=None, *, first_run=None):
    """``pdr.tracker.run_pdr`` started at the first fix: its position, and its heading AT THE
    FIX'S INSTANT when it has an attitude (else 0 at the start).

    ``run_pdr`` sets the yaw of the AHRS at the first IMU sample; the walker may have turned
    before the first fix (a fix 7 s into a walk, after a lane's end: the heading was then
    180 deg off).  The AHRS is equivariant under a rotation about world z (gyro integration
    R_k+1 = R_k Exp(w dt) and the gravity feedback through R^T e_z both commute with it), so a
    second run with the start yaw shifted by the heading error at the fix's instant is the run
    started at that heading; without a turn the first run is kept as it is.  ``first_run``: that
    first run, ``run_pdr(imu, first.p_m, yaw0, pdr_config)``, when the caller has it already (the
    AHRS is then not integrated again)."""
    from pdr.config import PdrConfig
    from pdr.heading import heading_from_attitude
    from pdr.tracker import run_pdr

    has_attitude = first.R_world_from_body is not None
    yaw0 = float(euler_ypr_from_matrix(first.R_world_from_body)[0]) if has_attitude else 0.0
    pdr = run_pdr(imu, first.p_m, yaw0, pdr_config) if first_run is None else first_run
    if not has_attitude or pdr.attitude is None or not len(pdr.attitude.t_ns):
        return pdr
    axis = (pdr_config or PdrConfig()).right_axis_body
    att = pdr.attitude
    i = int(np.clip(np.searchsorted(att.t_ns, int(first.t_ns)), 0, len(att.t_ns) - 1))
    R_i = Rotation.from_quat(att.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
    delta = float(wrap_angle_rad(heading_from_attitude(first.R_world_from_body, axis) - heading_from_attitude(R_i, axis)))
    if abs(delta) <= np.radians(5.0):
        return pdr
    return run_pdr(imu, first.p_m, yaw0 + delta, pdr_config)


def first_consistent_fix(imu: ImuData, fixes: Sequence[PoseMeasurement], max_tilt_error_rad: float,
                         pdr_config=None, attitude=None) -> int:
    """Index of the first fix whose tilt agrees with the AHRS (``tilt_error_rad``; fixes
    without attitude agree); the last index when none does.  ``attitude``: the AHRS run to
    compare with (default: ``pdr.tracker.run_pdr`` from yaw 0: the tilt does not depend on it)."""
    if attitude is None:
        from pdr.tracker import run_pdr

        attitude = run_pdr(imu, np.zeros(3), 0.0, pdr_config).attitude
    for i, f in enumerate(fixes):
        if f.R_world_from_body is None:
            return i
        j = int(np.clip(np.searchsorted(attitude.t_ns, int(f.t_ns)), 0, len(attitude.t_ns) - 1))
        R = Rotation.from_quat(attitude.q_wxyz[j][[1, 2, 3, 0]]).as_matrix()
        if tilt_error_rad(f.R_world_from_body, R) <= max_tilt_error_rad:
            return i
    return len(fixes) - 1


def position_only_start(track_t_ns: np.ndarray, track_xy: np.ndarray, fix_t_ns: np.ndarray, fix_xy: np.ndarray,
                        min_path_m: float) -> tuple[int, float] | None:
    """Where and with which yaw the filter starts when its fixes carry no attitude
    (``PdrFilterConfig.position_only_start_m``): without one the start heading is unknown, and the
    filter started at the first fix with yaw 0 took ~10 s of walking to turn its heading round
    (docs/live.md, session 14).

    ``track_t_ns`` / ``track_xy``: a PDR track started with yaw 0 (positions in the AHRS frame at
    increasing instants: ``pdr.tracker.run_pdr``'s trajectory, one row per step); ``fix_t_ns`` /
    ``fix_xy``: the fixes since the first, in time order.  Returns (k, theta): the first fix k at
    which the track has walked ``min_path_m`` since fix 0, and the rotation theta (rad, about
    world z) that best maps the track's positions at fixes 0..k onto them (2-D least squares
    with a free translation: theta = atan2(sum(p x f), sum(p . f)) of the centred points, fitted
    again without the fixes whose residual exceeds 3 x the median and 0.5 m); None while the
    track is shorter than that (or has fewer than three fixes)."""
    t = np.asarray(track_t_ns, dtype=np.float64)
    xy = np.asarray(track_xy, dtype=float).reshape(-1, 2)
    ft = np.asarray(fix_t_ns, dtype=np.float64)
    if len(t) < 2 or len(ft) < 3:
        return None
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    walked = np.interp(ft, t, path) - np.interp(ft[0], t, path)
    far = np.flatnonzero(walked >= min_path_m)
    if not len(far) or far[0] < 2:
        return None
    k = int(far[0])
    p = np.stack([np.interp(ft[:k + 1], t, xy[:, j]) for j in (0, 1)], axis=1)
    f = np.asarray(fix_xy, dtype=float)[:k + 1, :2]
    theta, keep = _rotation_2d(p, f), np.ones(k + 1, bool)
    # one more fit without the outliers of this one (a fix 1.5 m off turns a 3-m walk by degrees):
    # residuals above 3 x their median and 0.5 m
    c, s = np.cos(theta), np.sin(theta)
    q = p @ np.array([[c, s], [-s, c]])
    r = np.linalg.norm((f - f.mean(axis=0)) - (q - q.mean(axis=0)), axis=1)
    keep = r <= max(3.0 * float(np.median(r)), 0.5)
    if 3 <= keep.sum() < len(keep):
        theta = _rotation_2d(p[keep], f[keep])
    return k, theta


def _rotation_2d(p: np.ndarray, f: np.ndarray) -> float:
    """The rotation (rad) that best maps the points ``p`` onto ``f`` with a free translation."""
    p, f = p - p.mean(axis=0), f - f.mean(axis=0)
    return float(np.arctan2(np.sum(p[:, 0] * f[:, 1] - p[:, 1] * f[:, 0]), np.sum(p * f)))


def with_start_yaw(fix: PoseMeasurement, theta_rad: float, R_ahrs: np.ndarray, sigma_rad: float) -> PoseMeasurement:
    """``fix`` with the attitude R = Rz(theta) R_ahrs (the AHRS frame, heading 0 at its first
    sample, turned onto the room by ``position_only_start``'s theta) and ``sigma_rad`` on its
    angles: the start fix of a filter whose fixes carry no attitude.  A position-only fix's cov is
    3x3 (``PoseMeasurement``; vlp0 rows, a live fix stream); the result's is 6x6."""
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.asarray(fix.cov, float)[:3, :3]
    cov[3:, 3:] = np.eye(3) * sigma_rad**2
    return PoseMeasurement(int(fix.t_ns), int(fix.arrival_t_ns), np.asarray(fix.p_m, float).copy(),
                           Rotation.from_euler("z", theta_rad).as_matrix() @ R_ahrs, cov)


def start_after_walk(imu: ImuData, fixes: Sequence[PoseMeasurement], pdr, pdr_config, config):
    """``PdrFilterConfig.position_only_start_m`` offline (``run_pdr_fused``): (the fixes from the
    start fix on, the PDR run for the filter): the fix ``position_only_start`` finds on ``pdr``
    (the run from the first fix with yaw 0), given the attitude its theta turns the AHRS's onto
    (``with_start_yaw``), and the PDR run with theta as its start yaw (the AHRS frame's yaw in
    the room, so no ``start_pdr`` shift); unchanged when the walk never gets that far."""
    from pdr.tracker import run_pdr

    tr = pdr.trajectory
    got = position_only_start(tr.t_ns, tr.p_m[:, :2], np.array([f.t_ns for f in fixes], np.int64),
                              np.array([f.p_m[:2] for f in fixes]), config.position_only_start_m)
    if got is None:
        return list(fixes), pdr
    k, theta = got
    att = pdr.attitude
    i = int(np.clip(np.searchsorted(att.t_ns, int(fixes[k].t_ns)), 0, len(att.t_ns) - 1))
    R_ahrs = Rotation.from_quat(att.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()
    start = with_start_yaw(fixes[k], theta, R_ahrs, config.initial_sigma_heading_rad)
    return [start] + list(fixes[k + 1:]), run_pdr(imu, start.p_m, theta, pdr_config)
