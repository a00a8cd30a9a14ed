"""Estimators over whole arrays: ``run_fused`` (the ESKF) and ``run_vlp_only``.

``run_fused`` feeds the IMU samples in order, hands each fix to the filter when it has
*arrived* (``arrival_t_ns``), and records the real-time estimate after every IMU sample: the
output is at the IMU rate with no gaps from the first fix on.  Inputs are records of
``datasets.records``; nothing here reads a file.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.errors import RefrecError
from datasets.frames import xyzw_to_wxyz
from datasets.records import ImuData, ImuModel, PoseMeasurement, Trajectory, VlpFixes
from fusion.config import FusionConfig
from fusion.eskf import Eskf, FixLog, initial_state
from fusion.state import FilterState


class FusionInputError(RefrecError):
    """The data cannot start a filter (no IMU samples after the first fix, ...)."""


@dataclass(frozen=True)
class FusedResult:
    """Output of ``run_fused``: the trajectory at the IMU rate plus per-update logs."""

    trajectory: Trajectory  # name "fused", with q_wxyz and cov_p
    velocity_m_s: np.ndarray  # (N, 3) world
    accel_bias_m_s2: np.ndarray  # (N, 3)
    gyro_bias_rad_s: np.ndarray  # (N, 3)
    cov_diag: np.ndarray  # (N, 15) diagonal of the error covariance
    logs: tuple[FixLog, ...]  # one per fix, ``index`` into the caller's sequence, in that
    # order; the fix that started the filter has reason "init"
    pseudo_counts: dict  # {"zero_velocity": [accepted, gated], "nonholonomic": [...]}
    final_state: FilterState
    config: FusionConfig
    fix_bias_m: np.ndarray | None = None  # (N, 3) estimated fix bias (config.fix_bias), or None

    @property
    def n_rejected(self) -> int:
        return sum(1 for log in self.logs if not log.accepted)

    @property
    def nis(self) -> np.ndarray:
        return np.array([log.nis for log in self.logs], dtype=float)


def position_fix(t_ns: int, p_m, sigma_m, *, default_sigma_m: float, delay_s: float = 0.0,
                 source: str = "vlp0") -> PoseMeasurement:
    """One position-only measurement (a vlp0 row, or a fix of ``refrec live``'s stream); an
    unknown (NaN) sigma takes ``default_sigma_m``.  ``delay_s`` sets the arrival time
    (t + delay) to model a processing latency."""
    sigma = np.where(np.isfinite(sigma_m), sigma_m, default_sigma_m)
    t = int(t_ns)
    return PoseMeasurement(t_ns=t, arrival_t_ns=t + int(round(delay_s * 1e9)),
                           p_m=np.array(p_m, dtype=float), R_world_from_body=None,
                           cov=np.diag(sigma**2), source=source)


def fixes_from_vlp(vlp: VlpFixes, *, default_sigma_m: float = 0.1, delay_s: float = 0.0,
                   source: str = "vlp0") -> list[PoseMeasurement]:
    """Position-only measurements from vlp0 fixes (``position_fix`` per row)."""
    return [position_fix(vlp.t_ns[i], vlp.p_m[i], vlp.sigma_m[i], default_sigma_m=default_sigma_m,
                         delay_s=delay_s, source=source) for i in range(len(vlp))]


def imu_inputs(imu: ImuData, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Constant input of each interval (t[k-1], t[k]] (row k; row 0 repeats sample 0).

    "end": sample k (right for increment-derived rates, which average over the interval);
    "mean": the mean of samples k-1 and k (trapezoid, right for instantaneous samples).
    """
    gyro = np.asarray(imu.gyro_rad_s, dtype=float)
    acc = np.asarray(imu.accel_m_s2, dtype=float)
    if mode == "end":
        return gyro.copy(), acc.copy()
    g = gyro.copy()
    a = acc.copy()
    g[1:] = 0.5 * (gyro[1:] + gyro[:-1])
    a[1:] = 0.5 * (acc[1:] + acc[:-1])
    return g, a


def _every(t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Mask keeping at most ``rate_hz`` samples per second (the first of each slot)."""
    slot = (t_ns - t_ns[0]) * rate_hz // 1_000_000_000
    keep = np.ones(len(t_ns), dtype=bool)
    keep[1:] = slot[1:] != slot[:-1]
    return keep


def causal_standing(imu: ImuData, detector) -> np.ndarray:
    """(N,) causal standing detector for ZUPTs: sample k is flagged when, over every trailing
    window of ``detector.window_s`` ending in the last ``detector.min_duration_s`` up to k,
    std(|a|) < ``accel_std_max_m_s2`` and mean |w| < ``gyro_max_rad_s`` (the thresholds of
    PDR's centred detector ``pdr.tracker.zero_velocity``, which also looks ahead).  Uses IMU
    samples up to k only: ``OnlineStanding`` run over the array (``refrec live`` runs the same
    one sample at a time), its window ``window_s`` times the median IMU rate."""
    t = np.asarray(imu.t_ns, dtype=np.int64)
    n = len(t)
    if n < 2:
        return np.zeros(n, dtype=bool)
    rate = 1e9 / float(np.median(np.diff(t)))
    online = OnlineStanding(detector, round(detector.window_s * rate))
    return np.array([online.push(tk, g, a) for tk, g, a in zip(t.tolist(), imu.gyro_rad_s, imu.accel_m_s2)],
                    dtype=bool)


def _norm3(v) -> float:
    """|v| of a 3-vector with the operations of ``np.linalg.norm(rows, axis=1)`` (squares summed
    left to right), so a sample's norm is the same online and over the array."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt((x * x + y * y) + z * z)


class OnlineStanding:
    """The causal standing detector one sample at a time (``causal_standing`` over an array;
    ``refrec live``'s ZUPTs): running sums of |a|, |a|^2 and |w| over the trailing
    ``window_samples``, and the time since the last sample that was not still."""

    def __init__(self, detector, window_samples: int):
        self.detector, self.w = detector, max(3, int(window_samples))
        self._sums = deque([(0.0, 0.0, 0.0)], maxlen=self.w + 1)  # cumulative |a|, |a|^2, |w|
        self._n = 0
        self._t0: int | None = None
        self._t_last_moving: int | None = None
        self._min_ns = int(detector.min_duration_s * 1e9)

    def push(self, t_ns: int, gyro_rad_s, accel_m_s2) -> bool:
        """Is the IMU still at this sample (by the samples up to it)?"""
        mag, rate = _norm3(accel_m_s2), _norm3(gyro_rad_s)
        c_mag, c_sq, c_rate = self._sums[-1]
        self._sums.append((c_mag + mag, c_sq + mag * mag, c_rate + rate))
        self._n += 1
        if self._t0 is None:
            self._t0 = int(t_ns)
        hi, lo = self._sums[-1], self._sums[0]
        count = min(self._n, self.w)
        mean = (hi[0] - lo[0]) / count
        std = math.sqrt(max((hi[1] - lo[1]) / count - mean * mean, 0.0))
        still = (std < self.detector.accel_std_max_m_s2 and (hi[2] - lo[2]) / count < self.detector.gyro_max_rad_s
                 and self._n >= self.w)
        if not still:
            self._t_last_moving = int(t_ns)
        since = int(t_ns) - (self._t0 if self._t_last_moving is None else self._t_last_moving)
        return still and since >= self._min_ns


class SlotClock:
    """``_every`` one sample at a time: True for the first sample of each 1/``rate_hz`` slot
    counted from ``t0_ns`` (the stream's first sample, as offline from the recording's)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self._t0: int | None = None
        self._slot: int | None = None

    def tick(self, t_ns: int) -> bool:
        if self._t0 is None:
            self._t0 = int(t_ns)
        slot = int((int(t_ns) - self._t0) * self.rate_hz // 1_000_000_000)
        first, self._slot = slot != self._slot, slot
        return first


def step_speeds(imu: ImuData, config: FusionConfig) -> np.ndarray:
    """(N,) PDR horizontal speed at the IMU sample of each detected step's peak, NaN elsewhere:
    Weinberg length (``pdr.length``) over the step duration (``pdr.steps``)."""
    from pdr.length import StepLengthModel
    from pdr.steps import detect_steps

    sc = config.step_speed
    out = np.full(len(imu), np.nan)
    steps = detect_steps(imu.t_ns, imu.accel_m_s2, sc.detector)
    if len(steps) == 0:
        return out
    lengths = StepLengthModel(sc.length).lengths(steps)
    duration = steps.duration_s
    ok = duration > 0
    k = np.searchsorted(imu.t_ns, steps.t_ns[ok])
    k = np.clip(k, 0, len(imu) - 1)
    out[k] = lengths[ok] / duration[ok]
    return out


def standing_mask(imu: ImuData, config: FusionConfig) -> np.ndarray:
    """Where ZUPTs may apply: the causal detector or PDR's centred one (``zero_velocity.causal``)."""
    if config.zero_velocity.causal:
        return causal_standing(imu, config.zero_velocity.detector)
    from pdr.tracker import zero_velocity  # PDR's standing detector

    return zero_velocity(imu, config.zero_velocity.detector)


def run_fused(imu: ImuData, imu_model: ImuModel, fixes: Sequence[PoseMeasurement],
              config: FusionConfig = FusionConfig()) -> FusedResult:
    """The ``fused`` estimator: ESKF with IMU propagation and (delayed, gated) fix updates.

    Initialised at the first IMU sample at or after the first fix's arrival, from that fix's
    position and the mean accelerometer direction over ``config.init.gravity_window_s``.
    """
    n = len(imu)
    if n < 2:
        raise FusionInputError("run_fused needs at least two IMU samples")
    if not fixes:
        raise FusionInputError("run_fused needs at least one fix to start from")
    t = np.asarray(imu.t_ns, dtype=np.int64)
    order = sorted(range(len(fixes)), key=lambda i: (int(fixes[i].arrival_t_ns), i))
    first = fixes[order[0]]
    start_ns = max(int(first.arrival_t_ns), int(first.t_ns))
    k0 = int(np.searchsorted(t, start_ns, side="left"))
    if k0 >= n - 1:
        raise FusionInputError("no IMU samples after the first fix "
                               f"(fix arrives at {start_ns} ns, IMU ends at {int(t[-1])} ns)")
    window_ns = int(config.init.gravity_window_s * 1e9)
    lo = int(np.searchsorted(t, t[k0] - window_ns, side="left"))
    accel_mean = np.mean(imu.accel_m_s2[lo:k0 + 1], axis=0)
    gyro_mean = np.mean(imu.gyro_rad_s[lo:k0 + 1], axis=0)
    state0 = initial_state(first, int(t[k0]), accel_mean, gyro_mean, config)
    eskf = Eskf(imu_model, config, state0)

    omega_in, f_in = imu_inputs(imu, config.imu_input)
    zupt = np.zeros(n, dtype=bool)
    if config.zero_velocity.enabled:
        zupt = standing_mask(imu, config) & _every(t, config.zero_velocity.rate_hz)
    nhc = _every(t, config.nonholonomic.rate_hz) if config.nonholonomic.enabled else zupt & False
    step_speed = step_speeds(imu, config) if config.step_speed.enabled else np.full(n, np.nan)

    m = n - k0
    p = np.empty((m, 3))
    v = np.empty((m, 3))
    ba = np.empty((m, 3))
    bg = np.empty((m, 3))
    Rs = np.empty((m, 3, 3))
    cov_p = np.empty((m, 3, 3))
    cov_diag = np.empty((m, 15))
    fix_bias = np.zeros((m, 3)) if config.fix_bias.enabled else None

    def record(j: int, s: FilterState) -> None:
        nom = s.nominal
        p[j] = nom.p_m
        v[j] = nom.v_m_s
        ba[j] = nom.accel_bias_m_s2
        bg[j] = nom.gyro_bias_rad_s
        Rs[j] = nom.R_world_from_body
        cov_p[j] = s.P[0:3, 0:3]
        cov_diag[j] = np.diag(s.P)[:15]
        if fix_bias is not None:
            fix_bias[j] = nom.fix_bias_m

    record(0, eskf.state)
    pending = [fixes[i] for i in order[1:]]
    arrivals = np.array([int(f.arrival_t_ns) for f in pending], dtype=np.int64)
    next_fix = 0
    for k in range(k0 + 1, n):
        hi = int(np.searchsorted(arrivals, t[k], side="right"))
        arrived = pending[next_fix:hi]
        next_fix = hi
        sp = float(step_speed[k])
        state = eskf.step(int(t[k]), omega_in[k], f_in[k], zero_velocity=bool(zupt[k]),
                          nonholonomic=bool(nhc[k]), step_speed_m_s=sp if sp == sp else None,
                          fixes=arrived)
        record(k - k0, state)

    init_log = FixLog(order[0], int(first.t_ns), int(first.arrival_t_ns), int(t[k0]),
                      "position" if first.position_only else "pose", 0.0, float("inf"), True,
                      "init")
    # the filter numbers fixes in delivery order; report indices into the caller's sequence
    logs = sorted((init_log, *(replace(log, index=order[1 + log.index]) for log in eskf.logs)),
                  key=lambda log: log.index)
    q_wxyz = xyzw_to_wxyz(Rotation.from_matrix(Rs).as_quat())
    traj = Trajectory(name="fused", t_ns=t[k0:].copy(), p_m=p, q_wxyz=q_wxyz, cov_p=cov_p)
    return FusedResult(traj, v, ba, bg, cov_diag, tuple(logs),
                       {k: list(c) for k, c in eskf.pseudo_counts.items()}, eskf.state, config,
                       fix_bias)


def run_vlp_only(fixes: Sequence[PoseMeasurement], *, stamp: str = "t") -> Trajectory:
    """The ``vlp`` estimator: the fixes themselves, stamped at the instant they describe
    (``stamp="t"``) or when they arrive (``stamp="arrival"``, the real-time view, with lag).
    Position-only fixes give ``q_wxyz=None``."""
    if stamp not in ("t", "arrival"):
        raise ValueError(f"stamp must be 't' or 'arrival', got {stamp!r}")
    fx = sorted(fixes, key=lambda f: int(f.t_ns if stamp == "t" else f.arrival_t_ns))
    t_ns = np.array([int(f.t_ns if stamp == "t" else f.arrival_t_ns) for f in fx], dtype=np.int64)
    p = np.array([f.p_m for f in fx], dtype=float).reshape(-1, 3)
    cov_p = np.array([np.asarray(f.cov)[:3, :3] for f in fx], dtype=float).reshape(-1, 3, 3)
    q = None
    if fx and all(f.R_world_from_body is not None for f in fx):
        q = xyzw_to_wxyz(Rotation.from_matrix(np.array([f.R_world_from_body for f in fx]))
                         .as_quat())
    return Trajectory(name="vlp", t_ns=t_ns, p_m=p, q_wxyz=q, cov_p=cov_p)
