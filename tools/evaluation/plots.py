"""PNG plots of an evaluation (issue 6): matplotlib with the Agg backend, one file per figure.

* ``trajectories.png``: truth and estimates over the room plan (floor bounds, floor zones,
  LEDs with their ids and frequencies).
* ``error_cdf.png``: CDFs of the absolute per-axis errors |x|, |y|, |z| and the 3-D (or, without
  a truth z, horizontal) error per estimator, like RefRec+ Figure 17.
* ``error_time_<name>.png``: signed per-axis errors against time with the +-3 sigma bounds
  from the estimate's position covariance where the estimator provides one.
* ``attitude_time.png``: wrapped yaw / pitch / roll errors against time (full-pose pairs only).
* ``heatmap_<name>.png``: horizontal error over the floor like RefRec+ Figure 19B/C: per
  ``cell_m`` x ``cell_m`` cell of the TRUE position, the mean absolute horizontal error and its
  standard deviation (population, ddof = 0; cells with fewer than two pairs are left blank in
  the standard deviation panel).

Each function takes the errors from ``metrics.evaluate_run_detailed`` and returns the written
path; ``write_plots`` draws them all and returns {key: path}.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tools.evaluation.metrics import EstimatorErrors, Truth

_COLOURS = {"fused": "tab:blue", "vlp": "tab:orange", "pdr": "tab:green"}
_TRUTH_COLOUR = "black"


def _pyplot():
    """matplotlib's pyplot on the Agg backend, imported lazily (no import-time side effects)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _colour(name: str, index: int) -> str:
    if name in _COLOURS:
        return _COLOURS[name]
    cycle = ["tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray"]
    return cycle[index % len(cycle)]


def safe_stem(name: str) -> str:
    """File-name-safe version of an estimator name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "estimator"


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_trajectories(path: Path, truth: Truth, trajectories: Mapping[str, Any], room: Any = None) -> Path:
    """Truth and estimates (x, y) over the room plan with the LEDs."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 6.5), layout="constrained")
    if room is not None:
        (x0, y0), (x1, y1) = np.asarray(room.floor_bounds_m, dtype=float)
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1.5, ec="0.3", label="floor"))
        for zone in getattr(room, "zones", ()):
            ax.add_patch(plt.Polygon(zone.polygon_m, closed=True, alpha=0.15, fc="0.5", ec="0.5"))
            cx, cy = np.mean(zone.polygon_m, axis=0)
            ax.text(cx, cy, zone.material, fontsize=7, ha="center", color="0.35")
        leds = room.led_positions_m
        ax.scatter(leds[:, 0], leds[:, 1], marker="*", s=180, c="gold", ec="k", zorder=5, label="LEDs")
        for led in room.leds:
            ax.annotate(f"{led.id} ({led.frequency_hz:g} Hz)", led.position_m[:2], textcoords="offset points",
                        xytext=(6, 6), fontsize=7)
    style = "o" if truth.sparse else "-"
    ax.plot(truth.p_m[:, 0], truth.p_m[:, 1], style, color=_TRUTH_COLOUR, lw=2.0, ms=4, label=f"truth ({truth.name})")
    for k, (name, traj) in enumerate(sorted(trajectories.items())):
        p = np.asarray(traj.p_m)
        ax.plot(p[:, 0], p[:, 1], "-", color=_colour(name, k), lw=1.0, alpha=0.85, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Trajectories over the room plan")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _cdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.sort(np.abs(values[np.isfinite(values)]))
    c = np.arange(1, len(v) + 1) / max(len(v), 1)
    return np.concatenate([v[:1], v]), np.concatenate([[0.0], c])  # the step starts from 0


def plot_error_cdfs(path: Path, errors: Mapping[str, EstimatorErrors]) -> Path:
    """Empirical CDFs of |x|, |y|, |z| and 3-D (or horizontal) errors (paper Figure 17)."""
    plt = _pyplot()
    has_z = any(np.any(np.isfinite(e.err_p_m[:, 2])) for e in errors.values())
    panels = [("x", lambda e: e.err_p_m[:, 0]), ("y", lambda e: e.err_p_m[:, 1])]
    if has_z:
        panels += [("z", lambda e: e.err_p_m[:, 2]), ("3-D", lambda e: e.norm_3d_m)]
    else:
        panels += [("horizontal", lambda e: e.horizontal_m)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.6), sharey=True, layout="constrained")
    for ax, (label, get) in zip(np.atleast_1d(axes), panels):
        for k, (name, err) in enumerate(sorted(errors.items())):
            v, c = _cdf(get(err))
            ax.step(v, c, where="post", color=_colour(name, k), label=name)
        ax.axhline(0.9, color="0.6", lw=0.8, ls="--")
        ax.set_xlabel(f"|{label} error| [m]")
        ax.set_title(f"{label}")
        ax.grid(True, alpha=0.3)
        ax.set_ylim(0.0, 1.02)
    np.atleast_1d(axes)[0].set_ylabel("CDF")
    np.atleast_1d(axes)[-1].legend(loc="lower right", fontsize=8)
    fig.suptitle("Absolute position error CDFs (dashed: 90th percentile)")
    return _save(fig, path)


def plot_error_time(path: Path, err: EstimatorErrors, t0_ns: int) -> Path:
    """Signed x, y, z errors against time with +-3 sigma from cov_p where present."""
    plt = _pyplot()
    t_s = (err.assoc.t_ns - t0_ns) / 1e9
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True, layout="constrained")
    cov = err.assoc.cov_p
    for i, (ax, axis) in enumerate(zip(axes, "xyz")):
        e = err.err_p_m[:, i]
        ax.plot(t_s, e, ".-" if len(e) < 200 else "-", color=_colour(err.name, 0), lw=0.9, ms=3, label=f"{axis} error")
        if cov is not None:
            sigma3 = 3.0 * np.sqrt(np.maximum(cov[:, i, i], 0.0))
            ax.fill_between(t_s, -sigma3, sigma3, color="0.6", alpha=0.35, label="+-3 sigma")
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time since truth start [s]")
    fig.suptitle(f"{err.name}: position error against time")
    return _save(fig, path)


def plot_attitude_time(path: Path, errors: Mapping[str, EstimatorErrors], t0_ns: int) -> Path | None:
    """Wrapped yaw, pitch, roll errors against time for the estimators with attitude."""
    with_att = {n: e for n, e in errors.items() if e.err_ypr_deg is not None}
    if not with_att:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True, layout="constrained")
    for k, (name, err) in enumerate(sorted(with_att.items())):
        t_s = (err.assoc.t_ns - t0_ns) / 1e9
        for i, ax in enumerate(axes):
            ax.plot(t_s, err.err_ypr_deg[:, i], "-", lw=0.9, color=_colour(name, k), label=name)
    for ax, label in zip(axes, ("yaw", "pitch", "roll")):
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time since truth start [s]")
    fig.suptitle("Attitude error against time (wrapped to (-180, 180])")
    return _save(fig, path)


def cell_statistics(p_true_xy: np.ndarray, err_m: np.ndarray, bounds_m: np.ndarray, cell_m: float):
    """Per-cell (ny, nx) mean |err|, std (ddof 0; NaN where fewer than 2) and counts.

    Cells tile ``bounds_m`` = [[x0, y0], [x1, y1]] from (x0, y0); cell (iy, ix) holds the pairs
    whose TRUE position falls in [x0 + ix c, x0 + (ix + 1) c) x [y0 + iy c, ...).
    """
    (x0, y0), (x1, y1) = np.asarray(bounds_m, dtype=float)
    nx = max(1, int(np.ceil((x1 - x0) / cell_m - 1e-9)))
    ny = max(1, int(np.ceil((y1 - y0) / cell_m - 1e-9)))
    ix = np.clip(np.floor((p_true_xy[:, 0] - x0) / cell_m).astype(int), 0, nx - 1)
    iy = np.clip(np.floor((p_true_xy[:, 1] - y0) / cell_m).astype(int), 0, ny - 1)
    flat = iy * nx + ix
    a = np.abs(np.asarray(err_m, dtype=float))
    n = np.bincount(flat, minlength=nx * ny).astype(float)
    s1 = np.bincount(flat, weights=a, minlength=nx * ny)
    s2 = np.bincount(flat, weights=a * a, minlength=nx * ny)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, s1 / n, np.nan)
        std = np.where(n > 1, np.sqrt(np.maximum(s2 / n - mean**2, 0.0)), np.nan)
    return mean.reshape(ny, nx), std.reshape(ny, nx), n.reshape(ny, nx)


def plot_heatmap(path: Path, err: EstimatorErrors, room: Any = None, cell_m: float = 0.25) -> Path:
    """Mean absolute horizontal error and its std per floor cell (paper Figure 19B/C)."""
    plt = _pyplot()
    xy = err.assoc.p_true_m[:, :2]
    if room is not None:
        bounds = np.asarray(room.floor_bounds_m, dtype=float)
    else:
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        bounds = np.array([np.floor(lo / cell_m) * cell_m, np.floor(hi / cell_m) * cell_m + cell_m])
    mean, std, _ = cell_statistics(xy, err.horizontal_m, bounds, cell_m)
    extent = (bounds[0, 0], bounds[0, 0] + mean.shape[1] * cell_m, bounds[0, 1], bounds[0, 1] + mean.shape[0] * cell_m)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), layout="constrained")
    for ax, grid, title in ((axes[0], mean, "mean |horizontal error| [m]"), (axes[1], std, "std of |horizontal error| [m]")):
        im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", extent=extent, cmap="inferno", interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85)
        if room is not None:
            leds = room.led_positions_m
            ax.scatter(leds[:, 0], leds[:, 1], marker="*", s=120, c="cyan", ec="k", zorder=5)
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
    fig.suptitle(f"{err.name}: error over the floor ({cell_m:g} m cells, by true position)")
    return _save(fig, path)


def write_plots(out_dir: str | Path, truth: Truth, trajectories: Mapping[str, Any],
                errors: Mapping[str, EstimatorErrors], room: Any = None, cell_m: float = 0.25) -> dict[str, Path]:
    """Draw every plot into ``out_dir``; returns {key: path} in reading order."""
    if not np.isfinite(cell_m) or cell_m <= 0.0:
        from datasets.errors import ConfigError

        raise ConfigError(f"heat-map cell size must be > 0 m, got {cell_m}")
    out = Path(out_dir)
    t0 = int(truth.t_ns[0])
    plots: dict[str, Path] = {
        "trajectories": plot_trajectories(out / "trajectories.png", truth, trajectories, room),
        "error_cdf": plot_error_cdfs(out / "error_cdf.png", errors),
    }
    att = plot_attitude_time(out / "attitude_time.png", errors, t0)
    if att is not None:
        plots["attitude_time"] = att
    for name in sorted(errors):
        stem = safe_stem(name)
        plots[f"error_time_{name}"] = plot_error_time(out / f"error_time_{stem}.png", errors[name], t0)
        plots[f"heatmap_{name}"] = plot_heatmap(out / f"heatmap_{stem}.png", errors[name], room, cell_m)
    return plots
