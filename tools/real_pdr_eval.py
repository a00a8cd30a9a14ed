"""PDR-only accuracy on the real smartphone walks (issue 4 target, "Real smartphone walks").

For every trace of ../shared/data/indoor-location-competition-20 the PDR-only tracker
(``pdr.tracker.run_pdr``, started at the origin with heading 0: the floor plan's frame is
unknown to the phone) is interpolated at the waypoint times and aligned to the waypoints by a
2-D rigid transform (rotation + translation, least squares; Umeyama 1991 without scale).  The
figure per trace is

    error_pct = 100 * mean_i |R p_i + t - w_i| / (sum of distances between successive waypoints)

i.e. the mean waypoint error after alignment as a percentage of the distance walked (the
surveyed path, straight between waypoints).  RMS, maximum and final errors are reported too.

Weinberg's K for this phone: ``calibration="leave-one-out"`` (default) fits K on the OTHER 14
traces (least squares of waypoint path length against the sum of Weinberg roots) and applies it
to the held-out trace, so no trace is scored with a K fitted on itself; ``"default"`` uses
``PdrConfig().length.weinberg_k`` unchanged.  ``"oracle-segments"`` is a DIAGNOSTIC that cheats:
every step between two waypoints gets the length (chord / number of steps) that makes that
segment exactly as long as surveyed, so what error remains comes from the headings, the
non-straight walking between waypoints and the waypoints themselves - a floor for any
step-length model under this metric.

    python -m tools.real_pdr_eval [DATA_DIR]
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

TRACE_GLOB = "site1/*/path_data_files/*.txt"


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


def trace_files(data_dir: str | Path) -> list[Path]:
    root = Path(data_dir)
    if (root / "indoor-location-competition-20").is_dir():
        root = root / "indoor-location-competition-20"
    return sorted(root.glob(TRACE_GLOB))


def _positions_at(t_track_ns: np.ndarray, p_track: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_ns, t_track_ns, p_track[:, i]) for i in range(2)])


def score_trace(track_t_ns: np.ndarray, track_xy: np.ndarray, waypoints_t_ns: np.ndarray, waypoints_xy: np.ndarray) -> dict:
    """Align a PDR track to the waypoints and return the error figures of the module docstring.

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


CALIBRATIONS = ("leave-one-out", "default", "oracle-segments")


def _oracle_segment_track(run, waypoints_t_ns: np.ndarray, waypoints_xy: np.ndarray) -> np.ndarray:
    """The PDR track re-built with per-segment lengths taken from the waypoints (diagnostic)."""
    from pdr.tracker import step_displacements

    lengths = run.log.length_m.copy()
    for j in range(len(waypoints_t_ns) - 1):
        in_seg = (run.log.t_ns > waypoints_t_ns[j]) & (run.log.t_ns <= waypoints_t_ns[j + 1])
        if in_seg.any():
            lengths[in_seg] = np.linalg.norm(waypoints_xy[j + 1] - waypoints_xy[j]) / in_seg.sum()
    disp = step_displacements(lengths, run.log.heading_rad)
    return np.vstack([np.zeros((1, 2)), np.cumsum(disp, axis=0)])


def evaluate_indoor_competition(data_dir: str | Path, *, calibration: str = "leave-one-out", config=None) -> dict:
    """PDR-only waypoint error (% of distance walked) per trace and the median over traces.

    ``data_dir``: ../shared/data or ../shared/data/indoor-location-competition-20.
    Returns ``{"traces": {name: figures}, "median_error_pct": float, "k_per_trace": {...},
    "calibration": str}``.
    """
    from datasets.importers.indoor_competition import read_indoor_competition
    from pdr.config import PdrConfig
    from pdr.length import StepLengthModel, fit_k, weinberg_root
    from pdr.tracker import run_pdr

    if calibration not in CALIBRATIONS:
        raise ValueError(f"calibration must be one of {', '.join(CALIBRATIONS)}, got {calibration!r}")
    config = config or PdrConfig()
    files = trace_files(data_dir)
    if not files:
        raise FileNotFoundError(f"no traces matching {TRACE_GLOB} under {data_dir}")
    traces = [read_indoor_competition(f) for f in files]
    names = [f"{f.parts[-3]}/{f.stem}" for f in files]
    runs = [run_pdr(tr.imu, np.zeros(2), 0.0, config) for tr in traces]

    # Per trace: sum of Weinberg roots over the steps between the first and last waypoint, and
    # the surveyed distance over the same span.
    sums, dists = [], []
    for tr, run in zip(traces, runs):
        wp_t = tr.waypoints.t_ns
        inside = run.steps.between(int(wp_t[0]), int(wp_t[-1]))
        sums.append(float(np.sum(weinberg_root(inside.accel_peak_to_peak))))
        dists.append(float(np.sum(np.linalg.norm(np.diff(tr.waypoints.p_m[:, :2], axis=0), axis=1))))
    sums_a, dists_a = np.array(sums), np.array(dists)

    out: dict = {"traces": {}, "k_per_trace": {}, "calibration": calibration}
    for i, (name, tr) in enumerate(zip(names, traces)):
        if calibration == "default":
            k = config.length.weinberg_k
        else:
            others = np.arange(len(traces)) != i
            k = fit_k(dists_a[others], sums_a[others])
        model = StepLengthModel(replace(config.length, weinberg_k=k))
        run = run_pdr(tr.imu, np.zeros(2), 0.0, config, length_model=model)
        track_t, track_xy = run.trajectory.t_ns, run.trajectory.p_m[:, :2]
        if calibration == "oracle-segments":
            track_xy = _oracle_segment_track(run, tr.waypoints.t_ns, tr.waypoints.p_m[:, :2])
        figures = score_trace(track_t, track_xy, tr.waypoints.t_ns, tr.waypoints.p_m[:, :2])
        figures["n_steps"] = int(len(run.steps))
        figures["weinberg_k"] = float(k)
        out["traces"][name] = figures
        out["k_per_trace"][name] = float(k)
    pct = np.array([f["error_pct"] for f in out["traces"].values()])
    out["median_error_pct"] = float(np.median(pct))
    out["mean_error_pct"] = float(np.mean(pct))
    out["max_error_pct"] = float(np.max(pct))
    out["median_error_pct_of_pdr_distance"] = float(np.median([f["error_pct_of_pdr_distance"] for f in out["traces"].values()]))
    out["median_final_error_pct"] = float(np.median([f["final_error_pct"] for f in out["traces"].values()]))
    return out


def format_report(result: dict) -> str:
    title = f"PDR-only, waypoint error after 2-D rigid alignment (calibration: {result['calibration']})"
    if result["calibration"] == "oracle-segments":
        title += "  [DIAGNOSTIC: step lengths fitted to the waypoints, not a PDR result]"
    lines = [title,
             f"{'trace':34s} {'dist_m':>7s} {'pdr_m':>6s} {'wp':>3s} {'steps':>5s} {'K':>6s} {'mean_m':>7s} {'max_m':>7s} {'err_%':>6s} {'%pdr':>6s}"]
    for name, f in result["traces"].items():
        lines.append(f"{name:34s} {f['distance_m']:7.1f} {f['pdr_distance_m']:6.1f} {f['n_waypoints']:3d} {f['n_steps']:5d} {f['weinberg_k']:6.3f} "
                     f"{f['mean_error_m']:7.2f} {f['max_error_m']:7.2f} {f['error_pct']:6.2f} {f['error_pct_of_pdr_distance']:6.2f}")
    lines.append(f"median error: {result['median_error_pct']:.2f} %  (mean {result['mean_error_pct']:.2f} %, worst {result['max_error_pct']:.2f} %; "
                 f"median of the final waypoint's error: {result['median_final_error_pct']:.2f} %; "
                 f"median with the PDR track length as distance: {result['median_error_pct_of_pdr_distance']:.2f} %)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    default = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    data_dir = Path(argv[0]) if argv else default
    for calibration in CALIBRATIONS:
        print(format_report(evaluate_indoor_competition(data_dir, calibration=calibration)))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
