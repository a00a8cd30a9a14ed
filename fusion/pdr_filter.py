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

Walk model options (session 4, the handheld default of ``tools.pipeline``): the stops
(``stop_model``, ``fusion.pdr_stops``: the position holds while the
accelerometer is still, a deceleration leg into each stop), fixes applied at their own instant
(``split_steps_at_fixes``: the step around a fix is split there), a fifth state x[4], the rate
of dpsi (the AHRS's yaw drift from a gyro z bias: dpsi <- dpsi + x[4] dt), and the fixed-lag /
Rauch-Tung-Striebel smoother of the output (``smoother``; ``fusion.smoother.rts_gains``,
``fixed_lag_smooth``).

Session 5 (``state_layout``): a state s for the AHRS's yaw scale error (``heading_scale_sigma``:
dpsi <- dpsi + s x the AHRS heading turned), first-order Gauss-Markov fix-bias states for the
fixes' heading (``fix_heading_bias_sigma_rad``) and position (``fix_bias_sigma_m``; z = p + b + w,
as fusion.eskf's FixBiasConfig; exact discretisation b <- exp(-dt / tau) b + w), the first fix's
bias in the start covariance (``initial_state``), and a per-user start scale ``initial_scale``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np
from filterpy.stats import mahalanobis
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from datasets.errors import ConfigError
from datasets.frames import euler_ypr_from_matrix, wrap_angle_rad
from datasets.records import ImuData, PoseMeasurement, Trajectory


# The handheld phone's height bob between steps that the output's constant height does not
# follow (a walking phone moves a few cm up and down per step); enters the output's z variance.
Z_BOB_SIGMA_M = 0.02


@dataclass(frozen=True)
class PdrFilterConfig:
    sigma_length_rel: float = 0.10  # per-step length error, relative
    sigma_heading_step_rad: float = 0.05  # per-step heading noise
    heading_walk_rad_per_sqrt_s: float = 0.01  # random walk of dpsi
    scale_walk_per_sqrt_step: float = 0.003  # random walk of k
    initial_sigma_heading_rad: float = 0.35  # around the first fix's yaw (or 0 without attitude)
    initial_sigma_heading_position_only_rad: float = 1.5
    initial_sigma_scale: float = 0.15
    # the step scale k at the first fix: 1.0 = the PDR's own length model; a per-user value (the k
    # the filter learnt against VLP on an earlier walk of the same user and phone) is an explicit
    # input (``--config {"pdr_filter": {"initial_scale": ...}}``), never the simulator's truth
    initial_scale: float = 1.0
    fix_sigma_floor_m: float = 0.3  # added in quadrature to every fix's own sigma
    gate_probability: float = 0.999
    max_consecutive_rejections: int = 5
    # a fix whose attitude tilts more than this from the AHRS (gravity) tilt is dropped before
    # the position gate (a VLP pose with a wrong pitch / roll has a wrong position too);
    # None = off (the default, so ``run_pdr_fused`` keeps its figures)
    max_tilt_error_rad: float | None = None
    # fixes with an attitude also update dpsi through their heading, z = psi_fix - psi_AHRS(t)
    # (``update_heading``), with this sigma floor added in quadrature; None = off (the default)
    fix_heading_sigma_floor_rad: float | None = None
    # the output trajectory also passes through the state after each accepted fix (a knot at
    # the fix's instant), not only through the step states; False = steps only (the default)
    fix_knots: bool = False
    # stop-aware motion model (``stop_aware_steps``): while the accelerometer is still (std of
    # |a| over ``stop_window_s`` below ``stop_accel_std_max_m_s2``, no gyro condition: a walker
    # turns on the spot while standing) the position holds and steps detected there are dropped;
    # the ramp down into a stop, where PDR detects no step, is a leg of ``stop_decel_gain`` x
    # (the last step's PDR speed) x (the time from that step to the stop) along its heading,
    # at most one step long; False = off (the default)
    stop_model: bool = False
    stop_accel_std_max_m_s2: float = 0.1
    stop_window_s: float = 0.5
    stop_min_duration_s: float = 0.3
    stop_decel_gain: float = 0.6
    # the first step after a stop: None = its PDR length, placed between the stop's end and the
    # step; a gain g = min(L, g L / T (t - b)) with T the period of the step after it
    stop_accel_gain: float | None = None
    stop_step_period_min_s: float = 0.3  # a step's period (time since the step before) clamped to
    stop_step_period_max_s: float = 1.0  # [min, max] for its speed
    # fixes update the state at their own instant (the next step split there, ``_replay_from``)
    # rather than the state of the step before them; False = the step before (the default)
    split_steps_at_fixes: bool = False
    # a fifth state, the rate of dpsi (rad/s: the AHRS's yaw drift from a gyro z bias), with this
    # random walk (rad/s per sqrt(s)) and initial sigma; None = no rate state (the default)
    heading_rate_walk_rad_s_per_sqrt_s: float | None = None
    initial_sigma_heading_rate_rad_s: float = 0.005
    # time-correlated fix errors as first-order Gauss-Markov bias states (as fusion.eskf's
    # FixBiasConfig): VLP fixes come in clusters of correlated solves (the same LEDs, the same
    # shadow, the same stop), so a filter that treats them as white counts one error many times.
    # A position bias b_p (2 states, x/y): z_p = p + b_p + w; a heading bias b_h (1 state):
    # z_psi = dpsi + b_h + w; b <- exp(-dt / tau) b + noise (stationary 1-sigma as given).
    # None = no such state (the default)
    fix_bias_sigma_m: float | None = None
    fix_bias_correlation_time_s: float = 2.0
    fix_heading_bias_sigma_rad: float | None = None
    fix_heading_bias_correlation_time_s: float = 2.0
    # a state for the AHRS's yaw scale error (the gyro's scale factor: the AHRS heading error grows
    # by s x the heading turned), dpsi <- dpsi + s x (the AHRS heading turned, ``PdrFilter._turn``),
    # with this initial sigma (a constant, no walk); None = no such state (the default)
    heading_scale_sigma: float | None = None
    # output smoothed (``fixed_lag_smooth``): each knot from the data up to smoother_lag_s later
    # (None: the whole recording, Rauch-Tung-Striebel); False = the causal filter (the default)
    smoother: bool = False
    smoother_lag_s: float | None = None

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name in ("max_tilt_error_rad", "fix_heading_sigma_floor_rad", "stop_accel_gain", "smoother_lag_s",
                        "heading_rate_walk_rad_s_per_sqrt_s", "fix_bias_sigma_m",
                        "fix_heading_bias_sigma_rad", "heading_scale_sigma") and value is None:
                continue
            if name in ("fix_knots", "stop_model", "split_steps_at_fixes", "smoother"):
                continue
            if name == "max_consecutive_rejections":
                if value < 1:
                    raise ConfigError("PdrFilterConfig.max_consecutive_rejections must be >= 1")
            elif not value > 0 and name != "gate_probability":
                raise ConfigError(f"PdrFilterConfig.{name} must be > 0, got {value!r}")
        if not 0 < self.gate_probability < 1:
            raise ConfigError("PdrFilterConfig.gate_probability must lie in (0, 1)")
        if not self.stop_step_period_min_s <= self.stop_step_period_max_s:
            raise ConfigError("PdrFilterConfig.stop_step_period_min_s must not exceed stop_step_period_max_s")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PdrFixLog:
    t_ns: int
    nis: float
    threshold: float
    accepted: bool
    reason: str  # "init" | "accepted" | "gated" | "reanchor" | "tilt"


@dataclass(frozen=True)
class PdrFusedResult:
    trajectory: Trajectory  # at the IMU rate from the first fix on
    step_t_ns: np.ndarray
    step_state: np.ndarray  # (K, n) state after each step (n = state_layout(config).n: 4 .. 9)
    logs: tuple[PdrFixLog, ...] = field(default_factory=tuple)
    # the same filter's smoothed output (``result(with_smoothed=True)``), None unless asked for
    smoothed: Trajectory | None = None

    @property
    def n_rejected(self) -> int:
        return sum(1 for log in self.logs if not log.accepted)


def tilt_error_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle between the up directions R_a^T e_z and R_b^T e_z in the body frame (the tilt
    part of the rotation error; blind to yaw)."""
    ua, ub = np.asarray(R_a, float)[2], np.asarray(R_b, float)[2]
    return float(np.arccos(np.clip(np.dot(ua, ub) / (np.linalg.norm(ua) * np.linalg.norm(ub)), -1.0, 1.0)))


def _u(psi: float) -> np.ndarray:
    return np.array([-np.sin(psi), np.cos(psi)])


@dataclass(frozen=True)
class StateLayout:
    """Where the optional states sit in x = [p_x, p_y, dpsi, k, (rate), (s), (b_h), (b_px, b_py)]."""

    n: int
    rate: int | None = None  # the rate of dpsi (rad/s)
    turn_scale: int | None = None  # the AHRS yaw scale error (dpsi per rad turned)
    heading_bias: int | None = None  # the fixes' heading bias b_h (rad)
    position_bias: int | None = None  # the first of the fixes' position bias b_p (m, x then y)


def state_layout(config: PdrFilterConfig, n: int | None = None) -> StateLayout:
    """The layout of ``config``'s state; ``n`` (a state's length) not matching it: the layout of
    a state without bias states (a fifth entry is the rate), for callers that pass the state alone."""
    i, rate, ts, hb, pb = 4, None, None, None, None
    if config is not None and config.heading_rate_walk_rad_s_per_sqrt_s is not None:
        rate, i = i, i + 1
    if config is not None and config.heading_scale_sigma is not None:
        ts, i = i, i + 1
    if config is not None and config.fix_heading_bias_sigma_rad is not None:
        hb, i = i, i + 1
    if config is not None and config.fix_bias_sigma_m is not None:
        pb, i = i, i + 2
    if n is not None and n != i:
        return StateLayout(n, 4 if n > 4 else None)
    return StateLayout(i, rate, ts, hb, pb)


def _gauss_markov(config: PdrFilterConfig, lay: StateLayout, dt_s: float) -> list[tuple[int, float, float]]:
    """(index, phi, q) per bias state over dt_s: b <- phi b + w, phi = exp(-dt / tau), var(w) =
    sigma^2 (1 - phi^2) (first-order Gauss-Markov, exact discretisation)."""
    out = []
    dt = max(float(dt_s), 0.0)
    if lay.heading_bias is not None:
        phi = float(np.exp(-dt / config.fix_heading_bias_correlation_time_s))
        out.append((lay.heading_bias, phi, config.fix_heading_bias_sigma_rad**2 * (1.0 - phi**2)))
    if lay.position_bias is not None:
        phi = float(np.exp(-dt / config.fix_bias_correlation_time_s))
        for j in (0, 1):
            out.append((lay.position_bias + j, phi, config.fix_bias_sigma_m**2 * (1.0 - phi**2)))
    return out


def initial_state(first: PoseMeasurement, config: PdrFilterConfig, sigma_heading_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The state at the first fix: its position, dpsi 0 (the AHRS yaw is set from that fix), k =
    ``initial_scale``, rate 0; the bias states 0 with their stationary variance, and since the
    first fix carries its biases, p = z0 - b_p - w and dpsi = -b_h - w: cov(p, b_p) = -sigma^2
    (as fusion.eskf.initial_state) and cov(dpsi, b_h) = -sigma_h^2."""
    lay = state_layout(config)
    x = np.zeros(lay.n)
    x[:2], x[3] = np.asarray(first.p_m, float)[:2], config.initial_scale
    P = np.zeros((lay.n, lay.n))
    P[:2, :2] = first.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    P[2, 2], P[3, 3] = sigma_heading_rad**2, config.initial_sigma_scale**2
    if lay.rate is not None:
        P[lay.rate, lay.rate] = config.initial_sigma_heading_rate_rad_s**2
    if lay.turn_scale is not None:
        P[lay.turn_scale, lay.turn_scale] = config.heading_scale_sigma**2
    if lay.heading_bias is not None:
        v = config.fix_heading_bias_sigma_rad**2
        h = lay.heading_bias
        P[h, h], P[2, 2] = v, max(P[2, 2], v)
        P[2, h] = P[h, 2] = -v
    if lay.position_bias is not None:
        v = config.fix_bias_sigma_m**2
        for j in (0, 1):
            b = lay.position_bias + j
            P[b, b] = v
            P[j, j] += v
            P[j, b] = P[b, j] = -v
    return x, P


def predict_step(x: np.ndarray, P: np.ndarray, length_m: float, heading_rad: float, dt_s: float,
                 config: PdrFilterConfig, fraction: float = 1.0, turn_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One step of the motion model (pure): returns the predicted (x, P).  ``fraction`` in
    (0, 1]: only that part of the step (displacement f k L u, position and scale noise f times
    a whole step's, so the parts of a step split at fixes add up to the whole step's noise);
    ``turn_rad``: the AHRS heading turned over this (part of the) step, for the scale state."""
    f = float(fraction)
    psi = heading_rad + x[2]
    u, n = _u(psi), np.array([-np.cos(psi), -np.sin(psi)])  # n = du/dpsi
    step = x[3] * length_m
    x_new = x.copy()
    x_new[:2] = x[:2] + f * step * u
    lay = state_layout(config, len(x))
    F = step_jacobian(x, length_m, heading_rad, f, dt_s, config, turn_rad)
    sigma_l = config.sigma_length_rel * step
    Q = np.zeros((len(x), len(x)))
    if lay.rate is not None:  # dpsi drifts at the rate x[rate] (random walk)
        x_new[2] = x[2] + x[lay.rate] * max(dt_s, 0.0)
        Q[lay.rate, lay.rate] = config.heading_rate_walk_rad_s_per_sqrt_s**2 * max(dt_s, 0.0)
    if lay.turn_scale is not None:  # the AHRS yaw error grows with the heading turned
        x_new[2] = x_new[2] + x[lay.turn_scale] * float(turn_rad)
    for b, phi, q in _gauss_markov(config, lay, dt_s):  # fix biases decay (Gauss-Markov)
        x_new[b] = phi * x[b]
        Q[b, b] = q
    Q[:2, :2] = f * (sigma_l**2 * np.outer(u, u) + (step * config.sigma_heading_step_rad) ** 2 * np.outer(n, n))
    Q[2, 2] = config.heading_walk_rad_per_sqrt_s**2 * max(dt_s, 0.0)
    Q[3, 3] = f * config.scale_walk_per_sqrt_step**2
    P_new = F @ P @ F.T + Q
    return x_new, 0.5 * (P_new + P_new.T)


def step_jacobian(x: np.ndarray, length_m: float, heading_rad: float, fraction: float = 1.0,
                  dt_s: float = 0.0, config: PdrFilterConfig | None = None, turn_rad: float = 0.0) -> np.ndarray:
    """F = d(x after the step) / dx of ``predict_step`` (4 x 4, 5 x 5 with the rate state, more
    with ``config``'s bias states: ``state_layout``)."""
    psi = heading_rad + x[2]
    F = np.eye(len(x))
    lay = state_layout(config, len(x))
    if lay.rate is not None:
        F[2, lay.rate] = max(dt_s, 0.0)
    if lay.turn_scale is not None:
        F[2, lay.turn_scale] = float(turn_rad)
    if config is not None:
        for b, phi, _ in _gauss_markov(config, lay, dt_s):
            F[b, b] = phi
    F[:2, 2] = fraction * x[3] * length_m * np.array([-np.cos(psi), -np.sin(psi)])
    F[:2, 3] = fraction * length_m * _u(psi)
    return F


def update_position(x: np.ndarray, P: np.ndarray, z_xy: np.ndarray, R: np.ndarray,
                    threshold: float, bias_index: int | None = None) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Gated position update (pure, Joseph form): (x, P, nis, accepted); ``bias_index``: the
    fixes' position bias at x[i:i+2] (z = p + b_p + w)."""
    H = np.zeros((2, len(x)))
    H[:, :2] = np.eye(2)
    if bias_index is not None:
        H[:, bias_index:bias_index + 2] = np.eye(2)
    y = z_xy - H @ x
    S = H @ P @ H.T + R
    nis = float(mahalanobis(y, np.zeros(2), S) ** 2)  # filterpy takes the covariance itself
    if nis > threshold:
        return x, P, nis, False
    K = P @ H.T @ np.linalg.inv(S)
    I_KH = np.eye(len(x)) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x + K @ y, 0.5 * (P_new + P_new.T), nis, True


@dataclass(frozen=True)
class PdrStep:
    """One detected step for ``PdrFilter.predict``: its instant, PDR length and heading."""

    t_ns: int
    length_m: float
    heading_rad: float  # walking direction, (-sin, cos) convention of pdr.heading


@dataclass(frozen=True)
class PdrPose:
    """``PdrFilter.pose_at``: position (z = median of the accepted fixes' heights), attitude
    R_world_from_body (AHRS pitch / roll, yaw corrected by dpsi) and horizontal covariance."""

    p_m: np.ndarray
    R_world_from_body: np.ndarray
    cov_xy: np.ndarray


class PdrFilter:
    """The PDR-propagated filter, steppable (STYLE.md 4: a thin shell over ``predict_step`` and
    ``update_position``).

    Started from a first fix and the AHRS attitude of ``pdr.tracker.run_pdr`` (its yaw set from
    that fix).  ``predict(step)`` applies one step; ``update(fix)`` one position fix at its own
    time ``fix.t_ns``: a fix older than the last step (a VLP window describes its centre, half a
    window before it arrives) is inserted in time order and the later steps are predicted again
    (rollback, exact: the same result as feeding fixes and steps in time order, which
    ``run_pdr_fused`` does).  ``pose_at(t_ns)`` gives the pose between steps (linear in the step
    states) and after the last one (extrapolated at the last step's velocity for at most
    ``max_extrapolation_s``)."""

    def __init__(self, first: PoseMeasurement, attitude, config: PdrFilterConfig = PdrFilterConfig(),
                 *, max_extrapolation_s: float = 1.0):
        self.config = config
        self.attitude = attitude
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.threshold = float(chi2.ppf(config.gate_probability, df=2))
        self.threshold_heading = float(chi2.ppf(config.gate_probability, df=1))
        has_attitude = first.R_world_from_body is not None
        self._sig_h = config.initial_sigma_heading_rad if has_attitude else config.initial_sigma_heading_position_only_rad
        x, P = initial_state(first, config, self._sig_h)
        self.t0_ns = int(first.t_ns)
        self.first_p_m = np.asarray(first.p_m, float).copy()
        # time-ordered events ("step" PdrStep | "fix" PoseMeasurement) and the state after each:
        # (x, P, consecutive rejections, log or None)
        self._events: list[tuple[str, int, object]] = []
        self._after: list[tuple[np.ndarray, np.ndarray, int, PdrFixLog | None]] = []
        self._pred: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (x, P) before event i's update, F
        self._start = (x, P, 0)
        self._init_log = PdrFixLog(int(first.t_ns), 0.0, self.threshold, True, "init")
        self._z0 = float(first.p_m[2])
        self._psi_u: np.ndarray | None = None  # unwrapped AHRS heading (``_turn``), on first use
        self._cov_z0 = float(np.asarray(first.cov, float)[2, 2])

    # -- state ------------------------------------------------------------------------------
    def _state(self, i: int) -> tuple[np.ndarray, np.ndarray, int]:
        """State after event i (-1: the start)."""
        if i < 0:
            return self._start
        x, P, rej, _ = self._after[i]
        return x, P, rej

    @property
    def x(self) -> np.ndarray:
        return self._state(len(self._after) - 1)[0].copy()

    @property
    def P(self) -> np.ndarray:
        return self._state(len(self._after) - 1)[1].copy()

    @property
    def t_last_step_ns(self) -> int:
        ts = [t for kind, t, _ in self._events if kind == "step"]
        return ts[-1] if ts else self.t0_ns

    def _apply(self, kind: str, t_ns: int, item, x, P, rej, t_prev_step: int):
        cfg = self.config
        if kind == "step":
            x, P = predict_step(x, P, float(item.length_m), float(item.heading_rad),
                                (int(t_ns) - t_prev_step) * 1e-9, cfg)
            return x, P, rej, None
        f = item
        R_ahrs = None
        if f.R_world_from_body is not None and (cfg.max_tilt_error_rad is not None
                                                or cfg.fix_heading_sigma_floor_rad is not None):
            R_ahrs = self.ahrs_at(int(f.t_ns))
        x, P, rej, decision, nis = apply_fix(x, P, rej, f, R_ahrs, cfg, self.threshold, self.threshold_heading,
                                             self._sig_h)
        return x, P, rej, PdrFixLog(int(f.t_ns), nis, self.threshold, decision in ("accepted", "reanchor"), decision)

    def _replay_from(self, i: int) -> None:
        """Recompute the states of events i, i+1, ... from the state before event i.

        With ``split_steps_at_fixes`` a fix between steps k and k+1 is applied to the state AT
        ITS INSTANT: the part (t_fix - t_k) / (t_k+1 - t_k) of step k+1 is predicted first
        (``predict_step(fraction=)``) and the step later applies the rest; without step k+1 yet
        (streaming) the fix meets the state of step k and is applied again, split, when the step
        comes (the replay then starts at the first fix after step k)."""
        split = self.config.split_steps_at_fixes
        if split:
            while i > 0 and self._events[i - 1][0] == "fix":
                i -= 1
        x, P, rej = self._state(i - 1)
        t_prev = self.t0_ns
        for j in range(i - 1, -1, -1):
            if self._events[j][0] == "step":
                t_prev = self._events[j][1]
                break
        del self._after[i:]
        del self._pred[i:]
        t_last, done, nxt = t_prev, 0.0, None
        for n in range(i, len(self._events)):
            kind, t, item = self._events[n]
            F = np.eye(len(x))
            if kind == "step":
                frac = 1.0 - done if split else 1.0
                dt_s = (t - (t_last if split else t_prev)) * 1e-9
                turn = self._turn(t_last if split else t_prev, t)
                F = step_jacobian(x, float(item.length_m), float(item.heading_rad), frac, dt_s, self.config, turn)
                x, P = predict_step(x, P, float(item.length_m), float(item.heading_rad), dt_s, self.config,
                                    fraction=frac, turn_rad=turn)
                log, t_last, done, nxt = None, t, 0.0, None
                pred = (x, P, F)
            else:
                if split and (nxt is None or nxt <= n):
                    nxt = next((m for m in range(n + 1, len(self._events)) if self._events[m][0] == "step"), -1)
                if split and nxt > n and t > t_prev:
                    t_s, step = self._events[nxt][1], self._events[nxt][2]
                    alpha = (t - t_prev) / (t_s - t_prev)
                    if alpha > done:
                        turn = self._turn(t_last, t)
                        F = step_jacobian(x, float(step.length_m), float(step.heading_rad), alpha - done,
                                          (t - t_last) * 1e-9, self.config, turn)
                        x, P = predict_step(x, P, float(step.length_m), float(step.heading_rad), (t - t_last) * 1e-9,
                                            self.config, fraction=alpha - done, turn_rad=turn)
                        t_last, done = t, alpha
                pred = (x, P, F)
                x, P, rej, log = self._apply(kind, t, item, x, P, rej, t_prev)
            if kind == "step":
                t_prev = t
            self._after.append((x, P, rej, log))
            self._pred.append(pred)

    def predict(self, step: PdrStep) -> None:
        """Apply one step after the first fix (placed in time order: after the fixes at or
        before its instant; normally the newest event, so nothing is recomputed)."""
        t = int(step.t_ns)
        if t <= self.t0_ns:
            raise ConfigError(f"PdrFilter.predict: step at {t} ns is not after the first fix ({self.t0_ns} ns)")
        i = len(self._events)
        while i > 0 and self._events[i - 1][1] > t:
            i -= 1
        self._events.insert(i, ("step", t, step))
        self._replay_from(i)

    def update(self, fix: PoseMeasurement) -> PdrFixLog:
        """Apply a position fix at its time ``fix.t_ns`` (before any step at or after that time);
        returns its log entry."""
        t = int(fix.t_ns)
        i = len(self._events)
        while i > 0 and (self._events[i - 1][1] > t if self._events[i - 1][0] == "fix" else self._events[i - 1][1] >= t):
            i -= 1
        self._events.insert(i, ("fix", t, fix))
        self._replay_from(i)
        return self._after[i][3]

    def _turn(self, t0_ns: int, t1_ns: int) -> float:
        """The AHRS heading turned from t0 to t1 (unwrapped over the whole attitude, samples at
        or after each instant as ``ahrs_at``); 0 without the scale state."""
        if self.config.heading_scale_sigma is None:
            return 0.0
        if self._psi_u is None:
            from pdr.heading import heading_from_attitude

            R = Rotation.from_quat(np.asarray(self.attitude.q_wxyz)[:, [1, 2, 3, 0]]).as_matrix()
            self._psi_u = np.unwrap(heading_from_attitude(R))
        at = np.asarray(self.attitude.t_ns, dtype=np.int64)
        i0, i1 = (int(np.clip(np.searchsorted(at, int(t)), 0, len(at) - 1)) for t in (t0_ns, t1_ns))
        return float(self._psi_u[i1] - self._psi_u[i0])

    def ahrs_at(self, t_ns: int) -> np.ndarray:
        """R_world_from_body of the AHRS at the first sample at or after ``t_ns`` (clamped)."""
        att = self.attitude
        i = int(np.clip(np.searchsorted(att.t_ns, int(t_ns)), 0, len(att.t_ns) - 1))
        return Rotation.from_quat(att.q_wxyz[i][[1, 2, 3, 0]]).as_matrix()

    # -- outputs ----------------------------------------------------------------------------
    @property
    def logs(self) -> tuple[PdrFixLog, ...]:
        return (self._init_log,) + tuple(a[3] for a in self._after if a[3] is not None)

    def _z(self) -> float:
        z = [self._z0] + [float(item.p_m[2]) for (kind, _, item), a in zip(self._events, self._after)
                          if kind == "fix" and a[3].accepted and a[3].reason == "accepted"]
        return float(np.median(z))

    def step_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(step instants (K,), state after each step (K, n), n = ``state_layout(config).n``)."""
        idx = [i for i, e in enumerate(self._events) if e[0] == "step"]
        t = np.array([self._events[i][1] for i in idx], dtype=np.int64)
        x = np.array([self._after[i][0] for i in idx]).reshape(len(idx), len(self._start[0]))
        return t, x

    def _knots(self) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        t, xs = self.step_states()
        start = self._start[0]
        covs = [self._start[1]] + [self._after[i][1] for i, e in enumerate(self._events) if e[0] == "step"]
        return np.concatenate([[self.t0_ns], t]).astype(np.int64), np.vstack([start, xs]), covs

    def pose_at(self, t_ns: int) -> PdrPose | None:
        """The pose at ``t_ns`` (class doc); None before the first fix or beyond the
        extrapolation limit.  The state after the last event (fixes included) is the last
        knot."""
        return self.poses_at([t_ns])[0]

    def poses_at(self, t_ns) -> list[PdrPose | None]:
        """``pose_at`` at several instants (the knots are gathered once)."""
        kt, kx, covs = self._knots()
        if self._events and self._events[-1][0] == "fix" and self.config.split_steps_at_fixes:
            # the state after the last fix is the state at ITS instant: a knot of its own
            kt = np.append(kt, max(int(self._events[-1][1]), int(kt[-1]) + 1))
            kx = np.vstack([kx, self._after[-1][0]])
            covs = covs + [self._after[-1][1]]
        elif self._events and self._events[-1][0] == "fix":  # fixes after the last step move it
            kx = kx.copy()
            kx[-1] = self._after[-1][0]
            covs[-1] = self._after[-1][1]
        z = self._z()
        return [self._pose_from_knots(int(t), kt, kx, covs, z) for t in t_ns]

    def _pose_from_knots(self, t_ns: int, kt, kx, covs, z: float) -> PdrPose | None:
        if t_ns < self.t0_ns:
            return None
        if t_ns <= kt[-1]:
            j = int(np.searchsorted(kt, t_ns, side="left"))
            if kt[j] == t_ns or j == 0:
                xy, dpsi, cov = kx[j, :2], kx[j, 2], covs[j]
            else:
                a = (t_ns - kt[j - 1]) / (kt[j] - kt[j - 1])
                xy = (1 - a) * kx[j - 1, :2] + a * kx[j, :2]
                dpsi = (1 - a) * kx[j - 1, 2] + a * kx[j, 2]
                cov = covs[j]
        else:
            dt = (t_ns - kt[-1]) * 1e-9
            if dt > self.max_extrapolation_s:
                return None
            xy, dpsi, cov = kx[-1, :2].copy(), kx[-1, 2], covs[-1]
            if len(kt) >= 2:
                v = (kx[-1, :2] - kx[-2, :2]) / max((kt[-1] - kt[-2]) * 1e-9, 1e-3)
                xy = xy + v * dt
        R_ahrs = Rotation.from_matrix(self.ahrs_at(t_ns))
        R = (Rotation.from_euler("z", float(dpsi)) * R_ahrs).as_matrix()
        return PdrPose(np.array([xy[0], xy[1], z]), R, np.asarray(cov)[:2, :2].copy())

    def smoothed_states(self) -> np.ndarray:
        """(N + 1, n): the start state and the state after each event, smoothed with the data up
        to ``smoother_lag_s`` later (``fixed_lag_smooth``; None: the whole run, RTS)."""
        d = len(self._start[0])
        x = np.array([self._start[0]] + [a[0] for a in self._after]).reshape(-1, d)
        P = np.array([self._start[1]] + [a[1] for a in self._after]).reshape(-1, d, d)
        x_pred = np.array([self._start[0]] + [q[0] for q in self._pred]).reshape(-1, d)
        P_pred = np.array([self._start[1]] + [q[1] for q in self._pred]).reshape(-1, d, d)
        F = np.array([np.eye(d)] + [q[2] for q in self._pred]).reshape(-1, d, d)
        t = np.array([self.t0_ns] + [e[1] for e in self._events], dtype=np.int64)
        if len(x) < 2:
            return x
        from fusion.smoother import fixed_lag_smooth, rts_gains

        return fixed_lag_smooth(x, x_pred, rts_gains(P, P_pred, F), t, self.config.smoother_lag_s)

    def smoothed_covariances(self) -> np.ndarray | None:
        """(N + 1, d, d): the RTS smoother's covariances of ``smoothed_states`` (the whole run);
        None with a fixed lag (``smoother_lag_s``: its covariance is not computed)."""
        if self.config.smoother_lag_s is not None:
            return None
        d = len(self._start[0])
        P = np.array([self._start[1]] + [a[1] for a in self._after]).reshape(-1, d, d)
        if len(P) < 2:
            return P
        P_pred = np.array([self._start[1]] + [q[1] for q in self._pred]).reshape(-1, d, d)
        F = np.array([np.eye(d)] + [q[2] for q in self._pred]).reshape(-1, d, d)
        from fusion.smoother import rts_covariances, rts_gains

        return rts_covariances(P, P_pred, rts_gains(P, P_pred, F))

    def _z_var(self) -> float:
        """Variance of the output height ``_z`` (the median of the accepted fixes' heights, held
        while the phone bobs with the steps): the median's variance pi/2 s^2 / n with s the
        robust spread (1.4826 MAD) of those heights, plus ``Z_BOB_SIGMA_M`` squared for the
        bob the constant output does not follow; with fewer than 3 heights the first fix's own
        z variance instead of the median's."""
        z = [self._z0] + [float(item.p_m[2]) for (kind, _, item), a in zip(self._events, self._after)
                          if kind == "fix" and a[3].accepted and a[3].reason == "accepted"]
        if len(z) < 3:
            return float(self._cov_z0) + Z_BOB_SIGMA_M**2
        s = 1.4826 * float(np.median(np.abs(np.asarray(z) - np.median(z))))
        return 0.5 * np.pi * s**2 / len(z) + Z_BOB_SIGMA_M**2

    def result(self, imu_t_ns: np.ndarray, *, with_smoothed: bool = False) -> PdrFusedResult:
        """The trajectory at the IMU instants from the first fix on (positions linear between the
        step states, the last state held after the last step, attitude = AHRS with the yaw
        offset of the time), the step states and the fix logs.  The trajectory is smoothed when
        ``config.smoother``; ``with_smoothed`` adds the smoothed one as ``smoothed`` (one filter
        run for both the causal and the offline output)."""
        step_t, states = self.step_states()
        t_imu = np.asarray(imu_t_ns, dtype=np.int64)
        t_imu = t_imu[t_imu >= self.t0_ns]
        d = len(self._start[0])
        filtered = np.array([self._start[0]] + [a[0] for a in self._after]).reshape(-1, d)
        P_filtered = np.array([self._start[1]] + [a[1] for a in self._after]).reshape(-1, d, d)
        smooth = self.config.smoother or with_smoothed
        smoothed = self.smoothed_states() if smooth else None
        P_smoothed = self.smoothed_covariances() if smooth else None
        trajectory = (self._trajectory(t_imu, smoothed, "fused", P_smoothed) if self.config.smoother
                      else self._trajectory(t_imu, filtered, "fused", P_filtered))
        extra = self._trajectory(t_imu, smoothed, "smoothed", P_smoothed) if with_smoothed else None
        return PdrFusedResult(trajectory, step_t, states, self.logs, extra)

    def _trajectory(self, t_imu: np.ndarray, all_x: np.ndarray, name: str,
                    all_P: np.ndarray | None = None) -> Trajectory:
        """The output through the knots (the start, every step, every accepted fix with
        ``fix_knots``) of the states ``all_x`` (start and after each event).  With their
        covariances ``all_P`` the output carries ``cov_p``: the knots' horizontal blocks
        interpolated linearly in time like the positions (a convex combination: stays positive
        definite; the cross-covariance of neighbouring knots is not kept, so between steps this
        is an approximation) and the height variance of ``_z_var`` (z uncorrelated)."""
        idx = [i for i, (kind, _, _) in enumerate(self._events)
               if kind == "step" or (self.config.fix_knots and self._after[i][3] is not None and self._after[i][3].accepted)]
        knot_t = np.array([self._events[i][1] for i in idx], dtype=np.int64)
        knot_x = all_x[np.array(idx, dtype=int) + 1].reshape(len(idx), all_x.shape[1])
        if len(knot_x):
            knots_t = np.concatenate([[self.t0_ns], knot_t]).astype(np.int64)
            knots = np.vstack([all_x[0], knot_x])
            knots_P = None if all_P is None else np.concatenate([all_P[:1], all_P[np.array(idx, dtype=int) + 1]])
        else:
            knots_t = np.array([self.t0_ns], dtype=np.int64)
            knots = self.x[None]
            knots_P = None if all_P is None else self.P[None]
        xy, dpsi, cov_xy = interpolate_knots(t_imu, int(knots_t[0]), knots_t, knots, knots_P)
        p = np.column_stack([xy, np.full(len(t_imu), self._z())])
        att = self.attitude
        idx = np.clip(np.searchsorted(att.t_ns, t_imu), 0, len(att.t_ns) - 1)
        R_ahrs = Rotation.from_quat(att.q_wxyz[idx][:, [1, 2, 3, 0]])
        R = Rotation.from_euler("z", dpsi[:, None]) * R_ahrs
        q_xyzw = R.as_quat()
        cov_p = None
        if cov_xy is not None:
            cov_p = np.zeros((len(t_imu), 3, 3))
            cov_p[:, :2, :2] = cov_xy
            cov_p[:, 2, 2] = self._z_var()
        return Trajectory(name, t_imu, p, q_xyzw[:, [3, 0, 1, 2]], cov_p)


def interpolate_knots(t_ns, t0_ns: int, knot_t_ns: np.ndarray, knot_x: np.ndarray,
                      knot_P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The output between knots (pure): (p_xy (M, 2), dpsi (M,), cov_xy (M, 2, 2) or None) at the
    instants ``t_ns`` (M,), linear in time through the knots (``knot_t_ns`` increasing (K,),
    ``knot_x`` (K, >= 3) states, ``knot_P`` (K, >= 2, >= 2) covariances whose horizontal blocks
    are interpolated elementwise: a convex combination, so positive definite), clamped outside
    them (``np.interp``).  Times are float nanoseconds relative to ``t0_ns``, so the offline
    output (``PdrFilter._trajectory``) and the live delayed one (``tools.live.pdr_output``) give
    the same numbers from the same knots."""
    tt = (np.asarray(t_ns, dtype=np.int64) - t0_ns).astype(float)
    kt = (np.asarray(knot_t_ns, dtype=np.int64) - t0_ns).astype(float)
    xy = np.column_stack([np.interp(tt, kt, knot_x[:, 0]), np.interp(tt, kt, knot_x[:, 1])])
    dpsi = np.interp(tt, kt, knot_x[:, 2])
    cov = None
    if knot_P is not None:
        cov = np.empty((len(tt), 2, 2))
        for a, b in ((0, 0), (0, 1), (1, 1)):
            cov[:, a, b] = cov[:, b, a] = np.interp(tt, kt, knot_P[:, a, b])
    return xy, dpsi, cov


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


def update_heading(x: np.ndarray, P: np.ndarray, z_rad: float, r_rad2: float,
                   threshold: float, bias_index: int | None = None) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Gated scalar update of the heading offset dpsi = x[2] by a measured offset ``z_rad``
    (wrapped innovation, Joseph form): (x, P, nis, accepted); ``bias_index``: the fixes'
    heading bias at x[i] (z = dpsi + b_h + w)."""
    h = np.zeros(len(x))
    h[2] = 1.0
    if bias_index is not None:
        h[bias_index] = 1.0
    y = float(wrap_angle_rad(z_rad - h @ x))
    S = float(h @ P @ h + r_rad2)
    nis = y * y / S
    if nis > threshold:
        return x, P, nis, False
    K = P @ h / S
    I_KH = np.eye(len(x)) - np.outer(K, h)
    P_new = I_KH @ P @ I_KH.T + r_rad2 * np.outer(K, K)
    return x + K * y, 0.5 * (P_new + P_new.T), nis, True


def fix_heading_offset(fix: PoseMeasurement, R_ahrs: np.ndarray, right_axis_body=(1.0, 0.0, 0.0)) -> tuple[float, float]:
    """(z, var): the fix's heading minus the AHRS heading (pdr.heading convention) and the
    fix's variance of a rotation about world z (the body-frame attitude block of its (6, 6)
    covariance along u = R^T e_z)."""
    from pdr.heading import heading_from_attitude

    R = np.asarray(fix.R_world_from_body, float)
    z = float(wrap_angle_rad(heading_from_attitude(R, right_axis_body) - heading_from_attitude(R_ahrs, right_axis_body)))
    u = R[2]  # world z in the body frame
    C = np.asarray(fix.cov, float)
    var = float(u @ C[3:6, 3:6] @ u) if C.shape == (6, 6) else 0.0
    return z, var if np.isfinite(var) else 1e6


def run_pdr_fused(imu: ImuData, fixes: Sequence[PoseMeasurement], pdr_config=None,
                  config: PdrFilterConfig = PdrFilterConfig(), *, with_smoothed: bool = False,
                  pdr_run=None) -> PdrFusedResult:
    """The PDR-propagated filter over a whole recording (offline, steps and fixes in time order:
    a fix at or before a step's instant is applied before that step); ``with_smoothed``: the
    result also carries the smoothed output of the same run (``PdrFilter.result``).

    ``pdr_run``: ``pdr.tracker.run_pdr`` started at the earliest fix as ``start_pdr`` starts it
    (its position; its yaw, or 0 without attitude), when the caller has it (the replay's `pdr`
    estimator is that run).  Its AHRS attitude then serves the tilt check (``first_consistent_fix``:
    the tilt does not depend on the start yaw) and, when the earliest fix passes the check, it is
    ``start_pdr``'s first run: one AHRS pass for the tilt check, the start run and the caller's
    `pdr` estimator instead of three (about 12 ms each on 10 s of 200 Hz IMU)."""
    if not fixes:
        raise ConfigError("run_pdr_fused needs at least one fix to start from")
    fixes = sorted(fixes, key=lambda f: int(f.t_ns))
    earliest = fixes[0]
    if config.max_tilt_error_rad is not None:
        attitude = None if pdr_run is None else pdr_run.attitude
        fixes = fixes[first_consistent_fix(imu, fixes, config.max_tilt_error_rad, pdr_config, attitude=attitude):]
    first = fixes[0]
    pdr = start_pdr(imu, first, pdr_config, first_run=pdr_run if first is earliest else None)
    filt = PdrFilter(first, pdr.attitude, config)
    fi = 1
    from fusion.pdr_stops import filter_steps

    for step in filter_steps(pdr.log, imu, int(first.t_ns), config):
        while fi < len(fixes) and fixes[fi].t_ns <= step.t_ns:
            filt.update(fixes[fi])
            fi += 1
        filt.predict(step)
    while fi < len(fixes):
        filt.update(fixes[fi])
        fi += 1
    return filt.result(imu.t_ns, with_smoothed=with_smoothed)


def apply_fix(x: np.ndarray, P: np.ndarray, rejections: int, fix: PoseMeasurement, R_ahrs: np.ndarray | None,
              config: PdrFilterConfig, threshold: float, threshold_heading: float,
              sigma_heading_rad: float) -> tuple[np.ndarray, np.ndarray, int, str, float]:
    """One fix on the state (x, P) after ``rejections`` consecutive gated fixes: the optional tilt
    test against the AHRS attitude ``R_ahrs`` (``tilt_error_rad``; a dropped fix is not a
    rejection), the gated position update (``update_position``, the fix's covariance plus
    ``fix_sigma_floor_m``), the optional heading update (``fix_heading_offset`` /
    ``update_heading``) and, after ``max_consecutive_rejections``, re-anchoring at the fix with
    the heading variance raised to ``sigma_heading_rad``.  ``R_ahrs`` None (or a position-only
    fix) skips both optional parts.  Returns (x, P, rejections, decision, NIS) with decision
    "accepted" | "gated" | "reanchor" | "tilt"."""
    has_att = fix.R_world_from_body is not None and R_ahrs is not None
    if (config.max_tilt_error_rad is not None and has_att
            and tilt_error_rad(fix.R_world_from_body, R_ahrs) > config.max_tilt_error_rad):
        return x, P, rejections, "tilt", float("nan")
    lay = state_layout(config, len(x))
    R = fix.cov[:2, :2] + np.eye(2) * config.fix_sigma_floor_m**2
    x_new, P_new, nis, ok = update_position(x, P, fix.p_m[:2], R, threshold, lay.position_bias)
    if ok:
        if config.fix_heading_sigma_floor_rad is not None and has_att:
            z, var = fix_heading_offset(fix, R_ahrs)
            x_new, P_new, _, _ = update_heading(x_new, P_new, z, var + config.fix_heading_sigma_floor_rad**2,
                                                threshold_heading, lay.heading_bias)
        return x_new, P_new, 0, "accepted", nis
    if rejections + 1 >= config.max_consecutive_rejections:
        x = x.copy()
        x[:2] = fix.p_m[:2]
        P = P.copy()
        P[:2, :] = 0.0
        P[:, :2] = 0.0
        P[:2, :2] = R
        P[2, 2] = max(P[2, 2], sigma_heading_rad**2)
        if lay.position_bias is not None:  # anchored on a fix with an unknown bias (initial_state)
            v = config.fix_bias_sigma_m**2
            for j in (0, 1):
                b = lay.position_bias + j
                x[b] = 0.0
                P[b, :] = 0.0
                P[:, b] = 0.0
                P[b, b] = v
                P[j, j] += v
                P[j, b] = P[b, j] = -v
        return x, P, 0, "reanchor", nis
    return x, P, rejections + 1, "gated", nis
