"""The issue's live target as a benchmark (not a unit test): ``python -m tools.live.soak``.

``soak(duration_s=120)``:
1. simulates ``paper-walk`` for ``duration_s`` (``datasets.sim.simulate``, seed 0); the
   scenario's lanes last ~57 s, so for longer soaks the walk goes there and back again
   (``round_trip_scenario``: the waypoints, then the same ones in reverse order, repeated);
2. the room: ``--room FILE`` if given, else (paper rooms) the calibrated copy of the quick
   static-stop calibration of the paper room (``tools.experiments.calib.calibrate_paper_room``,
   16 known stops, ~2 s; ``refrec calibrate`` on a paper-calib walk is the full procedure), or
   the recording's uncalibrated room.yaml with ``--uncalibrated`` (calibration-free ranging: a
   fit of eq. (8) in every window, 50-400 ms per solve here, see ``tools.live.vlp_stage``);
3. plays it in real time through the loopback network path and tracks it live
   (``tools.live.session.sim_session``, UDP IMU + MJPEG over HTTP, ``--motion`` as
   ``refrec live``), sampling this process's resident memory and the load average every second;
4. replays the same walk offline with the same room, motion model, VLP configuration and hop
   (``tools.pipeline.replay``; for the strapdown motions with the live fusion configuration,
   ``tools.live.session.live_fusion_config``; for handheld the reference is the offline filter
   with the switches the live tracker runs, ``tools.live.pdr_tracker.live_filter_config``, so
   the ratio measures the streaming; the offline default's figures, with the switches that are
   off live, are printed beside it) and scores the fused trajectories against the
   ground truth (position error at each trajectory's own output instants, room frame, no
   alignment);
and prints: latency, memory (RSS at start/mid/end and its slope over the second half), accuracy
(RMSE and p90 of the position error, live vs offline, and their ratio; the target is ratio <=
1.10 against the replay's own, for handheld the offline default: since session 14 the
ratio against the same filter offline is printed as what the streaming alone costs, because
the live default now runs the walk model, whose offline interpolation is far better than its
newest state), drop/late counts, and the load average (1 min) at start/mid/end beside them.

Handheld's live output is ``PdrLiveConfig.output_delay_s`` D late (0 by default, the newest
state with the walk model since session 14, ``--no-live-switches`` the output of sessions 2-13;
``--output-delay 1.5`` the opt-in delayed output): each pose is scored at the
instant it describes, and the printout names D, the pose latency D + processing (IMU sample ->
pose, ``imu_to_pose``) and "frame_to_output" (frame arrival -> the delayed output at the fix's
instant) beside the filter-state latency below.

Latency (the issue's "frame arrival -> fused pose"), per VLP fix: from the moment the camera
thread received the frame that closed the fix's DFT window (``Frame.arrival_ns``, local
monotonic clock, after MJPEG decoding) to the moment the tracking loop handed out the first
fused pose whose state includes that fix (the ``fix_fused`` event, emitted with that pose;
``runner.LiveRunner._events``).  It spans the frame queue, the window snapshot, the solve in the
VLP worker, collecting the result and the filter update.  Fixes the filter gated out count too
(they were processed); windows the worker skipped while busy have no fix and no latency.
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
        self.loads: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set() and len(self.samples) < self.max_samples:
            self.samples.append((time.monotonic() - t0, rss_mb()))
            self.loads.append(load_average())
            self._stop.wait(self.period_s)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def load_summary(self) -> dict:
        if not self.loads:
            return {}
        return {"run_mid": self.loads[len(self.loads) // 2], "run_max": max(self.loads),
                "run_mean": float(np.mean(self.loads))}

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


def compare_fixes(live: tuple[np.ndarray, np.ndarray], offline) -> dict:
    """Live fixes (t_ns, p_m) against the offline replay's (``PoseMeasurement``s): how many
    describe the same instants, and how far apart those are (the JPEG frames' effect)."""
    t_live, p_live = np.asarray(live[0], np.int64), np.asarray(live[1], float)
    off = {int(m.t_ns): np.asarray(m.p_m, float) for m in offline}
    both = [i for i, t in enumerate(t_live.tolist()) if t in off]
    d = np.array([np.abs(p_live[i] - off[int(t_live[i])]).max() for i in both])
    return {"live": int(len(t_live)), "offline": len(off), "same_instants": len(both),
            "max_abs_dp_m": float(d.max()) if len(d) else None,
            "median_abs_dp_m": float(np.median(d)) if len(d) else None}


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


def load_average() -> float:
    """The 1-minute load average (0 where unavailable)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return 0.0


def soak_room(rec, scenario: str, room: str | Path | None, calibrated: bool, vlp_config, seed: int = 0):
    """(room, description) for the soak (module docstring, point 2)."""
    if room is not None:
        from datasets.recording import read_room_yaml

        return read_room_yaml(room), f"--room {room}"
    if not calibrated:
        return rec.room, "recording room.yaml (uncalibrated: calibration-free ranging)"
    if not scenario.startswith("paper"):
        return rec.room, f"recording room.yaml (no quick calibration for {scenario}: pass --room)"
    from tools.experiments.calib import calibrate_paper_room, room_with_calibration

    cal, info = calibrate_paper_room(seed, True, vlp_config)
    return room_with_calibration(rec.room, cal), f"quick static-stop calibration ({info['seconds']} s)"


def soak(duration_s: float = 120.0, *, scenario: str = "paper-walk", seed: int = 0, vlp_hop: int = 10,
         vlp_mode: str = "thread", recording: str | Path | None = None, out_dir: str | Path | None = None,
         offline: bool = True, verbose: bool = True, motion: str = "handheld", room: str | Path | None = None,
         calibrated: bool = True, pdr_live=None) -> dict:
    """Run the benchmark (module docstring) and return its figures.  ``pdr_live``: the live PDR
    tracker's ``PdrLiveConfig`` (default: ``SessionConfig``'s)."""
    from datasets.recording import read_recording
    from tools.live.session import OutputOptions, SessionConfig, live_fusion_config, sim_session
    from tools.live.sim_source import simulated_recording
    from tools.live.tracker import TrackerConfig
    from tools.pipeline import ReplayConfig, replay

    work = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="refrec-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    figures: dict = {"scenario": scenario, "duration_s": duration_s, "vlp_hop": vlp_hop, "vlp_mode": vlp_mode,
                     "motion": motion, "load_1min": {"start": load_average()}}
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

    preset = ReplayConfig.preset(motion, ("fused",))
    vlp_config = replace(preset.vlp, hop=vlp_hop)
    the_room, figures["room"] = soak_room(rec, scenario, room, calibrated, vlp_config, seed)
    config = SessionConfig(tracker=TrackerConfig(vlp_hop=vlp_hop, vlp_mode=vlp_mode), motion=motion, vlp=vlp_config)
    if pdr_live is not None:
        config = replace(config, pdr_live=pdr_live)
    figures["pdr_live"] = {"live_switches": list(config.pdr_live.live_switches),
                           "extrapolate_max_steps": config.pdr_live.extrapolate_max_steps,
                           "extrapolate_horizon_s": config.pdr_live.extrapolate_horizon_s,
                           "output_delay_s": config.pdr_live.output_delay_s if motion == "handheld" else 0.0}
    out = OutputOptions(mcap=work / "live.mcap", status=False)
    with MemorySampler() as mem:
        report = sim_session(recording, duration_s=duration_s, config=config, out=out, room=the_room)
    figures["memory"] = mem.summary()
    # The soak keeps every pose for scoring (64 B each, ~0.8 MB/min at 200 Hz); `refrec live`
    # keeps them only with --tum (RunnerConfig.keep_estimates).
    figures["memory"]["kept_trajectories_mb"] = sum(a.nbytes for tr in report.trajectories.values()
                                                    for a in tr if a is not None) / 1e6
    figures["load_1min"].update(mem.load_summary())
    figures["latency"] = report.latency
    figures["queues"] = {k: v for k, v in report.queues.items() if k != "observer_errors"}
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
        cfg = replace(preset, vlp=vlp_config)
        if motion != "handheld":
            cfg = replace(cfg, fusion=live_fusion_config(preset.fusion))
        res = replay(rec, cfg, room=the_room)
        off = res.trajectories.get("fused")
        off_err = np.zeros(0) if off is None else position_errors(off.t_ns, off.p_m, rec.groundtruth)
        figures["offline"] = {**_scores(off_err), "vlp_solves": len(res.vlp_results), "fixes": len(res.measurements),
                              "replay_s": time.monotonic() - t}
        if motion == "handheld":  # the reference: the offline filter with the live tracker's switches
            from fusion.pdr_filter import run_pdr_fused
            from tools.live.pdr_tracker import live_filter_config

            live_cfg, off_live = live_filter_config(cfg.pdr_filter, config.pdr_live.live_switches)
            figures["filter_off_live"] = list(off_live)
            if off_live and res.measurements:
                figures["offline_default"] = figures["offline"]
                same = run_pdr_fused(rec.imu, res.measurements, cfg.pdr, live_cfg).trajectory
                off_err = position_errors(same.t_ns, same.p_m, rec.groundtruth)
                figures["offline"] = {**_scores(off_err), "vlp_solves": len(res.vlp_results),
                                      "fixes": len(res.measurements), "replay_s": time.monotonic() - t,
                                      "filter": "live_filter_config(offline default)"}
        if "vlp" in report.trajectories:
            figures["fixes_live_vs_offline"] = compare_fixes(report.trajectories["vlp"][:2], res.measurements)
        if len(off_err) and len(live_err):
            figures["accuracy_ratio_rmse"] = figures["live"]["rmse_m"] / figures["offline"]["rmse_m"]
            figures["accuracy_ratio_p90"] = figures["live"]["p90_m"] / figures["offline"]["p90_m"]
    figures["load_1min"]["end"] = load_average()
    if verbose:
        print(format_figures(figures))
    (work / "soak.json").write_text(json.dumps(figures, indent=2, default=str) + "\n", encoding="utf-8")
    return figures


def format_figures(f: dict) -> str:
    lat = f.get("latency", {}).get("frame_to_fused", {})
    lat_out = f.get("latency", {}).get("frame_to_output", {})
    lat_pose = f.get("latency", {}).get("imu_to_pose", {})
    mem = f.get("memory", {})
    load = f.get("load_1min", {})
    pl = f.get("pdr_live", {})
    lines = [f"soak: {f['scenario']} {f['duration_s']:g} s (walk {f.get('walk_s', 0):.1f} s), motion {f['motion']}, "
             f"VLP hop {f['vlp_hop']} ({f['vlp_mode']}), room: {f.get('room')}",
             f"  live PDR tracker: ported switches on {pl.get('live_switches') or 'none'}, "
             + (f"extrapolate_horizon_s {pl.get('extrapolate_horizon_s')}" if "split_steps_at_fixes"
                in (pl.get("live_switches") or ()) else f"extrapolate_max_steps {pl.get('extrapolate_max_steps')}")
             + f"; filter switches off live: {f.get('filter_off_live') or 'none'}",
             (f"  output delay D = {pl['output_delay_s']:g} s: each published pose describes the instant D before its "
              "publication (interpolated between the filter's knots as offline)" if pl.get("output_delay_s")
              else "  output delay D = 0 s: each published pose is the latest state (extrapolated)"),
             f"  load average (1 min): start {load.get('start', 0):.1f}, mid-run {load.get('run_mid', 0):.1f}, "
             f"run max {load.get('run_max', 0):.1f}, end {load.get('end', 0):.1f} (2 cores)"]
    if lat:
        lines.append(f"  latency frame arrival -> fused state including its fix: p50 {lat['p50_ms']:.1f} ms, p95 "
                     f"{lat['p95_ms']:.1f} ms, max {lat['max_ms']:.1f} ms over {lat['count']} fixes (target p95 < 100 ms)")
    D = pl.get("output_delay_s") or 0.0
    if D and lat_pose:
        lines.append(f"  latency of the published pose (IMU sample -> pose) = D + processing: {D * 1e3:.0f} ms + p50 "
                     f"{lat_pose['p50_ms']:.1f} / p95 {lat_pose['p95_ms']:.1f} ms")
    if D and lat_out:
        lines.append(f"  latency frame arrival -> the delayed output at the fix's instant: p50 {lat_out['p50_ms']:.0f} ms, "
                     f"p95 {lat_out['p95_ms']:.0f} ms over {lat_out['count']} fixes")
    if "rss_start_mb" in mem:
        lines.append(f"  memory RSS: start {mem['rss_start_mb']:.0f} MB, mid {mem['rss_mid_mb']:.0f} MB, "
                     f"end {mem['rss_end_mb']:.0f} MB, slope over the 2nd half "
                     f"{mem['slope_second_half_mb_per_min']:+.1f} MB/min (of which the poses kept for scoring: "
                     f"{mem.get('kept_trajectories_mb', 0):.1f} MB over the run)")
    live, off = f.get("live", {}), f.get("offline", {})
    if live.get("n"):
        late = f" (output {D:g} s late)" if D else ""
        lines.append(f"  live fused{late}: RMSE {live['rmse_m']:.3f} m, p90 {live['p90_m']:.3f} m ({live['n']} poses, "
                     "each at the instant it describes)")
    if off.get("n"):
        same = " and the live filter switches" if f.get("offline_default") else ""
        lines.append(f"  offline replay (same room, motion, VLP config, hop{same}): RMSE {off['rmse_m']:.3f} m, "
                     f"p90 {off['p90_m']:.3f} m ({off['fixes']} fixes of {off['vlp_solves']} solves)")
    if "accuracy_ratio_rmse" in f:
        lines.append(f"  live / offline: RMSE x{f['accuracy_ratio_rmse']:.3f}, p90 x{f['accuracy_ratio_p90']:.3f} "
                     + ("(the streaming alone: the same filter offline)" if f.get("offline_default")
                        else "(target <= 1.10)"))
    dflt = f.get("offline_default", {})
    if dflt.get("n") and live.get("n"):
        lines.append(f"  offline replay with the offline default filter (incl. {', '.join(f['filter_off_live'])}, "
                     f"off live): RMSE {dflt['rmse_m']:.3f} m, p90 {dflt['p90_m']:.3f} m; live / that: RMSE "
                     f"x{live['rmse_m'] / dflt['rmse_m']:.3f}, p90 x{live['p90_m'] / dflt['p90_m']:.3f} "
                     "(target <= 1.10: `refrec replay`'s accuracy)")
    fx = f.get("fixes_live_vs_offline")
    if fx:
        gaps = f.get("counts", {}).get("tracker", {}).get("frame_gaps", 0)
        lines.append(f"  fixes live {fx['live']}, offline {fx['offline']}, at the same instants {fx['same_instants']} "
                     f"(apart by median {_mm(fx['median_abs_dp_m'])}, max {_mm(fx['max_abs_dp_m'])}: JPEG frames"
                     + (f"; {gaps} frame hole(s) restarted the VLP window)" if gaps else ")"))
    q = f.get("queues", {})
    if q:
        lines.append("  queue high water: " + ", ".join(f"{k} {v.get('high_water')} (dropped {v.get('dropped')})"
                                                         for k, v in q.items() if isinstance(v, dict)))
    c = f.get("counts", {})
    if c:
        tr = c["tracker"]
        lines.append(f"  frames dropped {c['frames']['queue_dropped']}, missing upstream {c['frames']['missing_upstream']}, "
                     f"imu late {c['imu']['late']} (max {c['imu']['max_lateness_ms']:.0f} ms), imu rejected "
                     f"{c['imu_stream_rejected']}, VLP solves {tr.get('vlp_solved')} (busy skips "
                     f"{tr.get('vlp_skipped_busy')}), fixes {tr.get('fixes')} (late {tr.get('fixes_late', 0)}, "
                     f"dropped {tr.get('fixes_dropped', 0)})")
        lines.append(f"  stages: VLP submit -> result p50 {_ms(tr.get('vlp_solve_ms_p50'))}, p95 "
                     f"{_ms(tr.get('vlp_solve_ms_p95'))}; frame queue p95 {_ms(f['latency'].get('queue', {}).get('p95_ms'))}; "
                     f"PDR update p50 {_ms(tr.get('pdr_update_ms_p50'))}; player: {c['player'].get('late_sends_20ms')} "
                     f"sends > 20 ms late, frames skipped by the server {c['player'].get('server_skipped')}")
    return "\n".join(lines)


def _mm(v) -> str:
    return "-" if v is None else f"{v * 1e3:.2f} mm"


def _ms(v) -> str:
    return "-" if v is None else f"{v:.1f} ms"


def main(argv: list[str] | None = None) -> int:
    from tools.blas import limit_blas_threads

    limit_blas_threads()  # as `refrec live` runs (tools/blas.py)
    parser = argparse.ArgumentParser(prog="python -m tools.live.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--scenario", default="paper-walk")
    parser.add_argument("--recording", help="use this recording instead of simulating")
    parser.add_argument("--out-dir", help="keep the walk, live.mcap and soak.json here")
    parser.add_argument("--vlp-hop", type=int, default=10)
    parser.add_argument("--vlp-mode", choices=("process", "thread", "sync"), default="thread")
    parser.add_argument("--no-offline", action="store_true")
    parser.add_argument("--motion", choices=("handheld", "handheld-imu", "cart"), default="handheld")
    parser.add_argument("--room", help="room.yaml for live and offline (default: quick calibration of the paper room)")
    parser.add_argument("--uncalibrated", action="store_true", help="use the recording's uncalibrated room.yaml")
    parser.add_argument("--live-switch", action="append", default=[], metavar="NAME",
                        help="a ported filter switch to run live (tools.live.pdr_tracker.LIVE_PORTED; repeatable)")
    parser.add_argument("--no-live-switches", action="store_true",
                        help="run none of the ported filter switches live (the live default of sessions 2-13)")
    parser.add_argument("--extrapolate-max-steps", type=float, help="PdrLiveConfig.extrapolate_max_steps")
    parser.add_argument("--extrapolate-horizon", type=float, metavar="S", help="PdrLiveConfig.extrapolate_horizon_s")
    parser.add_argument("--output-delay", type=float, metavar="S",
                        help="PdrLiveConfig.output_delay_s (0: the latest state, the output of sessions 2-4)")
    args = parser.parse_args(argv)
    from tools.live.pdr_tracker import PdrLiveConfig

    pdr_live = None
    if (args.live_switch or args.no_live_switches or args.extrapolate_max_steps is not None
            or args.extrapolate_horizon is not None or args.output_delay is not None):
        pdr_live = PdrLiveConfig()
        if args.live_switch or args.no_live_switches:
            pdr_live = replace(pdr_live, live_switches=tuple(args.live_switch))
        if args.extrapolate_max_steps is not None:
            pdr_live = replace(pdr_live, extrapolate_max_steps=args.extrapolate_max_steps)
        if args.extrapolate_horizon is not None:
            pdr_live = replace(pdr_live, extrapolate_horizon_s=args.extrapolate_horizon)
        if args.output_delay is not None:
            pdr_live = replace(pdr_live, output_delay_s=args.output_delay)
    soak(args.duration, scenario=args.scenario, vlp_hop=args.vlp_hop, vlp_mode=args.vlp_mode,
         recording=args.recording, out_dir=args.out_dir, offline=not args.no_offline, motion=args.motion,
         room=args.room, calibrated=not args.uncalibrated, pdr_live=pdr_live)
    return 0


if __name__ == "__main__":
    from datasets.errors import run_main

    raise SystemExit(run_main(main, "python -m tools.live.soak"))
