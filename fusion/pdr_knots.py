"""The PDR filter's output between its knots (``fusion.pdr_filter.PdrFilter._trajectory`` offline,
``tools.live.pdr_output`` live: the same numbers from the same knots).  Split out of
fusion/pdr_filter.py (session 6); ``interpolate_knots`` is importable from ``fusion.pdr_filter``."""
from __future__ import annotations

import numpy as np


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
