"""A parameter sweep over replay configurations with a tune / held-out split (`refrec sweep`).

The grid is a JSON object mapping dotted paths in the shape of ``ReplayConfig.to_dict()``
(``"pdr_filter.fix_sigma_floor_m"``, ``"vlp.hop"``) to non-empty lists of values; the sweep
runs their full product (``itertools.product`` in the grid's key order: the last key varies
fastest).  Every point is built and validated (``ReplayConfig.from_dict`` over
``merge_config(base, point)``) before any replay runs.

Each (configuration, recording) pair is one ``tools.pipeline.replay`` with only the scored
estimator, scored against the recording's truth (ground truth, else waypoints0) by
``tools.evaluation.metrics``: the metric is the p50 / p90 / RMSE of the horizontal error, the
p90 of the absolute yaw error, or the mean horizontal error after a 2-D rigid alignment as a
percentage of the truth's distance, the same numbers ``refrec evaluate`` reports
(``position_m.horizontal``, ``attitude_deg.yaw``, and with ``--align se2``
``horizontal_error_pct_of_distance``: PDR-only on phone walks against surveyed waypoints).  A replay or a score that raises a
RefrecError is a failure of that pair (its message kept), not of the sweep.

Choice: the grid point with the lowest mean metric over the tune recordings; a point that
failed on any tune recording has no mean and cannot be chosen; ties go to the earlier point.
Held-out recordings are replayed only at the baseline (the base configuration) and at the
chosen point, after the choice: they cannot influence it.  Replays are pure functions of
(recording, configuration, room), so identical configurations are replayed once and
``jobs > 1`` (a process pool, one job per recording: each worker reads its recording itself)
gives the same numbers in the same order as ``jobs = 1``, so it helps with several recordings.
The camera VLP runs once per recording and VLP configuration (``tools.pipeline.replay``'s
``vlp_cache``): a grid over the filter's settings costs one VLP run per recording (demo walk:
0.32 s a point against 4.3 s).
"""
from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

from datasets.errors import ConfigError, RefrecError

# metric name -> (error quantity, statistic of tools.evaluation.metrics.Stats, unit)
METRICS = {
    "horizontal_p90_m": ("horizontal", "p90", "m"),
    "horizontal_p50_m": ("horizontal", "p50", "m"),
    "horizontal_rmse_m": ("horizontal", "rmse", "m"),
    "yaw_p90_deg": ("yaw", "p90", "deg"),
    # mean horizontal error after the 2-D rigid alignment, % of the truth's distance (`refrec
    # evaluate --align se2`'s horizontal_error_pct_of_distance: issue 4's phone-walk figure)
    "se2_error_pct_of_distance": ("se2_pct", "mean", "%"),
}


# --------------------------------------------------------------------------------------------
# the grid


def expand_grid(grid: Mapping[str, Any], source: str = "grid") -> list[dict[str, Any]]:
    """The product of the grid's value lists as ``{dotted key: value}`` points, in the order of
    ``itertools.product`` over the keys in the grid's order (the last key varies fastest).
    ``source`` names the grid in errors (its file)."""
    if not grid:
        raise ConfigError(f"{source}: the grid names no configuration key")
    for key, values in grid.items():
        if not isinstance(values, list):
            raise ConfigError(f"{source}: key {key!r}: expected a list of values, got {json.dumps(values)}")
        if not values:
            raise ConfigError(f"{source}: key {key!r}: the list of values is empty")
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def nested_override(point: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "a.c": 2}`` -> ``{"a": {"b": 1, "c": 2}}`` (the shape ``merge_config`` takes)."""
    out: dict[str, Any] = {}
    for key, value in point.items():
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def check_keys(base: Mapping[str, Any], keys: Sequence[str], source: str = "grid") -> None:
    """Every dotted key must name an entry of the configuration ``base`` (a ``to_dict()``), no
    key may lie inside another, and ``estimators`` is set by the sweep's estimator."""
    for key in keys:
        parts = key.split(".")
        if parts[0] == "estimators":
            raise ConfigError(f"{source}: key {key!r}: the estimators are set by --estimator, not by the grid")
        node: Any = base
        for depth, part in enumerate(parts):
            where = ".".join(parts[:depth])
            if not isinstance(node, dict):
                raise ConfigError(f"{source}: key {key!r} is not in the configuration ({where} is a value, "
                                  f"not an object)")
            if part not in node:
                raise ConfigError(f"{source}: key {key!r} is not in the configuration "
                                  f"({part!r} is not a key of {where or 'the configuration'})")
            node = node[part]
        inner = [other for other in keys if other.startswith(key + ".")]
        if inner:
            raise ConfigError(f"{source}: key {inner[0]!r} lies inside key {key!r}")


def validate_points(base: Any, grid: Mapping[str, Any], source: str = "grid") -> list[tuple[dict[str, Any], Any]]:
    """(point, ReplayConfig) for every grid point over the base ``ReplayConfig``: the keys
    checked (``check_keys``), each point built by ``ReplayConfig.from_dict(merge_config(base,
    point))``; the first invalid point is a ConfigError naming ``source`` and the point."""
    from tools.cmd_replay import merge_config
    from tools.pipeline import ReplayConfig

    points = expand_grid(grid, source)
    base_dict = base.to_dict()
    check_keys(base_dict, list(grid), source)
    out = []
    for i, point in enumerate(points):
        try:
            config = ReplayConfig.from_dict(merge_config(base_dict, nested_override(point)))
        except (ConfigError, TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: point {i} ({describe_point(point)}): {exc}") from None
        out.append((point, replace(config, estimators=base.estimators)))
    return out


def describe_point(point: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in point.items()) or "the base configuration"


# --------------------------------------------------------------------------------------------
# scoring one replay


def score_trajectory(truth: Any, traj: Any, metric: str) -> float:
    """``metric`` (a METRICS name) of ``traj`` against ``truth`` (tools.evaluation.metrics.Truth):
    the statistic of ``error_stats`` over the scored pairs, as ``refrec evaluate`` computes it."""
    from tools.evaluation.metrics import (EvaluationError, align_se2, error_pct_of_distance, error_stats,
                                          estimator_errors)

    quantity, stat, _ = METRICS[metric]
    if quantity == "se2_pct":
        moved, info = align_se2(truth, traj)
        pct = error_pct_of_distance(estimator_errors(truth, moved, info))
        if pct is None:
            raise EvaluationError(f"the truth does not move while {traj.name!r} is scored: no distance for {metric}")
        return pct
    err = estimator_errors(truth, traj)
    if quantity == "horizontal":
        values = err.horizontal_m
    elif err.err_ypr_deg is None:
        raise EvaluationError(f"estimator {traj.name!r} has no attitude to score {metric}")
    else:
        values = err.err_ypr_deg[:, 0]
    return float(getattr(error_stats(values), stat))


def check_truth(rec: Any, label: str, metric: str) -> Any:
    """The recording's truth (``truth_from``), checked to carry attitude for a yaw metric."""
    from tools.evaluation.metrics import truth_from

    try:
        truth = truth_from(rec)
    except RefrecError as exc:
        raise RefrecError(str(exc) if str(exc).startswith(label) else f"{label}: {exc}") from None
    if METRICS[metric][0] == "yaw" and (truth.q_wxyz is None or truth.sparse):
        raise ConfigError(f"{label}: its truth ({truth.name}) has no attitude, so {metric} cannot be scored")
    return truth


def score_replay(rec: Any, config: Any, *, room: Any, estimator: str, metric: str,
                 vlp_cache: dict | None = None) -> tuple[float | None, str | None]:
    """(metric, None) of one replay, or (None, reason) when the replay or the score raised a
    RefrecError or the estimator produced no trajectory.  ``vlp_cache``: ``replay``'s, kept
    across the points of a sweep (points that differ only outside the VLP reuse its results)."""
    from tools.evaluation.metrics import truth_from
    from tools.pipeline import replay

    try:
        result = replay(rec, config, room=room, progress=False, vlp_cache=vlp_cache)
        traj = result.trajectories.get(estimator)
        if traj is None:
            said = [n for n in result.notes if n.startswith(estimator)] or result.notes
            return None, f"no {estimator} trajectory ({'; '.join(said) or 'no reason given'})"
        return score_trajectory(truth_from(rec), traj, metric), None
    except RefrecError as exc:
        return None, str(exc) or type(exc).__name__


def score_path(path: str, configs: Sequence[Any], room: Any, estimator: str,
               metric: str) -> list[tuple[float | None, str | None]]:
    """``score_replay`` of each of ``configs`` on the recording at ``path``, in order (the
    process pool's task: a worker reads the recording itself, a Recording's frame loader does
    not pickle, and reuses its VLP across the configurations as the one-process sweep does)."""
    from tools.cmd_replay import load_input

    rec, _ = load_input(path)
    vlp_cache: dict = {}
    return [score_replay(rec, config, room=room, estimator=estimator, metric=metric, vlp_cache=vlp_cache)
            for config in configs]


# --------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class SweepRow:
    """One configuration's scores: ``values[rec]`` is the metric or None (``failed[rec]`` says why)."""

    point: dict[str, Any]
    values: dict[str, float | None]
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def mean(self) -> float | None:
        """Mean over the recordings; None when any failed (or there are none)."""
        vals = list(self.values.values())
        if not vals or any(v is None for v in vals):
            return None
        return math.fsum(vals) / len(vals)

    def to_dict(self) -> dict[str, Any]:
        return {"point": dict(self.point), "values": {k: _finite(v) for k, v in self.values.items()},
                "mean": _finite(self.mean), "failed": dict(self.failed)}


@dataclass(frozen=True)
class SweepResult:
    grid: dict[str, list]
    estimator: str
    metric: str
    recordings: tuple[str, ...]
    held_out: tuple[str, ...]
    rows: tuple[SweepRow, ...]
    baseline: SweepRow
    chosen_index: int | None  # index into rows; None when no point has a mean
    held_out_chosen: SweepRow | None  # the held-out recordings at the chosen point
    held_out_baseline: SweepRow | None  # and at the baseline
    warnings: tuple[str, ...] = ()  # the recordings' own warnings, each prefixed with its path

    @property
    def chosen(self) -> SweepRow | None:
        return None if self.chosen_index is None else self.rows[self.chosen_index]

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` document (no NaN: null instead)."""
        chosen_ho = self.held_out_chosen or SweepRow({}, {})
        base_ho = self.held_out_baseline or SweepRow({}, {})
        return {
            "grid": self.grid, "estimator": self.estimator, "metric": self.metric,
            "recordings": list(self.recordings), "held_out": list(self.held_out),
            "rows": [row.to_dict() for row in self.rows],
            "baseline": self.baseline.to_dict(),
            "chosen": None if self.chosen is None else self.chosen.to_dict(),
            "chosen_index": self.chosen_index,
            "held_out_scores": {"chosen": {k: _finite(v) for k, v in chosen_ho.values.items()},
                                "baseline": {k: _finite(v) for k, v in base_ho.values.items()}},
            "held_out_failed": {"chosen": dict(chosen_ho.failed), "baseline": dict(base_ho.failed)},
        }


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def choose(rows: Sequence[SweepRow]) -> int | None:
    """Index of the row with the lowest mean (the earliest of equal ones); None if no row has one."""
    best = None
    for i, row in enumerate(rows):
        m = row.mean
        if m is not None and math.isfinite(m) and (best is None or m < rows[best].mean):
            best = i
    return best


# --------------------------------------------------------------------------------------------
# the sweep


def _config_key(config: Any) -> str:
    return json.dumps(config.to_dict(), sort_keys=True, default=repr)


def _run_tasks(tasks: list[tuple[str, Any]], loaded: Mapping[str, Any], *, room: Any, estimator: str, metric: str,
               pool: Any, progress: bool, desc: str, vlp_cache: dict) -> list[tuple[float | None, str | None]]:
    """Scores of (recording, config) tasks in task order: in this process with the loaded
    recordings (``pool`` None; the VLP results reused through ``vlp_cache``) or in the process
    pool, one job per recording with all its configurations (``score_path``)."""
    if pool is None:
        scores = (score_replay(loaded[rec], config, room=room, estimator=estimator, metric=metric,
                               vlp_cache=vlp_cache) for rec, config in tasks)
        if progress and tasks:
            from tqdm import tqdm

            scores = tqdm(scores, total=len(tasks), desc=desc, unit="replay")
        return list(scores)
    recs = list(dict.fromkeys(rec for rec, _ in tasks))  # first-seen order
    jobs = [[c for r, c in tasks if r == rec] for rec in recs]
    n = len(recs)
    per_rec = pool.map(score_path, recs, jobs, [room] * n, [estimator] * n, [metric] * n)  # in order
    if progress and recs:
        from tqdm import tqdm

        per_rec = tqdm(per_rec, total=n, desc=desc, unit="recording")
    done = {rec: iter(scores) for rec, scores in zip(recs, per_rec)}
    return [next(done[rec]) for rec, _ in tasks]


def _score_pairs(pairs: Sequence[tuple[Any, str]], loaded: Mapping[str, Any], cache: dict,
                 **kwargs: Any) -> list[tuple[float | None, str | None]]:
    """The score of every (config, recording) pair, in order; a configuration equal to one in
    ``cache`` (or earlier in ``pairs``) is not replayed again on the same recording."""
    keyed = [((_config_key(config), rec), config) for config, rec in pairs]
    todo: dict[tuple[str, str], Any] = {}
    for key, config in keyed:
        if key not in cache:
            todo.setdefault(key, config)
    results = _run_tasks([(rec, config) for (_, rec), config in todo.items()], loaded, **kwargs)
    cache.update(zip(todo, results))
    return [cache[key] for key, _ in keyed]


def _row(point: dict[str, Any], recs: Sequence[str], scores: Sequence[tuple[float | None, str | None]]) -> SweepRow:
    values = {rec: v for rec, (v, _) in zip(recs, scores)}
    failed = {rec: why for rec, (v, why) in zip(recs, scores) if v is None}
    return SweepRow(dict(point), values, failed)


def run_sweep(recordings: Sequence[str | Path], grid: Mapping[str, Any], *, base_config: Any, room: Any = None,
              estimator: str = "fused", metric: str = "horizontal_p90_m", held_out: Sequence[str | Path] = (),
              jobs: int = 1, progress: bool = False, grid_source: str = "grid") -> SweepResult:
    """Sweep ``grid`` over ``base_config`` (a ReplayConfig) on the tune ``recordings`` (folders or
    refrec MCAPs), choose a point (module docstring), then score the ``held_out`` recordings at the
    baseline and the chosen point.  ``room`` overrides every recording's room.  Grid and
    arguments are checked, and every recording read and its truth checked, before any replay.
    ``jobs > 1`` spawns worker processes, so a script calling this needs the
    ``if __name__ == "__main__":`` guard (the ``refrec`` command has it)."""
    from tools.cmd_replay import load_input
    from tools.pipeline import ESTIMATORS

    if metric not in METRICS:
        raise ConfigError(f"unknown metric {metric!r}; choose from {', '.join(METRICS)}")
    if estimator not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {estimator!r}; choose from {', '.join(ESTIMATORS)}")
    if not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs must be an integer >= 1, got {jobs!r}")
    tune = tuple(str(r) for r in recordings)
    hold = tuple(str(r) for r in held_out)
    if not tune:
        raise ConfigError("the sweep needs at least one tune recording")
    for name, group in (("recordings", tune), ("held-out recordings", hold)):
        dup = sorted({r for r in group if group.count(r) > 1})
        if dup:
            raise ConfigError(f"{name}: {', '.join(dup)} given more than once")
    both = sorted(set(tune) & set(hold))
    if both:
        raise ConfigError(f"{', '.join(both)}: both a tune and a held-out recording")
    base = replace(base_config, estimators=(estimator,))
    points = validate_points(base, grid, grid_source)
    loaded = {}
    for rec in (*tune, *hold):
        loaded[rec] = load_input(rec)[0]
        check_truth(loaded[rec], rec, metric)
    warnings = tuple(f"{rec}: {w}" for rec in loaded for w in loaded[rec].warnings)
    configs = [config for _, config in points]
    cache: dict[tuple[str, str], tuple[float | None, str | None]] = {}  # (config key, recording) -> score
    pool = None
    if jobs > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawned, not forked: this process may hold threads (numba, BLAS)
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))
    try:
        kwargs = dict(room=room, estimator=estimator, metric=metric, pool=pool, progress=progress, vlp_cache={})
        # phase 1: every point and the baseline on the tune recordings, the baseline on the held-out ones
        pairs = [(config, rec) for config in (*configs, base) for rec in tune] + [(base, rec) for rec in hold]
        scores = _score_pairs(pairs, loaded, cache, desc="sweep", **kwargs)
        n = len(tune)
        rows = tuple(_row(point, tune, scores[i * n:(i + 1) * n]) for i, (point, _) in enumerate(points))
        baseline = _row({}, tune, scores[len(points) * n:(len(points) + 1) * n])
        held_base = _row({}, hold, scores[(len(points) + 1) * n:]) if hold else None
        chosen = choose(rows)  # from the tune rows only
        held_chosen = None
        if hold and chosen is not None:  # phase 2: the held-out recordings at the chosen point
            pairs = [(configs[chosen], rec) for rec in hold]
            held_chosen = _row(rows[chosen].point, hold, _score_pairs(pairs, loaded, cache, desc="held out", **kwargs))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return SweepResult(dict(grid), estimator, metric, tune, hold, rows, baseline, chosen, held_chosen, held_base,
                       warnings)


# --------------------------------------------------------------------------------------------
# the table


def recording_labels(paths: Sequence[str]) -> dict[str, str]:
    """Short column labels: the folder or file name, the full path where two names collide."""
    names = [Path(p).name or p for p in paths]
    return {p: (n if names.count(n) == 1 else p) for p, n in zip(paths, names)}


def _fmt(value: float | None, unit: str, sign: str = "") -> str:
    if value is None:
        return "failed"
    return f"{value:{sign}.4f}" if unit == "m" else f"{value:{sign}.3f}"


def _diff(a: float | None, b: float | None, unit: str) -> str:
    return "-" if a is None or b is None else _fmt(a - b, unit, "+")


def _table(header: list[str], rows: list[list[str]], left: int) -> list[str]:
    """Columns: the first ``left`` left-aligned, the rest right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return [line(header), "  ".join("-" * w for w in widths), *(line(r) for r in rows)]


def format_table(result: SweepResult) -> str:
    """The printed table: one row per grid point (its values, the metric per tune recording and
    the mean; the chosen one marked with *), the baseline row, the failures, then the held-out
    recordings at the chosen point and at the baseline."""
    unit = METRICS[result.metric][2]
    keys, tune = list(result.grid), result.recordings
    labels = recording_labels(list(tune) + list(result.held_out))
    base = result.baseline
    body = [["*" if i == result.chosen_index else "", str(i), *(json.dumps(row.point[k]) for k in keys),
             *(_fmt(row.values[r], unit) for r in tune), _fmt(row.mean, unit)] for i, row in enumerate(result.rows)]
    body.append(["", "base", *("-" for _ in keys), *(_fmt(base.values[r], unit) for r in tune), _fmt(base.mean, unit)])
    lines = [f"sweep: {result.estimator} {result.metric} on {len(tune)} tune recording(s), {len(result.rows)} "
             "point(s) + the baseline (base = the base configuration); * = chosen (lowest mean)", ""]
    lines += _table(["", "#", *keys, *(labels[r] for r in tune), "mean"], body, 2 + len(keys))
    named = [(f"point {i}", row) for i, row in enumerate(result.rows)] + [("the baseline", base)]
    lines += [f"failed: {name} on {labels[rec]}: {why}" for name, row in named for rec, why in row.failed.items()]
    if result.chosen is None:
        lines += ["", "chosen: none (every point failed on some tune recording)"]
    else:
        lines += ["", f"chosen: point {result.chosen_index} ({describe_point(result.chosen.point)}), mean "
                      f"{_fmt(result.chosen.mean, unit)} against the baseline's {_fmt(base.mean, unit)}"]
    if result.held_out:
        chosen = result.held_out_chosen or SweepRow({}, {r: None for r in result.held_out}, {})
        held_base = result.held_out_baseline
        rows = [[labels[r], _fmt(chosen.values[r], unit), _fmt(held_base.values[r], unit),
                 _diff(chosen.values[r], held_base.values[r], unit)] for r in result.held_out]
        rows.append(["mean", _fmt(chosen.mean, unit), _fmt(held_base.mean, unit),
                     _diff(chosen.mean, held_base.mean, unit)])
        lines += ["", f"held out ({result.estimator} {result.metric}; not used for the choice):"]
        lines += _table(["recording", "chosen", "baseline", "chosen - baseline"], rows, 1)
        lines += [f"failed: held out {labels[rec]} at the {name}: {why}" for name, row in
                  (("chosen point", chosen), ("baseline", held_base)) for rec, why in row.failed.items()]
    return "\n".join(lines) + "\n"
