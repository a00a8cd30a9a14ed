"""``refrec bench`` ESKF figure: IMU propagations per second, ours vs filterpy's EKF.

    .venv/bin/python -m tools.bench_fusion

Both run the same 15-state error-state propagation on the same synthetic IMU stream in one
Python thread (one core): nominal strapdown integration, F and Q, P <- F P F^T + Q.
- ``eskf_kernel``: ``fusion.propagation.propagate`` (the pure kernel);
- ``eskf_filter``: ``fusion.eskf.Eskf.step`` (kernel + out-of-sequence buffer bookkeeping);
- ``filterpy_ekf``: ``filterpy.kalman.ExtendedKalmanFilter.predict`` with ``predict_x`` doing
  the nominal integration and F, Q from ``error_transition`` / ``impulse_variances`` set before
  each call (filterpy's own covariance step and prior copies).
Timed with ``time.process_time`` (CPU time of this single-threaded process, so other load on
the machine does not count against it); ``wall_*`` repeats the kernel with the wall clock.
Target (issue 4): ESKF >= 20,000 propagations per second.
"""
from __future__ import annotations

import json
import time

import numpy as np


def _stream(n: int, rate_hz: float = 200.0):
    from fusion.synthetic import simulate_walk

    imu, _ = simulate_walk(n / rate_hz, rate_hz)
    return imu


def bench(n_steps: int = 20_000, repeats: int = 3) -> dict:
    """Propagations per second (best of ``repeats``) for the three loops above."""
    from filterpy.kalman import ExtendedKalmanFilter

    from datasets.records import ImuModel
    from fusion.config import FusionConfig
    from fusion.eskf import Eskf
    from fusion.propagation import ProcessNoise, error_transition, integrate_nominal, propagate
    from fusion.state import FilterState, NominalState

    imu = _stream(n_steps)
    t_ns = imu.t_ns
    w = np.ascontiguousarray(imu.gyro_rad_s)
    f = np.ascontiguousarray(imu.accel_m_s2)
    model = ImuModel(200.0, 1.2e-4, 2e-5, 1.6e-3, 3e-4)
    noise = ProcessNoise.from_imu_model(model)
    g = np.array([0.0, 0.0, -9.80665])
    nom0 = NominalState(int(t_ns[0]), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3),
                        np.zeros(3))
    P0 = np.eye(15) * 1e-2
    n = len(t_ns) - 1

    def run_kernel() -> float:
        s = FilterState(nom0, P0)
        t0 = time.process_time()
        for k in range(1, n + 1):
            s = propagate(s, w[k], f[k], int(t_ns[k]), noise, g)
        return time.process_time() - t0

    def run_filter() -> float:
        eskf = Eskf(model, FusionConfig(), FilterState(nom0, P0))
        t0 = time.process_time()
        for k in range(1, n + 1):
            eskf.step(int(t_ns[k]), w[k], f[k])
        return time.process_time() - t0

    class _NominalEkf(ExtendedKalmanFilter):
        """filterpy EKF whose x is our nominal state and whose P is the 15x15 error cov."""

        def predict_x(self, u=0):
            omega, f_m, dt, t_end = u
            self.nominal = integrate_nominal(self.nominal, omega, f_m, dt, g, t_end)

    def run_filterpy() -> float:
        ekf = _NominalEkf(dim_x=15, dim_z=3)
        ekf.nominal = nom0
        ekf.P = P0.copy()
        t0 = time.process_time()
        for k in range(1, n + 1):
            dt = (int(t_ns[k]) - int(t_ns[k - 1])) * 1e-9
            ekf.F = error_transition(ekf.nominal, w[k], f[k], dt)
            ekf.Q = np.diag(noise.impulse_variances(dt))
            ekf.predict(u=(w[k], f[k], dt, int(t_ns[k])))
        return time.process_time() - t0

    best = {}
    for name, fn in (("eskf_kernel", run_kernel), ("eskf_filter", run_filter),
                     ("filterpy_ekf", run_filterpy)):
        best[name] = min(fn() for _ in range(repeats))
    rates = {k: n / v for k, v in best.items()}
    wall = []
    for _ in range(repeats):
        s = FilterState(nom0, P0)
        t0 = time.perf_counter()
        for k in range(1, n + 1):
            s = propagate(s, w[k], f[k], int(t_ns[k]), noise, g)
        wall.append(time.perf_counter() - t0)
    return {
        "n_propagations": n,
        "eskf_kernel_per_s": rates["eskf_kernel"],
        "eskf_filter_per_s": rates["eskf_filter"],
        "filterpy_ekf_per_s": rates["filterpy_ekf"],
        "wall_eskf_kernel_per_s": n / min(wall),
        "ratio_kernel_vs_filterpy": rates["eskf_kernel"] / rates["filterpy_ekf"],
        "ratio_filter_vs_filterpy": rates["eskf_filter"] / rates["filterpy_ekf"],
        "target_per_s": 20_000,
        "target_met": rates["eskf_kernel"] >= 20_000,
    }


def main() -> int:
    print(json.dumps(bench(), indent=2))
    return 0


if __name__ == "__main__":
    from datasets.errors import run_main

    raise SystemExit(run_main(main, "python -m tools.bench_fusion"))
