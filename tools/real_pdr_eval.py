"""PDR-only accuracy on the real smartphone walks (issue 4 target, "Real smartphone walks").

For every trace of ../shared/data/indoor-location-competition-20 the PDR-only tracker
(``pdr.tracker.run_pdr``, started at the origin with heading 0: the floor plan's frame is
unknown to the phone) is interpolated (linearly between step instants) at the waypoint times
and aligned to the waypoints by a 2-D rigid transform (rotation + translation, least squares
over all waypoints of the trace; Umeyama 1991 without scale).  The figure per trace is

    error_pct = 100 * mean_i |R p_i + t - w_i| / (sum of distances between successive waypoints)

i.e. "waypoint error" = the MEAN over the trace's waypoints of the horizontal distance between
the aligned PDR position and the surveyed waypoint, and "distance walked" = the surveyed path
(straight between waypoints, a lower bound of what was walked).  The headline is the median of
error_pct over the 15 traces.  This is the definition the previous session used and it matches
the issue's wording, so it is kept; RMS, maximum and final errors and the median with the PDR
track's own length as the distance are printed beside it.

Methods (``METHODS``), each a fixed configuration for this phone:

- ``weinberg-loo`` (the previous headline, 5.52 %): Weinberg's L = K (a_max - a_min)^(1/4) with
  K fitted (least squares of surveyed distance against the sum of roots) on the OTHER 14 traces.
- ``pendulum``: the inverted-pendulum step length of Zijlstra & Hof (2003),
  L = K 2 sqrt(2 l h - h^2) with h the phone's vertical bounce per step (``pdr.length``),
  l = 0.9 m (the result hardly depends on l: K absorbs it), K fitted on the TUNE half only (``tune_indices``) and scored on every trace; the
  TEST half was never used to choose anything in it.
  Headings: the gyro AHRS, each step's window shifted ``PENDULUM_HEADING_DELAY_S`` later
  (chosen on the tune half; ``pendulum-d0`` is the same without the shift).  Why a later
  heading fits better is not known: the phone's yaw may trail the walked path in turns, or the
  waypoint taps may lag the IMU clock (shifting the waypoint times by +0.5 s helps the tune half
  too, but not the test half).
- ``pendulum-rv``: the same with the heading (and vertical) of the phone's own magnetometer-aided
  TYPE_ROTATION_VECTOR instead of our gyro AHRS.
- ``pendulum-turn`` and ``pendulum-turn-rv`` (session 3): the pendulum length with a turn term,
  L = K x max(0, 1 - c |w|), |w| the mean gyro norm over the step (``StepLengthConfig.
  rotation_coef_s_per_rad``; walkers shorten their steps while turning, and a phone that
  rotates a lot walks a path that bends between the waypoints).  K and c minimise the MEAN
  error_pct over the TUNE half (Nelder-Mead from K = 1, c = 0.3 s/rad; ``fit_turn_model``),
  nothing from the test half.  Headings: the gyro AHRS (``pendulum-turn``) or the phone's
  magnetometer-aided rotation vector (``pendulum-turn-rv``), both with the 0.4 s delay.  The
  tune half prefers the rotation vector (tune mean 3.28 vs 3.39 %, tune median 3.25 vs 3.52 %),
  so ``HEADLINE_METHOD`` is ``pendulum-turn-rv``.  Tried on the tune half and not kept
  (session 3, out/pdr/): snapping straight stretches to the walk's own dominant directions
  (90 or 45 deg grids, 10-25 deg capture: tune median 4.3-4.9 % vs 4.16 %), a gyro bias from
  standing (no usable standing stretch: unchanged), AHRS gains 0.02-1 rad/s and heading delays
  0-0.6 s (within 0.1 %), step lengths linear in step frequency and a constant fitted to the
  segment chords (worse on the test half), blends of the gyro and rotation-vector headings
  (between the two), PCA of the horizontal acceleration as the walking direction (worse), a
  shorter first 1-8 steps (tune better, test worse).  A third factor (x_median_so_far)^p (causal)
  reaches a tune mean of 3.05 % and an all-15 median of 2.89 %, but its held-out mean rises to
  4.83 % and fitted on the test half it gives p = 0.05: an overfit, not kept.  ``main`` prints the
  cross-check: the turn model fitted on the test half and scored on the tune half.
- ``pendulum-turn-pca`` and ``pendulum-turn-mag`` (session 4, literature methods that use only
  the phone's data; (K, c) refitted on the tune half for each): the walking direction from the
  principal axis of the world-frame horizontal acceleration over 2 steps (PCA, Kourogi & Kurata
  2003; ``PdrConfig.heading_source="accel-pca"``, the rotation vector's attitude for the world
  frame and the sign), and the gyro AHRS with a magnetometer-aided, disturbance-gated yaw
  (``pdr.magnetic``; ``MAG_*``).  Neither is better than the rotation vector on the tune half (the
  phone is held flat in front of the walker on every segment of every trace, so the phone
  heading already is the walking direction up to a constant that the rigid alignment absorbs;
  PCA adds per-step noise of ~20 deg; the magnetometer is the rotation vector's own input), so
  neither is the headline.  Session 4's diagnosis of what is left (out/s4-pdr/SUMMARY.md): the
  per-segment residuals are lateral offsets of ~1 m whatever the segment length, anti-correlated
  between consecutive segments (a waypoint tapped off the walked point or at the wrong time), and
  a per-walk length scale (0.86-1.19) that no step feature tried predicts.
- ``weinberg-online``: CAUSAL calibration from the waypoints (reported separately, it uses the
  ground truth): the steps between waypoints j and j+1 get the K that the scalar Kalman filter of
  ``pdr.length.StepLengthModel`` had after absorbing segments 0..j-1 (surveyed chord against the
  sum of Weinberg roots, reference noise ``ONLINE_*``); the first segment uses the default K.
- Diagnostics that CHEAT (not PDR results, bounds on what a step-length model can give under
  this metric): ``oracle-segments`` gives every step between two waypoints the length that makes
  that segment as long as surveyed (headings unchanged); ``oracle-scale`` multiplies the
  ``pendulum`` lengths of each trace by the single factor that minimises that trace's error.

Session 6 (out/s6-pdrreal/SUMMARY.md), printed after the cross-check and not used by the headline:

- ``waypoint_lag_s``: a constant lag between the waypoint tap and the sensor clock (every waypoint
  time shifted later, (K, c) refitted on the tune half).  The tune half's choice, +0.6 s
  (``WAYPOINT_LAG_S``), lowers the tune mean (3.19 vs 3.28 %) and raises the held-out mean (4.09
  vs 3.97 %): not a property of the clock.  (The phone's rotation vector itself lags the gyro by
  0-20 ms, so the 0.4 s heading delay is not a sensor latency either.)
- The noise floor of the metric: the waypoints are taps on a floor plan, off the walked point by
  a tap error.  ``pdr.waypoint_score.waypoint_noise_bounds`` bounds that error from the headline's segment residuals
  (consecutive segments share a waypoint, so its error enters them with opposite signs: the
  mean product of consecutive residuals is -2 sigma^2 when the PDR's own segment errors are
  uncorrelated) and ``perfect_pdr_floor`` scores a perfect PDR track against waypoints carrying
  such errors (seeded Monte-Carlo on the traces' own waypoint geometry).  Measured: sigma between
  0.51 and 0.72 m per axis, so a perfect PDR would score a median of 1.9-2.6 %: the 3 % target
  leaves 0.4-1.1 points for the PDR's own error.
- Tried on the tune half and not kept (scripts out of tree): step lengths regressed on per-step
  features (ridge, leave-one-walk-out CV: on the segment chords worse on the tune half; fitted on
  the metric, per-step features get ~0 weight and walk-level ones -- the cadence / bounce /
  vertical-acceleration "height proxies" -- win in CV on the tune half and lose held out), a
  bounce power law (p = 0.45, the pendulum's 0.5), a step moving the walker only in its last
  0.4-1 s (within 0.05 %), wider heading windows (worse).  Step counts per segment agree with
  the chords on 69 of 72 segments (the three others are a start and a loop in F3); the traces
  carry no game rotation vector to compare.

Session 7 (out/s7-hde/SUMMARY.md), printed last and not used by the headline: ``HDE_METHOD``, the
headline with heuristic drift elimination of its step headings (iHDE, ``pdr.hde``: while the walker
goes straight the heading is pulled toward the nearest of the walk's dominant directions, their
orientation found from the walk's own straight steps; no floor plan is used: the data has only the
plan's size).  Measured: tune mean 3.17 % (headline 3.28), held-out mean 4.00 % (3.97) and median
4.37 % (4.24): not the headline.  Why it cannot do more here: even snapping every aligned segment to
a 90 or 45 deg grid fitted to the TRUE chords does not improve the tune half (many walked chords
of this mall point 20-40 deg off a 90 deg grid, and a 45 deg grid fits no better), and the PDR's own
per-segment heading error is only ~4-8 deg against 4-20 deg of chord-direction noise from the tap
errors; a perfect per-segment heading would give ~2.3 % on the tune half, so the heading error is
real but not grid-shaped.

The metric was checked against the issue's words: the mean waypoint error after the
least-squares rigid (rotation + translation, Umeyama without scale) alignment over the
surveyed distance, the median over the 15 traces (tests/test_pdr_real_eval.py,
tests/test_pdr_real2_floor.py).

Tune/test split: traces sorted by floor/name, even positions tune, odd positions test (8 / 7).

    python -m tools.real_pdr_eval [DATA_DIR]
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pdr.waypoint_score import (_positions_at, perfect_pdr_floor, rigid_align_2d, score_trace, segment_residuals,  # noqa: F401
                                waypoint_noise_bounds)

TRACE_GLOB = "site1/*/path_data_files/*.txt"
METHODS = ("weinberg-loo", "pendulum-d0", "pendulum", "pendulum-rv", "pendulum-turn", "pendulum-turn-rv", "pendulum-turn-pca",
           "pendulum-turn-mag", "weinberg-online", "oracle-segments", "oracle-scale")
TURN_METHODS = ("pendulum-turn", "pendulum-turn-rv", "pendulum-turn-pca", "pendulum-turn-mag")
RV_METHODS = ("pendulum-rv", "pendulum-turn-rv", "pendulum-turn-pca")  # attitude: the phone's rotation vector
HEADLINE_METHOD = "pendulum-turn-rv"  # the tune half's choice (module docstring)
TURN_START = (1.0, 0.3)  # Nelder-Mead start (K, c in s/rad) of fit_turn_model
DIAGNOSTICS = ("weinberg-online", "oracle-segments", "oracle-scale")
CALIBRATIONS = ("leave-one-out", "default", "oracle-segments")  # the previous API's names (``calibration=``)
PENDULUM_LEG_LENGTH_M = 0.9
# Heading window shifted 0.4 s later (``PdrConfig.heading_delay_s``), chosen on the tune half
# from 0, 0.2, ..., 1.0 s (tune medians 4.24, 4.18, 4.16, 4.16, 4.20, 4.25 %: the smaller of the tie).
PENDULUM_HEADING_DELAY_S = 0.4
# Noise of one waypoint-chord reference for ``weinberg-online`` (chosen on the tune half among
# (0.15 m, 5 %, K sigma 0.1), (1 m, 10 %, 0.1) and (1 m, 20 %, 0.05): taps on the plan are ~1 m off
# and the walk between two waypoints is not straight).
ONLINE_REFERENCE_SIGMA_M = 1.0
ONLINE_REFERENCE_SIGMA_FRACTION = 0.2
ONLINE_K_SIGMA = 0.05
# Session 4 (out/s4-pdr/SUMMARY.md), both chosen on the tune half by its mean error_pct:
# ``pendulum-turn-pca``: PCA window of 2 steps (1, 2, 4 steps x delay 0, 0.4 s tried).
PCA_WINDOW_STEPS = 2
# ``pendulum-turn-mag``: magnetometer gate and time constant (tau 0.4 / 2 / 10 s x norm 3 / 6 / 100
# uT x dip 3 / 6 / 90 deg tried: tune means 3.31-3.57 %, all worse than the rotation vector's 3.28 %).
# The tune half's choice has no norm gate (100 uT) and a 6 deg dip gate.
MAG_TIME_CONSTANT_S = 10.0
MAG_MAX_NORM_DEVIATION_UT = 100.0
MAG_MAX_DIP_DEVIATION_DEG = 6.0
# Session 6 (out/s6-pdrreal/SUMMARY.md).  A constant lag between the waypoint tap and the sensor
# clock: waypoint times shifted by -1.0, -0.6, -0.4, -0.2, 0, 0.2, 0.4, 0.6, 1.0 s with (K, c)
# refitted on the tune half; the tune half's mean error_pct is lowest at +0.6 s (3.19 vs 3.28 %)
# but the held-out mean rises (4.09 vs 3.97 %): printed by ``main``, not used by the headline.
WAYPOINT_LAG_S = 0.6
# Session 7 (out/s7-hde/SUMMARY.md): heuristic drift elimination of the headline's headings
# (``pdr.hde``, ``PdrConfig.hde``), not in ``METHODS`` (the comparison table stays as it was) and
# printed as its own block.  Its parameters are ``HdeConfig``'s defaults, chosen on the tune half
# (grid 90 / 45 deg x straight window 2-14 steps x straight threshold 4-24 deg x capture 8-30 deg x
# gain 0.05-1, (K, c) of the headline held fixed, the lowest tune mean error_pct: 45 deg, 6 steps,
# 16 deg, 8 deg, gain 1); (K, c) are then refitted on the tune half.
HDE_METHOD = "pendulum-turn-rv-hde"
# Noise floor of the metric (``waypoint_noise_bounds``, ``perfect_pdr_floor``): repetitions and seed.
NOISE_FLOOR_REPS = 200  # (also perfect_pdr_floor's default)
NOISE_FLOOR_SEED = 0


def trace_files(data_dir: str | Path) -> list[Path]:
    root = Path(data_dir)
    if (root / "indoor-location-competition-20").is_dir():
        root = root / "indoor-location-competition-20"
    return sorted(root.glob(TRACE_GLOB))


def tune_indices(n: int) -> np.ndarray:
    """Positions (in ``trace_files`` order) of the tuning half: the even ones."""
    return np.arange(0, n, 2)


@dataclass(frozen=True)
class _Walk:
    """One trace with a PDR run whose lengths can be recomputed for any K (L = clip(K x))."""

    name: str
    trace: object  # IndoorTrace
    run: object  # PdrResult
    feature: np.ndarray  # x per step (Weinberg root or pendulum chord)

    @property
    def wp_t(self) -> np.ndarray:
        return self.trace.waypoints.t_ns

    @property
    def wp_xy(self) -> np.ndarray:
        return self.trace.waypoints.p_m[:, :2]

    def distance_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.wp_xy, axis=0), axis=1)))

    def feature_sum(self) -> float:
        inside = (self.run.steps.t_ns > self.wp_t[0]) & (self.run.steps.t_ns <= self.wp_t[-1])
        return float(np.sum(self.feature[inside]))

    def track_xy(self, lengths_m: np.ndarray) -> np.ndarray:
        """(K + 1, 2) PDR positions at ``run.trajectory.t_ns`` (origin, then one row per step)."""
        from pdr.tracker import step_displacements

        return np.vstack([np.zeros((1, 2)), np.cumsum(step_displacements(lengths_m, self.run.log.heading_rad), axis=0)])

    def score(self, lengths_m: np.ndarray, waypoint_lag_s: float = 0.0) -> dict:
        """``score_trace`` of the track; ``waypoint_lag_s`` shifts every waypoint time (the tap) later by that much."""
        wp_t = self.wp_t + int(round(waypoint_lag_s * 1e9))
        figures = score_trace(self.run.trajectory.t_ns, self.track_xy(lengths_m), wp_t, self.wp_xy)
        figures["n_steps"] = int(len(self.run.steps))
        return figures


def rotation_vector_attitude(trace):
    """The phone's TYPE_ROTATION_VECTOR (R_enu_from_device) as a ``pdr.heading.Attitude``."""
    from pdr.heading import Attitude

    return Attitude(trace.rotation_t_ns, trace.rotation_q_wxyz)


def method_config(method: str):
    """The ``PdrConfig`` of a method (K is set per trace by ``evaluate_indoor_competition``)."""
    from pdr.config import PdrConfig, StepLengthConfig

    if method == HDE_METHOD:
        from dataclasses import replace

        from pdr.config import HdeConfig

        return replace(method_config(HEADLINE_METHOD), hde=HdeConfig(enabled=True))
    if method.startswith("pendulum") or method == "oracle-scale":
        delay = 0.0 if method == "pendulum-d0" else PENDULUM_HEADING_DELAY_S
        pca = method == "pendulum-turn-pca"
        return PdrConfig(length=StepLengthConfig(model="inverted-pendulum", leg_length_m=PENDULUM_LEG_LENGTH_M),
                         heading_delay_s=delay, heading_source="accel-pca" if pca else "attitude",
                         pca_window_steps=PCA_WINDOW_STEPS if pca else 2)
    if method == "weinberg-online":
        return PdrConfig(length=StepLengthConfig(reference_sigma_m=ONLINE_REFERENCE_SIGMA_M, k_sigma=ONLINE_K_SIGMA,
                                                 reference_sigma_fraction=ONLINE_REFERENCE_SIGMA_FRACTION))
    return PdrConfig()


def turn_lengths(walk: _Walk, k: float, coef_s_per_rad: float, config) -> np.ndarray:
    """L = clip(K x max(0, 1 - c |w|)) per step of a walk run with the pendulum model."""
    from pdr.length import inverted_pendulum_chord, rotation_factor

    steps = walk.run.steps
    x = inverted_pendulum_chord(steps.vertical_bounce_m, config.length.leg_length_m)
    return np.clip(k * x * rotation_factor(steps.rotation_rate_rad_s, coef_s_per_rad),
                   config.length.min_length_m, config.length.max_length_m)


def fit_turn_model(walks: list[_Walk], config, start: tuple[float, float] = TURN_START,
                   waypoint_lag_s: float = 0.0) -> tuple[float, float]:
    """(K, c) of ``turn_lengths`` minimising the mean error_pct over ``walks`` (pass the tune half only).

    Nelder-Mead (scipy) from ``start``; c is kept >= 0 by optimising over |c|.  ``waypoint_lag_s``
    as in ``_Walk.score``.
    """
    from scipy.optimize import minimize

    def cost(theta: np.ndarray) -> float:
        return float(np.mean([w.score(turn_lengths(w, theta[0], abs(theta[1]), config), waypoint_lag_s)["error_pct"]
                              for w in walks]))

    res = minimize(cost, np.asarray(start, dtype=float), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-4})
    return float(res.x[0]), float(abs(res.x[1]))


def read_magnetometer(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, (M, 3) uT) of a trace's TYPE_MAGNETIC_FIELD rows (Android's calibrated field, device frame)."""
    t, v = [], []
    with open(path, encoding="utf-8") as f:
        for line in f:
            cells = line.rstrip("\r\n").split("\t")
            if len(cells) >= 5 and cells[1] == "TYPE_MAGNETIC_FIELD":
                t.append(int(cells[0]))
                v.append([float(c) for c in cells[2:5]])
    return np.array(t, dtype=np.int64) * 1_000_000, np.array(v, dtype=float).reshape(-1, 3)


def mag_attitude(trace, config):
    """Gyro AHRS (``config.ahrs``) with the magnetometer-aided yaw of ``pdr.magnetic`` (method ``pendulum-turn-mag``)."""
    from pdr.config import MagHeadingConfig
    from pdr.heading import run_ahrs
    from pdr.magnetic import mag_aided_attitude

    imu = trace.imu
    ahrs = run_ahrs(imu.t_ns, imu.gyro_rad_s, imu.accel_m_s2, config.ahrs)
    mag_t, mag = read_magnetometer(trace.path)
    return mag_aided_attitude(ahrs, mag_t, mag, MagHeadingConfig(MAG_TIME_CONSTANT_S, MAG_MAX_NORM_DEVIATION_UT,
                                                                 MAG_MAX_DIP_DEVIATION_DEG))


def _walks(traces, names, config, heading: str) -> list[_Walk]:
    from pdr.length import step_length_feature
    from pdr.tracker import run_pdr

    out = []
    for name, tr in zip(names, traces):
        attitude = {"rotation-vector": rotation_vector_attitude, "magnetometer": lambda t: mag_attitude(t, config)}.get(
            heading, lambda t: None)(tr)
        run = run_pdr(tr.imu, np.zeros(2), 0.0, config, attitude=attitude)
        out.append(_Walk(name, tr, run, step_length_feature(run.steps, config.length)))
    return out


def _online_lengths(walk: _Walk, config) -> tuple[np.ndarray, float]:
    """Causal K per waypoint segment (see ``weinberg-online``); returns lengths and the final K."""
    from pdr.length import StepLengthModel

    model = StepLengthModel(config.length)
    steps = walk.run.steps
    k = np.full(len(steps), model.k)
    for j in range(len(walk.wp_t) - 1):
        k[steps.t_ns > walk.wp_t[j]] = model.k
        in_seg = (steps.t_ns > walk.wp_t[j]) & (steps.t_ns <= walk.wp_t[j + 1])
        model.update(float(np.linalg.norm(walk.wp_xy[j + 1] - walk.wp_xy[j])), steps.select(in_seg))
    c = config.length
    return np.clip(k * walk.feature, c.min_length_m, c.max_length_m), model.k


def _oracle_segment_lengths(walk: _Walk, lengths: np.ndarray) -> np.ndarray:
    out = lengths.copy()
    t = walk.run.steps.t_ns
    for j in range(len(walk.wp_t) - 1):
        in_seg = (t > walk.wp_t[j]) & (t <= walk.wp_t[j + 1])
        if in_seg.any():
            out[in_seg] = np.linalg.norm(walk.wp_xy[j + 1] - walk.wp_xy[j]) / in_seg.sum()
    return out


def _oracle_scale(walk: _Walk, lengths: np.ndarray) -> tuple[dict, float]:
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(lambda s: walk.score(s * lengths)["error_pct"], bounds=(0.3, 2.5), method="bounded",
                          options={"xatol": 1e-4})
    return walk.score(res.x * lengths), float(res.x)


def evaluate_indoor_competition(data_dir: str | Path, *, method: str = HEADLINE_METHOD, calibration: str | None = None,
                                config=None, fit_half: str = "tune", waypoint_lag_s: float = 0.0) -> dict:
    """PDR-only waypoint error (% of distance walked) per trace and the medians over traces.

    ``data_dir``: ../shared/data or ../shared/data/indoor-location-competition-20.  ``method``:
    one of ``METHODS`` (module docstring); ``calibration`` is the previous API (``"leave-one-out"``
    = ``weinberg-loo``, ``"oracle-segments"``, ``"default"`` = Weinberg with the default K).
    Returns ``{"traces": {name: figures}, "median_error_pct", "tune_median_error_pct",
    "test_median_error_pct", "k_per_trace", "method", "calibration", ...}``; every trace's figures
    carry ``split`` ("tune" or "test") and ``weinberg_k`` (the K used, whatever the model).
    ``fit_half="test"`` fits the turn methods' (K, c) on the TEST half instead (a cross-check of
    the model's form in the other direction, printed by ``main``; the headline is ``"tune"``).
    ``waypoint_lag_s``: every waypoint time shifted later by this much before scoring (and
    fitting): a constant lag between the tap and the sensor clock (session 6; 0 = the source's
    clock, the headline).
    """
    from datasets.importers.indoor_competition import read_indoor_competition
    from pdr.length import fit_k

    if calibration is not None:
        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {', '.join(CALIBRATIONS)}, got {calibration!r}")
        method = {"leave-one-out": "weinberg-loo", "default": "weinberg-default", "oracle-segments": "oracle-segments"}[calibration]
    if method not in METHODS + ("weinberg-default", HDE_METHOD):
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    config = config or method_config(method)
    files = trace_files(data_dir)
    if not files:
        raise FileNotFoundError(f"no traces matching {TRACE_GLOB} under {data_dir}")
    traces = [read_indoor_competition(f) for f in files]
    names = [f"{f.parts[-3]}/{f.stem}" for f in files]
    heading = "rotation-vector" if method in RV_METHODS + (HDE_METHOD,) else "magnetometer" if method == "pendulum-turn-mag" else "gyro"
    walks = _walks(traces, names, config, heading)
    n = len(walks)
    tune = np.zeros(n, dtype=bool)
    tune[tune_indices(n)] = True
    dists = np.array([w.distance_m() for w in walks])
    sums = np.array([w.feature_sum() for w in walks])
    c = config.length

    out: dict = {"traces": {}, "k_per_trace": {}, "method": method, "calibration": calibration or method}
    lengths_by_name: dict[str, np.ndarray] = {}
    turn = method in TURN_METHODS + (HDE_METHOD,)
    if turn:
        if fit_half not in ("tune", "test"):
            raise ValueError(f"fit_half must be 'tune' or 'test', got {fit_half!r}")
        fit_on = tune if fit_half == "tune" else ~tune
        k_turn, c_turn = fit_turn_model([w for w, t in zip(walks, fit_on) if t], config, waypoint_lag_s=waypoint_lag_s)
        out["fit_half"] = fit_half
        out["rotation_coef_s_per_rad"] = c_turn
    for i, walk in enumerate(walks):
        if method in ("weinberg-loo", "oracle-segments"):
            k = fit_k(dists[np.arange(n) != i], sums[np.arange(n) != i])
        elif method in ("weinberg-default", "weinberg-online"):
            k = c.weinberg_k
        else:  # the pendulum methods: K from the tune half only
            k = fit_k(dists[tune], sums[tune])
        lengths = np.clip(k * walk.feature, c.min_length_m, c.max_length_m)
        extra = {}
        if turn:
            k = k_turn
            lengths = turn_lengths(walk, k_turn, c_turn, config)
            extra["rotation_coef_s_per_rad"] = c_turn
        if method == "weinberg-online":
            lengths, k_final = _online_lengths(walk, config)
            extra["final_k"] = k_final
        elif method == "oracle-segments":
            lengths = _oracle_segment_lengths(walk, lengths)
        if method == "oracle-scale":
            figures, scale = _oracle_scale(walk, lengths)
            extra["oracle_scale"] = scale
            lengths = scale * lengths
        else:
            figures = walk.score(lengths, waypoint_lag_s)
        figures.update(extra)
        figures["weinberg_k"] = float(k)
        figures["split"] = "tune" if tune[i] else "test"
        if walk.run.hde is not None:
            figures["hde_grid_deg"] = float(np.degrees(walk.run.hde.grid_rad))
            figures["hde_concentration"] = walk.run.hde.concentration
            figures["hde_snapped_fraction"] = float(np.mean(walk.run.hde.snapped)) if len(walk.run.hde.snapped) else 0.0
        out["traces"][walk.name] = figures
        out["k_per_trace"][walk.name] = float(k)
        lengths_by_name[walk.name] = lengths
    f_all = list(out["traces"].values())
    pct = np.array([f["error_pct"] for f in f_all])
    out["median_error_pct"] = float(np.median(pct))
    out["tune_median_error_pct"] = float(np.median(pct[tune]))
    out["test_median_error_pct"] = float(np.median(pct[~tune]))
    out["mean_error_pct"] = float(np.mean(pct))
    out["max_error_pct"] = float(np.max(pct))
    out["median_error_pct_of_pdr_distance"] = float(np.median([f["error_pct_of_pdr_distance"] for f in f_all]))
    out["median_final_error_pct"] = float(np.median([f["final_error_pct"] for f in f_all]))
    out["waypoint_lag_s"] = float(waypoint_lag_s)
    out["segment_residuals_m"] = {w.name: segment_residuals(w.run.trajectory.t_ns, w.track_xy(lengths_by_name[w.name]), w.wp_t, w.wp_xy)
                                  for w in walks}
    out["waypoints_xy"] = {w.name: w.wp_xy for w in walks}
    return out


def format_report(result: dict) -> str:
    method = result["method"]
    title = f"PDR-only, mean waypoint error after 2-D rigid alignment, % of surveyed distance (method: {method})"
    if method in DIAGNOSTICS:
        title += "  [uses the waypoints: not a PDR-only result]"
    if method in TURN_METHODS + (HDE_METHOD,):
        title += f"  [K {result['traces'][next(iter(result['traces']))]['weinberg_k']:.3f}, turn term c {result['rotation_coef_s_per_rad']:.3f} s/rad, both from the {result['fit_half']} half]"
    lines = [title,
             f"{'trace':34s} {'split':5s} {'dist_m':>7s} {'pdr_m':>6s} {'wp':>3s} {'steps':>5s} {'K':>6s} {'mean_m':>7s} {'max_m':>7s} {'err_%':>6s} {'%pdr':>6s}"]
    for name, f in result["traces"].items():
        lines.append(f"{name:34s} {f['split']:5s} {f['distance_m']:7.1f} {f['pdr_distance_m']:6.1f} {f['n_waypoints']:3d} {f['n_steps']:5d} "
                     f"{f['weinberg_k']:6.3f} {f['mean_error_m']:7.2f} {f['max_error_m']:7.2f} {f['error_pct']:6.2f} {f['error_pct_of_pdr_distance']:6.2f}")
    lines.append(f"median error: {result['median_error_pct']:.2f} %  (tune half {result['tune_median_error_pct']:.2f} %, "
                 f"test half {result['test_median_error_pct']:.2f} %; mean {result['mean_error_pct']:.2f} %, worst {result['max_error_pct']:.2f} %; "
                 f"median of the final waypoint's error: {result['median_final_error_pct']:.2f} %; "
                 f"median with the PDR track length as distance: {result['median_error_pct_of_pdr_distance']:.2f} %)")
    return "\n".join(lines)


def format_comparison(results: dict[str, dict]) -> str:
    """One row per trace, one column per method (error_pct), then the medians."""
    methods = list(results)
    first = results[methods[0]]
    head = f"{'trace':34s} {'split':5s} " + " ".join(f"{m:>16s}" for m in methods)
    lines = [f"Per-walk error_pct by method (session 1 = weinberg-loo, session 2 = pendulum, session 3 = {HEADLINE_METHOD}, "
             "session 4 = pendulum-turn-pca and pendulum-turn-mag, not better on the tune half)", head]
    for name in first["traces"]:
        lines.append(f"{name:34s} {first['traces'][name]['split']:5s} " + " ".join(f"{results[m]['traces'][name]['error_pct']:16.2f}" for m in methods))
    for key, label in (("median_error_pct", "median (all 15)"), ("tune_median_error_pct", "median (tune 8)"),
                       ("test_median_error_pct", "median (test 7)")):
        lines.append(f"{label:40s} " + " ".join(f"{results[m][key]:16.2f}" for m in methods))
    return "\n".join(lines)


def format_cross_check(fit_tune: dict, fit_test: dict, baseline: dict) -> str:
    """The headline's turn model fitted on either half, each scored on the other (means and medians of error_pct)."""
    def halves(result: dict) -> tuple[np.ndarray, np.ndarray]:
        pct = np.array([f["error_pct"] for f in result["traces"].values()])
        split = np.array([f["split"] for f in result["traces"].values()])
        return pct[split == "tune"], pct[split == "test"]

    lines = [f"Cross-check of {fit_tune['method']}: (K, c) fitted on one half, scored on the other (mean / median error_pct)"]
    for label, result, held in (("fitted on tune", fit_tune, 1), ("fitted on test", fit_test, 0)):
        pct = halves(result)
        base = halves(baseline)[held]
        lines.append(f"  {label}: K {result['traces'][next(iter(result['traces']))]['weinberg_k']:.3f}, c {result['rotation_coef_s_per_rad']:.3f} s/rad; "
                     f"held-out {'test' if held else 'tune'} half {pct[held].mean():.2f} / {np.median(pct[held]):.2f} % "
                     f"(pendulum, K from the tune half: {base.mean():.2f} / {np.median(base):.2f} %); all 15: median {np.median(np.concatenate(pct)):.2f} %")
    return "\n".join(lines)


def _halves(result: dict) -> tuple[np.ndarray, np.ndarray]:
    pct = np.array([f["error_pct"] for f in result["traces"].values()])
    split = np.array([f["split"] for f in result["traces"].values()])
    return pct[split == "tune"], pct[split == "test"]


def noise_floor(result: dict, seed: int = NOISE_FLOOR_SEED, reps: int = NOISE_FLOOR_REPS) -> dict:
    """``waypoint_noise_bounds`` of a result's segment residuals and ``perfect_pdr_floor`` at both bounds."""
    bounds = waypoint_noise_bounds(result["segment_residuals_m"].values())
    tune = np.array([f["split"] == "tune" for f in result["traces"].values()])
    rng = np.random.default_rng(seed)
    wps = list(result["waypoints_xy"].values())
    return {"bounds": bounds, "floor_lower": perfect_pdr_floor(wps, bounds["lower_m"], rng, reps, tune),
            "floor_upper": perfect_pdr_floor(wps, bounds["upper_m"], rng, reps, tune)}


def format_noise_floor(result: dict, floor: dict) -> str:
    """What a perfect PDR would score on these waypoints (``noise_floor``)."""
    b = floor["bounds"]
    lines = [f"Noise floor of the metric ({result['method']}'s {b['n_segments']} segment residuals r_j = aligned PDR "
             f"displacement - waypoint chord, {b['n_pairs']} consecutive pairs):",
             f"  mean r_j.r_j+1 {b['mean_lag1_product_m2']:+.3f} m^2, mean |r_j|^2 {b['mean_square_m2']:.3f} m^2 -> waypoint error "
             f"sigma between {b['lower_m']:.2f} m (iid waypoint errors, uncorrelated PDR segment errors) and "
             f"{b['upper_m']:.2f} m (every residual on the waypoints), per axis"]
    for key, label in (("floor_lower", "lower"), ("floor_upper", "upper")):
        f = floor[key]
        lines.append(f"  a perfect PDR with sigma {f['sigma_m']:.2f} m ({label}): median {f['all_median_pct']:.2f} % "
                     f"(5-95 % {f['all_median_p5_pct']:.2f}-{f['all_median_p95_pct']:.2f}; tune half {f['tune_median_pct']:.2f} %, "
                     f"test half {f['test_median_pct']:.2f} %), {NOISE_FLOOR_REPS} seeded draws")
    return "\n".join(lines)


def format_lag(lagged: dict, baseline: dict) -> str:
    """The headline with the waypoint times shifted by ``WAYPOINT_LAG_S`` (the tune half's choice) beside the headline."""
    lt, ls = _halves(lagged)
    bt, bs = _halves(baseline)
    return (f"Waypoint lag {lagged['waypoint_lag_s']:+.1f} s (the tune half's choice, (K, c) refitted: K "
            f"{lagged['traces'][next(iter(lagged['traces']))]['weinberg_k']:.3f}, c {lagged['rotation_coef_s_per_rad']:.3f} s/rad): "
            f"median {lagged['median_error_pct']:.2f} % (tune half {lagged['tune_median_error_pct']:.2f} %, test half "
            f"{lagged['test_median_error_pct']:.2f} %); means tune {lt.mean():.2f} / test {ls.mean():.2f} % against "
            f"{bt.mean():.2f} / {bs.mean():.2f} % without the lag: worse held out, not used")


def format_hde(hde: dict, baseline: dict) -> str:
    """The headline with heuristic drift elimination (``HDE_METHOD``) beside the headline, per trace and by half."""
    ht, hs = _halves(hde)
    bt, bs = _halves(baseline)
    first = hde["traces"][next(iter(hde["traces"]))]
    lines = [f"Heuristic drift elimination ({HDE_METHOD}: iHDE on the {HEADLINE_METHOD} headings, pdr.hde with HdeConfig's "
             f"defaults from the tune half; (K, c) refitted on the tune half: K {first['weinberg_k']:.3f}, c "
             f"{hde['rotation_coef_s_per_rad']:.3f} s/rad)",
             f"{'trace':34s} {'split':5s} {'grid_deg':>8s} {'R':>5s} {'snap':>5s} {'err_%':>6s} {'headline':>8s}"]
    for name, f in hde["traces"].items():
        lines.append(f"{name:34s} {f['split']:5s} {f['hde_grid_deg']:8.1f} {f['hde_concentration']:5.2f} {f['hde_snapped_fraction']:5.2f} "
                     f"{f['error_pct']:6.2f} {baseline['traces'][name]['error_pct']:8.2f}")
    verdict = ("better on the tune half and not worse held out" if ht.mean() < bt.mean() and hs.mean() <= bs.mean()
               and hde["test_median_error_pct"] <= baseline["test_median_error_pct"] else "not better held out: not the headline")
    lines.append(f"median {hde['median_error_pct']:.2f} % (tune half {hde['tune_median_error_pct']:.2f} %, test half "
                 f"{hde['test_median_error_pct']:.2f} %); means tune {ht.mean():.2f} / test {hs.mean():.2f} % against "
                 f"{bt.mean():.2f} / {bs.mean():.2f} % for the headline (medians {baseline['median_error_pct']:.2f} / "
                 f"{baseline['tune_median_error_pct']:.2f} / {baseline['test_median_error_pct']:.2f} %): {verdict}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from tools.blas import limit_blas_threads

    limit_blas_threads()  # numpy is loaded: threadpoolctl limits its BLAS (tools/blas.py)
    argv = sys.argv[1:] if argv is None else argv
    default = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    data_dir = Path(argv[0]) if argv else default
    results = {m: evaluate_indoor_competition(data_dir, method=m) for m in METHODS}
    for m in ("weinberg-loo", "pendulum", HEADLINE_METHOD):
        print(format_report(results[m]))
        print()
    print(format_comparison(results))
    print()
    print(format_cross_check(results[HEADLINE_METHOD], evaluate_indoor_competition(data_dir, method=HEADLINE_METHOD, fit_half="test"),
                             results["pendulum"]))
    print()
    print(format_lag(evaluate_indoor_competition(data_dir, method=HEADLINE_METHOD, waypoint_lag_s=WAYPOINT_LAG_S),
                     results[HEADLINE_METHOD]))
    print(format_noise_floor(results[HEADLINE_METHOD], noise_floor(results[HEADLINE_METHOD])))
    print()
    print(format_hde(evaluate_indoor_competition(data_dir, method=HDE_METHOD), results[HEADLINE_METHOD]))
    return 0


if __name__ == "__main__":
    from datasets.errors import run_main

    raise SystemExit(run_main(main, "python -m tools.real_pdr_eval"))
