"""Real VLP + IMU target (issue 4): fused vs VLP-only on the three ob-gins-vlp runs.

    .venv/bin/python -m tools.real_vlp_eval [DATA_DIR] [--from-first-fix] [--loo]
                                            [--loo-grid time|distance|both]
                                            [--bias-distance-m L] [--bias-time-s T]
                                            [--outliers N] [--seed S]
                                            [--fix-time-shift S|estimate]

DATA_DIR defaults to ../shared/data/ob-gins-vlp/1203.  For each run A/B/C: horizontal error
p50/p90 of the causal fused trajectory (every IMU-rate estimate inside the ground-truth span,
truth linearly interpolated at the estimate times) and of the VLP-only fixes (at the fix
times), the number of real fixes the gate rejected, the same run with N (default 10) 2 m
outlier fixes injected (seeded: how many the gate rejected, how far the trajectory moved), the
fused run with a simulated 0.5 s fix latency handled by rollback vs. applied at arrival (the
effect of the out-of-sequence handling), and the offline RTS smoother (estimator
``smoothed``).  The filter starts at the upstream run configuration's start position
(``START_POSITIONS_SOURCE``, like the start yaw) unless ``--from-first-fix``; the start yaw
comes from the upstream configuration on both paths.  ``--loo`` adds the leave-one-run-out
selection of the fix-noise parameters (``leave_one_out``) over ``LOO_GRID`` (time-only bias),
``DISTANCE_LOO_GRID`` (bias that also decorrelates with the distance moved) or both.
``--bias-distance-m`` / ``--bias-time-s`` run the whole evaluation with that bias model.
``--fix-time-shift`` moves the fixes in time before fusing (a clock offset: the files stamp the
fixes in whole seconds), or estimates the offset per run from the innovations
(``fusion.time_offset``; docs/real-data.md).
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

RUNS = {
    "A": ("VLP_2022123_171728.txt", "20221203_171732_imu.txt", "ground_truth_2022123_171728.txt",
          (0.1781, -0.9389, 180.0)),
    "B": ("VLP_2022123_185427.txt", "20221203_185431_imu.txt", "ground_truth_2022123_185427.txt",
          (0.0, -1.87, 180.0)),
    "C": ("VLP_2022123_190349.txt", "20221203_190354_imu.txt", "ground_truth_2022123_190349.txt",
          (0.34, -2.259, 180.0)),
}


# Start positions of the upstream OB_GINS_VLP run configurations (``initpos``, source
# north/east/height, the same configs that give the start yaw), in the room frame.
START_POSITIONS_SOURCE = {"A": (1.6, 0.8, 0.31), "B": (1.6, 1.6, 0.31), "C": (1.6, 0.8, 0.31)}

# The shared cart setting of the fix-noise model (see ``cart_config``): white sigma per axis,
# Gauss-Markov bias sigma and correlation time.
CART_FIX_SIGMA_M = 0.1
CART_BIAS_SIGMA_M = 0.1
CART_BIAS_TIME_S = 20.0

# Leave-one-run-out grid: (white sigma m, bias sigma m, bias correlation time s).
LOO_GRID = tuple((w, sb, tau) for w in (0.07, 0.1, 0.15) for sb in (0.07, 0.1, 0.15)
                 for tau in (5.0, 10.0, 20.0))
# The same with a bias that also decorrelates with the distance moved (``FixBiasConfig.
# correlation_distance_m``): (white sigma m, bias sigma m, bias time s, bias distance m).
DISTANCE_LOO_GRID = tuple((w, sb, tau, dist) for dist in (1.0, 2.0, 4.0) for w in (0.07, 0.1, 0.15)
                          for sb in (0.07, 0.1, 0.15) for tau in (20.0, 60.0))


def start_position(run: str) -> tuple[float, float, float]:
    """The upstream configuration's start position of ``run`` in the room frame (m)."""
    from datasets.importers.ob_gins_vlp import room_from_source

    return tuple(float(v) for v in room_from_source(np.array(START_POSITIONS_SOURCE[run])))


def cart_config(*, fix_sigma_m: float = CART_FIX_SIGMA_M, bias_sigma_m: float = CART_BIAS_SIGMA_M,
                bias_time_s: float = CART_BIAS_TIME_S, bias_distance_m: float | None = None,
                start_position_m=None):
    """FusionConfig for the cart runs.

    - heading along the source's +y at the start (upstream yaw 90 deg; room +x after the
      importer's NED -> ENU swap, ZXY yaw -90 deg), gyro bias from the first second at rest;
      ``start_position_m`` (e.g. ``start_position(run)``, the upstream ``initpos``) starts the
      filter there (sigma 0.02 m) instead of at the first fix;
    - accelerometer bias prior 1e-3 m/s^2 (upstream i300 config: 30 mGal = 2.9e-4);
    - planar wheeled motion: non-holonomic constraint (0.05 m/s) and zero-velocity updates
      where a causal standing detector (``fusion.run.causal_standing``, tight thresholds for a
      cart) flags rest;
    - fix noise: the real VLP errors are correlated over seconds (lag-1 s autocorrelation
      0.75-0.97 on runs A-C), so each fix is z = p + b + w with b a first-order Gauss-Markov
      bias state (``fix_bias``: sigma ``bias_sigma_m``, correlation time ``bias_time_s``,
      horizontal) and w white (``fix_sigma_m`` per axis; the file gives no sigma);
    - gate at the 99.9% chi-square quantile, re-anchoring after 3 consecutive rejections.

    How the values were chosen: the IMU, NHC, ZUPT and gate values come from session 1 (chosen
    on runs A-C themselves).  The three fix-noise values were chosen by leave-one-run-out
    (``leave_one_out``): for each run, the grid ``LOO_GRID`` is scored on the two OTHER runs
    (worst p90 reduction vs VLP-only) and the winner is reported on the held-out run.  The
    shared defaults here are the grid point with the best worst-case over all three runs, so
    the shared-setting figures are optimistic; the leave-one-out figures are the honest ones.
    Measured (2026-12-14, started at the upstream start position): every held-out run chose
    (0.1 m, 0.1 m, 20 s), the shared point too, so leave-one-out = shared: fused p90 -31 / -31
    / -33 % vs VLP-only on A / B / C; four neighbouring grid points also reach -25 % on all
    three.  Started at the first fix (``--from-first-fix``) the target is NOT met: leave-one-out
    +4 / -20 / -8 %, shared point (0.07, 0.1, 5) -21 / -20 / -19 % (the fix error at the start,
    0.05-0.1 m, then stays in the position for the 20 s at rest).

    The start yaw comes from the upstream configuration on both paths (it matches the first
    motion in the ground truth within 0.3 deg; a start yaw taken from the first motion in the
    fixes is 1-9 deg off: B 11-17 and C 1-7 points worse, A 1-2 better, out/s6-realvlp).
    From the first fix the default point above gives -29 / -40 / -17 % (its values were
    chosen by the known-start leave-one-out, so these are held-out figures too).
    ``bias_distance_m`` (the bias also decorrelates with the distance moved: a VLP error is a
    function of position, constant at rest) was tried for the first-fix start (2026-12-14):
    leave-one-out over ``DISTANCE_LOO_GRID`` -3 / -21 / -18 %, over (0.1, 0.1, 20 s) with the
    distance in {none, 1, 2, 4 m} -30 / -25 / -19 %; better on C, worse on B: not the default.
    """
    from datasets.importers.ob_gins_vlp import START_YAW_RAD
    from fusion.config import (FixBiasConfig, FusionConfig, InitConfig, NonHolonomicConfig,
                               ZeroVelocityConfig)
    from pdr.config import ZeroVelocityConfig as StandingDetector

    known = start_position_m is not None
    return FusionConfig(
        gate_probability=0.999,
        max_consecutive_rejections=3,
        default_position_sigma_m=fix_sigma_m,
        imu_input="end",  # rates come from increments over the interval ending at t
        init=InitConfig(initial_yaw_rad=START_YAW_RAD, sigma_yaw_rad=0.05, sigma_v_m_s=0.05,
                        gravity_window_s=1.0, gyro_bias_from_window=True,
                        sigma_gyro_bias_rad_s=1e-4, sigma_accel_bias_m_s2=1e-3,
                        initial_position_m=tuple(start_position_m) if known else None,
                        sigma_p_m=0.02 if known else None),
        zero_velocity=ZeroVelocityConfig(
            enabled=True, sigma_m_s=0.01, rate_hz=20.0, causal=True,
            detector=StandingDetector(window_s=0.5, accel_std_max_m_s2=0.02,
                                      gyro_max_rad_s=0.005, min_duration_s=1.0)),
        nonholonomic=NonHolonomicConfig(enabled=True, sigma_m_s=0.05, rate_hz=20.0),
        fix_bias=FixBiasConfig(enabled=True, sigma_m=bias_sigma_m,
                               correlation_time_s=bias_time_s, horizontal_only=True,
                               correlation_distance_m=bias_distance_m),
    )


def horizontal_errors(t_ns: np.ndarray, p_m: np.ndarray, gt_t_ns: np.ndarray,
                      gt_p_m: np.ndarray) -> np.ndarray:
    """|xy error| at the estimate times inside the truth span (truth interpolated linearly)."""
    inside = (t_ns >= gt_t_ns[0]) & (t_ns <= gt_t_ns[-1])
    tt = (t_ns[inside] - gt_t_ns[0]).astype(float)
    gt_t = (gt_t_ns - gt_t_ns[0]).astype(float)
    gx = np.interp(tt, gt_t, gt_p_m[:, 0])
    gy = np.interp(tt, gt_t, gt_p_m[:, 1])
    return np.hypot(p_m[inside, 0] - gx, p_m[inside, 1] - gy)


def moving_mask(t_ns: np.ndarray, gt_t_ns: np.ndarray, gt_p_m: np.ndarray,
                min_step_m: float = 0.02) -> np.ndarray:
    """Of the estimates inside the truth span (as ``horizontal_errors``): True where the cart
    moves, i.e. the truth interval holding t (either side of a truth sample) spans more than
    ``min_step_m``."""
    inside = (t_ns >= gt_t_ns[0]) & (t_ns <= gt_t_ns[-1])
    step = np.hypot(*np.diff(gt_p_m[:, :2], axis=0).T) > min_step_m
    t = t_ns[inside]
    right = np.clip(np.searchsorted(gt_t_ns, t, side="right") - 1, 0, len(step) - 1)
    left = np.clip(np.searchsorted(gt_t_ns, t, side="left") - 1, 0, len(step) - 1)
    return step[right] | step[left]


def smoother_config(config):
    """The ``smoothed`` estimator's setting: session 1's cart setting (white fixes of 0.15 m,
    PDR's centred standing detector, start at the first fix).  With the Gauss-Markov fix bias
    and the known start the RTS smoother got worse on run B (p90 0.34 m, VLP-only 0.27 m;
    white fixes with the known start 0.204 m, 2026-12-14), so the offline estimator keeps it.
    """
    return replace(config, default_position_sigma_m=0.15,
                   fix_bias=replace(config.fix_bias, enabled=False),
                   zero_velocity=replace(config.zero_velocity, causal=False),
                   init=replace(config.init, initial_position_m=None, sigma_p_m=None))


def _moving_fix_error(vlp, gt, outlier_m: float = 1.0) -> dict:
    """Mean and std (x, y) of fix - truth at the fixes inside the truth's span where the cart
    moves (``moving_mask``), fixes more than ``outlier_m`` off left out."""
    inside = (vlp.t_ns >= gt.t_ns[0]) & (vlp.t_ns <= gt.t_ns[-1])
    t = (vlp.t_ns[inside] - gt.t_ns[0]).astype(float)
    g = np.column_stack([np.interp(t, (gt.t_ns - gt.t_ns[0]).astype(float), gt.p_m[:, k]) for k in (0, 1)])
    e = vlp.p_m[inside, :2] - g
    use = moving_mask(vlp.t_ns, gt.t_ns, gt.p_m) & (np.hypot(e[:, 0], e[:, 1]) < outlier_m)
    if use.sum() < 2:
        return {}
    return {"vlp_moving_mean_error_m": [round(float(v), 4) for v in e[use].mean(axis=0)],
            "vlp_moving_std_error_m": [round(float(v), 4) for v in e[use].std(axis=0)]}


def _p(e: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(e, 50)), float(np.percentile(e, 90))


def load_run(data_dir: Path, run: str):
    """Run A/B/C of ob-gins-vlp/1203 as an in-memory Recording."""
    from datasets.importers.ob_gins_vlp import load_ob_gins_vlp

    vlp_name, imu_name, gt_name, angles = RUNS[run]
    data_dir = Path(data_dir)
    return load_ob_gins_vlp(data_dir / vlp_name, data_dir / imu_name, data_dir / gt_name, angles)


def run_config(run: str, known_start: bool, **fix_noise):
    """``cart_config`` for ``run``: started at the upstream start position or at the first fix."""
    return cart_config(start_position_m=start_position(run) if known_start else None,
                       **fix_noise)


def inject_outliers(fixes, n: int, rng: np.random.Generator, *, offset_m: float = 2.0,
                    after_s: float = 0.5, skip_first: int = 5):
    """(fixes + n outliers, indices of the outliers in the returned list).

    Each outlier copies a real fix (chosen without replacement, never among the first
    ``skip_first``), moved ``offset_m`` horizontally in a random direction and stamped
    ``after_s`` later (between two real fixes, so the real ones all stay)."""
    from dataclasses import replace as _replace

    pool = np.arange(skip_first, len(fixes))
    chosen = np.sort(rng.choice(pool, size=min(n, len(pool)), replace=False))
    extra = []
    for i in chosen:
        a = rng.uniform(0.0, 2.0 * np.pi)
        f = fixes[int(i)]
        dt = int(round(after_s * 1e9))
        extra.append(_replace(f, t_ns=int(f.t_ns) + dt, arrival_t_ns=int(f.arrival_t_ns) + dt,
                              p_m=f.p_m + offset_m * np.array([np.cos(a), np.sin(a), 0.0])))
    combined = sorted([*fixes, *extra], key=lambda f: int(f.t_ns))
    ids = {id(f) for f in extra}
    return combined, [k for k, f in enumerate(combined) if id(f) in ids]


def evaluate_run(data_dir: Path, run: str, config=None, delay_s: float = 0.5,
                 smoothed: bool = True, *, known_start: bool = True, n_outliers: int = 0,
                 seed: int = 0, rec=None, fix_noise: dict | None = None,
                 fix_time_shift: float | str = 0.0) -> dict:
    """One run's figures (see ``evaluate_ob_gins_vlp``); ``config`` defaults to
    ``run_config(run, known_start, **fix_noise)``.

    ``fix_time_shift``: seconds by which every fix is moved later before the fused, smoothed
    and delayed runs (``fusion.time_offset.shift_fixes``), or "estimate" for the offset
    ``fusion.time_offset.estimate_fix_time_offset`` finds from the run's own innovations (no
    ground truth).  The VLP-only baseline keeps the file's stamps."""
    from fusion.run import fixes_from_vlp, run_fused, run_vlp_only
    from fusion.smoother import run_smoothed
    from fusion.time_offset import estimate_fix_time_offset, heading_time_offset, shift_fixes

    rec = rec if rec is not None else load_run(data_dir, run)
    config = config or run_config(run, known_start, **(fix_noise or {}))
    raw_fixes = fixes_from_vlp(rec.vlp, default_sigma_m=config.default_position_sigma_m)
    estimate = None
    if fix_time_shift == "estimate":
        estimate = estimate_fix_time_offset(rec.imu, rec.imu_model, raw_fixes, config)
        shift_s = estimate.offset_s
    else:
        shift_s = float(fix_time_shift)
    fixes = shift_fixes(raw_fixes, shift_s)
    fused = run_fused(rec.imu, rec.imu_model, fixes, config)
    vlp = run_vlp_only(raw_fixes)
    gt = rec.waypoints
    e_f = horizontal_errors(fused.trajectory.t_ns, fused.trajectory.p_m, gt.t_ns, gt.p_m)
    e_v = horizontal_errors(vlp.t_ns, vlp.p_m, gt.t_ns, gt.p_m)
    out = {
        "fused_p50_m": _p(e_f)[0], "fused_p90_m": _p(e_f)[1],
        "vlp_p50_m": _p(e_v)[0], "vlp_p90_m": _p(e_v)[1],
        "p90_reduction": 1.0 - _p(e_f)[1] / _p(e_v)[1],
        # the same over the samples where the cart moves (about 20 s of each run are at rest)
        "fused_moving_p90_m": _p(e_f[moving_mask(fused.trajectory.t_ns, gt.t_ns, gt.p_m)])[1],
        # at rest (from the first fix: the start bias of the fixes, which the filter cannot see)
        "fused_rest_p50_m": _p(e_f[~moving_mask(fused.trajectory.t_ns, gt.t_ns, gt.p_m)])[0],
        "vlp_moving_p90_m": _p(e_v[moving_mask(vlp.t_ns, gt.t_ns, gt.p_m)])[1],
        # the fixes' error while moving: its mean is what no filter started at a fix can see
        **_moving_fix_error(rec.vlp, gt),
        "n_fixes": len(fixes), "n_rejected": fused.n_rejected,
        "rejected_fix_errors_m": [],
        "n_estimates": len(fused.trajectory),
        "imu_rate_hz": float(1e9 / np.median(np.diff(fused.trajectory.t_ns))),
        "max_output_gap_s": float(np.max(np.diff(fused.trajectory.t_ns)) * 1e-9),
        "fix_time_shift_s": shift_s,
    }
    # The yardstick: where the truth's turns fall on the IMU clock (its rows are stamped in
    # whole seconds as the fixes are; fusion.time_offset.heading_time_offset, headings only).
    clock = heading_time_offset(rec.imu.t_ns, rec.imu.gyro_rad_s[:, 2], gt.t_ns, gt.p_m)
    out["truth_clock_offset_s"], out["truth_clock_rms_deg"] = clock.offset_s, round(clock.rms, 2)
    if estimate is not None:
        out["fix_time_shift_cost"] = dict(zip((f"{g:+.2f}" for g in estimate.grid_s),
                                              (round(c, 2) for c in estimate.cost)))
    for log in fused.logs:
        if not log.accepted:
            k = int(np.searchsorted(gt.t_ns, log.t_ns))
            k = min(k, len(gt) - 1)
            f = fixes[log.index]
            out["rejected_fix_errors_m"].append(
                round(float(np.hypot(*(f.p_m[:2] - gt.p_m[k, :2]))), 3))
    if n_outliers > 0:
        noisy, injected = inject_outliers(fixes, n_outliers, np.random.default_rng(seed))
        res = run_fused(rec.imu, rec.imu_model, noisy, config)
        e_o = horizontal_errors(res.trajectory.t_ns, res.trajectory.p_m, gt.t_ns, gt.p_m)
        out["outliers_injected"] = len(injected)
        out["outliers_rejected"] = sum(1 for k in injected if not res.logs[k].accepted)
        out["outliers_fused_p90_m"] = _p(e_o)[1]
        out["outliers_max_dp_m"] = float(np.max(np.linalg.norm(
            res.trajectory.p_m - fused.trajectory.p_m, axis=1)))
        out["outliers_real_fixes_rejected"] = res.n_rejected - out["outliers_rejected"]
    if smoothed:
        sm_config = smoother_config(config)
        sm_fixes = shift_fixes(fixes_from_vlp(rec.vlp,
                                              default_sigma_m=sm_config.default_position_sigma_m),
                               shift_s)
        sm, _ = run_smoothed(rec.imu, rec.imu_model, sm_fixes, sm_config)
        e_s = horizontal_errors(sm.t_ns, sm.p_m, gt.t_ns, gt.p_m)
        out["smoothed_p50_m"], out["smoothed_p90_m"] = _p(e_s)
        out["smoothed_p90_reduction"] = 1.0 - _p(e_s)[1] / _p(e_v)[1]
    if delay_s > 0:
        late = shift_fixes(fixes_from_vlp(rec.vlp, default_sigma_m=config.default_position_sigma_m,
                                          delay_s=delay_s), shift_s)
        for mode in ("rollback", "at_arrival"):
            res = run_fused(rec.imu, rec.imu_model, late, replace(config, oos_mode=mode))
            e = horizontal_errors(res.trajectory.t_ns, res.trajectory.p_m, gt.t_ns, gt.p_m)
            out[f"delay{delay_s:g}s_{mode}_p50_m"], out[f"delay{delay_s:g}s_{mode}_p90_m"] = _p(e)
    return out


def evaluate_ob_gins_vlp(data_dir: str | Path, config=None, delay_s: float = 0.5,
                         smoothed: bool = True, *, known_start: bool = True,
                         n_outliers: int = 0, seed: int = 0,
                         fix_noise: dict | None = None,
                         fix_time_shift: float | str = 0.0) -> dict:
    """Per run A/B/C: fused and VLP-only horizontal p50/p90 (m), rejected fixes, the offline
    RTS ``smoothed`` figures, the fused figures with a ``delay_s`` fix latency (rollback vs
    at_arrival) and, with ``n_outliers``, the same run with that many 2 m outlier fixes
    injected (seeded): how many the gate rejected and how far the trajectory moved.
    ``fix_noise`` (keywords of ``cart_config``: fix_sigma_m, bias_sigma_m, bias_time_s,
    bias_distance_m) overrides the fix-noise model when ``config`` is None;
    ``fix_time_shift`` as in ``evaluate_run``."""
    data_dir = Path(data_dir)
    return {run: evaluate_run(data_dir, run, config, delay_s, smoothed, known_start=known_start,
                              n_outliers=n_outliers, seed=seed, fix_noise=fix_noise,
                              fix_time_shift=fix_time_shift)
            for run in RUNS}


def grid_reductions(data_dir: str | Path, grid=LOO_GRID, *, known_start: bool = True,
                    runs=tuple(RUNS)) -> dict:
    """{run: [(fused p90, p90 reduction vs VLP-only) per grid point]} (fused only)."""
    from fusion.run import fixes_from_vlp, run_fused

    out = {}
    for run in runs:
        rec = load_run(Path(data_dir), run)
        gt = rec.waypoints
        e_v = horizontal_errors(rec.vlp.t_ns, rec.vlp.p_m, gt.t_ns, gt.p_m)
        vlp_p90 = _p(e_v)[1]
        rows = []
        for w, sb, tau, *dist in grid:
            config = run_config(run, known_start, fix_sigma_m=w, bias_sigma_m=sb,
                                bias_time_s=tau, bias_distance_m=dist[0] if dist else None)
            fixes = fixes_from_vlp(rec.vlp, default_sigma_m=w)
            res = run_fused(rec.imu, rec.imu_model, fixes, config)
            e = horizontal_errors(res.trajectory.t_ns, res.trajectory.p_m, gt.t_ns, gt.p_m)
            rows.append((_p(e)[1], 1.0 - _p(e)[1] / vlp_p90))
        out[run] = rows
    return out


def select(scores: dict, runs) -> int:
    """Index of the grid point with the best worst-case p90 reduction over ``runs`` (ties: the
    better mean)."""
    n = len(next(iter(scores.values())))
    key = [(min(scores[r][i][1] for r in runs), np.mean([scores[r][i][1] for r in runs]))
           for i in range(n)]
    return max(range(n), key=lambda i: key[i])


def leave_one_out(data_dir: str | Path, grid=LOO_GRID, *, known_start: bool = True,
                  scores: dict | None = None) -> dict:
    """For each run: the grid point chosen on the two other runs and its figures on this run;
    plus "shared": the point chosen on all three."""
    scores = scores or grid_reductions(data_dir, grid, known_start=known_start)
    out = {}
    for held in RUNS:
        i = select(scores, [r for r in RUNS if r != held])
        out[held] = {"chosen": grid[i], "fused_p90_m": scores[held][i][0],
                     "p90_reduction": scores[held][i][1]}
    i = select(scores, list(RUNS))
    out["shared"] = {"chosen": grid[i], **{r: {"fused_p90_m": scores[r][i][0],
                                                "p90_reduction": scores[r][i][1]} for r in RUNS}}
    return out


def _time_shift(text: str) -> float | str:
    """--fix-time-shift: seconds, or "estimate"."""
    import argparse

    if text == "estimate":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need seconds or 'estimate', got {text!r}") from None
    if not abs(value) <= 5.0:
        raise argparse.ArgumentTypeError(f"a fix time shift must lie within +-5 s, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    import argparse
    from tools.blas import limit_blas_threads

    limit_blas_threads()  # numpy is loaded: threadpoolctl limits its BLAS (tools/blas.py)

    parser = argparse.ArgumentParser(prog="python -m tools.real_vlp_eval",
                                     description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ob-gins-vlp" / "1203"
    parser.add_argument("data_dir", nargs="?", type=Path, default=default)
    parser.add_argument("--from-first-fix", action="store_true",
                        help="start at the first fix instead of the upstream start position")
    parser.add_argument("--loo", action="store_true",
                        help=f"also run the leave-one-run-out selection ({len(LOO_GRID)} grid "
                             "points x 3 runs, a few minutes)")
    parser.add_argument("--loo-grid", choices=("time", "distance", "both"), default="time",
                        help="grid of --loo: LOO_GRID (time-only bias, default), "
                             f"DISTANCE_LOO_GRID ({len(DISTANCE_LOO_GRID)} points) or both")
    parser.add_argument("--bias-distance-m", type=float, default=None,
                        help="the fix bias also decorrelates over this distance moved (m)")
    parser.add_argument("--bias-time-s", type=float, default=None,
                        help=f"fix-bias correlation time (s, default {CART_BIAS_TIME_S:g})")
    parser.add_argument("--outliers", type=int, default=10,
                        help="2 m outlier fixes injected per run (seeded)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fix-time-shift", type=_time_shift, default=0.0, metavar="S|estimate",
                        help="move every fix S seconds later before fusing (the VLP-only "
                             "baseline keeps the file's stamps), or 'estimate' the offset per "
                             "run from the fused filter's innovations (fusion.time_offset)")
    args = parser.parse_args(argv)
    known = not args.from_first_fix
    fix_noise = {}
    if args.bias_distance_m is not None:
        fix_noise["bias_distance_m"] = args.bias_distance_m
    if args.bias_time_s is not None:
        fix_noise["bias_time_s"] = args.bias_time_s
    result = evaluate_ob_gins_vlp(args.data_dir, known_start=known, n_outliers=args.outliers,
                                  seed=args.seed, fix_noise=fix_noise,
                                  fix_time_shift=args.fix_time_shift)
    print(json.dumps(result, indent=2))
    print(f"start: {'upstream start position' if known else 'first fix'} (start yaw: upstream "
          "configuration); fix bias: time "
          f"{fix_noise.get('bias_time_s', CART_BIAS_TIME_S):g} s, distance "
          f"{fix_noise.get('bias_distance_m')} m; fix time shift: "
          + ", ".join(f"{run} {r['fix_time_shift_s']:+.2f} s" for run, r in result.items())
          + (" (estimated from the innovations)" if args.fix_time_shift == "estimate" else ""))
    for run, r in result.items():
        line = (f"run {run}: VLP-only p90 {r['vlp_p90_m']:.3f} m, fused {r['fused_p90_m']:.3f} m "
                f"({-100 * r['p90_reduction']:+.0f} %), smoothed {r['smoothed_p90_m']:.3f} m, "
                f"moving only: VLP {r['vlp_moving_p90_m']:.3f} / fused {r['fused_moving_p90_m']:.3f} m, "
                f"rejected real fixes {r['n_rejected']}, fused at rest p50 "
                f"{r['fused_rest_p50_m']:.3f} m")
        if "outliers_injected" in r:
            line += (f"; injected 2 m outliers rejected {r['outliers_rejected']}/"
                     f"{r['outliers_injected']}, trajectory moved <= {r['outliers_max_dp_m']:.1e} m")
        print(line)
    print("the fixes' error while moving, mean (x, y) against its std: " + ", ".join(
        f"{run} ({r['vlp_moving_mean_error_m'][0]:+.3f}, {r['vlp_moving_mean_error_m'][1]:+.3f}) m against "
        f"({r['vlp_moving_std_error_m'][0]:.3f}, {r['vlp_moving_std_error_m'][1]:.3f})"
        for run, r in result.items() if "vlp_moving_mean_error_m" in r))
    print("the truth's clock against the IMU's, from where its turns fall (heading fit): "
          + ", ".join(f"{run} {r['truth_clock_offset_s']:+.2f} s (rms {r['truth_clock_rms_deg']:.2f} deg)"
                      for run, r in result.items()))
    ok = all(r["fused_p90_m"] <= 0.75 * r["vlp_p90_m"] for r in result.values())
    print("target (fused p90 <= 0.75 * VLP-only p90 on every run):", "MET" if ok else "NOT MET")
    ok_s = all(r["smoothed_p90_m"] <= 0.75 * r["vlp_p90_m"] for r in result.values())
    print("same for the offline smoothed estimator:", "MET" if ok_s else "NOT MET")
    if args.outliers > 0:
        ok_o = all(r["outliers_rejected"] == r["outliers_injected"] for r in result.values())
        print("every injected outlier rejected by the gate:", "YES" if ok_o else "NO")
    if args.loo:
        grid = {"time": LOO_GRID, "distance": DISTANCE_LOO_GRID,
                "both": LOO_GRID + DISTANCE_LOO_GRID}[args.loo_grid]
        loo = leave_one_out(args.data_dir, grid, known_start=known)
        print(f"leave-one-run-out over the {args.loo_grid} grid (fix sigma m, bias sigma m, bias "
              "time s[, bias distance m] chosen on the other two):")
        for run in RUNS:
            r = loo[run]
            print(f"  run {run}: chosen {r['chosen']}, fused p90 {r['fused_p90_m']:.3f} m "
                  f"({-100 * r['p90_reduction']:+.0f} %)")
        sh = loo["shared"]
        print(f"  shared (chosen on all three): {sh['chosen']}: " + ", ".join(
            f"{run} {sh[run]['fused_p90_m']:.3f} m ({-100 * sh[run]['p90_reduction']:+.0f} %)"
            for run in RUNS))
    return 0 if ok else 1


if __name__ == "__main__":
    from datasets.errors import run_main

    raise SystemExit(run_main(main, "python -m tools.real_vlp_eval"))
