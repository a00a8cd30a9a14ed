"""Analytic walks with exact IMU readings, for the filter's tests and Monte-Carlo runs.

A smooth closed walk (a circle with vertical bob and a swaying phone, yaw following the
path) whose derivatives are known in closed form, so the IMU readings are exact:

    R_world_from_body = Rz(yaw) Rx(pitch) Ry(roll)            (CONVENTIONS.md)
    omega_body = Ry(roll)^T Rx(pitch)^T e_z yaw' + Ry(roll)^T e_x pitch' + e_y roll'
    f_body     = R^T (p'' - g)                                 (specific force)

Noise, biases and fixes are drawn from a passed ``np.random.Generator``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.frames import GRAVITY_WORLD, xyzw_to_wxyz
from datasets.records import GroundTruth, ImuData, ImuModel, PoseMeasurement


@dataclass(frozen=True)
class WalkShape:
    """Circle of ``radius_m`` walked at ``speed_m_s`` with a bob and a sway."""

    center_m: tuple[float, float] = (2.0, 2.0)
    radius_m: float = 1.5
    speed_m_s: float = 0.8
    height_m: float = 1.2
    bob_m: float = 0.03
    step_hz: float = 1.8
    sway_rad: float = 0.05


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def walk_truth(t_s: np.ndarray, shape: WalkShape = WalkShape()):
    """(p, v, a, R_world_from_body, omega_body) at times ``t_s`` (closed forms)."""
    t = np.asarray(t_s, dtype=float)
    w = shape.speed_m_s / shape.radius_m
    cx, cy = shape.center_m
    r = shape.radius_m
    ws = 2.0 * np.pi * shape.step_hz
    ang = w * t
    p = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang),
                  shape.height_m + shape.bob_m * np.sin(ws * t)], -1)
    v = np.stack([-r * w * np.sin(ang), r * w * np.cos(ang), shape.bob_m * ws * np.cos(ws * t)], -1)
    a = np.stack([-r * w * w * np.cos(ang), -r * w * w * np.sin(ang),
                  -shape.bob_m * ws * ws * np.sin(ws * t)], -1)
    # Head (+y body) along the velocity: yaw = ang (ZXY yaw 0 faces +Y; tangent at ang is
    # (-sin, cos) = Rz(ang) e_y).
    yaw, dyaw = ang, np.full_like(t, w)
    pitch = 0.3 + shape.sway_rad * np.sin(0.5 * ws * t)
    dpitch = shape.sway_rad * 0.5 * ws * np.cos(0.5 * ws * t)
    roll = shape.sway_rad * np.cos(0.5 * ws * t + 0.4)
    droll = -shape.sway_rad * 0.5 * ws * np.sin(0.5 * ws * t + 0.4)
    Rz, Rx, Ry = _rz(yaw), _rx(pitch), _ry(roll)
    R = Rz @ Rx @ Ry
    ez = np.array([0.0, 0.0, 1.0])
    ex = np.array([1.0, 0.0, 0.0])
    RyT = np.swapaxes(Ry, -1, -2)
    RxT = np.swapaxes(Rx, -1, -2)
    omega = (np.einsum("nij,njk,k->ni", RyT, RxT, ez) * dyaw[:, None]
             + np.einsum("nij,j->ni", RyT, ex) * dpitch[:, None]
             + np.stack([np.zeros_like(t), droll, np.zeros_like(t)], -1))
    return p, v, a, R, omega


def simulate_walk(duration_s: float, rate_hz: float = 200.0, *, shape: WalkShape = WalkShape(),
                  imu_model: ImuModel | None = None, rng: np.random.Generator | None = None,
                  accel_bias_m_s2=(0.0, 0.0, 0.0), gyro_bias_rad_s=(0.0, 0.0, 0.0),
                  t0_ns: int = 1_000_000_000) -> tuple[ImuData, GroundTruth]:
    """IMU samples (exact, or with white noise and constant biases when ``rng`` is given,
    noise densities from ``imu_model``) and the ground truth at the same instants."""
    n = int(round(duration_s * rate_hz)) + 1
    t_ns = t0_ns + np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    t_s = (t_ns - t0_ns) * 1e-9
    p, v, a, R, omega = walk_truth(t_s, shape)
    f = np.einsum("nji,nj->ni", R, a - GRAVITY_WORLD)
    gyro = omega + np.asarray(gyro_bias_rad_s, dtype=float)
    acc = f + np.asarray(accel_bias_m_s2, dtype=float)
    if rng is not None and imu_model is not None:
        sq = np.sqrt(rate_hz)
        gyro = gyro + rng.normal(size=gyro.shape) * imu_model.gyroscope_noise_density * sq
        acc = acc + rng.normal(size=acc.shape) * imu_model.accelerometer_noise_density * sq
    q = xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())
    gt = GroundTruth(t_ns=t_ns, p_m=p, q_wxyz=q, v_m_s=v,
                     bias_gyro_rad_s=np.tile(np.asarray(gyro_bias_rad_s, float), (n, 1)),
                     bias_accel_m_s2=np.tile(np.asarray(accel_bias_m_s2, float), (n, 1)))
    return ImuData(t_ns=t_ns, gyro_rad_s=gyro, accel_m_s2=acc), gt


def pose_fixes(gt: GroundTruth, every_s: float, *, sigma_p_m: float, sigma_theta_rad: float,
               rng: np.random.Generator | None = None, delay_s: float = 0.0,
               position_only: bool = False, offset_s: float = 0.0) -> list[PoseMeasurement]:
    """Fixes from the truth every ``every_s`` (noise drawn from ``rng`` with the stated
    sigmas, or exact when ``rng`` is None), arriving ``delay_s`` later."""
    t0 = int(gt.t_ns[0])
    step = int(round(every_s * 1e9))
    times = np.arange(t0 + int(round(offset_s * 1e9)), int(gt.t_ns[-1]), step)
    idx = np.searchsorted(gt.t_ns, times)
    idx = idx[idx < len(gt)]
    R_all = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    out = []
    for i in idx:
        p = gt.p_m[i].copy()
        R = R_all[i]
        if rng is not None:
            p = p + rng.normal(size=3) * sigma_p_m
            R = R @ Rotation.from_rotvec(rng.normal(size=3) * sigma_theta_rad).as_matrix()
        t = int(gt.t_ns[i])
        arrival = t + int(round(delay_s * 1e9))
        if position_only:
            out.append(PoseMeasurement(t, arrival, p, None, np.eye(3) * sigma_p_m**2, "sim"))
        else:
            cov = np.diag([sigma_p_m**2] * 3 + [sigma_theta_rad**2] * 3)
            out.append(PoseMeasurement(t, arrival, p, R, cov, "sim"))
    return out
