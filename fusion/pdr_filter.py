"""PDR as the filter's motion model (issue 4, item 2: "selectable, for phones whose IMU is too
poor for strapdown", and for VLP fixes too sparse or too noisy to hold a strapdown filter).

State x = [p_x, p_y, dpsi, k]: horizontal position (room frame), a heading offset between the
AHRS heading and the true walking direction (gyro drift, the way the phone is held), and a
scale on the Weinberg step lengths (online calibration of K against VLP, issue 4 item 2).

Propagation at every detected step i with PDR length L_i and heading psi_i (pdr.tracker):

    p <- p + k L_i u(psi_i + dpsi),   u(psi) = (-sin psi, cos psi)   (pdr.heading convention)

an EKF with F = d(p, dpsi, k)/dx and per-step noise: length sigma_L (relative), heading
sigma_psi, a random walk on dpsi (gyro bias, per sqrt(s)) and on k.  Updates: position fixes
(6DoF or position-only), with the fix covariance plus a floor, gated by the chi-square test on
their NIS (filterpy's ``mahalanobis``); after ``max_consecutive_rejections`` the filter
re-anchors on the next fix (so a wrong heading cannot lock it out forever).  The attitude
output is the AHRS attitude with its yaw corrected by dpsi.  Knows no file format.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np
from filterpy.stats import mahalanobis
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from datasets.errors import ConfigError
from datasets.frames import euler_ypr_from_matrix
from datasets.records import ImuData, PoseMeasurement, Trajectory


@dataclass(frozen=True)
class PdrFilterConfig:
    sigma_length_rel: float = 0.10  # per-step length error, relative
    sigma_heading_step_rad: float = 0.05  # per-step heading noise
    heading_walk_rad_per_sqrt_s: float = 0.01  # random walk of dpsi
    scale_walk_per_sqrt_step: float = 0.003  # random walk of k
    initial_sigma_heading_rad: float = 0.35  # around the first fix's yaw (or 0 without attitude)
    initial_sigma_heading_position_only_rad: float = 1.5
    initial_sigma_scale: float = 0.15
    fix_sigma_floor_m: float = 0.3  # added in quadrature to every fix's own sigma
    gate_probability: float = 0.999
    max_consecutive_rejections: int = 5

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "max_consecutive_rejections":
                if value < 1:
                    raise ConfigError("PdrFilterConfig.max_consecutive_rejections must be >= 1")
            elif not value > 0 and name != "gate_probability":
                raise ConfigError(f"PdrFilterConfig.{name} must be > 0, got {value!r}")
        if not 0 < self.gate_probability < 1:
            raise ConfigError("PdrFilterConfig.gate_probability must lie in (0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PdrFixLog:
    t_ns: int
    nis: float
    threshold: float
    accepted: bool
    reason: str  # "init" | "accepted" | "gated" | "reanchor"


@dataclass(frozen=True)
class PdrFusedResult:
    trajectory: Trajectory  # at the IMU rate from the first fix on
    step_t_ns: np.ndarray
    step_state: np.ndarray  # (K, 4) state after each step
    logs: tuple[PdrFixLog, ...] = field(default_factory=tuple)

    @property
    def n_rejected(self) -> int:
        return sum(1 for log in self.logs if not log.accepted)


def _u(psi: float) -> np.ndarray:
    return np.array([-np.sin(psi), np.cos(psi)])


def predict_step(x: np.ndarray, P: np.ndarray, length_m: float, heading_rad: float, dt_s: float,
                 config: PdrFilterConfig) -> tuple[np.ndarray, np.ndarray]:
    """One step of the motion model (pure): returns the predicted (x, P)."""
    psi = heading_rad + x[2]
    u, n = _u(psi), np.array([-np.cos(psi), -np.sin(psi)])  # n = du/dpsi
    step = x[3] * length_m
    x_new = x.copy()
    x_new[:2] = x[:2] + step * u
    F = np.eye(4)
    F[:2, 2] = step * n
    F[:2, 3] = length_m * u
    sigma_l = config.sigma_length_rel * step
    Q = np.zeros((4, 4))
    Q[:2, :2] = sigma_l**2 * np.outer(u, u) + (step * config.sigma_heading_step_rad) ** 2 * np.outer(n, n)
    Q[2, 2] = config.heading_walk_rad_per_sqrt_s**2 * max(dt_s, 0.0)
    Q[3, 3] = config.scale_walk_per_sqrt_step**2
    P_new = F @ P @ F.T + Q
    return x_new, 0.5 * (P_new + P_new.T)


def update_position(x: np.ndarray, P: np.ndarray, z_xy: np.ndarray, R: np.ndarray,
                    threshold: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Gated position update (pure, Joseph form): (x, P, nis, accepted)."""
    H = np.zeros((2, 4))
    H[:, :2] = np.eye(2)
    y = z_xy - x[:2]
    S = H @ P @ H.T + R
    nis = float(mahalanobis(y, np.zeros(2), S) ** 2)  # filterpy takes the covariance itself
    if nis > threshold:
        return x, P, nis, False
    K = P @ H.T @ np.linalg.inv(S)
    I_KH = np.eye(4) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x + K @ y, 0.5 * (P_new + P_new.T), nis, True


def run_pdr_fused(imu: ImuData, fixes: Sequence[PoseMeasurement], pdr_config=None,
                  config: PdrFilterConfig = PdrFilterConfig()) -> PdrFusedResult:
    """The PDR-propagated filter over a whole recording (offline, in time order of the fixes)."""
    from pdr.tracker import run_pdr

    if not fixes:
        raise ConfigError("run_pdr_fused needs at least one fix to start from")
    fixes = sorted(fixes, key=lambda f: int(f.t_ns))
    first = fixes[0]
    has_attitude = first.R_world_from_body is not None
    yaw0 = float(euler_ypr_from_matrix(first.R_world_from_body)[0]) if has_attitude else 0.0
    pdr = run_pdr(imu, first.p_m, yaw0, pdr_config)
    log = pdr.log
    threshold = float(chi2.ppf(config.gate_probability, df=2))

    sig_h = config.initial_sigma_heading_rad if has_attitude else config.initial_sigma_heading_position_only_rad
    x = np.array([first.p_m[0], first.p_m[1], 0.0, 1.0])
    P = np.diag([0.0, 0.0, sig_h**2, config.initial_sigma_scale**2])
    P[:2, :2] = first.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    logs = [PdrFixLog(int(first.t_ns), 0.0, threshold, True, "init")]
    z_values = [float(first.p_m[2])]

    step_t = np.asarray(log.t_ns, dtype=np.int64)
    keep = step_t > first.t_ns
    step_t, lengths, headings = step_t[keep], log.length_m[keep], log.heading_rad[keep]
    states = np.empty((len(step_t), 4))
    rejections = 0
    fi, t_prev = 1, int(first.t_ns)

    def apply_fix(f: PoseMeasurement) -> None:
        nonlocal x, P, rejections
        R = f.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
        x_new, P_new, nis, ok = update_position(x, P, f.p_m[:2], R, threshold)
        if ok:
            x, P, rejections = x_new, P_new, 0
            z_values.append(float(f.p_m[2]))
            logs.append(PdrFixLog(int(f.t_ns), nis, threshold, True, "accepted"))
        elif rejections + 1 >= config.max_consecutive_rejections:
            x = x.copy()
            x[:2] = f.p_m[:2]
            P = P.copy()
            P[:2, :] = 0.0
            P[:, :2] = 0.0
            P[:2, :2] = R
            P[2, 2] = max(P[2, 2], sig_h**2)
            rejections = 0
            logs.append(PdrFixLog(int(f.t_ns), nis, threshold, True, "reanchor"))
        else:
            rejections += 1
            logs.append(PdrFixLog(int(f.t_ns), nis, threshold, False, "gated"))

    for i, (t, length, heading) in enumerate(zip(step_t, lengths, headings)):
        while fi < len(fixes) and fixes[fi].t_ns <= t:
            apply_fix(fixes[fi])
            fi += 1
        x, P = predict_step(x, P, float(length), float(heading), (int(t) - t_prev) * 1e-9, config)
        t_prev = int(t)
        states[i] = x
    while fi < len(fixes):
        apply_fix(fixes[fi])
        fi += 1

    # Output at the IMU rate: positions between step instants interpolated linearly; the last
    # state holds after the last step; attitude = AHRS with the yaw offset of the time.
    t_imu = np.asarray(imu.t_ns, dtype=np.int64)
    t_imu = t_imu[t_imu >= first.t_ns]
    knots_t = np.concatenate([[int(first.t_ns)], step_t]).astype(np.int64)
    knots = np.vstack([[first.p_m[0], first.p_m[1], 0.0, 1.0], states]) if len(states) else \
        np.array([[x[0], x[1], x[2], x[3]]])
    if not len(states):
        knots_t = np.array([int(first.t_ns)], dtype=np.int64)
    tt = (t_imu - knots_t[0]).astype(float)
    kt = (knots_t - knots_t[0]).astype(float)
    px = np.interp(tt, kt, knots[:, 0])
    py = np.interp(tt, kt, knots[:, 1])
    dpsi = np.interp(tt, kt, knots[:, 2])
    z = float(np.median(z_values))
    p = np.column_stack([px, py, np.full(len(t_imu), z)])
    att = pdr.attitude
    idx = np.clip(np.searchsorted(att.t_ns, t_imu), 0, len(att.t_ns) - 1)
    R_ahrs = Rotation.from_quat(att.q_wxyz[idx][:, [1, 2, 3, 0]])
    R = Rotation.from_euler("z", dpsi[:, None]) * R_ahrs
    q_xyzw = R.as_quat()
    trajectory = Trajectory("fused", t_imu, p, q_xyzw[:, [3, 0, 1, 2]])
    return PdrFusedResult(trajectory, step_t, states, tuple(logs))
