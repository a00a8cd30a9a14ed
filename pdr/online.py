"""Causal PDR front end for live tracking: attitude and steps from a ring buffer of recent IMU.

``OnlinePdr`` is fed one IMU sample at a time and reuses the offline pieces of ``pdr.tracker.run_pdr``
unchanged, on the samples it holds:

- attitude: ``pdr.heading.run_ahrs`` on each chunk of new samples, started from the attitude of
  the last sample already integrated (the chunks overlap by that sample, so the trapezoid rule
  and the tilt correction see exactly the samples the whole-array call sees).  The first
  attitude is ``run_pdr``'s: the tilt of the mean specific force over ``ahrs.init_window_s``,
  but with heading 0 ("AHRS frame"): the start yaw comes from the first VLP fix, later.  The
  Mahony filter is invariant to a rotation about world z (its correction uses R^T e_z only), so
  the attitude ``run_pdr`` integrates from Rz(yaw0 - psi0) tilt0 is Rz(yaw0) times this one.
- steps: every ``update()`` runs ``pdr.steps.detect_steps``, ``pdr.tracker.zero_velocity``
  (steps while standing are dropped), ``pdr.length.StepLengthModel.lengths`` and
  ``pdr.tracker.step_headings`` over the last ``buffer_s`` of samples.  A step is FINAL once its
  peak is ``final_lag_s`` older than the newest sample: the detector is zero-phase and looks
  ``window_s / 2`` ahead (moving mean and std), the Butterworth pass decays in ~75 ms at 3 Hz,
  so with 1.5 s of look-ahead and >= 4 s of look-back a final step is, to rounding, the step the
  whole-recording ``detect_steps`` finds.  Younger steps are PROVISIONAL (they may move, vanish
  or appear as samples come in) and are returned separately on every update.

Sample rate: ``rate_hz`` (Hz) is handed to ``detect_steps`` (its filter and window lengths);
None uses the median interval of the buffer, which with jittered stamps is not the whole
recording's median that ``run_pdr`` uses (committed filter states then differ by ~2e-5 m on the
tests' walk).  Given the rate the offline run uses (``pdr.steps.sample_rate_hz`` of all its
samples), final steps are exact with jittered stamps too (tests/test_live_pdr.py).

The step lengths' turn term (``length.rotation_coef_s_per_rad`` > 0) gets each step's mean gyro
norm over the buffer (``pdr.length.step_rotation_rate``, as ``run_pdr``).

Differences from the offline ``run_pdr`` (by construction, not tuning):
- the start time of the FIRST step of a walking bout is its peak minus the median step period;
  offline that median is over the whole recording, here over the steps in the buffer (a causal
  estimator cannot know the future steps).  It changes that step's heading window only;
- ``gyro_bias_from_standing`` (a bias from all standing stretches of the recording) and an
  integral gain ``ahrs.ki_rad_s2`` > 0 (whose integral ``run_ahrs`` restarts at every call) are
  not available online: ``ConfigError``; so is ``heading_source="accel-pca"`` (offline only).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError
from datasets.records import ImuData
from pdr.config import PdrConfig
from pdr.heading import Attitude, heading_from_attitude, run_ahrs, tilt_from_accel
from pdr.length import StepLengthModel, step_rotation_rate
from pdr.steps import detect_steps
from pdr.tracker import step_headings, zero_velocity


@dataclass(frozen=True)
class OnlineSteps:
    """Steps of one update: ``t_ns`` peak instants, ``start_t_ns``, ``length_m`` (Weinberg, the
    config's K) and ``heading_rad`` in the AHRS frame (add the start yaw for the room frame).
    ``final[i]`` says whether step i is final (module docstring)."""

    t_ns: np.ndarray
    start_t_ns: np.ndarray
    length_m: np.ndarray
    heading_rad: np.ndarray
    final: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)

    def select(self, keep: np.ndarray) -> "OnlineSteps":
        return OnlineSteps(self.t_ns[keep], self.start_t_ns[keep], self.length_m[keep], self.heading_rad[keep],
                           self.final[keep])


def _empty_steps() -> OnlineSteps:
    z = np.zeros(0)
    return OnlineSteps(np.zeros(0, np.int64), np.zeros(0, np.int64), z, z.copy(), np.zeros(0, bool))


class OnlinePdr:
    """Ring buffer of IMU samples, their attitude, and the steps in it (module docstring).

    ``push(t_ns, gyro, accel)`` (increasing t_ns); ``attitude()`` -> (t_ns, R_world_from_body in
    the AHRS frame) of the newest sample, integrating what is pending; ``update()`` ->
    ``OnlineSteps`` with the steps that became final since the last update (each final step is
    returned once) and the current provisional ones.
    """

    def __init__(self, config: PdrConfig | None = None, *, buffer_s: float = 6.0, final_lag_s: float = 1.5,
                 rate_hz: float | None = None):
        self.config = config or PdrConfig()
        if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"online PDR: rate_hz must be a positive number of Hz or None, got {rate_hz!r}")
        if self.config.length.model == "inverted-pendulum":
            raise ConfigError("online PDR: length.model 'inverted-pendulum' needs the vertical bounce, which is not "
                              "computed online; use 'weinberg'")
        self.rate_hz = None if rate_hz is None else float(rate_hz)
        if self.config.gyro_bias_from_standing:
            raise ConfigError("online PDR: gyro_bias_from_standing needs the whole recording; disable it")
        if self.config.heading_source != "attitude":
            raise ConfigError(f"online PDR: heading_source {self.config.heading_source!r} is offline only; use 'attitude'")
        if self.config.ahrs.ki_rad_s2 > 0:
            raise ConfigError("online PDR: ahrs.ki_rad_s2 must be 0 (run_ahrs restarts its integral at every call)")
        if not (final_lag_s > 0 and buffer_s > final_lag_s + self.config.steps.max_step_interval_s):
            raise ConfigError("online PDR needs final_lag_s > 0 and buffer_s > final_lag_s + steps.max_step_interval_s")
        self.buffer_s, self.final_lag_s = float(buffer_s), float(final_lag_s)
        self._length = StepLengthModel(self.config.length)
        self._cap = 0
        self._t = np.zeros(0, np.int64)
        self._g = np.zeros((0, 3))
        self._a = np.zeros((0, 3))
        self._q = np.zeros((0, 4))
        self._start = 0  # first sample of the buffer
        self._n = 0  # samples stored
        self._n_att = 0  # samples with an attitude
        self._t_first: int | None = None
        self._last_final_t: int | None = None
        self._horizon: int | None = None

    # -- samples ------------------------------------------------------------------------------
    def push(self, t_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> None:
        t_ns = int(t_ns)
        if self._n and t_ns <= self._t[self._n - 1]:
            raise ConfigError(f"online PDR: IMU time must increase ({t_ns} after {int(self._t[self._n - 1])})")
        if self._n == self._cap:
            self._make_room()
        i = self._n
        self._t[i], self._g[i], self._a[i] = t_ns, gyro_rad_s, accel_m_s2
        self._n += 1
        if self._t_first is None:
            self._t_first = t_ns
        lo = self._t[self._n - 1] - int(self.buffer_s * 1e9)
        while self._start < self._n_att - 1 and self._t[self._start] < lo:
            self._start += 1  # only samples whose attitude is known leave the buffer

    def _make_room(self) -> None:
        keep = slice(self._start, self._n)
        m = self._n - self._start
        cap = max(1024, 2 * m, self._cap)
        t, g, a, q = (np.zeros(cap, np.int64), np.zeros((cap, 3)), np.zeros((cap, 3)), np.zeros((cap, 4)))
        t[:m], g[:m], a[:m], q[:m] = self._t[keep], self._g[keep], self._a[keep], self._q[keep]
        self._t, self._g, self._a, self._q, self._cap = t, g, a, q, cap
        self._n_att = max(0, self._n_att - self._start)
        self._n, self._start = m, 0

    @property
    def newest_t_ns(self) -> int | None:
        return int(self._t[self._n - 1]) if self._n else None

    @property
    def oldest_t_ns(self) -> int | None:
        """The oldest sample held (where ``attitude_at`` clamps earlier instants)."""
        return int(self._t[self._start]) if self._n else None

    @property
    def ready(self) -> bool:
        """True once the initial tilt is known (``ahrs.init_window_s`` of samples)."""
        return self._n_att > 0 or self._try_init()

    def _try_init(self) -> bool:
        if not self._n or self._t[self._n - 1] < self._t_first + int(self.config.ahrs.init_window_s * 1e9):
            return False
        # run_pdr: the mean over the samples before t0 + init_window_s (at least one).
        n_init = max(1, int(np.searchsorted(self._t[:self._n], self._t_first + int(self.config.ahrs.init_window_s * 1e9))))
        tilt0 = tilt_from_accel(self._a[:n_init].mean(axis=0))
        psi0 = float(heading_from_attitude(tilt0, self.config.right_axis_body))
        R0 = Rotation.from_euler("z", -psi0).as_matrix() @ tilt0  # heading 0: the AHRS frame
        att = run_ahrs(self._t[:1], self._g[:1], self._a[:1], self.config.ahrs, R0_world_from_body=R0)
        self._q[0] = att.q_wxyz[0]
        self._n_att = 1
        return True

    def _integrate(self) -> None:
        if not self.ready or self._n_att >= self._n:
            return
        k0 = self._n_att - 1
        w, x, y, z = self._q[k0]
        R0 = Rotation.from_quat([x, y, z, w]).as_matrix()
        sl = slice(k0, self._n)
        att = run_ahrs(self._t[sl], self._g[sl], self._a[sl], self.config.ahrs, R0_world_from_body=R0)
        self._q[k0 + 1:self._n] = att.q_wxyz[1:]
        self._n_att = self._n

    def attitude(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """(t_ns, R_world_from_body, q_wxyz) in the AHRS frame of the newest sample, or None
        before the tilt."""
        self._integrate()
        if self._n_att == 0:
            return None
        q = self._q[self._n_att - 1].copy()
        w, x, y, z = q
        return int(self._t[self._n_att - 1]), Rotation.from_quat([x, y, z, w]).as_matrix(), q

    def attitude_at(self, t_ns: int) -> np.ndarray | None:
        """R_world_from_body (AHRS frame) of the first sample at or after ``t_ns``, clamped to the
        samples held; None before the tilt is known."""
        self._integrate()
        if self._n_att == 0:
            return None
        ts = self._t[self._start:self._n_att]
        i = self._start + int(np.clip(np.searchsorted(ts, int(t_ns)), 0, len(ts) - 1))
        w, x, y, z = self._q[i]
        return Rotation.from_quat([x, y, z, w]).as_matrix()

    def buffer(self) -> tuple[ImuData, Attitude]:
        """The samples held (with attitude) and their attitude."""
        self._integrate()
        sl = slice(self._start, self._n_att)
        return ImuData(self._t[sl].copy(), self._g[sl].copy(), self._a[sl].copy()), Attitude(self._t[sl].copy(), self._q[sl].copy())

    # -- steps --------------------------------------------------------------------------------
    def update(self) -> OnlineSteps:
        """Detect over the buffer; the newly final steps and the provisional ones (in time order)."""
        imu, att = self.buffer()
        if len(imu) < 3:
            return _empty_steps()
        self._horizon = int(imu.t_ns[-1]) - int(self.final_lag_s * 1e9)
        out = self._detect(imu, att, self._last_final_t)
        if len(out) and out.final.any():
            self._last_final_t = int(out.t_ns[out.final][-1])
        return out

    def buffer_steps(self) -> OnlineSteps:
        """Every step detected over the buffer now, final or not (``update``'s detection without
        its bookkeeping: nothing is marked as reported)."""
        imu, att = self.buffer()
        if len(imu) < 3:
            return _empty_steps()
        return self._detect(imu, att, None, int(imu.t_ns[-1]) - int(self.final_lag_s * 1e9))

    def _detect(self, imu: ImuData, att: Attitude, after_t_ns: int | None,
                horizon_ns: int | None = None) -> OnlineSteps:
        """The steps over ``imu`` after ``after_t_ns`` (None: all), final up to ``horizon_ns``
        (None: ``update``'s horizon)."""
        c = self.config
        steps = detect_steps(imu.t_ns, imu.accel_m_s2, c.steps, rate_hz=self.rate_hz)
        if len(steps):
            standing = zero_velocity(imu, c.zupt)
            idx = np.clip(np.searchsorted(imu.t_ns, steps.t_ns), 0, len(imu) - 1)
            steps = steps.select(~standing[idx])
        if not len(steps):
            return _empty_steps()
        if after_t_ns is not None:
            steps = steps.select(steps.t_ns > after_t_ns)
            if not len(steps):
                return _empty_steps()
        final = steps.t_ns <= (self._horizon if horizon_ns is None else horizon_ns)
        steps = steps.with_rotation_rate(step_rotation_rate(imu.t_ns, imu.gyro_rad_s, steps))
        # Headings need the attitude over the steps' spans only (step_headings' cumulative sums
        # then start there: the same means up to rounding).
        lo = max(0, int(np.searchsorted(att.t_ns, int(steps.start_t_ns.min()), side="left")) - 1)
        part = Attitude(att.t_ns[lo:], att.q_wxyz[lo:])
        return OnlineSteps(steps.t_ns.copy(), steps.start_t_ns.copy(), self._length.lengths(steps),
                           step_headings(part, steps, c), final)

    def final_horizon_t_ns(self) -> int | None:
        """Every step with a peak at or before this instant has been returned as final (as of
        the last ``update``; None before the first)."""
        return self._horizon
