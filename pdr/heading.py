"""Attitude and heading of a handheld phone from gyroscope and accelerometer (issue 4, item 2).

Attitude: a Mahony-type complementary filter (Mahony, Hamel, Pflimlin, "Nonlinear
complementary filters on the special orthogonal group", IEEE TAC 2008), in the notation of
Sola (2017): q = q_world_from_body (Hamilton, scalar first), propagated with the body rate as
q <- q (x) Exp((w_meas - b + kp e + ki int(e)) dt)  (Sola eq. 214 with the corrected rate),
where e = a_n x v is the tilt error between the measured specific-force direction a_n and the
predicted one v = R^T e_z (the accelerometer at rest reads +g on the up axis, CONVENTIONS.md).
The correction acts only while | |a| - g | < ``accel_gate_m_s2``.  Yaw is unobservable without a
magnetometer: it comes from the gyroscope alone and drifts with its bias.

Heading ``psi`` (radians, counter-clockwise from above) is defined so that the phone's forward
direction in the room is (-sin psi, cos psi): psi = 0 faces +Y, the identity attitude's head
direction.  It is the yaw of CONVENTIONS.md's Z-X-Y Euler angles whenever the roll is zero, for
any pitch.  The forward direction is taken as the horizontal direction 90 deg counter-clockwise
from the phone's right axis (+x): for a phone held in portrait in front of the walker, flat
(reading) or upright (filming), its x axis is horizontal and points to the walker's right, so
the forward direction is the walking direction whatever the pitch, and the estimate stays
defined when the head axis +y points up.  A constant offset between phone and walk (phone held
crooked) is ``PdrConfig.heading_offset_rad``.  For a phone whose yaw is not the walking
direction (pocket, swinging hand) ``pca_walking_heading`` takes the direction from the
horizontal acceleration instead (``PdrConfig.heading_source="accel-pca"``); the phone heading
still resolves its 180 deg ambiguity, so a phone facing backwards is not handled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pdr.config import AhrsConfig


@dataclass(frozen=True)
class Attitude:
    """Attitude per IMU sample: ``q_wxyz`` is R_world_from_body, scalar first."""

    t_ns: np.ndarray  # (N,)
    q_wxyz: np.ndarray  # (N, 4)

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def R_world_from_body(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices."""
        return Rotation.from_quat(self.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()

    def at_sample(self, t_ns: np.ndarray) -> np.ndarray:
        """R_world_from_body of the first sample at or after each ``t_ns`` (clamped to the
        samples; no interpolation): what ``pdr.online.OnlinePdr.attitude_at`` returns live."""
        i = np.clip(np.searchsorted(self.t_ns, np.asarray(t_ns, dtype=np.int64)), 0, len(self.t_ns) - 1)
        return Rotation.from_quat(self.q_wxyz[i][..., [1, 2, 3, 0]]).as_matrix()

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """R_world_from_body at arbitrary times (spherical interpolation, clamped at the ends)."""
        from scipy.spatial.transform import Slerp

        t = np.clip(np.asarray(t_ns, dtype=np.int64), self.t_ns[0], self.t_ns[-1])
        slerp = Slerp(self.t_ns.astype(float), Rotation.from_quat(self.q_wxyz[:, [1, 2, 3, 0]]))
        return slerp(t.astype(float)).as_matrix()


def tilt_from_accel(accel_m_s2: np.ndarray, yaw_rad: float = 0.0) -> np.ndarray:
    """R_world_from_body whose up axis agrees with a specific force at rest, with the given yaw.

    With R = Rz(yaw) Rx(pitch) Ry(roll) (CONVENTIONS.md), R^T e_z = (-sin r cos p, sin p,
    cos r cos p), so pitch = asin(a_y/|a|) and roll = atan2(-a_x, a_z).
    """
    a = np.asarray(accel_m_s2, dtype=float)
    a = a / np.linalg.norm(a)
    pitch = math.asin(float(np.clip(a[1], -1.0, 1.0)))
    roll = math.atan2(-float(a[0]), float(a[2]))
    return Rotation.from_euler("ZXY", [yaw_rad, pitch, roll]).as_matrix()


def heading_from_attitude(R_world_from_body: np.ndarray, right_axis_body: tuple[float, float, float] = (1.0, 0.0, 0.0)) -> np.ndarray:
    """Heading psi of the phone's forward direction (module docstring), for (3,3) or (N,3,3)."""
    R = np.asarray(R_world_from_body, dtype=float)
    right_world = R @ np.asarray(right_axis_body, dtype=float)
    # forward = e_z x right = (-right_y, right_x, 0) and forward = (-sin psi, cos psi).
    forward_x = -right_world[..., 1]
    forward_y = right_world[..., 0]
    return np.arctan2(-forward_x, forward_y)


def heading_to_direction(psi_rad: np.ndarray) -> np.ndarray:
    """Unit horizontal forward direction(s) (-sin psi, cos psi)."""
    psi = np.asarray(psi_rad, dtype=float)
    return np.stack([-np.sin(psi), np.cos(psi)], axis=-1)


def with_yaw(R_world_from_body: np.ndarray, yaw_rad: float, right_axis_body: tuple[float, float, float] = (1.0, 0.0, 0.0)) -> np.ndarray:
    """Rotate an attitude about world z so that its heading becomes ``yaw_rad``."""
    current = float(heading_from_attitude(R_world_from_body, right_axis_body))
    return Rotation.from_euler("z", yaw_rad - current).as_matrix() @ R_world_from_body


def run_ahrs(
    t_ns: np.ndarray,
    gyro_rad_s: np.ndarray,
    accel_m_s2: np.ndarray,
    config: AhrsConfig | None = None,
    *,
    R0_world_from_body: np.ndarray | None = None,
    initial_yaw_rad: float = 0.0,
    gyro_bias_rad_s: np.ndarray | None = None,
) -> Attitude:
    """Mahony filter over a whole IMU stream; attitude at every sample.

    The initial attitude is ``R0_world_from_body`` when given, else the tilt of the mean
    specific force over the first ``init_window_s`` with yaw ``initial_yaw_rad``.  The gyro rate
    is integrated with the trapezoid rule between samples.  The loop runs on Python floats
    (3-vectors in numpy cost more than they compute).
    """
    config = config or AhrsConfig()
    t_ns = np.asarray(t_ns, dtype=np.int64)
    gyro = np.asarray(gyro_rad_s, dtype=float)
    accel = np.asarray(accel_m_s2, dtype=float)
    n = len(t_ns)
    if n == 0:
        return Attitude(t_ns, np.zeros((0, 4)))
    if R0_world_from_body is None:
        n_init = max(1, int(np.searchsorted(t_ns, t_ns[0] + int(config.init_window_s * 1e9))))
        R0_world_from_body = tilt_from_accel(accel[:n_init].mean(axis=0), initial_yaw_rad)
    x, y, z, w = Rotation.from_matrix(R0_world_from_body).as_quat()
    bias = np.zeros(3) if gyro_bias_rad_s is None else np.asarray(gyro_bias_rad_s, dtype=float)
    g_list = (gyro - bias).tolist()
    a_list = accel.tolist()
    dt_list = (np.diff(t_ns) / 1e9).tolist()
    kp, ki, gate, g0 = config.kp_rad_s, config.ki_rad_s2, config.accel_gate_m_s2, config.gravity_m_s2
    ix = iy = iz = 0.0
    out = np.empty((n, 4))
    out[0] = (w, x, y, z)
    for k in range(n - 1):
        dt = dt_list[k]
        gx0, gy0, gz0 = g_list[k]
        gx1, gy1, gz1 = g_list[k + 1]
        wx, wy, wz = 0.5 * (gx0 + gx1), 0.5 * (gy0 + gy1), 0.5 * (gz0 + gz1)
        ax, ay, az = a_list[k]
        an = math.sqrt(ax * ax + ay * ay + az * az)
        if kp > 0.0 or ki > 0.0:
            if an > 0.0 and abs(an - g0) < gate:
                ax, ay, az = ax / an, ay / an, az / an
                # v = R^T e_z, the third row of R(q) (Sola eq. 115).
                vx = 2.0 * (x * z - w * y)
                vy = 2.0 * (y * z + w * x)
                vz = w * w - x * x - y * y + z * z
                ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
                ix += ki * ex * dt
                iy += ki * ey * dt
                iz += ki * ez * dt
                wx += kp * ex + ix
                wy += kp * ey + iy
                wz += kp * ez + iz
            else:
                wx += ix
                wy += iy
                wz += iz
        # q <- q (x) Exp(w dt)  (Sola eq. 101, 214)
        rx, ry, rz = wx * dt, wy * dt, wz * dt
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        if angle > 1e-12:
            s = math.sin(0.5 * angle) / angle
            dw, dx, dy, dz = math.cos(0.5 * angle), rx * s, ry * s, rz * s
        else:
            dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        w, x, y, z = (
            w * dw - x * dx - y * dy - z * dz,
            w * dx + x * dw + y * dz - z * dy,
            w * dy - x * dz + y * dw + z * dx,
            w * dz + x * dy - y * dx + z * dw,
        )
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        out[k + 1] = (w, x, y, z)
    return Attitude(t_ns, out)


def pca_walking_heading(t_ns: np.ndarray, accel_m_s2: np.ndarray, R_world_from_body: np.ndarray, start_t_ns: np.ndarray,
                        end_t_ns: np.ndarray, reference_heading_rad: np.ndarray) -> np.ndarray:
    """Walking direction per window from the principal axis of the horizontal acceleration.

    PCA walking direction (Kourogi & Kurata 2003; Deng et al. 2015, "Heading estimation for
    indoor pedestrian navigation using a smartphone in the pocket", RMPCA without its rotation
    step): while walking, the body accelerates and brakes along the walking direction once per
    step and sways sideways once per stride, so over a window of whole steps the world-frame
    horizontal specific force a_h = [R a]_xy (mean removed) varies most along the walking
    direction, whatever the phone's yaw relative to the body.  Per window [start_t_ns[k],
    end_t_ns[k]] the scatter S = sum (a_h - mean)(a_h - mean)^T gives its leading eigenvector v,
    the heading psi = atan2(-v_x, v_y) (pdr.heading convention) up to 180 deg, and the sign is the
    one within 90 deg of ``reference_heading_rad[k]`` (the phone heading: the phone does not face
    backwards).  A window with fewer than three samples keeps the reference.  Returns (K,) rad.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    R = np.asarray(R_world_from_body, dtype=float)
    a_h = np.einsum("nij,nj->ni", R, np.asarray(accel_m_s2, dtype=float))[:, :2]
    ref = np.asarray(reference_heading_rad, dtype=float)
    lo = np.searchsorted(t_ns, np.asarray(start_t_ns, dtype=np.int64), side="left")
    hi = np.searchsorted(t_ns, np.asarray(end_t_ns, dtype=np.int64), side="right")
    # Window sums of a_h and a_h a_h^T from cumulative sums: the scatter of every window in O(N).
    first = np.concatenate([np.zeros((1, 2)), np.cumsum(a_h, axis=0)])
    outer = np.concatenate([np.zeros((1, 3)), np.cumsum(np.column_stack([a_h[:, 0] ** 2, a_h[:, 0] * a_h[:, 1], a_h[:, 1] ** 2]), axis=0)])
    count = (hi - lo).astype(float)
    ok = count >= 3
    n = np.where(ok, count, 1.0)
    mean = (first[hi] - first[lo]) / n[:, None]
    sxx, sxy, syy = ((outer[hi] - outer[lo]) / n[:, None]).T
    sxx, sxy, syy = sxx - mean[:, 0] ** 2, sxy - mean[:, 0] * mean[:, 1], syy - mean[:, 1] ** 2
    # Leading eigenvector of [[sxx, sxy], [sxy, syy]] is at angle theta = atan2(2 sxy, sxx - syy) / 2
    # from +x: v = (cos theta, sin theta).
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    psi = np.arctan2(-np.cos(theta), np.sin(theta))
    psi = np.where(np.cos(psi - ref) < 0.0, psi + math.pi, psi)
    psi = np.angle(np.exp(1j * psi))
    return np.where(ok, psi, ref)
