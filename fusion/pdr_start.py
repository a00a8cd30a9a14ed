"""Starting the PDR filter (``fusion.pdr_filter``): the PDR run from the first fix
(``start_pdr``), the first fix whose tilt agrees with the AHRS (``first_consistent_fix``) and
the steps after an instant (``pdr_steps_after``).  Split out of fusion/pdr_filter.py (session 6);
the names are importable from ``fusion.pdr_filter`` too."""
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
