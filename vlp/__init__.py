"""RefRec+ visible-light positioning: camera frames of the floor -> 6DoF pose with covariance.

Stages (paper equations in each module): ``poi`` (POI layout), ``intensity`` (POI means,
tone-curve linearisation), ``spectrum`` (eq. 3-4, 6: sliding DFT, exposure sinc, frame-timing
correction), ``ranging`` (eq. 5, 7, 8: sech and generalised-Lambertian models), ``floorpoint``
(eq. 9), ``pose`` (eq. 10-12: PnP, refinement, covariance), ``joint`` (pose fitted to all
amplitudes), ``calibration`` (per-LED parameters from a walk with known poses), ``estimator``
(``VlpEstimator``, ``run_vlp``, ``estimate_from_amplitudes``, ``batch_amplitudes``), ``config``
(``VlpConfig``); ``synthetic`` and ``study`` are small test / study helpers.
"""
