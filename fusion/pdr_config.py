"""The configuration of the PDR-propagated filter (``fusion.pdr_filter``): noise, gates, the walk
model's switches and the optional states (``fusion.pdr_model.state_layout``).  Split out of
fusion/pdr_filter.py (session 6); ``from fusion.pdr_filter import PdrFilterConfig`` still works."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

from datasets.errors import ConfigError


MAX_IMU_BRIDGE_S = 5.0  # PdrFilterConfig.max_imu_bridge_s at most (as tools.live.tracker's)


@dataclass(frozen=True)
class PdrFilterConfig:
    sigma_length_rel: float = 0.10  # per-step length error, relative
    sigma_heading_step_rad: float = 0.05  # per-step heading noise
    heading_walk_rad_per_sqrt_s: float = 0.01  # random walk of dpsi
    scale_walk_per_sqrt_step: float = 0.003  # random walk of k
    initial_sigma_heading_rad: float = 0.35  # around the first fix's yaw (or 0 without attitude)
    initial_sigma_heading_position_only_rad: float = 1.5
    # fixes without attitude (a photodiode receiver's): the filter starts at the first fix at which
    # the PDR has walked this far since the first fix, with the yaw that best turns the PDR track
    # onto the fixes so far (``fusion.pdr_start.position_only_start``) and
    # ``initial_sigma_heading_rad``; None = at the first fix with yaw 0 and
    # ``initial_sigma_heading_position_only_rad`` (the default)
    position_only_start_m: float | None = None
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
    # position fixes do not correct the heading states (dpsi, its rate, the yaw scale, the fixes'
    # heading bias): a Schmidt-Kalman "consider" update (Schmidt 1966; Simon 2006, sec. 7.5) whose
    # gain rows for those states are 0, the covariance kept exact for that gain by the Joseph form.
    # The heading then comes from the fixes' headings and the AHRS only, not from the displacement
    # between fixes (the fixes' per-stop position errors read as heading errors over a lane:
    # out/s6-fusedyaw/SUMMARY.md); False = the full update (the default)
    position_fix_consider_heading: bool = False
    # output smoothed (``fixed_lag_smooth``): each knot from the data up to smoother_lag_s later
    # (None: the whole recording, Rauch-Tung-Striebel); False = the causal filter (the default)
    smoother: bool = False
    smoother_lag_s: float | None = None
    # the covariance the filter REPORTS (its output's ``cov_p``): None = its own P (the default);
    # a mapping {noise field: value} (``ANALYSIS_NOISE_FIELDS``) = the covariance of this filter's
    # error when the noise is that (a measured model), computed with the filter's own gains and
    # decisions (``fusion.pdr_analysis``: covariance analysis of a suboptimal filter, Gelb 1974
    # sec. 7.2).  The estimates, the gate and the smoother do not change; the correlation times
    # and the states are the filter's (the error then follows the filter's own transition).
    covariance_analysis: Mapping[str, float] | None = None
    # IMU holes (``fusion.pdr_holes``, docs/live.md "IMU holes"; the live tracker's
    # ``TrackerConfig`` defaults): two IMU samples more than max_imu_gap_s apart are a hole, one of
    # at most max_imu_bridge_s is bridged (the detector and the AHRS filled over it, its peaks no
    # steps, a HOLE event predicting the walk over it and inflating the covariance); a longer one
    # is left as it is.  0 (or <= max_imu_gap_s): never bridge, the replay of sessions 1-12
    max_imu_gap_s: float = 0.1
    max_imu_bridge_s: float = 1.0

    def __post_init__(self) -> None:
        _check_analysis(self)
        for name, value in asdict(self).items():
            if name == "covariance_analysis":
                continue
            if name in ("max_tilt_error_rad", "fix_heading_sigma_floor_rad", "stop_accel_gain", "smoother_lag_s",
                        "heading_rate_walk_rad_s_per_sqrt_s", "fix_bias_sigma_m",
                        "fix_heading_bias_sigma_rad", "heading_scale_sigma", "position_only_start_m") and value is None:
                continue
            if name in ("fix_knots", "stop_model", "split_steps_at_fixes", "smoother", "position_fix_consider_heading"):
                continue
            if name == "max_imu_bridge_s":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= MAX_IMU_BRIDGE_S:
                    raise ConfigError(f"PdrFilterConfig.max_imu_bridge_s must lie in [0, {MAX_IMU_BRIDGE_S:g}] s, "
                                      f"got {value!r}")
            elif name == "max_consecutive_rejections":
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


# the noise parameters a covariance analysis may set (``PdrFilterConfig.covariance_analysis``):
# intensities only, no correlation time or switch (the analysed error follows the filter's own
# transition and states)
ANALYSIS_NOISE_FIELDS = ("sigma_length_rel", "sigma_heading_step_rad", "heading_walk_rad_per_sqrt_s",
                         "scale_walk_per_sqrt_step", "initial_sigma_heading_rad",
                         "initial_sigma_heading_position_only_rad", "initial_sigma_scale", "fix_sigma_floor_m",
                         "fix_heading_sigma_floor_rad", "heading_rate_walk_rad_s_per_sqrt_s",
                         "initial_sigma_heading_rate_rad_s", "fix_bias_sigma_m", "fix_heading_bias_sigma_rad",
                         "heading_scale_sigma")


def _check_analysis(config: PdrFilterConfig) -> None:
    noise = config.covariance_analysis
    if noise is None:
        return
    if not isinstance(noise, Mapping):
        raise ConfigError(f"PdrFilterConfig.covariance_analysis must be a mapping of noise fields, got {noise!r}")
    for name, value in noise.items():
        if name not in ANALYSIS_NOISE_FIELDS:
            raise ConfigError(f"PdrFilterConfig.covariance_analysis: {name!r} is not a noise field "
                              f"(one of {', '.join(ANALYSIS_NOISE_FIELDS)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"PdrFilterConfig.covariance_analysis.{name} must be a number > 0, got {value!r}")
        if getattr(config, name) is None:
            raise ConfigError(f"PdrFilterConfig.covariance_analysis.{name}: the filter has no such state or "
                              f"update ({name} is None), so its error has no such noise")

