"""The issue's live target as a benchmark (not a unit test): ``python -m tools.live.soak``.

``soak(duration_s=120)``:
1. simulates ``paper-walk`` for ``duration_s`` (``datasets.sim.simulate``, seed 0); the
   scenario's lanes last ~57 s, so for longer soaks the walk goes there and back again
   (``round_trip_scenario``: the waypoints, then the same ones in reverse order, repeated);
2. plays it in real time through the loopback network path and tracks it live
   (``tools.live.session.sim_session``, UDP IMU + MJPEG over HTTP), sampling this process's
   resident memory every second;
3. replays the same walk offline with the same VLP hop (``vlp.estimator.run_vlp`` +
   ``fusion.run.run_fused``) and scores both fused trajectories against the ground truth
   (position error at the fused output instants, room frame, no alignment);
and prints: latency frame arrival -> fused pose (p50/p95/max), memory (RSS at start/mid/end
and its slope over the second half), accuracy (RMSE and p90 of the position error, live vs
offline, and their ratio; the target is ratio <= 1.10), plus drop/late counts.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux /proc; 0 where unavailable)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError):
        return 0.0


class MemorySampler:
    def __init__(self, period_s: float = 1.0, max_samples: int = 100_000):
        self.period_s, self.max_samples = period_s, max_samples
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set() and len(self.samples) < self.max_samples:
            self.samples.append((time.monotonic() - t0, rss_mb()))
            self._stop.wait(self.period_s)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def summary(self) -> dict:
        if len(self.samples) < 4:
            return {"samples": len(self.samples)}
        t, m = np.array(self.samples).T
        half = t >= t[-1] / 2
        slope = float(np.polyfit(t[half], m[half], 1)[0] * 60.0) if half.sum() >= 2 else float("nan")
        return {"samples": len(t), "rss_start_mb": float(m[0]), "rss_mid_mb": float(np.interp(t[-1] / 2, t, m)),
                "rss_end_mb": float(m[-1]), "rss_max_mb": float(m.max()), "slope_second_half_mb_per_min": slope}


def position_errors(t_ns: np.ndarray, p_m: np.ndarray, gt) -> np.ndarray:
    """|p - p_true| at the estimate instants inside the truth's span (linear interpolation)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    inside = (t_ns >= gt.t_ns[0]) & (t_ns <= gt.t_ns[-1])
    truth = np.column_stack([np.interp(t_ns[inside], gt.t_ns, gt.p_m[:, k]) for k in range(3)])
    return np.linalg.norm(np.asarray(p_m)[inside] - truth, axis=1)


def _scores(err: np.ndarray) -> dict:
    if not len(err):
        return {"n": 0}
    return {"n": int(len(err)), "rmse_m": float(np.sqrt(np.mean(err**2))), "p50_m": float(np.percentile(err, 50)),
            "p90_m": float(np.percentile(err, 90))}


def round_trip_scenario(name: str, out_path: Path, repeats: int) -> Path:
    """A copy of a walk scenario whose waypoints go there and back ``repeats`` times."""
    import yaml

    from datasets.sim.scenario import scenario_path

    data = yaml.safe_load(scenario_path(name).read_text(encoding="utf-8"))
    wps = list(data["trajectory"]["waypoints_m"])
    route = list(wps)
    for k in range(repeats):
        back = wps[::-1] if k % 2 == 0 else wps
        route += back[1:]  # no repeated consecutive point
    data["trajectory"]["waypoints_m"] = route
    data["name"] = f"{data.get('name', name)}-round-trip"
    data["description"] = f"{data.get('description', '')} (waypoints there and back, {repeats} extra legs)"
    out_path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out_path


def soak(duration_s: float = 120.0, *, scenario: str = "paper-walk", seed: int = 0, vlp_hop: int = 5,
         vlp_mode: str = "process", recording: str | Path | None = None, out_dir: str | Path | None = None,
         offline: bool = True, verbose: bool = True) -> dict:
    """Run the benchmark (module docstring) and return its figures."""
    from datasets.recording import read_recording
    from fusion.config import FusionConfig
    from fusion.run import run_fused
    from tools.live.session import OutputOptions, SessionConfig, sim_session
    from tools.live.sim_source import simulated_recording
    from tools.live.tracker import TrackerConfig
    from vlp.config import VlpConfig
    from vlp.estimator import run_vlp

    work = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="refrec-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    figures: dict = {"scenario": scenario, "duration_s": duration_s, "vlp_hop": vlp_hop, "vlp_mode": vlp_mode}
    t = time.monotonic()
    if recording is None:
        recording = work / "walk"
        if not (Path(recording) / "mav0").is_dir():
            source = scenario
            if scenario == "paper-walk" and duration_s > 55.0:
                source = round_trip_scenario(scenario, work / "scenario.yaml", int(duration_s // 55.0))
            simulated_recording(str(source), recording, seed=seed, duration_s=duration_s)
    figures["simulate_s"] = time.monotonic() - t
    rec = read_recording(recording)
    figures["walk_s"] = rec.duration_s

    config = SessionConfig(tracker=TrackerConfig(vlp_hop=vlp_hop, vlp_mode=vlp_mode))
    out = OutputOptions(mcap=work / "live.mcap", status=False)
    with MemorySampler() as mem:
        report = sim_session(recording, duration_s=duration_s, config=config, out=out)
    figures["memory"] = mem.summary()
    figures["latency"] = report.latency
    figures["counts"] = {"imu": report.imu, "frames": report.frames, "tracker": report.tracker,
                         "imu_stream_rejected": report.extra.get("imu_stream", {}).get("rejected_total"),
                         "player": report.extra.get("player")}
    live_err = np.zeros(0)
    if "fused" in report.trajectories and rec.groundtruth is not None:
        tl, pl, _ = report.trajectories["fused"]
        live_err = position_errors(tl, pl, rec.groundtruth)
    figures["live"] = _scores(live_err)

    if offline:
        t = time.monotonic()
        _, results = run_vlp(rec, config=replace(VlpConfig(), hop=vlp_hop))
        fixes = [r.measurement for r in results if r.measurement is not None]
        off = run_fused(rec.imu, rec.imu_model, fixes, FusionConfig())
        off_err = position_errors(off.trajectory.t_ns, off.trajectory.p_m, rec.groundtruth)
        figures["offline"] = {**_scores(off_err), "vlp_solves": len(results), "fixes": len(fixes),
                              "replay_s": time.monotonic() - t}
        if len(off_err) and len(live_err):
            figures["accuracy_ratio_rmse"] = figures["live"]["rmse_m"] / figures["offline"]["rmse_m"]
            figures["accuracy_ratio_p90"] = figures["live"]["p90_m"] / figures["offline"]["p90_m"]
    if verbose:
        print(format_figures(figures))
    (work / "soak.json").write_text(json.dumps(figures, indent=2, default=str) + "\n", encoding="utf-8")
    return figures


def format_figures(f: dict) -> str:
    lat = f.get("latency", {}).get("frame_to_fused", {})
    mem = f.get("memory", {})
    lines = [f"soak: {f['scenario']} {f['duration_s']:g} s (walk {f.get('walk_s', 0):.1f} s), VLP hop {f['vlp_hop']} "
             f"({f['vlp_mode']})"]
    if lat:
        lines.append(f"  latency frame arrival -> fused pose: p50 {lat['p50_ms']:.1f} ms, p95 {lat['p95_ms']:.1f} ms, "
                     f"max {lat['max_ms']:.1f} ms over {lat['count']} fixes (target p95 < 100 ms)")
    if "rss_start_mb" in mem:
        lines.append(f"  memory RSS: start {mem['rss_start_mb']:.0f} MB, mid {mem['rss_mid_mb']:.0f} MB, "
                     f"end {mem['rss_end_mb']:.0f} MB, slope over the 2nd half "
                     f"{mem['slope_second_half_mb_per_min']:+.1f} MB/min")
    live, off = f.get("live", {}), f.get("offline", {})
    if live.get("n"):
        lines.append(f"  live fused: RMSE {live['rmse_m']:.3f} m, p90 {live['p90_m']:.3f} m ({live['n']} poses)")
    if off.get("n"):
        lines.append(f"  offline fused (same hop): RMSE {off['rmse_m']:.3f} m, p90 {off['p90_m']:.3f} m "
                     f"({off['fixes']} fixes of {off['vlp_solves']} solves)")
    if "accuracy_ratio_rmse" in f:
        lines.append(f"  live / offline: RMSE x{f['accuracy_ratio_rmse']:.3f}, p90 x{f['accuracy_ratio_p90']:.3f} "
                     "(target <= 1.10)")
    c = f.get("counts", {})
    if c:
        lines.append(f"  frames dropped {c['frames']['queue_dropped']}, missing upstream {c['frames']['missing_upstream']}, "
                     f"imu late {c['imu']['late']}, imu rejected {c['imu_stream_rejected']}, "
                     f"VLP fixes {c['tracker'].get('fixes')} (busy skips {c['tracker'].get('vlp_skipped_busy')})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.live.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--scenario", default="paper-walk")
    parser.add_argument("--recording", help="use this recording instead of simulating")
    parser.add_argument("--out-dir", help="keep the walk, live.mcap and soak.json here")
    parser.add_argument("--vlp-hop", type=int, default=5)
    parser.add_argument("--vlp-mode", choices=("process", "thread", "sync"), default="process")
    parser.add_argument("--no-offline", action="store_true")
    args = parser.parse_args(argv)
    soak(args.duration, scenario=args.scenario, vlp_hop=args.vlp_hop, vlp_mode=args.vlp_mode,
         recording=args.recording, out_dir=args.out_dir, offline=not args.no_offline)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
