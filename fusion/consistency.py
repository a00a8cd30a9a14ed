"""Filter consistency: NEES and its Monte-Carlo chi-square bounds (Bar-Shalom et al. 2001,
"Estimation with Applications to Tracking and Navigation", sec. 5.4; OpenVINS evaluates its
filter the same way).

For M independent runs, the average NEES at a time, (1/M) sum e^T P^-1 e, times M is
chi-square with M*d degrees of freedom when the filter is consistent; its two-sided 95% bounds
are chi2.ppf([0.025, 0.975], M d) / M.  ``filterpy.stats.NEES`` gives the per-run values.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.stats import NEES
from scipy.stats import chi2

from datasets.records import ImuModel
from fusion.config import FusionConfig
from fusion.eskf import Eskf
from fusion.run import imu_inputs
from fusion.state import ERROR_DIM, FilterState, NominalState, difference, inject
from fusion.synthetic import WalkShape, pose_fixes, simulate_walk


def nees_bounds(n_runs: int, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the Monte-Carlo average NEES (chi-square, n_runs * dof dof)."""
    lo, hi = chi2.ppf([(1.0 - probability) / 2.0, (1.0 + probability) / 2.0], n_runs * dof)
    return float(lo / n_runs), float(hi / n_runs)


def nees(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Per-sample e^T P^-1 e (filterpy's NEES with zero estimates)."""
    errors = np.asarray(errors, dtype=float)
    return np.asarray(NEES(errors, np.zeros_like(errors), covariances), dtype=float)


@dataclass(frozen=True)
class MonteCarloResult:
    t_s: np.ndarray  # (T,) evaluation times since the start
    nees: np.ndarray  # (M, T) per run and time, over ``blocks``
    dof: int
    bounds: tuple[float, float]

    @property
    def average(self) -> np.ndarray:
        """(T,) Monte-Carlo average NEES."""
        return self.nees.mean(axis=0)

    @property
    def fraction_inside(self) -> float:
        lo, hi = self.bounds
        a = self.average
        return float(np.mean((a >= lo) & (a <= hi)))


def monte_carlo_nees(n_runs: int, duration_s: float, rng: np.random.Generator, *,
                     imu_model: ImuModel, config: FusionConfig = FusionConfig(),
                     fix_every_s: float = 0.5, sigma_p_m: float = 0.05,
                     sigma_theta_rad: float = 0.02, eval_every_s: float = 1.0,
                     index: slice = slice(0, 9), shape: WalkShape = WalkShape(),
                     rate_hz: float = 200.0) -> MonteCarloResult:
    """Simulated walks drawn from the filter's own model; NEES of ``index`` (default the
    position, velocity and attitude errors, 9 dof).

    Each run: true biases and the initial error are drawn from the initial covariance P0,
    IMU white noise from ``imu_model``'s densities, pose fixes with the stated sigmas.  The
    filter starts from truth [+] (-initial error) with P0, so e ~ N(0, P0) at t = 0.
    """
    ic = config.init
    sig0 = np.concatenate([
        np.full(3, sigma_p_m), np.full(3, ic.sigma_v_m_s),
        [ic.sigma_roll_pitch_rad, ic.sigma_roll_pitch_rad, ic.sigma_yaw_rad],
        np.full(3, ic.sigma_accel_bias_m_s2), np.full(3, ic.sigma_gyro_bias_rad_s)])
    P0 = np.diag(sig0**2)
    all_nees = []
    t_eval = None
    for _ in range(n_runs):
        ba = rng.normal(size=3) * ic.sigma_accel_bias_m_s2
        bg = rng.normal(size=3) * ic.sigma_gyro_bias_rad_s
        imu, gt = simulate_walk(duration_s, rate_hz, shape=shape, imu_model=imu_model, rng=rng,
                                accel_bias_m_s2=ba, gyro_bias_rad_s=bg)
        fixes = pose_fixes(gt, fix_every_s, sigma_p_m=sigma_p_m, sigma_theta_rad=sigma_theta_rad,
                           rng=rng, offset_s=fix_every_s)
        R_true = _rotations(gt.q_wxyz)
        truth0 = NominalState(int(gt.t_ns[0]), gt.p_m[0], gt.v_m_s[0], R_true[0], ba, bg)
        e0 = rng.multivariate_normal(np.zeros(ERROR_DIM), P0)
        start = inject(truth0, -e0)  # truth = start [+] e0 to first order
        eskf = Eskf(imu_model, config, FilterState(start, P0.copy()))
        omega_in, f_in = imu_inputs(imu, config.imu_input)
        step = max(1, int(round(eval_every_s * rate_hz)))
        fix_t = np.array([f.arrival_t_ns for f in fixes], dtype=np.int64)
        j = 0
        errs, covs, times = [], [], []
        for k in range(1, len(imu)):
            hi = int(np.searchsorted(fix_t, imu.t_ns[k], side="right"))
            eskf.step(int(imu.t_ns[k]), omega_in[k], f_in[k], fixes=fixes[j:hi])
            j = hi
            if k % step == 0:
                s = eskf.state
                truth = NominalState(int(gt.t_ns[k]), gt.p_m[k], gt.v_m_s[k], R_true[k], ba, bg)
                errs.append(difference(truth, s.nominal)[index])
                covs.append(s.P[index, index])
                times.append((int(gt.t_ns[k]) - int(gt.t_ns[0])) * 1e-9)
        all_nees.append(nees(np.array(errs), np.array(covs)))
        t_eval = np.array(times)
    dof = len(range(ERROR_DIM)[index])
    return MonteCarloResult(t_eval, np.array(all_nees), dof, nees_bounds(n_runs, dof))


def _rotations(q_wxyz: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]]).as_matrix()
