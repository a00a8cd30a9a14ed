"""`refrec live`: the replay pipeline (RefRec+ VLP + the fused filter) on live streams.

``--motion handheld`` (default, like ``refrec replay``) runs the PDR-propagated filter,
``handheld-imu`` / ``cart`` the strapdown ESKF (``tools.live.session`` docstring).  ``--room``
gives the lights for live streams and overrides a played recording's room.yaml (pass the
calibrated room of ``refrec calibrate``: the VLP is the replay's, calibrated ranging then).

Real streams::

    refrec live --camera http://127.0.0.1:8080/stream.mjpg --imu udp://127.0.0.1:9000 \\
                --room room.yaml --camera-model cam0/sensor.yaml [--imu-model imu0/sensor.yaml]

A phone's IMU by Sensor Logger's HTTP Push (``tools/live/sensor_logger_push.py``, docs/live.md)::

    refrec live --imu http://0.0.0.0:8000/data --phone-platform android [--fixes udp://0.0.0.0:9001]

A simulated walk played in real time through the same network path (UDP JSON lines +
MJPEG over HTTP on 127.0.0.1)::

    refrec live --sim paper-walk --duration 20 --out live.mcap [--rrd live.rrd] [--serve]
    refrec live --recording WALK_DIR --duration 20 --out live.mcap
    refrec live --recording WALK_DIR --imu-cut 10 5 --camera-cut 10 5   # both streams drop for 5 s

The IMU message is documented in ``tools/live/imu_stream.py``; frame timestamps in
``tools/live/camera_stream.py``.  Sockets bind 127.0.0.1 unless ``--listen`` (or the
``--imu`` URL) says otherwise.  The sim player (and the VLP solver with ``--vlp-mode
process``) run in spawned processes: a script calling ``tools.live.session`` must guard
its entry point with ``if __name__ == "__main__":`` (multiprocessing "spawn").
"""
from __future__ import annotations

import argparse
import os

from tools.cmd_import_phone import _yes_no  # (argparse only: no start-up cost)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("live streams")
    src.add_argument("--camera", metavar="SRC", help="device index, http(s)/rtsp URL, or a video file (played at its pace)")
    src.add_argument("--imu", metavar="URL", help="udp://HOST:PORT or ws://HOST:PORT to listen on, or "
                     "http://HOST:PORT/PATH for Sensor Logger's HTTP Push (docs/live.md)")
    src.add_argument("--phone-platform", choices=("android", "ios"),
                     help="with an http:// --imu (required): the pushing phone's platform")
    src.add_argument("--standardised-frames", type=_yes_no, default=None, metavar="yes|no",
                     help="with an http:// --imu on iOS (required): is Sensor Logger's 'Standardise Units & "
                     "Frames' on? (as `refrec import sensor-logger`)")
    src.add_argument("--fixes", metavar="udp://HOST:PORT", help="with an http:// --imu: an external receiver's "
                     "fix lines (tools/live/imu_stream.py) on a UDP endpoint of their own")
    src.add_argument("--room", metavar="ROOM.yaml", help="the lights (RECORDING.md room.yaml); with --sim/--recording "
                     "it overrides the recording's (e.g. the calibrated room of `refrec calibrate`)")
    src.add_argument("--camera-model", metavar="sensor.yaml", help="camera intrinsics/extrinsic (mav0/cam0/sensor.yaml)")
    src.add_argument("--imu-model", metavar="sensor.yaml", help="IMU noise figures (mav0/imu0/sensor.yaml); "
                     "default: the phone-grade figures of RECORDING.md")
    src.add_argument("--timestamps", choices=("auto", "strip", "source", "arrival"), default="auto",
                     help="frame timestamps (see tools/live/camera_stream.py)")
    sim = parser.add_argument_group("simulated streams (loopback)")
    sim.add_argument("--sim", metavar="SCENARIO", help="simulate SCENARIO, then play it in real time through 127.0.0.1")
    sim.add_argument("--recording", metavar="DIR", help="play an existing recording folder instead of simulating (one without cam0 "
                     "plays its IMU and vlp0 fixes: an external receiver, e.g. an imported OB_GINS_VLP run, "
                     "with --motion cart)")
    sim.add_argument("--seed", type=int, default=0, help="simulation seed (--sim)")
    sim.add_argument("--imu-transport", choices=("udp", "ws"), default="udp", help="IMU transport of the sim player")
    sim.add_argument("--jpeg-quality", type=int, default=100, help="MJPEG quality of the sim camera (1..100, default 100)")
    sim.add_argument("--imu-cut", nargs=2, type=float, metavar=("START_S", "LENGTH_S"),
                     help="silence the sim IMU for LENGTH_S seconds from START_S (stream-drop drill)")
    sim.add_argument("--camera-cut", nargs=2, type=float, metavar=("START_S", "LENGTH_S"),
                     help="send no sim frames for LENGTH_S seconds from START_S (stream-drop drill)")
    sim.add_argument("--speed", type=float, default=1.0, help="play the recording this many times real time "
                     "(default 1)")
    run_ = parser.add_argument_group("run")
    run_.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: the whole "
                      "recording for --sim/--recording, 600 s for live streams)")
    run_.add_argument("--motion", choices=("handheld", "handheld-imu", "cart"), default="handheld",
                      help="what propagates the fused filter: handheld = PDR steps (default), handheld-imu = "
                      "strapdown ESKF, cart = ESKF for the OB_GINS_VLP cart (as `refrec replay --motion`)")
    run_.add_argument("--vlp-hop", type=int, default=10, help="frames between VLP solves (default 10, the replay's)")
    run_.add_argument("--max-imu-bridge", type=float, default=1.0, metavar="S",
                      help="bridge IMU holes up to S seconds (the filter is kept, its covariance grows; "
                      "docs/live.md \"IMU holes\"); longer holes reset the filter (default 1, 0: never bridge)")
    run_.add_argument("--output-delay", type=float, default=0.0, metavar="S",
                      help="handheld: publish the pose of S seconds ago, interpolated like the offline replay "
                      "(default 0: the newest pose; 1.5 is nearly the replay's accuracy, S seconds late)")
    walk = run_.add_mutually_exclusive_group()
    walk.add_argument("--live-walk-model", action="store_true",
                      help="handheld: run the replay's split-at-fix and stop model live (the default since "
                      "session 14; the flag is kept for older scripts)")
    walk.add_argument("--no-live-walk-model", action="store_true",
                      help="handheld: without them, as the default of sessions 2-13 (docs/live.md)")
    run_.add_argument("--config", metavar="FILE.json",
                      help="the replay's --config override (its vlp, pdr, pdr_filter and fusion parts: e.g. what "
                      "`refrec sweep` chose) merged onto the motion's preset, as `refrec replay --config` does; "
                      "--vlp-hop sets the hop")
    run_.add_argument("--start-pose", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW_DEG"),
                      help="handheld: start the filter at this room-frame pose (yaw as CONVENTIONS.md) without "
                      "waiting for a fix: PDR from there on an IMU-only stream; fixes that come later update it")
    run_.add_argument("--vlp-mode", choices=("process", "thread", "sync"), default="thread",
                      help="thread: solve the newest window on a worker thread, never block (default); process: "
                      "in a worker process; sync: inline, exactly as the offline replay")
    run_.add_argument("--out", metavar="live.mcap", help="write the run to this MCAP file")
    run_.add_argument("--rrd", metavar="live.rrd", help="write the rerun stream to this file")
    run_.add_argument("--serve", action="store_true", help="serve a live rerun viewer stream (gRPC) on --listen")
    run_.add_argument("--grpc-port", type=int, default=0, help="port of --serve (default: a free port)")
    run_.add_argument("--listen", default="127.0.0.1", metavar="ADDR",
                      help="address the sim's IMU receiver and MJPEG server and the rerun viewer bind "
                      "(default 127.0.0.1); --imu names its own")
    run_.add_argument("--report", metavar="FILE.json", help="write the run's report (counts, latencies) as JSON")
    run_.add_argument("--tum", metavar="FILE.tum", help="write the fused trajectory as TUM")


def _push_options(args) -> dict:
    """``open_imu_receiver``'s keywords of ``--imu http://...`` (Sensor Logger push); one-line errors."""
    from datasets.errors import ConfigError

    push = bool(args.imu) and args.imu.lower().startswith("http://")
    flags = [f for f, v in (("--phone-platform", args.phone_platform), ("--standardised-frames",
             args.standardised_frames), ("--fixes", args.fixes)) if v is not None]
    if not push:
        if flags:
            raise ConfigError(f"{', '.join(flags)}: only with --imu http://HOST:PORT/PATH (Sensor Logger HTTP Push)")
        return {}
    if args.phone_platform is None:
        raise ConfigError("--imu http://... is Sensor Logger's HTTP Push, whose messages do not say the platform: "
                          "pass --phone-platform android|ios")
    if args.phone_platform == "ios" and args.standardised_frames is None:
        raise ConfigError("--phone-platform ios: pass --standardised-frames yes|no (is Sensor Logger's 'Standardise "
                          "Units & Frames' on? it flips the sign of acceleration)")
    return {"phone_platform": args.phone_platform, "standardised_frames": args.standardised_frames,
            "fixes_url": args.fixes}


LIVE_CONFIG_PARTS = ("vlp", "pdr", "pdr_filter", "fusion")  # the replay configuration's parts live runs


def _replay_config(path: str, motion: str):
    """``ReplayConfig.preset(motion)`` with the ``--config`` file merged in (``apply_config_file``,
    as `refrec replay --config`); a part live does not run (estimators, gates, ...) is refused
    with its line, not ignored."""
    from datasets.errors import ConfigError
    from tools.cmd_replay import apply_config_file, read_config_override
    from tools.pipeline import ReplayConfig

    lines: dict = {}
    unused = [k for k in read_config_override(path, lines) if k not in LIVE_CONFIG_PARTS]
    if unused:
        line = lines.get((unused[0],))
        where = f"{path}:{line}" if line else path
        raise ConfigError(f"{where}: {', '.join(repr(k) for k in unused)}: not a part `refrec live` runs "
                          f"(it takes {', '.join(LIVE_CONFIG_PARTS)})")
    return apply_config_file(ReplayConfig.preset(motion), path)


def _session_config(args):
    from dataclasses import replace

    from tools.live.camera_stream import CameraConfig
    from tools.live.session import SessionConfig
    from tools.live.tracker import TrackerConfig

    from tools.live.pdr_tracker import LIVE_PORTED

    base = SessionConfig()
    if args.start_pose is not None and args.motion != "handheld":
        from datasets.errors import ConfigError

        raise ConfigError(f"--start-pose is for --motion handheld (the PDR tracker), not {args.motion}")
    replay = None if args.config is None else _replay_config(args.config, args.motion)
    pdr_live = replace(base.pdr_live, output_delay_s=args.output_delay,
                       live_switches=() if args.no_live_walk_model else LIVE_PORTED,
                       start_pose=None if args.start_pose is None else tuple(args.start_pose))
    # Trajectories are kept in memory only when they are written out (--tum): a live run may be long.
    return replace(base, motion=args.motion, replay=replay, tracker=TrackerConfig(vlp_hop=args.vlp_hop, vlp_mode=args.vlp_mode,
                                                               max_imu_bridge_s=args.max_imu_bridge),
                   camera=CameraConfig(timestamps=args.timestamps), pdr_live=pdr_live,
                   runner=replace(base.runner, keep_estimates=bool(args.tum)))


def run(args: argparse.Namespace) -> int:
    import json
    import tempfile
    from pathlib import Path

    from datasets.errors import ConfigError
    from tools.live.session import OutputOptions

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be > 0 s, got {args.duration}")
    out = OutputOptions(mcap=Path(args.out) if args.out else None, rrd=Path(args.rrd) if args.rrd else None,
                        serve=args.serve, listen=args.listen, grpc_port=args.grpc_port)
    config = _session_config(args)
    imu_options = _push_options(args)
    if args.sim or args.recording:
        if args.sim and args.recording:
            raise ConfigError("give --sim SCENARIO or --recording DIR, not both")
        if args.camera or args.imu:
            raise ConfigError("--camera/--imu are for live streams; --sim/--recording play their own")
        # the loopback player closes its MJPEG stream at the end: what FFmpeg and OpenCV print
        # about that ("Stream ends prematurely", "Connection reset by peer") is not the user's
        # concern (the run's own summary counts frames and gaps); a caller's settings are kept
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")  # AV_LOG_FATAL, read at the first capture
        if "OPENCV_LOG_LEVEL" not in os.environ:  # (read when cv2 was imported: set it directly)
            import cv2

            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        from tools.live.session import sim_session
        from tools.live.sim_source import PlayerConfig, simulated_recording

        room = None
        if args.room:
            from datasets.recording import read_room_yaml

            room_warnings: list[str] = []
            room = read_room_yaml(args.room, room_warnings)
            for w in room_warnings:
                print(f"warning: {w}")

        player = PlayerConfig(jpeg_quality=args.jpeg_quality, speed=args.speed,
                              imu_cut_s=tuple(args.imu_cut) if args.imu_cut else None,
                              camera_cut_s=tuple(args.camera_cut) if args.camera_cut else None)
        with tempfile.TemporaryDirectory(prefix="refrec-live-") as tmp:
            folder = args.recording
            if args.sim:
                print(f"simulating {args.sim} ...")
                folder = simulated_recording(args.sim, Path(tmp) / "walk", seed=args.seed, duration_s=args.duration)
            if room is None and (Path(folder) / "room.yaml").is_file():
                from datasets.recording import read_room_yaml

                _warn_uncalibrated(read_room_yaml(Path(folder) / "room.yaml", []))
            else:
                _warn_uncalibrated(room)  # a missing folder is sim_session's error to report
            report = sim_session(folder, duration_s=args.duration, imu_scheme=args.imu_transport, config=config,
                                 player=player, out=out, room=room)
    else:
        camera_less = bool(args.imu) and not (args.camera or args.camera_model)
        if not camera_less and not (args.camera and args.imu and args.room and args.camera_model):
            raise ConfigError("live streams need --camera, --imu, --room and --camera-model (or use --sim); "
                              "without a camera, --imu alone takes an external receiver's fixes on the IMU "
                              "stream")
        from datasets.recording import read_camera_yaml, read_imu_yaml, read_room_yaml
        from tools.live.camera_stream import source_kind
        from tools.live.session import DEFAULT_IMU_MODEL, live_session

        if args.camera and source_kind(args.camera) == "file" and not Path(args.camera).is_file():
            raise ConfigError(f"--camera {args.camera}: neither a device index, a URL nor a video file")
        warnings: list[str] = []
        room = read_room_yaml(args.room, warnings) if args.room else None
        camera = None if camera_less else read_camera_yaml(Path(args.camera_model), warnings)
        imu_model = read_imu_yaml(Path(args.imu_model), warnings) if args.imu_model else DEFAULT_IMU_MODEL
        for w in warnings:
            print(f"warning: {w}")
        if not camera_less:
            _warn_uncalibrated(room)
        report = live_session(args.camera, args.imu, room, camera, imu_model=imu_model,
                              duration_s=args.duration or 600.0, config=config, out=out, imu_options=imu_options)
    print(summary(report))
    if args.out:  # the replay's Foxglove layout for the live MCAP (its topics; no truth live)
        from tools.logs.foxglove_layout import layout_path_for, write_foxglove_layout

        names = list(report.trajectories) or ["fused", "vlp"]
        layout = write_foxglove_layout(layout_path_for(args.out), names, with_truth=False)
        print(f"Foxglove layout (Layouts > Import from file): {layout}")
    if args.report:
        Path(args.report).write_text(json.dumps(report.to_dict(), indent=2, default=str) + "\n", encoding="utf-8")
    if args.tum and "fused" not in report.trajectories:
        print(f"no fused pose to write to {args.tum}: the tracker starts at its first fix, and none came "
              "(--start-pose X Y Z YAW_DEG starts it without one)")
    if args.tum and "fused" in report.trajectories:
        from datasets.recording import write_tum
        from datasets.records import Trajectory

        t, p, q = report.trajectories["fused"]
        write_tum(args.tum, Trajectory("fused", t, p, q))
    return 0


def _warn_uncalibrated(room) -> None:
    """The live VLP needs a calibrated room to keep up (tools.live.tracker.TrackerConfig)."""
    from vlp.ranging import models_from_calibration

    if room is not None and models_from_calibration(room) is None:
        print("warning: the room has no LED calibration: calibration-free ranging (~0.3 s per VLP solve here, "
              "few fixes); pass --room with the room of `refrec calibrate`")


def summary(report) -> str:
    """A few lines for the terminal."""
    lat = report.latency.get("frame_to_fused", {})
    imu = report.extra.get("imu_stream", {})
    reasons = {k: v for k, v in imu.get("rejected", {}).items() if v}
    lines = [
        f"live run: {report.duration_s:.1f} s",
        f"  imu: {report.imu['processed']} samples, {imu.get('rejected_total', 0)} rejected"
        f"{f' {reasons}' if reasons else ''}, {report.imu['late']} late "
        f"(> {report.imu['late_threshold_ms']:g} ms), {report.imu['queue_dropped']} dropped by the queue",
        f"  frames: {report.frames['processed']} processed, {report.frames['queue_dropped']} dropped by the queue, "
        f"{report.frames['missing_upstream']} missing upstream",
        f"  tracker ({report.tracker.get('motion', 'strapdown')}): {report.tracker.get('fixes', 0)} VLP fixes, "
        f"{report.tracker.get('filter_inits', 0)} filter "
        f"start(s), {report.tracker.get('imu_gaps', 0)} IMU gap(s), {report.tracker.get('frame_gaps', 0)} frame gap(s)",
    ]
    if lat:
        lines.append(f"  latency frame arrival -> fused pose: p50 {lat['p50_ms']:.1f} ms, p95 {lat['p95_ms']:.1f} ms, "
                     f"max {lat['max_ms']:.1f} ms ({lat['count']} fixes)")
    camera = report.extra.get("camera")
    if camera and not camera.get("frames"):
        lines.append(f"  camera {camera.get('source')}: no frame received ({camera.get('reconnects', 0)} re-open "
                     f"attempt(s)): is the URL right and the camera streaming?")
    lines.append(f"  poses out: {report.extra.get('estimates', 0)} (fused at the IMU rate, vlp per fix)")
    return "\n".join(lines)
