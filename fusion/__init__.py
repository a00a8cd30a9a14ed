"""Error-state Kalman filter fusing IMU, PDR pseudo-measurements and VLP fixes (issue 4).

Public entry points: ``fusion.run.run_fused`` (estimator ``fused``), ``fusion.run.run_vlp_only``
(``vlp``), ``fusion.smoother.run_smoothed`` (``smoothed``), ``fusion.eskf.Eskf`` (the
stateful shell), ``fusion.config.FusionConfig``, ``fusion.consistency`` (NEES).
"""
