"""Scoring a PDR track against surveyed waypoints (issue 4, "Real smartphone walks").

The issue's figure: the PDR positions at the waypoint times (linear between the track's
samples), aligned to the waypoints by the least-squares 2-D rigid transform (rotation +
translation, Umeyama 1991 without scale), and the MEAN distance to the waypoints as a percentage
of the surveyed distance (the chords between successive waypoints).  ``tools.real_pdr_eval``
uses these on the indoor-competition traces.  The noise floor of that figure (session 6): the
waypoints are taps on a floor plan, themselves off the walked point; ``waypoint_noise_bounds``
bounds that error from the segment residuals and ``perfect_pdr_floor`` scores a perfect track
against waypoints that carry it.
"""
from __future__ import annotations

import numpy as np


def rigid_align_2d(source_xy: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares R (2x2, det +1), t with target ~ R source + t (Umeyama 1991, c = 1).

    Umeyama eq. (34)-(36) without scale: Sigma = (1/n) sum (y - mu_y)(x - mu_x)^T = U D V^T,
    S = diag(1, det(U) det(V)), R = U S V^T, t = mu_y - R mu_x (eq. 41 with c = 1).
    """
    x = np.asarray(source_xy, dtype=float)
    y = np.asarray(target_xy, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 2 or len(x) < 2:
        raise ValueError("rigid_align_2d needs two (n >= 2, 2) arrays of the same shape")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    sigma = (y - mu_y).T @ (x - mu_x) / len(x)  # eq. (38)
    U, _, Vt = np.linalg.svd(sigma)
    S = np.diag([1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])  # eq. (39)
    R = U @ S @ Vt  # eq. (40)
    t = mu_y - R @ mu_x  # eq. (42), c = 1
    return R, t


def _positions_at(t_track_ns: np.ndarray, p_track: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_ns, t_track_ns, p_track[:, i]) for i in range(2)])


def score_trace(track_t_ns: np.ndarray, track_xy: np.ndarray, waypoints_t_ns: np.ndarray, waypoints_xy: np.ndarray) -> dict:
    """Align a PDR track to the waypoints and return the error figures (tools.real_pdr_eval docstring).

    ``pdr_distance_m`` is the track's own length between the first and last waypoint times (a
    walk is longer than the straight chords between waypoints); ``error_pct_of_pdr_distance``
    divides by it instead.  The headline ``error_pct`` uses the surveyed chords (conservative).
    """
    p = _positions_at(track_t_ns, track_xy, waypoints_t_ns)
    inside = (track_t_ns > waypoints_t_ns[0]) & (track_t_ns < waypoints_t_ns[-1])
    path = np.vstack([p[:1], track_xy[inside], p[-1:]])
    pdr_distance = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    R, t = rigid_align_2d(p, waypoints_xy)
    err = np.linalg.norm(p @ R.T + t - waypoints_xy, axis=1)
    distance = float(np.sum(np.linalg.norm(np.diff(waypoints_xy, axis=0), axis=1)))
    return {
        "distance_m": distance,
        "n_waypoints": int(len(waypoints_xy)),
        "mean_error_m": float(err.mean()),
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "max_error_m": float(err.max()),
        "final_error_m": float(err[-1]),
        "error_pct": 100.0 * float(err.mean()) / distance,
        "final_error_pct": 100.0 * float(err[-1]) / distance,
        "pdr_distance_m": pdr_distance,
        "error_pct_of_pdr_distance": 100.0 * float(err.mean()) / pdr_distance if pdr_distance > 0 else float("nan"),
        "rotation_deg": float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))),
    }


def segment_residuals(track_t_ns: np.ndarray, track_xy: np.ndarray, waypoints_t_ns: np.ndarray,
                      waypoints_xy: np.ndarray) -> np.ndarray:
    """(J, 2) r_j = (aligned PDR displacement over segment j) - (waypoint chord j), j over successive waypoints.

    The PDR positions at the waypoint times are aligned as in ``score_trace`` (``rigid_align_2d``).
    """
    p = _positions_at(track_t_ns, track_xy, waypoints_t_ns)
    R, _ = rigid_align_2d(p, waypoints_xy)
    return np.diff(p, axis=0) @ R.T - np.diff(np.asarray(waypoints_xy, dtype=float), axis=0)


def waypoint_noise_bounds(residuals_per_trace) -> dict:
    """Bounds on the waypoints' own position error sigma (m per axis) from the segment residuals.

    Model: a waypoint is the walked point plus e ~ N(0, sigma^2 I), iid; the PDR adds a segment
    error d_j.  Then r_j = d_j - (e_{j+1} - e_j), so for consecutive segments of one trace
    E[r_j . r_{j+1}] = -2 sigma^2 + E[d_j . d_{j+1}] and E|r_j|^2 = 4 sigma^2 + E|d_j|^2.
    ``lower`` = sqrt(max(0, -mean(r_j . r_{j+1}) / 2)) is sigma when the PDR errors of
    consecutive segments are uncorrelated, less than sigma when they persist (a wrong length
    scale: E[d_j . d_{j+1}] > 0) and more when they anti-correlate (a step credited to the wrong
    side of a waypoint at a corner); ``upper`` = sqrt(mean |r_j|^2 / 4) puts every residual on the
    waypoints.  The rigid alignment absorbs a little of both (3 of the 2n coordinates).
    """
    prod, sq = [], []
    for r in residuals_per_trace:
        r = np.asarray(r, dtype=float).reshape(-1, 2)
        sq.extend(np.sum(r**2, axis=1))
        prod.extend(np.sum(r[:-1] * r[1:], axis=1))
    if not sq or not prod:
        raise ValueError("waypoint_noise_bounds needs traces with at least two segments")
    return {"lower_m": float(np.sqrt(max(0.0, -np.mean(prod) / 2.0))), "upper_m": float(np.sqrt(np.mean(sq) / 4.0)),
            "n_segments": len(sq), "n_pairs": len(prod), "mean_lag1_product_m2": float(np.mean(prod)),
            "mean_square_m2": float(np.mean(sq))}


def perfect_pdr_floor(waypoints_xy, sigma_m: float, rng: np.random.Generator, reps: int = 200,
                      tune_mask: np.ndarray | None = None) -> dict:
    """Figures a PERFECT PDR track would get if the waypoints carry iid N(0, sigma^2) per-axis errors.

    For each trace (its surveyed waypoints taken as the walked points) and each repetition the
    waypoints are perturbed, the true points aligned to them (``rigid_align_2d``) and scored as
    ``score_trace`` does (mean error / sum of the perturbed chords, %).  Returns the mean over
    ``reps`` of the median over traces (all, and the tune / test halves with ``tune_mask``) and
    the 5-95 % range of the all-traces median.
    """
    medians = {"all": [], "tune": [], "test": []}
    for _ in range(int(reps)):
        pct = []
        for w in waypoints_xy:
            w = np.asarray(w, dtype=float)
            obs = w + rng.normal(0.0, sigma_m, w.shape)
            R, t = rigid_align_2d(w, obs)
            err = np.linalg.norm(w @ R.T + t - obs, axis=1)
            pct.append(100.0 * err.mean() / float(np.sum(np.linalg.norm(np.diff(obs, axis=0), axis=1))))
        pct = np.array(pct)
        medians["all"].append(np.median(pct))
        if tune_mask is not None:
            medians["tune"].append(np.median(pct[tune_mask]))
            medians["test"].append(np.median(pct[~tune_mask]))
    out = {f"{k}_median_pct": float(np.mean(v)) for k, v in medians.items() if v}
    out["all_median_p5_pct"], out["all_median_p95_pct"] = (float(v) for v in np.percentile(medians["all"], [5, 95]))
    out["sigma_m"] = float(sigma_m)
    return out
