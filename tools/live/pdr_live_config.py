"""``PdrLiveConfig``: the knobs of the live handheld tracker (``tools.live.pdr_tracker``), validated on
construction; the design and its measurements are in the tracker's docstring and docs/live.md."""
from __future__ import annotations

import math
from dataclasses import dataclass

from datasets.errors import ConfigError
from tools.live.pdr_state import LIVE_PORTED


MAX_OUTPUT_DELAY_S = 5.0  # PdrLiveConfig.output_delay_s at most (the attitude at t - D is in the buffer)


@dataclass(frozen=True)
class PdrLiveConfig:
    """Knobs of the live PDR front end (``pdr.online.OnlinePdr``) and of the event replay."""

    buffer_s: float = 8.0  # IMU kept for the step detector (5 s changed steps on paper-walk)
    final_lag_s: float = 1.5  # a step is final this long after its peak
    update_every: int = 20  # IMU samples between AHRS chunks / step detections (100 ms at 200 Hz)
    max_fix_delay_s: float = 2.0  # fixes describing instants this long before the newest frame are late
    max_camera_silence_s: float = 10.0  # then the IMU clock stands in for the frames' (module docstring)
    max_pending_fixes: int = 256  # received fixes after the checkpoint (older ones are committed)
    max_committed_steps: int = 100_000  # kept for committed_steps() (bounded memory)
    max_z_values: int = 1000  # accepted fix heights kept for the median
    # the undelayed output's walk past the head (tools.live.pdr_estimate): with split_steps_at_fixes
    # live, in time from the head's instant at the last step's speed, at most this long (0: none)
    extrapolate_horizon_s: float = 0.5
    # without it, at most this fraction of a step past the head (0: none; the output of sessions 2-13)
    extrapolate_max_steps: float = 0.25
    # output delay D (s): the pose published at IMU sample t describes t - D, interpolated between
    # the filter's knots as the offline output (tools.live.pdr_output); 0 (default): the newest
    # state walked on (tools.live.pdr_estimate); 1.5 s the recommended opt-in (docs/live.md)
    output_delay_s: float = 0.0
    detector_rate_hz: float | None = None  # step detector's sample rate (None: the buffer's median interval)
    # the ported switches of the filter configuration that run live (``LIVE_PORTED``; the others
    # are set off, ``live_filter_config``); default all (since session 14: with the output's walk
    # in time they no longer lag, docs/live.md); () is the walk model of sessions 2-13's default
    live_switches: tuple[str, ...] = LIVE_PORTED
    # (x, y, z, yaw_deg): start the filter there, at the first IMU sample with the AHRS's tilt
    # when no fix is waiting (an IMU-only run: PDR from a known pose; fixes that come later
    # update it), and after an IMU hole too long to bridge with no fix waiting, at the newest
    # pose before it (``PdrLiveTracker._start_at_pose``); None: the filter starts at a fix
    start_pose: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if not (self.buffer_s > 0 and self.final_lag_s > 0 and self.max_fix_delay_s > 0 and self.max_camera_silence_s > 0):
            raise ConfigError("PdrLiveConfig needs buffer_s, final_lag_s, max_fix_delay_s and max_camera_silence_s > 0")
        if not 0 <= self.extrapolate_horizon_s <= 3:
            raise ConfigError(f"PdrLiveConfig.extrapolate_horizon_s must lie in [0, 3] s, got {self.extrapolate_horizon_s}")
        if not 0 <= self.extrapolate_max_steps <= 3:
            raise ConfigError(f"PdrLiveConfig.extrapolate_max_steps must lie in [0, 3], got {self.extrapolate_max_steps}")
        if not 0 <= self.output_delay_s <= MAX_OUTPUT_DELAY_S:
            raise ConfigError(f"PdrLiveConfig.output_delay_s must lie in [0, {MAX_OUTPUT_DELAY_S:g}] s "
                              f"(within the IMU buffer), got {self.output_delay_s!r}")
        if not self.output_delay_s < self.buffer_s - self.final_lag_s:
            raise ConfigError("PdrLiveConfig.output_delay_s must be shorter than buffer_s - final_lag_s "
                              "(the attitude at t - D comes from the IMU buffer)")
        if min(self.update_every, self.max_pending_fixes, self.max_committed_steps, self.max_z_values) < 1:
            raise ConfigError("PdrLiveConfig counts must be >= 1")
        if self.start_pose is not None and (len(self.start_pose) != 4 or not all(
                isinstance(v, (int, float)) and math.isfinite(v) for v in self.start_pose)):
            raise ConfigError(f"PdrLiveConfig.start_pose must be four finite numbers (x, y, z, yaw_deg), "
                              f"got {self.start_pose!r}")
        unknown = [name for name in self.live_switches if name not in LIVE_PORTED]
        if unknown:
            raise ConfigError(f"PdrLiveConfig.live_switches: {', '.join(unknown)} not ported live "
                              f"(ported: {', '.join(LIVE_PORTED)})")
