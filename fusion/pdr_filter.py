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

Session 6: ``position_fix_consider_heading`` (opt-in): position fixes leave the heading states
as they are (a Schmidt-Kalman consider update, ``fusion.pdr_model.update_position(consider=)``);
with the fix noise measured on the tune walks (position floor 0.05 m, bias 0.1 m / 1 s; heading
floor 0.03 rad, bias 0.04 rad / 3 s) and a smaller process noise (length 2 %, step heading 0.02
rad, scale walk 0.001) on top of the handheld default it gives a consistent covariance (NEES
1.77 averaged over paper-walk seeds 1-5), not the default: worse on two of the three held-out
walks (out/s6-fusedyaw/SUMMARY.md).

Session 12 (``fusion.pdr_holes``, docs/live.md "IMU holes"): an IMU hole of at most
``max_imu_bridge_s`` is bridged as live (the PDR on the IMU filled over it, no step inside it, a
"hole" event predicting the walk over it and inflating the covariance, ``PdrFilter.hole``); after
a longer one a fix re-anchors (``fusion.pdr_holes.reanchor_at``).  Session 13: after a
bridged hole a fix only the inflation lets through waits for a second that agrees with it
(``fusion.pdr_holes.gate_after_hole``, the state's ``HoleGate``); after a longer one a fix
re-anchors only when it agrees with the one before it (``reanchor_after_long_hole``).

The pieces (session 6): ``fusion.pdr_config`` (``PdrFilterConfig``), ``fusion.pdr_model`` (the state
layout, transition, Jacobian, start state, updates, ``apply_fix``), ``fusion.pdr_start`` (the PDR
run from the first fix), ``fusion.pdr_knots`` (the output between knots); this module keeps the
stateful ``PdrFilter``, the offline driver ``run_pdr_fused`` and re-exports the public names.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from datasets.errors import ConfigError
from datasets.records import ImuData, PoseMeasurement, Trajectory
from fusion.pdr_config import PdrFilterConfig
from fusion.pdr_knots import interpolate_knots
from fusion.pdr_analysis import FixOp, StepOp, analysed_after, analysed_covariances
from fusion.pdr_holes import (REANCHOR_NEXT, HoleEvent, HoleGate, HoleInflation, gate_after, gate_after_hole,
                              end_of_long_hole, hole_inflation, predict_hole, reanchor_after_long_hole)
from fusion.pdr_model import (PdrStep, StateLayout, apply_fix, fix_heading_offset, heading_states, initial_state,
                              predict_step, state_layout, step_jacobian, tilt_error_rad, update_heading,
                              update_position)
from fusion.pdr_start import first_consistent_fix, pdr_steps_after, start_after_walk, start_pdr

__all__ = ["Z_BOB_SIGMA_M", "PdrFilterConfig", "PdrFixLog", "PdrFusedResult", "PdrStep", "PdrPose", "PdrFilter",
           "StateLayout", "state_layout", "heading_states", "initial_state", "predict_step", "step_jacobian",
           "update_position", "update_heading", "fix_heading_offset", "apply_fix", "tilt_error_rad",
           "interpolate_knots", "pdr_steps_after", "start_pdr", "first_consistent_fix", "run_pdr_fused"]


# The handheld phone's height bob between steps that the output's constant height does not
# follow (a walking phone moves a few cm up and down per step); enters the output's z variance.
Z_BOB_SIGMA_M = 0.02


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
        # (x, P, consecutive rejections, log or None, the gate after IMU holes: ``gate_after_hole``)
        self._events: list[tuple[str, int, object]] = []
        self._after: list[tuple[np.ndarray, np.ndarray, int, PdrFixLog | None, HoleGate | None]] = []
        self._pred: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (x, P) before event i's update, F
        # with ``covariance_analysis``: what event i did (``fusion.pdr_analysis`` StepOp / FixOp), else None
        self._ops: list[list | None] = []
        self._analysis_cache = None  # (first fix, ops, covariances) of the last analysed_covariances
        self._first = first
        self._start = (x, P, 0, None)
        self._init_log = PdrFixLog(int(first.t_ns), 0.0, self.threshold, True, "init")
        self._z0 = float(first.p_m[2])
        self._psi_u: np.ndarray | None = None  # unwrapped AHRS heading (``_turn``), on first use
        self._cov_z0 = float(np.asarray(first.cov, float)[2, 2])

    # -- state ------------------------------------------------------------------------------
    def _state(self, i: int) -> tuple[np.ndarray, np.ndarray, int, HoleGate | None]:
        """State after event i (-1: the start)."""
        if i < 0:
            return self._start
        x, P, rej, _, gate = self._after[i]
        return x, P, rej, gate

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

    def _apply(self, kind: str, t_ns: int, item, x, P, rej, gate, t_prev_step: int, ops: list | None = None):
        cfg = self.config
        if kind == "step":
            x, P = predict_step(x, P, float(item.length_m), float(item.heading_rad),
                                (int(t_ns) - t_prev_step) * 1e-9, cfg)
            return x, P, rej, None, gate
        f = item
        R_ahrs = None
        if f.R_world_from_body is not None and (cfg.max_tilt_error_rad is not None
                                                or cfg.fix_heading_sigma_floor_rad is not None):
            R_ahrs = self.ahrs_at(int(f.t_ns))
        x_in, P_in = x, P
        if rej == REANCHOR_NEXT:  # after a long IMU hole: re-anchor at a fix that agrees with the one before
            x, P, rej, decision, nis, gate = reanchor_after_long_hole(x, P, gate, f, R_ahrs, cfg, self._sig_h)
        else:  # after a bridged hole, a fix only its inflation lets through waits for a second one
            x, P, rej, decision, nis, gate = gate_after_hole(x, P, rej, gate, f, R_ahrs, cfg, self.threshold,
                                                             self.threshold_heading, self._sig_h)
        if ops is not None:
            ops.append(FixOp(x_in, P_in, f, R_ahrs, decision))
        log = PdrFixLog(int(f.t_ns), nis, self.threshold, decision in ("accepted", "reanchor"), decision)
        return x, P, rej, log, gate

    def _replay_from(self, i: int) -> None:
        """Recompute the states of events i, i+1, ... from the state before event i.

        With ``split_steps_at_fixes`` a fix between steps k and k+1 is applied to the state AT
        ITS INSTANT: the part (t_fix - t_k) / (t_k+1 - t_k) of step k+1 is predicted first
        (``predict_step(fraction=)``) and the step later applies the rest; without step k+1 yet
        (streaming) the fix meets the state of step k and is applied again, split, when the step
        comes (the replay then starts at the first fix after step k)."""
        split = self.config.split_steps_at_fixes
        if split:
            while i > 0 and self._events[i - 1][0] in ("fix", "hole"):
                i -= 1
        x, P, rej, gate = self._state(i - 1)
        t_prev = self.t0_ns
        for j in range(i - 1, -1, -1):
            if self._events[j][0] == "step":
                t_prev = self._events[j][1]
                break
        del self._after[i:]
        del self._pred[i:]
        del self._ops[i:]
        record = self.config.covariance_analysis is not None
        t_last, done, nxt = t_prev, 0.0, None
        for n in range(i, len(self._events)):
            kind, t, item = self._events[n]
            F = np.eye(len(x))
            ops = [] if record else None
            if kind == "step":
                frac = 1.0 - done if split else 1.0
                dt_s = (t - (t_last if split else t_prev)) * 1e-9
                turn = self._turn(t_last if split else t_prev, t)
                F = step_jacobian(x, float(item.length_m), float(item.heading_rad), frac, dt_s, self.config, turn)
                if record:
                    ops.append(StepOp(x, float(item.length_m), float(item.heading_rad), dt_s, frac, turn))
                x, P = predict_step(x, P, float(item.length_m), float(item.heading_rad), dt_s, self.config,
                                    fraction=frac, turn_rad=turn)
                log, t_last, done, nxt = None, t, 0.0, None
                pred = (x, P, F)
            elif kind == "hole" and item.reanchor:  # a long hole: re-anchoring from here (``_apply``)
                end = item.end_t_ns if item.end_t_ns is not None else item.t_ns + item.hole_ns
                log, pred, rej, gate = None, (x, P, F), REANCHOR_NEXT, HoleGate(0.0, reanchor_until_ns=int(end))
            elif kind == "hole" and item.long_hole_end:  # bridged from the last fix re-anchored at inside it, if any
                P, rej, gate, rest = end_of_long_hole(P, rej, gate, item)
                if record and rest is not None:
                    ops.append(rest)
                log, pred = None, (x, P, F)
            elif kind == "hole":  # ``fusion.pdr_holes``: the walk over it and the inflation, no step
                x_in = x
                x, P, F = predict_hole(x, P, item.hole_ns * 1e-9, self.config, item.length_m, item.heading_rad,
                                       item.turn_bound_rad_s)
                gate = gate_after(gate, hole_inflation(item.hole_ns * 1e-9, item.turn_bound_rad_s)[0])
                if record:
                    if item.length_m > 0:
                        ops.append(StepOp(x_in, float(item.length_m), float(item.heading_rad), 0.0, 1.0, 0.0))
                    ops.append(HoleInflation(*hole_inflation(item.hole_ns * 1e-9, item.turn_bound_rad_s)))
                log, pred = None, (x, P, F)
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
                        if record:
                            ops.append(StepOp(x, float(step.length_m), float(step.heading_rad), (t - t_last) * 1e-9,
                                              alpha - done, turn))
                        x, P = predict_step(x, P, float(step.length_m), float(step.heading_rad), (t - t_last) * 1e-9,
                                            self.config, fraction=alpha - done, turn_rad=turn)
                        t_last, done = t, alpha
                pred = (x, P, F)
                x, P, rej, log, gate = self._apply(kind, t, item, x, P, rej, gate, t_prev, ops)
            if kind == "step":
                t_prev = t
            self._after.append((x, P, rej, log, gate))
            self._pred.append(pred)
            self._ops.append(ops)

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

    def hole(self, event: HoleEvent) -> None:
        """A bridged IMU hole (``fusion.pdr_holes.HoleEvent``) after the first fix, placed in time
        order after the fixes and steps at or before its instant: the walk over it predicted, the
        covariance inflated (``predict_hole``); the next step still counts its dt from the step
        before."""
        t = int(event.t_ns)
        i = len(self._events)
        while i > 0 and self._events[i - 1][1] > t:
            i -= 1
        self._events.insert(i, ("hole", t, event))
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

    def _reported_covariances(self) -> list[np.ndarray]:
        """The covariance the output reports at the start and after each event: the analysed one
        with ``config.covariance_analysis`` (``analysed_covariances``), else the filter's P."""
        analysed = self.analysed_covariances()
        if analysed is not None:
            return list(analysed)
        return [self._start[1]] + [a[1] for a in self._after]

    def _knots(self) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """(knot instants, knot states, their reported covariances, the reported covariance
        after every event)."""
        t, xs = self.step_states()
        start = self._start[0]
        reported = self._reported_covariances()
        covs = [reported[0]] + [reported[i + 1] for i, e in enumerate(self._events) if e[0] == "step"]
        return np.concatenate([[self.t0_ns], t]).astype(np.int64), np.vstack([start, xs]), covs, reported

    def pose_at(self, t_ns: int) -> PdrPose | None:
        """The pose at ``t_ns`` (class doc); None before the first fix or beyond the
        extrapolation limit.  The state after the last event (fixes included) is the last
        knot."""
        return self.poses_at([t_ns])[0]

    def poses_at(self, t_ns) -> list[PdrPose | None]:
        """``pose_at`` at several instants (the knots are gathered once)."""
        kt, kx, covs, reported = self._knots()
        if self._events and self._events[-1][0] in ("fix", "hole") and self.config.split_steps_at_fixes:
            # the state after the last fix is the state at ITS instant: a knot of its own
            kt = np.append(kt, max(int(self._events[-1][1]), int(kt[-1]) + 1))
            kx = np.vstack([kx, self._after[-1][0]])
            covs = covs + [reported[-1]]
        elif self._events and self._events[-1][0] in ("fix", "hole"):  # fixes / holes after the last step move it
            kx = kx.copy()
            kx[-1] = self._after[-1][0]
            covs[-1] = reported[-1]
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

    def analysed_covariances(self) -> np.ndarray | None:
        """(N + 1, n, n): the covariance of this filter's error at the start and after each event
        under ``config.covariance_analysis``'s noise (``fusion.pdr_analysis``); None without it."""
        if self.config.covariance_analysis is None:
            return None
        # the covariances of the events whose operations are still the very objects of the last
        # call are kept: a replay from event i (``_replay_from``) makes new ones from i on, so
        # only those are analysed again (the steppable loop asks after every frame: without
        # this the analysis re-ran over the whole history each time, O(N^2))
        cached = self._analysis_cache
        if cached is None or cached[0] is not self._first:
            covs = list(analysed_covariances(self._first, self._ops, self.config, self.threshold_heading))
        else:
            _, old_ops, covs = cached
            k = 0
            n = min(len(old_ops), len(self._ops))
            while k < n and old_ops[k] is self._ops[k]:
                k += 1
            covs = analysed_after(covs[k], self._ops[k:], self.config, self.threshold_heading, out=covs[:k + 1])
        self._analysis_cache = (self._first, list(self._ops), covs)
        return np.array(covs)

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
        P_filtered = np.array(self._reported_covariances()).reshape(-1, d, d)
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


def run_pdr_fused(imu: ImuData, fixes: Sequence[PoseMeasurement], pdr_config=None,
                  config: PdrFilterConfig = PdrFilterConfig(), *, with_smoothed: bool = False,
                  pdr_run=None) -> PdrFusedResult:
    """The PDR-propagated filter over a whole recording (offline, steps and fixes in time order:
    a fix at or before a step's instant is applied before that step); ``with_smoothed``: the
    result also carries the smoothed output of the same run (``PdrFilter.result``).

    ``config`` defaults to the bare filter; `refrec replay`'s handheld one (stop model, fix
    bias, ...) is ``ReplayConfig.preset("handheld").pdr_filter`` (tools.pipeline).

    ``pdr_run``: ``pdr.tracker.run_pdr`` started at the earliest fix as ``start_pdr`` starts it
    (its position; its yaw, or 0 without attitude), when the caller has it (the replay's `pdr`
    estimator is that run).  Its AHRS attitude then serves the tilt check (``first_consistent_fix``:
    the tilt does not depend on the start yaw) and, when the earliest fix passes the check, it is
    ``start_pdr``'s first run: one AHRS pass for the tilt check, the start run and the caller's
    `pdr` estimator instead of three (about 12 ms each on 10 s of 200 Hz IMU)."""
    if not fixes:
        raise ConfigError("run_pdr_fused needs at least one fix to start from")
    from fusion.pdr_holes import drop_steps_in_holes, fill_holes, hole_events, imu_holes

    holes = imu_holes(imu.t_ns, config.max_imu_gap_s)
    imu_out, spans = imu, ()
    if len(holes):  # ``fusion.pdr_holes``: the PDR runs on the IMU filled over them (not the caller's run)
        imu, spans = fill_holes(imu, holes)
        pdr_run = None
    fixes = sorted(fixes, key=lambda f: int(f.t_ns))
    earliest = fixes[0]
    if config.max_tilt_error_rad is not None:
        attitude = None if pdr_run is None else pdr_run.attitude
        fixes = fixes[first_consistent_fix(imu, fixes, config.max_tilt_error_rad, pdr_config, attitude=attitude):]
    first = fixes[0]
    pdr = start_pdr(imu, first, pdr_config, first_run=pdr_run if first is earliest else None)
    if first.R_world_from_body is None and config.position_only_start_m is not None:
        fixes, pdr = start_after_walk(imu, fixes, pdr, pdr_config, config)
        first = fixes[0]
    filt = PdrFilter(first, pdr.attitude, config)
    fi = 1
    from fusion.pdr_stops import filter_steps, still_intervals

    pending: list[HoleEvent] = []
    if spans:
        from pdr.config import PdrConfig

        pdr = drop_steps_in_holes(pdr, spans)
        pending = hole_events(pdr, spans, int(first.t_ns), (pdr_config or PdrConfig()).steps.max_step_interval_s,
                              still_intervals(imu, config) if config.stop_model else None, config.max_imu_bridge_s)

    def holes_before(t_ns: int) -> None:  # a hole goes after the fixes and the step at its instant
        while pending and pending[0].t_ns < t_ns:
            filt.hole(pending.pop(0))

    for step in filter_steps(pdr.log, imu, int(first.t_ns), config):
        while fi < len(fixes) and fixes[fi].t_ns <= step.t_ns:
            holes_before(int(fixes[fi].t_ns))
            filt.update(fixes[fi])
            fi += 1
        holes_before(int(step.t_ns))
        filt.predict(step)
    while fi < len(fixes):
        holes_before(int(fixes[fi].t_ns))
        filt.update(fixes[fi])
        fi += 1
    holes_before(np.iinfo(np.int64).max)
    return filt.result(imu_out.t_ns, with_smoothed=with_smoothed)
