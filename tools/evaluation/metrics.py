"""Trajectory error metrics against ground truth (issue 6, "Evaluation"): pure maths, no I/O.

Association (which estimate is compared with which truth)
    * Dense truth (``mav0/state_groundtruth_estimate0``, or any ``Trajectory`` given as truth):
      the truth is interpolated at each estimate time -- linearly for the position, by slerp for
      the attitude (geodesic, R(t) = R_0 Exp(f Log(R_0^T R_1)), Sola 2017 eq. 59).  Estimates
      outside the truth's time span [t_first, t_last] are not scored.
    * Sparse, position-only truth (``mav0/waypoints0``): the ESTIMATE is interpolated linearly at
      each waypoint time inside the estimate's time span [first, last estimate]; waypoints
      outside it are not scored.  The interpolation also bridges the estimator's own gaps (a
      step-based PDR emits nothing while the surveyor stands still to tap a waypoint); the
      coverage figure reports those gaps.  No attitude block.

Errors are estimate minus truth.  Per axis x, y, z; horizontal = |(ex, ey)|; 3-D = |e|.
Attitude (CONVENTIONS.md "Rotations"): yaw, pitch, roll from R_world_from_body = Rz(yaw)
Rx(pitch) Ry(roll) (scipy intrinsic "ZXY"), per-angle error wrap(est - true) in (-180, 180]
degrees, and the total angle |Log(R_true^T R_est)| in degrees.

Statistics of the absolute errors: p50 and p90 (numpy's default linear percentile,
CONVENTIONS.md "Percentiles"), rmse = sqrt(mean(e^2)), max.

APE RMSE: sqrt(mean |p_est - p_true|^2) over the scored pairs, no alignment by default (the room
frame is absolute) -- what ``evo_ape tum GT EST --pose_relation trans_part`` prints as rmse (no
``-a``).

Alignment (``EvalConfig.align``, `refrec evaluate --align`): ``"none"`` (default) or ``"se2"``:
each estimator is first moved by the 2-D rigid transform (a rotation about z and a horizontal
translation; Umeyama 1991 without scale, ``pdr.waypoint_score.rigid_align_2d``) that fits its
scored horizontal positions to the truth's in least squares, then scored again.  For a track
whose frame is not the room's: PDR-only from an unknown start heading, a phone walk against a
floor plan (issue 4's "after a 2-D rigid alignment").  The whole trajectory is moved (positions,
attitudes, covariances); the entry's ``alignment`` key gives the transform.

Distance-normalised error (optional key ``horizontal_error_pct_of_distance``, with an alignment
only, so the default document keeps issue 6's shape): 100 x the mean horizontal error over the
scored pairs / the truth's path length over them (the sum of the chords between successive
scored truth positions; for waypoints the surveyed distance, issue 4's PDR figure).  Omitted
when the truth does not move.

RPE in metres per metre travelled: let s_k be the true path length up to scored pair k (sum of
|p_true_{m+1} - p_true_m| over the scored pairs in time order).  For every k let j(k) be the
first later pair with s_j - s_k >= ``rpe_delta_m``; the pair's drift is
e_k = |(p_est_j - p_est_k) - (p_true_j - p_true_k)| over d_k = s_j - s_k, and
rpe_m_per_m = mean_k(e_k / d_k).  A constant offset gives 0; an estimate scaled by (1 + c)
along a straight walk gives c.  Position only (world-frame displacements), so it is defined
for position-only estimators too.

Coverage: let T = [t_first, t_last] of the truth and tau the median of the estimator's
successive time differences.  Each interval between two successive estimates that are at most
``gap_factor`` x tau apart (2 by default) counts as covered; coverage = |union of covered
intervals intersected with T| / |T|, in [0, 1].  An estimator timed exactly like a gap-free
truth has coverage 1; one with fewer than two estimates has coverage 0.

Consistency (optional key ``nees_horizontal`` = {"mean", "median", "inside_95"}, beyond the
issue's shape): present for an estimator whose trajectory claims a position covariance
(``Trajectory.cov_p``: from a RUN.mcap; TUM files carry none): the horizontal NEES at the
scored pairs, see ``horizontal_nees``.

Rules instead of NaN (metrics.json never holds NaN):
    * an estimator with no scored pair raises ``EvaluationError`` (a run whose estimator
      produced nothing usable is broken; a silent omission would hide it in the comparison).
      ``refrec evaluate`` asks instead to skip it (``skip_unscorable``): it is then absent from
      metrics.json, named with its reason on the terminal and in report.html;
    * truth with fewer than two samples, or a zero time span, raises ``EvaluationError``;
    * waypoints whose z is unknown (empty p_z, NaN) are scored horizontally only: "z" and "3d"
      use the pairs with a known z; when no scored pair has one, "z" and "3d" are omitted and
      ``ape_rmse_m`` is the horizontal RMSE (evo: ``--project_to_plane xy``);
    * ``rpe_m_per_m`` is omitted when the truth travels less than ``rpe_delta_m`` over the scored
      pairs (no pair to compare);
    * ``attitude_deg`` is omitted for position-only estimators and position-only truth.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from datasets.errors import ConfigError, RefrecError
from datasets.frames import wrap_angle_deg
from datasets.records import GroundTruth, Recording, Trajectory, Waypoints

POSITION_KEYS = ("x", "y", "z", "horizontal", "3d")
ATTITUDE_KEYS = ("yaw", "pitch", "roll", "total")
STAT_KEYS = ("p50", "p90", "rmse", "max")
ALIGNMENTS = ("none", "se2")


PREFERRED_ORDER = ("fused", "vlp", "pdr")  # estimators in reports: these first, then alphabetical


def estimator_order(names) -> list[str]:
    names = list(names)
    return [n for n in PREFERRED_ORDER if n in names] + sorted(n for n in names if n not in PREFERRED_ORDER)


class EvaluationError(RefrecError):
    """A metric cannot be computed from the given truth and estimates."""


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings.

    gap_factor: a step between successive estimates longer than this many median periods is a
        gap for the coverage figure, dimensionless, > 1.
    rpe_delta_m: travelled distance over which the RPE compares displacements, metres, > 0.
    """

    gap_factor: float = 2.0
    rpe_delta_m: float = 1.0
    align: str = "none"  # "none" or "se2" (module docstring, "Alignment")

    def __post_init__(self) -> None:
        if self.align not in ALIGNMENTS:
            raise ConfigError(f"align must be one of {', '.join(ALIGNMENTS)}, got {self.align!r}")
        if not np.isfinite(self.gap_factor) or self.gap_factor <= 1.0:
            raise ConfigError(f"gap_factor must be > 1, got {self.gap_factor}")
        if not np.isfinite(self.rpe_delta_m) or self.rpe_delta_m <= 0.0:
            raise ConfigError(f"rpe_delta_m must be > 0 m, got {self.rpe_delta_m}")


@dataclass(frozen=True)
class Truth:
    """Reference trajectory. ``sparse`` (waypoints) switches the association direction."""

    name: str
    t_ns: np.ndarray  # (N,) int64
    p_m: np.ndarray  # (N, 3), z may be NaN for sparse truth
    q_wxyz: np.ndarray | None = None  # (N, 4) R_world_from_body, None = position only
    sparse: bool = False

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass(frozen=True)
class Stats:
    p50: float
    p90: float
    rmse: float
    max: float

    def as_dict(self) -> dict[str, float]:
        return {"p50": self.p50, "p90": self.p90, "rmse": self.rmse, "max": self.max}


@dataclass(frozen=True)
class Association:
    """Scored pairs of one estimator, in time order."""

    t_ns: np.ndarray  # (M,) times of the pairs
    p_true_m: np.ndarray  # (M, 3)
    p_est_m: np.ndarray  # (M, 3)
    R_true: np.ndarray | None  # (M, 3, 3) R_world_from_body, None without attitude
    R_est: np.ndarray | None
    cov_p: np.ndarray | None  # (M, 3, 3) estimate position covariance where known


@dataclass(frozen=True)
class EstimatorErrors:
    """Per-pair errors of one estimator (inputs of the plots)."""

    name: str
    assoc: Association
    err_p_m: np.ndarray  # (M, 3) signed estimate - truth, NaN in z where truth z is unknown
    err_ypr_deg: np.ndarray | None  # (M, 3) wrapped yaw, pitch, roll errors
    err_total_deg: np.ndarray | None  # (M,)
    alignment: dict | None = None  # {"method", "yaw_deg", "translation_m"} when aligned

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self.err_p_m[:, 0], self.err_p_m[:, 1])

    @property
    def norm_3d_m(self) -> np.ndarray:
        return np.linalg.norm(self.err_p_m, axis=1)


@dataclass(frozen=True)
class RunEvaluation:
    metrics: dict[str, Any]  # the metrics.json document
    errors: dict[str, EstimatorErrors]
    truth: Truth
    skipped: dict[str, str] = field(default_factory=dict)  # estimator -> why it was not scored
    aligned: dict[str, Trajectory] = field(default_factory=dict)  # the moved trajectories (align != "none")


# --------------------------------------------------------------------------------------------
# small kernels


def error_stats(errors: np.ndarray) -> Stats:
    """p50, p90 (numpy linear percentile), rmse and max of |errors|; errors must be finite."""
    a = np.abs(np.asarray(errors, dtype=float).ravel())
    if a.size == 0:
        raise EvaluationError("no errors to summarise")
    if not np.all(np.isfinite(a)):
        raise EvaluationError("non-finite error value")
    p50, p90 = np.percentile(a, [50.0, 90.0])
    return Stats(float(p50), float(p90), float(np.sqrt(np.mean(a**2))), float(a.max()))


def _rotations(q_wxyz: np.ndarray) -> Rotation:
    q = np.asarray(q_wxyz, dtype=float)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy is scalar-last


def _bracket(t_ref: np.ndarray, t_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower index i (t_ref[i] <= t < t_ref[i+1], last segment at the end) and fraction in [0, 1].

    Integer nanosecond differences keep full precision before the division.
    """
    i = np.clip(np.searchsorted(t_ref, t_query, side="right") - 1, 0, len(t_ref) - 2)
    num = (t_query - t_ref[i]).astype(np.float64)
    den = (t_ref[i + 1] - t_ref[i]).astype(np.float64)
    return i, num / den


def interpolate_positions(t_ref: np.ndarray, p_ref: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, 3) positions at times inside [t_ref[0], t_ref[-1]]."""
    i, f = _bracket(t_ref, t_query)
    return p_ref[i] + f[:, None] * (p_ref[i + 1] - p_ref[i])


def interpolate_rotations(t_ref: np.ndarray, q_wxyz: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Slerp of R_world_from_body at times inside the span: R_i Exp(f Log(R_i^T R_{i+1}))."""
    i, f = _bracket(t_ref, t_query)
    rot = _rotations(q_wxyz)
    r0, r1 = rot[i], rot[i + 1]
    step = (r0.inv() * r1).as_rotvec()
    return (r0 * Rotation.from_rotvec(f[:, None] * step)).as_matrix()


def attitude_errors_deg(R_true: np.ndarray, R_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) wrapped yaw/pitch/roll errors (ZXY, CONVENTIONS.md) and (M,) |Log(R_true^T R_est)|."""
    r_true, r_est = Rotation.from_matrix(R_true), Rotation.from_matrix(R_est)
    ypr_true = np.degrees(r_true.as_euler("ZXY"))
    ypr_est = np.degrees(r_est.as_euler("ZXY"))
    total = np.degrees(np.linalg.norm((r_true.inv() * r_est).as_rotvec(), axis=1))
    return wrap_angle_deg(ypr_est - ypr_true), total


def median_period_ns(t_ns: np.ndarray) -> float | None:
    """Median of successive time differences; None for fewer than two samples."""
    if len(t_ns) < 2:
        return None
    return float(np.median(np.diff(np.asarray(t_ns, dtype=np.int64))))


def coverage(t_est_ns: np.ndarray, t_first_ns: int, t_last_ns: int, gap_factor: float = 2.0) -> float:
    """Fraction of [t_first, t_last] covered by gap-free estimate intervals (module docstring)."""
    if t_last_ns <= t_first_ns:
        raise EvaluationError("the truth's time span is empty")
    t = np.asarray(t_est_ns, dtype=np.int64)
    tau = median_period_ns(t)
    if tau is None:
        return 0.0
    a, b = t[:-1], t[1:]
    ok = (b - a) <= gap_factor * tau
    lo = np.clip(a[ok], t_first_ns, t_last_ns)
    hi = np.clip(b[ok], t_first_ns, t_last_ns)
    # Successive intervals share only end points, so their clipped lengths add up exactly.
    covered = float(np.sum(hi - lo))
    return min(1.0, covered / float(t_last_ns - t_first_ns))


def rpe_m_per_m(p_true_m: np.ndarray, p_est_m: np.ndarray, delta_m: float = 1.0) -> float | None:
    """Mean drift per metre travelled over ``delta_m`` segments (module docstring); None if none."""
    p_true = np.asarray(p_true_m, dtype=float)
    p_est = np.asarray(p_est_m, dtype=float)
    if len(p_true) < 2:
        return None
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_true, axis=0), axis=1))])
    k = np.arange(len(s))
    j = np.searchsorted(s, s + delta_m, side="left")
    valid = j < len(s)
    if not np.any(valid):
        return None
    k, j = k[valid], j[valid]
    drift = np.linalg.norm((p_est[j] - p_est[k]) - (p_true[j] - p_true[k]), axis=1)
    return float(np.mean(drift / (s[j] - s[k])))


# --------------------------------------------------------------------------------------------
# truth and association


def truth_from(source: Any, name: str | None = None) -> Truth:
    """Truth from a Recording (or a Recording-like object with ``groundtruth`` / ``waypoints``
    attributes, e.g. a RUN.mcap's log; ground truth preferred), GroundTruth, Waypoints,
    Trajectory (dense, position-only when ``q_wxyz`` is None) or Truth.

    Raises EvaluationError when there is none, it is too short or it is not finite.
    """
    if isinstance(source, Truth):
        truth = source
    elif isinstance(source, Recording):
        if source.groundtruth is not None:
            truth = truth_from(source.groundtruth, name)
        elif source.waypoints is not None:
            truth = truth_from(source.waypoints, name)
        else:
            where = "" if source.path is None else f"{source.path}: "
            raise EvaluationError(f"{where}recording has no ground truth (state_groundtruth_estimate0 or waypoints0)")
    elif not isinstance(source, (GroundTruth, Waypoints, Trajectory)) and (
            getattr(source, "groundtruth", None) is not None or getattr(source, "waypoints", None) is not None):
        # Recording-like (e.g. the RunLog of tools.logs.mcap_io): ground truth preferred.
        gt = getattr(source, "groundtruth", None)
        truth = truth_from(gt if gt is not None else source.waypoints, name)
    elif isinstance(source, GroundTruth):
        truth = Truth(name or "groundtruth", source.t_ns, source.p_m, source.q_wxyz, sparse=False)
    elif isinstance(source, Waypoints):
        truth = Truth(name or "waypoints0", source.t_ns, source.p_m, None, sparse=True)
    elif isinstance(source, Trajectory):
        truth = Truth(name or source.name, source.t_ns, source.p_m, source.q_wxyz, sparse=False)
    else:
        raise EvaluationError(f"cannot use a {type(source).__name__} as ground truth")
    t = np.asarray(truth.t_ns, dtype=np.int64)
    if len(t) < 2 or t[-1] <= t[0]:
        raise EvaluationError(f"truth {truth.name!r} needs at least two samples spanning a time > 0")
    if np.any(np.diff(t) <= 0):
        raise EvaluationError(f"truth {truth.name!r} timestamps do not increase")
    p = np.asarray(truth.p_m, dtype=float)
    if not np.all(np.isfinite(p[:, :2])) or (not truth.sparse and not np.all(np.isfinite(p))):
        raise EvaluationError(f"truth {truth.name!r} has non-finite positions")
    q = None if truth.q_wxyz is None else np.asarray(truth.q_wxyz, dtype=float)
    return Truth(truth.name, t, p, q, truth.sparse)


def associate(truth: Truth, traj: Trajectory) -> Association:
    """Scored pairs of ``traj`` against ``truth`` (module docstring, "Association")."""
    t_est = np.asarray(traj.t_ns, dtype=np.int64)
    p_est = np.asarray(traj.p_m, dtype=float).reshape(-1, 3)
    if len(t_est) and np.any(np.diff(t_est) <= 0):
        raise EvaluationError(f"estimator {traj.name!r}: timestamps do not increase")
    if not np.all(np.isfinite(p_est)):
        raise EvaluationError(f"estimator {traj.name!r}: non-finite positions")
    if traj.q_wxyz is not None and not np.all(np.isfinite(traj.q_wxyz)):
        raise EvaluationError(f"estimator {traj.name!r}: non-finite quaternions")
    with_attitude = traj.q_wxyz is not None and truth.q_wxyz is not None and not truth.sparse
    if truth.sparse:
        if len(t_est) < 2:
            raise EvaluationError(f"estimator {traj.name!r}: needs two estimates to interpolate at waypoints")
        inside = (truth.t_ns >= t_est[0]) & (truth.t_ns <= t_est[-1])
        t_q = truth.t_ns[inside]
        p_true = truth.p_m[inside]
        p_at = interpolate_positions(t_est, p_est, t_q) if len(t_q) else np.zeros((0, 3))
        return Association(t_q, p_true, p_at, None, None, None)
    keep = (t_est >= truth.t_ns[0]) & (t_est <= truth.t_ns[-1])
    t_q = t_est[keep]
    p_true = interpolate_positions(truth.t_ns, truth.p_m, t_q) if len(t_q) else np.zeros((0, 3))
    R_true = R_est = None
    if with_attitude and len(t_q):
        R_true = interpolate_rotations(truth.t_ns, truth.q_wxyz, t_q)
        R_est = _rotations(np.asarray(traj.q_wxyz)[keep]).as_matrix()
    cov = None if traj.cov_p is None else np.asarray(traj.cov_p, dtype=float)[keep]
    return Association(t_q, p_true, p_est[keep], R_true, R_est, cov)


def transform_trajectory(traj: Trajectory, R_xy: np.ndarray, t_xy: np.ndarray) -> Trajectory:
    """``traj`` moved by the horizontal rigid transform p -> R p + t (R 2 x 2 rotation about z):
    positions, attitudes (R_world_from_body -> Rz R_world_from_body) and covariances."""
    from dataclasses import replace

    Rz = np.eye(3)
    Rz[:2, :2] = np.asarray(R_xy, dtype=float)
    p = np.asarray(traj.p_m, dtype=float) @ Rz.T
    p[:, :2] += np.asarray(t_xy, dtype=float)
    q = None
    if traj.q_wxyz is not None:
        rot = Rotation.from_matrix(Rz) * _rotations(traj.q_wxyz)
        q = rot.as_quat()[:, [3, 0, 1, 2]]
    cov = None if traj.cov_p is None else Rz @ np.asarray(traj.cov_p, dtype=float) @ Rz.T
    return replace(traj, p_m=p, q_wxyz=q, cov_p=cov)


def align_se2(truth: Truth, traj: Trajectory) -> tuple[Trajectory, dict]:
    """(``traj`` moved by the 2-D rigid transform that best fits its scored horizontal positions
    to the truth's, the transform as {"method", "yaw_deg", "translation_m"})."""
    from pdr.waypoint_score import rigid_align_2d

    assoc = associate(truth, traj)
    if len(assoc.t_ns) < 2:
        raise EvaluationError(f"estimator {traj.name!r}: needs two scored pairs to align, has {len(assoc.t_ns)}")
    R, t = rigid_align_2d(assoc.p_est_m[:, :2], assoc.p_true_m[:, :2])
    info = {"method": "se2", "yaw_deg": float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))),
            "translation_m": [float(t[0]), float(t[1])]}
    return transform_trajectory(traj, R, t), info


def estimator_errors(truth: Truth, traj: Trajectory, alignment: dict | None = None) -> EstimatorErrors:
    """Per-pair errors of ``traj`` (already moved when ``alignment`` names the transform)."""
    assoc = associate(truth, traj)
    if len(assoc.t_ns) == 0:
        span = f"[{truth.t_ns[0] / 1e9:.3f}, {truth.t_ns[-1] / 1e9:.3f}] s"
        raise EvaluationError(f"estimator {traj.name!r}: no estimate can be scored inside the truth's span {span}")
    err = assoc.p_est_m - assoc.p_true_m
    ypr = total = None
    if assoc.R_true is not None:
        ypr, total = attitude_errors_deg(assoc.R_true, assoc.R_est)
    return EstimatorErrors(traj.name, assoc, err, ypr, total, alignment)


def estimator_metrics(errors: EstimatorErrors, t_est_ns: np.ndarray, truth: Truth, cfg: EvalConfig) -> dict[str, Any]:
    """One ``estimators[NAME]`` entry of metrics.json (key order fixed)."""
    e = errors.err_p_m
    known_z = np.isfinite(e[:, 2])
    position = {"x": error_stats(e[:, 0]).as_dict(), "y": error_stats(e[:, 1]).as_dict()}
    if np.any(known_z):
        position["z"] = error_stats(e[known_z, 2]).as_dict()
    horizontal = errors.horizontal_m
    position["horizontal"] = error_stats(horizontal).as_dict()
    if np.any(known_z):
        position["3d"] = error_stats(errors.norm_3d_m[known_z]).as_dict()
        ape = position["3d"]["rmse"]
    else:
        ape = position["horizontal"]["rmse"]
    out: dict[str, Any] = {
        "count": int(len(e)),
        "coverage": coverage(t_est_ns, int(truth.t_ns[0]), int(truth.t_ns[-1]), cfg.gap_factor),
        "position_m": position,
    }
    if errors.err_ypr_deg is not None:
        ypr = errors.err_ypr_deg
        out["attitude_deg"] = {
            "yaw": error_stats(ypr[:, 0]).as_dict(),
            "pitch": error_stats(ypr[:, 1]).as_dict(),
            "roll": error_stats(ypr[:, 2]).as_dict(),
            "total": error_stats(errors.err_total_deg).as_dict(),
        }
    out["ape_rmse_m"] = float(ape)
    if np.any(known_z):
        rpe = rpe_m_per_m(errors.assoc.p_true_m[known_z], errors.assoc.p_est_m[known_z], cfg.rpe_delta_m)
    else:
        rpe = rpe_m_per_m(errors.assoc.p_true_m[:, :2], errors.assoc.p_est_m[:, :2], cfg.rpe_delta_m)
    if rpe is not None:
        out["rpe_m_per_m"] = rpe
    pct = error_pct_of_distance(errors) if errors.alignment is not None else None
    if pct is not None:  # with an alignment only: the default document keeps issue 6's shape
        out["horizontal_error_pct_of_distance"] = pct
    nees = horizontal_nees(errors)
    if nees is not None:
        out["nees_horizontal"] = nees
    if errors.alignment is not None:
        out["alignment"] = dict(errors.alignment)
    return out


def error_pct_of_distance(errors: EstimatorErrors) -> float | None:
    """100 x mean horizontal error / the truth's horizontal path length over the scored pairs
    (module docstring); None when the truth does not move."""
    p = errors.assoc.p_true_m[:, :2]
    distance = float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0
    if distance <= 0.0:
        return None
    return 100.0 * float(np.mean(errors.horizontal_m)) / distance


def horizontal_nees(errors: EstimatorErrors, probability: float = 0.95) -> dict[str, float] | None:
    """Consistency of an estimator that claims a position covariance (optional metrics.json
    key ``nees_horizontal``): the NEES e^T P_xy^-1 e of the horizontal error at the scored
    pairs (2 dof: mean 2 when the covariance is right, below when it is conservative), its
    median and the fraction of pairs inside the two-sided ``probability`` chi-square(2)
    interval.  Pairs without a finite positive-definite covariance are left out; None when
    none is left."""
    cov = errors.assoc.cov_p
    if cov is None:
        return None
    C = np.asarray(cov, dtype=float)[:, :2, :2]
    ok = np.all(np.isfinite(C.reshape(len(C), 4)), axis=1)
    det = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
    ok &= (C[:, 0, 0] > 0) & (det > 0)
    if not np.any(ok):
        return None
    from scipy.stats import chi2

    e, C, det = errors.err_p_m[ok, :2], C[ok], det[ok]
    # closed-form 2x2 inverse: e^T C^-1 e = (c11 ex^2 - (c01 + c10) ex ey + c00 ey^2) / det
    n = (C[:, 1, 1] * e[:, 0] ** 2 - (C[:, 0, 1] + C[:, 1, 0]) * e[:, 0] * e[:, 1]
         + C[:, 0, 0] * e[:, 1] ** 2) / det
    lo, hi = chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], df=2)
    return {"mean": float(np.mean(n)), "median": float(np.median(n)),
            "inside_95": float(np.mean((n >= lo) & (n <= hi)))}


def evaluate_run_detailed(recording_truth: Any, trajectories: Mapping[str, Trajectory], room: Any = None,
                          recording_name: str | None = None, config: EvalConfig | None = None, *,
                          skip_unscorable: bool = False) -> RunEvaluation:
    """Metrics document plus the per-pair errors the plots need.

    ``recording_truth``: a Recording, GroundTruth, Waypoints, Trajectory or Truth (wherever it
    came from: a recording folder, a RUN.mcap, a TUM file).  ``room`` is accepted for the
    callers' symmetry (plots use it); the metrics do not depend on it.  An estimator that cannot
    be scored raises EvaluationError, unless ``skip_unscorable``: it is then left out of the
    document and its reason kept in ``RunEvaluation.skipped`` (an error still if none is left).
    """
    cfg = config or EvalConfig()
    truth = truth_from(recording_truth)
    if not trajectories:
        raise EvaluationError("no estimator trajectories to evaluate")
    if recording_name is None:
        path = getattr(recording_truth, "path", None)
        recording_name = path.name if path is not None else truth.name
    errors: dict[str, EstimatorErrors] = {}
    entries: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    aligned: dict[str, Trajectory] = {}
    for name in estimator_order(trajectories):
        traj = trajectories[name]
        try:
            info = None
            if cfg.align == "se2":
                traj, info = align_se2(truth, traj)
                aligned[name] = traj
            err = estimator_errors(truth, traj, info)
            entry = estimator_metrics(err, np.asarray(traj.t_ns, dtype=np.int64), truth, cfg)
        except EvaluationError as exc:
            if not skip_unscorable:
                raise
            skipped[name] = str(exc)
            continue
        errors[name], entries[name] = err, entry
    if not entries:
        raise EvaluationError("no estimator could be scored: " + "; ".join(skipped.values()))
    metrics = {"recording": str(recording_name), "estimators": entries}
    check_finite(metrics)
    return RunEvaluation(metrics, errors, truth, skipped, {k: v for k, v in aligned.items() if k in errors})


def evaluate_run(recording_truth: Any, trajectories: Mapping[str, Trajectory], room: Any = None,
                 recording_name: str | None = None, config: EvalConfig | None = None) -> dict[str, Any]:
    """The metrics.json document (issue 6 shape) of ``trajectories`` against the truth."""
    return evaluate_run_detailed(recording_truth, trajectories, room, recording_name, config).metrics


def check_finite(document: Any, where: str = "metrics") -> None:
    """Raise EvaluationError if any float in the nested document is NaN or infinite."""
    if isinstance(document, dict):
        for key, value in document.items():
            check_finite(value, f"{where}.{key}")
    elif isinstance(document, float) and not np.isfinite(document):
        raise EvaluationError(f"{where} is not finite")
