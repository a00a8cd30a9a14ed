"""`make demo`: the whole workflow of a user on the built-in paper scenario.

simulate paper-calib -> calibrate the room -> simulate paper-walk -> replay (fused, vlp, pdr)
-> evaluate (metrics.json, plots, report.html) -> print the fused vs VLP-only vs PDR-only table.

Every step is the library call behind the matching `refrec` command, so each can be rerun by
hand (the commands are printed as it goes).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path


def _step(message: str) -> float:
    print(f"\n== {message}", flush=True)
    return time.perf_counter()


def run_demo(out: Path, *, seed: int = 0, walk_duration_s: float | None = None,
             calib_duration_s: float | None = None, progress: bool = True) -> dict:
    from datasets.recording import read_recording, read_room_yaml, write_tum
    from datasets.sim import simulate
    from tools.cmd_compare import compare_paths
    from tools.cmd_evaluate import evaluate_path
    from tools.evaluation.compare import format_table
    from tools.evaluation.report import write_evaluation
    from tools.pipeline import ReplayConfig, replay
    from vlp.calibration import calibrate_recording, write_calibrated_room

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    calib_dir, walk_dir = out / "paper-calib", out / "paper-walk"
    room_path, run_dir, report_dir = out / "paper-room.yaml", out / "run", out / "report"
    cut = lambda d: f" --duration {d:g}" if d else ""  # noqa: E731

    t0 = _step(f"refrec simulate paper-calib --out {calib_dir} --seed {seed}{cut(calib_duration_s)}")
    simulate("paper-calib", calib_dir, seed=seed, duration_s=calib_duration_s, progress=progress)
    print(f"   {time.perf_counter() - t0:.1f} s")

    t0 = _step(f"refrec calibrate {calib_dir} --out {room_path} --max-motion-m 0.3")
    calib = read_recording(calib_dir)
    config = ReplayConfig(estimators=("fused", "vlp", "pdr"))
    calibration = calibrate_recording(calib, config.vlp, max_motion_m=0.3)
    write_calibrated_room(room_path, calib.room, calibration)
    print(f"   {time.perf_counter() - t0:.1f} s")

    t0 = _step(f"refrec simulate paper-walk --out {walk_dir} --seed {seed + 1}{cut(walk_duration_s)}")
    simulate("paper-walk", walk_dir, seed=seed + 1, duration_s=walk_duration_s, progress=progress)
    print(f"   {time.perf_counter() - t0:.1f} s")

    t0 = _step(f"refrec replay {walk_dir} --room {room_path} --estimators fused,vlp,pdr --tum-dir {run_dir}")
    walk = read_recording(walk_dir)
    room = read_room_yaml(room_path)
    result = replay(walk, config, room=room, progress=progress)
    for name, traj in result.trajectories.items():
        write_tum(run_dir / f"{name}.tum", traj)
    for note in result.notes:
        print(f"   {note}")
    print(f"   {time.perf_counter() - t0:.1f} s")

    t0 = _step(f"refrec evaluate {run_dir} --recording {walk_dir} --report {report_dir}")
    evaluation, trajectories, _ = evaluate_path(run_dir, recording=walk_dir, name="paper-walk")
    write_evaluation(report_dir, evaluation, trajectories, room)
    print(f"   {time.perf_counter() - t0:.1f} s")

    _step(f"refrec compare {report_dir}")
    table = compare_paths([report_dir])
    print(format_table(table), end="")
    print(f"\nreport: {report_dir / 'report.html'}")
    return table


def main(argv: list[str] | None = None) -> int:
    from tools.blas import limit_blas_threads

    limit_blas_threads()  # before run_demo imports numpy (tools/blas.py)
    parser = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/demo", help="work folder (replaced)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--walk-duration", type=float, default=None, help="cut paper-walk to S seconds")
    parser.add_argument("--calib-duration", type=float, default=None, help="cut paper-calib to S seconds")
    args = parser.parse_args(argv)
    from datasets.errors import RefrecError

    try:
        run_demo(Path(args.out), seed=args.seed, walk_duration_s=args.walk_duration,
                 calib_duration_s=args.calib_duration, progress=sys.stderr.isatty())
    except RefrecError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
