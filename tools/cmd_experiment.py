"""`refrec experiment NAME --json OUT [--seed N] [--quick] [--plots DIR] [--room ROOM.yaml]
[--ranging R] [--seeds N] [--recordings DIR]`: one of the paper's
experiments on the simulator (tools/experiments), or one of issue 5's walking experiments
(shadow-walk, materials-walk: tools/cmd_experiment_walks.py); prints a compact table and writes
the JSON figures."""
from __future__ import annotations

import argparse

NAMES = ("ranging", "poi-size", "exposure", "ambient", "multipath", "static6dof", "combinations")
WALKS = ("shadow-walk", "materials-walk")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=NAMES + WALKS, help="the experiment")
    parser.add_argument("--json", required=True, metavar="OUT", help="write the figures to this JSON file")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random stream (default 0)")
    parser.add_argument("--quick", action="store_true", help="few estimates and settings (seconds, for tests)")
    parser.add_argument("--plots", default=None, metavar="DIR", help="walk experiments: write error heat maps (PNG) here")
    from tools.cmd_experiment_walks import add_walk_options

    add_walk_options(parser)


def _f(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def table(name: str, r: dict) -> str:
    """A compact text table of the figures ``r`` of experiment ``name``."""
    lines = []
    if name == "ranging":
        lines.append("material           d0   mean_err  std    p90")
        for mat, v in r["materials"].items():
            for d0, s in v["d0"].items():
                lines.append(f"{mat:<18} {d0:>4} {_f(s['mean_error_m']):>8} {_f(s['std_m']):>6} {_f(s['p90_abs_m']):>6}")
    elif name == "poi-size":
        lines.append("n  POI_px  std_m  mean_err_m  p90_m")
        for n, s in r["n"].items():
            lines.append(f"{n:<2} {s['poi_px']:>6} {_f(s['std_m']):>6} {_f(s['mean_error_m']):>10} {_f(s['p90_abs_m']):>6}")
    elif name == "exposure":
        lines.append("setting          mean_abs_m  std_m")
        for k, s in r["grid"].items():
            lines.append(f"{k:<16} {_f(s['mean_abs_m']):>10} {_f(s['std_m']):>6}" + (f"  ({s['reason']})" if s.get("reason") else ""))
    elif name == "ambient":
        lines.append("setting       p50_m  p90_m  mean_err_m")
        for k, s in r["settings"].items():
            lines.append(f"{k:<12} {_f(s['cdf_abs_error_m'].get('q50')):>6} {_f(s['all']['p90_abs_m']):>6} "
                         f"{_f(s['all']['mean_error_m']):>10}")
    elif name == "multipath":
        lines.append("wall_m  amplitude/amp(0.5m)  amp/no_wall  range_err_m")
        for k, s in r["walls"].items():
            lines.append(f"{k:>6} {_f(s['normalised_at_0.5m']):>20} {_f(s['amplitude_over_no_wall']):>12} "
                         f"{_f(s['range_error_no_wall_calibration']['mean_error_m']):>12}")
    elif name == "static6dof":
        axes = ("x_m", "y_m", "z_m", "pitch_deg", "roll_deg", "yaw_deg")
        lines.append(f"{'p90':<18}" + "".join(f"{a:>10}" for a in axes))
        for m, v in r["methods"].items():
            lines.append(f"{m:<18}" + "".join(f"{_f(v['p90'][a]):>10}" for a in axes))
        lines.append(f"{'paper':<18}" + "".join(f"{_f(r['paper']['p90'][a], 4):>10}" for a in axes))
        ratio = r["crb"]["ratio_std_over_sqrt_crb"].get("joint_calibrated")
        if ratio:
            lines.append("joint_calibrated std/sqrt(CRB): " + " ".join(f"{k}={_f(v, 2)}" for k, v in ratio.items()))
    elif name == "combinations":
        for variant, v in r.get("variants", {"calibration_free": {"sizes": r["sizes"]}}).items():
            lines.append(f"{variant}: POIs  subsets  min_p90  median_p90  max_p90 (deg)")
            for k, s in v["sizes"].items():
                lines.append(f"{'':>{len(variant) + 2}}{k:>4} {s['n_subsets']:>8} {_f(s['min_p90_deg'], 2):>8} "
                             f"{_f(s['median_p90_deg'], 2):>11} {_f(s['max_p90_deg'], 2):>8}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    if args.name in WALKS:
        from tools import cmd_experiment_walks

        return cmd_experiment_walks.run(args)
    from tools.experiments import run_experiment

    result = run_experiment(args.name, seed=args.seed, quick=args.quick)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    print(table(args.name, result))
    print(f"figures: {out}" + (f" ({result['seconds']} s)" if "seconds" in result else ""))
    return 0
