"""Pedestrian dead reckoning: steps, Weinberg / inverted-pendulum step length, AHRS heading, PDR-only tracker.

Public API (all pure functions on frozen dataclasses, plus two small stateful shells):

- ``pdr.config``: ``PdrConfig``, ``StepDetectorConfig``, ``StepLengthConfig``, ``AhrsConfig``,
  ``ZeroVelocityConfig``, ``MagHeadingConfig``.
- ``pdr.steps``: ``detect_steps(t_ns, accel_m_s2, config, *, rate_hz=None) -> StepEvents``.
- ``pdr.length``: ``weinberg_length``, ``inverted_pendulum_chord``, ``vertical_position_m``,
  ``vertical_bounce_m``, ``step_rotation_rate``, ``rotation_factor``, ``step_length_feature``,
  ``StepLengthModel`` (``lengths``, ``update``), ``update_k``; ``StepLengthConfig.model`` picks Weinberg
  (default) or the inverted pendulum, ``StepLengthConfig.rotation_coef_s_per_rad`` a turn term (off by default).
- ``pdr.heading``: ``run_ahrs(...) -> Attitude``, ``heading_from_attitude``, ``tilt_from_accel``,
  ``pca_walking_heading`` (walking direction from the horizontal acceleration; used by ``run_pdr``
  when ``PdrConfig.heading_source == "accel-pca"``).
- ``pdr.magnetic``: ``magnetic_yaw_correction``, ``mag_aided_attitude`` (magnetometer-aided yaw with
  a norm / dip disturbance gate, ``MagHeadingConfig``; pass the result to ``run_pdr(attitude=)``).
- ``pdr.tracker``: ``run_pdr(imu, start_p_m, start_yaw_rad, config, *, length_model, attitude) -> PdrResult``,
  ``zero_velocity(imu, config)``, ``standing_intervals``, ``gyro_bias_from_standing``,
  ``step_headings``, ``pca_step_headings``, ``step_displacements``, ``displacement_covariance``.

Conventions: heading psi is counter-clockwise from above with forward = (-sin psi, cos psi),
psi = 0 along +Y of the room (the Z-X-Y yaw of CONVENTIONS.md when the roll is zero).
"""
