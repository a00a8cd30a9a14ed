"""The IMU's gravity for the live VLP: the replay's ``set_gravity`` feed on streams.

The tracker's VLP (``tools.pipeline.tracker_vlp_config``: the joint fit with a gravity prior,
``VlpConfig.gravity_sigma_rad``) is told, before each frame, the world's up in the body frame at
the centre of the window the frame closes and how far the phone turned over that window
(``vlp.estimator.tilt_instants_ns``: the window's first frame, its centre, one frame period
before the frame; ``window_tilt_inputs``).  The offline replay reads them from
``pdr.tracker.ahrs_attitude`` of the whole recording at the first IMU sample at or after each
instant (``pdr.heading.Attitude.at_sample``, ``tools.pipeline.run_camera_vlp``); live they come
from ``pdr.online.OnlinePdr.attitude_at`` -- the same start tilt, gyro and Mahony AHRS, run in
chunks.  The chunks restart ``run_ahrs`` from the matrix of the last quaternion, so the live
attitude equals the batch one to rounding only (~1e-15; tests/test_live_gravity.py bounds it).

Before the AHRS has its tilt (``ahrs.init_window_s`` of IMU) there is no prior and no rotation
test (``None``).  An instant after the newest IMU sample held is clamped to that sample
(``clamped_late``: offline would read a later one), one before the oldest held (after an IMU
hole restarted the buffer) to the oldest (``clamped_early``).
"""
from __future__ import annotations

from typing import Any

import numpy as np


class GravityFeed:
    """``inputs(pdr, t_ns)`` -> ``(up_in_body (3,), sigma_rad, window_rotation_rad)`` for
    ``VlpEstimator.set_gravity`` before the frame at ``t_ns``, or None (no prior: the config has
    no ``gravity_sigma_rad``, or the AHRS has no tilt yet).  ``pdr``: an ``OnlinePdr`` (its
    ``attitude_at``, ``newest_t_ns``, ``oldest_t_ns``)."""

    def __init__(self, vlp_config: Any, camera_rate_hz: float):
        self.sigma_rad = getattr(vlp_config, "gravity_sigma_rad", None)
        self.window_frames = int(vlp_config.window_frames)
        self.rate_hz = float(camera_rate_hz)
        self.counts = {"frames_fed": 0, "no_tilt": 0, "clamped_late": 0, "clamped_early": 0}

    @property
    def enabled(self) -> bool:
        return self.sigma_rad is not None

    def inputs(self, pdr: Any, t_ns: int) -> tuple[np.ndarray, float, float] | None:
        if not self.enabled:
            return None
        from vlp.estimator import tilt_instants_ns, window_tilt_inputs

        instants = [int(t) for t in tilt_instants_ns(int(t_ns), self.window_frames, self.rate_hz)]
        R = [pdr.attitude_at(t) for t in instants]
        if R[0] is None:
            self.counts["no_tilt"] += 1
            return None
        newest, oldest = pdr.newest_t_ns, pdr.oldest_t_ns
        self.counts["clamped_late"] += newest is not None and instants[-1] > newest
        self.counts["clamped_early"] += oldest is not None and instants[0] < oldest
        up, turned = window_tilt_inputs(*R)
        self.counts["frames_fed"] += 1
        return up, float(self.sigma_rad), float(turned)

    def stats(self) -> dict:
        """The counts as ``gravity_*`` tracker stats (``gravity_fed``: False when not fed)."""
        return {"gravity_fed": self.enabled, **{f"gravity_{k}": v for k, v in self.counts.items()}}
