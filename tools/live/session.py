"""Library entry points of ``refrec live`` (the CLI's ``run`` only parses and calls these).

- ``live_session``: real streams (``--camera SRC --imu udp://...|ws://...``).
- ``sim_session``: a recording played through the same network path on 127.0.0.1 (``--sim``,
  ``--recording``): UDP/WebSocket IMU and MJPEG-over-HTTP frames (``sim_source``), the player
  in a spawned process of its own (like a phone).  A recording without cam0 but with external
  fixes (vlp0: a photodiode receiver, the imported OB_GINS_VLP runs) plays its IMU and fixes on
  the IMU channel (the player on a thread here: no frames to encode); the tracker, of any
  motion, fuses those fixes alone (the cart runs: ``--motion cart``).

Both return a ``runner.LiveReport``.  The default VLP mode and the sim player use
multiprocessing "spawn": call them from a guarded entry point (``if __name__ == "__main__":``).

Motion models (``SessionConfig.motion``, ``refrec live --motion``, the presets of
``tools.pipeline.ReplayConfig``): ``handheld`` (default) is the PDR-propagated filter
(``tools.live.pdr_tracker.PdrLiveTracker``, the offline handheld default minus the switches it
does not run live, ``tools.live.pdr_tracker.live_filter_config``: recorded in the session's
configuration as "pdr_filter_off_live" and in the tracker's stats as "filter_off_live");
``handheld-imu`` and ``cart`` are the strapdown ESKF (``tools.live.tracker.PipelineTracker``)
with the preset's fusion configuration minus the pseudo-updates that look ahead (the centred
zero-velocity detector and the step speeds of ``handheld-imu``, whole-array detectors); the
cart's causal zero-velocity detector and its non-holonomic constraint run live, on the same
samples as offline (``fusion.run.OnlineStanding``, ``SlotClock``).  The VLP configuration is
the offline replay's (``tools.pipeline.tracker_vlp_config``) unless ``SessionConfig.vlp`` says
otherwise; pass the calibrated room (``refrec calibrate``) as ``room`` for calibrated ranging.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from datasets.errors import ConfigError
from datasets.records import CameraModel, ImuModel, Room
from tools.live.camera_stream import CameraConfig, CameraStream, MjpegServer
from tools.live.imu_stream import ImuStreamConfig, open_imu_receiver
from tools.live.runner import LiveReport, LiveRunner, RunnerConfig, StatusLine
from tools.live.sim_source import PlayerConfig, SimPlayer, SimProcess
from tools.live.pdr_tracker import PdrLiveConfig, PdrLiveTracker
from tools.live.tracker import PipelineTracker, TrackerConfig

MOTIONS = ("handheld", "handheld-imu", "cart")

# A phone-grade IMU when no imu0/sensor.yaml is given (densities of RECORDING.md's example).
DEFAULT_IMU_MODEL = ImuModel(200.0, 1.2e-4, 2.0e-5, 1.6e-3, 3.0e-4)


@dataclass(frozen=True)
class OutputOptions:
    mcap: Path | None = None
    rrd: Path | None = None
    serve: bool = False  # live rerun viewer: gRPC server on ``listen``
    listen: str = "127.0.0.1"
    grpc_port: int = 0  # 0: a free port
    status: bool | None = None  # terminal status line; None = when stderr is a TTY


@dataclass(frozen=True)
class SessionConfig:
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    imu_stream: ImuStreamConfig = field(default_factory=ImuStreamConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    vlp: Any = None  # VlpConfig (None: the offline replay's, tools.pipeline.tracker_vlp_config)
    fusion: Any = None  # FusionConfig of the strapdown motions (None: the preset's, live-capable)
    motion: str = "handheld"  # MOTIONS (module docstring)
    pdr_live: PdrLiveConfig = field(default_factory=PdrLiveConfig)
    # the replay configuration whose VLP, PDR and filter parts the tracker runs (None: the
    # motion's preset, ``ReplayConfig.preset``; `refrec live --config FILE.json`)
    replay: Any = None

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ConfigError(f"motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")

    def resolved(self) -> dict:
        """The configurations the tracker runs: {"vlp", "pdr" (the AHRS whose gravity the VLP
        gets; handheld: also the steps), "fusion" (strapdown) or "pdr_filter" (handheld)} as
        config objects."""
        from tools.pipeline import ReplayConfig

        preset = self.replay if self.replay is not None else ReplayConfig.preset(self.motion)
        vlp = self.vlp or preset.vlp
        if self.motion == "handheld":
            return {"vlp": vlp, "pdr": preset.pdr, "pdr_filter": preset.pdr_filter}
        return {"vlp": vlp, "fusion": self.fusion or live_fusion_config(preset.fusion), "pdr": preset.pdr}

    def to_dict(self) -> dict:
        """The configurations as dicts; handheld also "pdr_filter_live" (what the live tracker runs:
        ``tools.live.pdr_tracker.live_filter_config``) and "pdr_filter_off_live" (the switches of
        "pdr_filter" set off live)."""
        resolved = self.resolved()
        parts = {k: (v.to_dict() if hasattr(v, "to_dict") else asdict(v)) for k, v in resolved.items()}
        if "pdr_filter" in resolved:
            from tools.live.pdr_tracker import live_filter_config

            effective, off = live_filter_config(resolved["pdr_filter"], self.pdr_live.live_switches)
            parts.update(pdr_filter_live=effective.to_dict(), pdr_filter_off_live=list(off))
        return {"motion": self.motion, "tracker": asdict(self.tracker), "runner": asdict(self.runner),
                "imu_stream": asdict(self.imu_stream), "camera": asdict(self.camera),
                "pdr_live": asdict(self.pdr_live), **parts}


def live_fusion_config(fusion: Any) -> Any:
    """``fusion`` without the pseudo-updates the live ESKF cannot run (module docstring)."""
    from dataclasses import replace

    out = fusion
    if not fusion.zero_velocity.causal:
        out = replace(out, zero_velocity=replace(fusion.zero_velocity, enabled=False))
    if getattr(out, "step_speed", None) is not None:
        out = replace(out, step_speed=replace(out.step_speed, enabled=False))
    return out


def make_tracker(room: Room | None, camera: CameraModel | None, imu_model: ImuModel, config: "SessionConfig"):
    """The live tracker of ``config.motion`` (module docstring); ``camera`` None: no VLP of its
    own, the fixes come from outside (``on_fix``: an external receiver's)."""
    parts = config.resolved()
    if config.motion == "handheld":
        return PdrLiveTracker(room, camera, imu_model, vlp_config=parts["vlp"], pdr_config=parts["pdr"],
                              pdr_filter_config=parts["pdr_filter"], config=config.tracker, live=config.pdr_live,
                              vlp=camera is not None)
    return PipelineTracker(room, camera, imu_model, vlp_config=parts["vlp"], fusion_config=parts["fusion"],
                           config=config.tracker, pdr_config=parts["pdr"])


def _observers(out: OutputOptions, room: Room, camera: CameraModel, imu_model: ImuModel, config: dict):
    observers, url = [], None
    if out.mcap is not None:
        from tools.live.outputs import mcap_writer

        observers.append(mcap_writer(out.mcap, room=room, camera=camera, imu_model=imu_model, config=config))
    if out.serve or out.rrd is not None:
        from tools.live.outputs import LiveRerunObserver, rerun_stream

        stream, url = rerun_stream(rrd=out.rrd, serve=out.serve, listen=out.listen, port=out.grpc_port)
        observers.append(LiveRerunObserver(stream, room=room, camera=camera))
    return observers, url


def _check_listen(listen: str) -> None:
    import ipaddress

    try:
        ipaddress.ip_address(listen)
    except ValueError:
        raise ConfigError(f"--listen must be an IP address (e.g. 127.0.0.1), got {listen!r}") from None


def live_session(camera_source: str | None, imu_url: str, room: Room | None, camera: CameraModel | None, *,
                 imu_model: ImuModel = DEFAULT_IMU_MODEL, duration_s: float = 600.0,
                 config: SessionConfig | None = None, out: OutputOptions | None = None,
                 imu_options: dict | None = None) -> LiveReport:
    """Track from a camera source and an IMU endpoint for ``duration_s`` (then stop by itself).
    ``camera_source`` and ``camera`` None: no camera, the IMU endpoint's fix lines (an external
    receiver) are the fixes.  ``imu_options``: ``open_imu_receiver``'s keywords of an http://
    (Sensor Logger push) endpoint."""
    config = config or SessionConfig()
    out = out or OutputOptions()
    _check_listen(out.listen)
    tracker = make_tracker(room, camera, imu_model, config)
    observers, url = _observers(out, room, camera, imu_model, config.to_dict())
    if url:
        print(f"rerun viewer: rerun {url}")
    status = StatusLine(rate_hz=config.runner.status_hz, enabled=out.status)
    runner = LiveRunner(tracker, observers=observers, config=config.runner,
                        camera_rate_hz=None if camera is None else camera.rate_hz, status=status)
    margin = duration_s + 10.0
    receiver = open_imu_receiver(imu_url, runner.imu_sink, config=config.imu_stream, deadline_s=margin,
                                 **(imu_options or {}))
    print(f"IMU{' and fixes' if camera is None and not imu_options else ''}: listening on {receiver.url}")
    cam = None
    if camera_source is not None:
        cam = CameraStream(camera_source, runner.frame_sink, config=config.camera, deadline_s=margin).start()
    try:
        report = runner.run(duration_s, until=cam.finished.is_set if cam is not None and cam.kind == "file" else None,
                            extra=lambda: {"imu_stream": receiver.gate.stats(),
                                           "camera": None if cam is None else _camera_stats(cam), "viewer": url})
    finally:
        if cam is not None:
            cam.stop()
        receiver.stop()
    return report


def _camera_stats(cam: CameraStream) -> dict:
    return {"source": cam.source, "timestamps": cam.mode, "frames": cam.frames, "reconnects": cam.reconnects,
            "strip_failures": cam.strip_failures}


def sim_session(recording: str | Path, *, duration_s: float | None = None, imu_scheme: str = "udp",
                config: SessionConfig | None = None, player: PlayerConfig | None = None,
                out: OutputOptions | None = None, player_process: bool = True,
                room: Room | None = None) -> LiveReport:
    """Play ``recording`` in real time through 127.0.0.1 and track it live.

    ``room`` overrides the recording's room.yaml for the tracker (e.g. the calibrated copy of
    ``refrec calibrate``), as in ``refrec replay --room``.

    ``player_process``: run the player and its MJPEG server in a spawned process (default, like
    a phone: it does not compete with the tracker for this process's GIL), else on threads here.
    """
    from datasets.recording import read_recording

    config = config or SessionConfig()
    out = out or OutputOptions()
    player = player or PlayerConfig()
    if imu_scheme not in ("udp", "ws"):
        raise ConfigError(f"imu_scheme must be 'udp' or 'ws', got {imu_scheme!r}")
    _check_listen(out.listen)
    rec = read_recording(recording)
    room = room if room is not None else rec.room
    camera_less = rec.camera is None and rec.vlp is not None and len(rec.vlp) > 0
    if not camera_less and (rec.camera is None or rec.frames is None or room is None):
        raise ConfigError(f"{recording}: live tracking needs a recording with cam0 and room.yaml, "
                          f"or one with vlp0 fixes")
    if camera_less:
        player_process = False  # IMU and fixes only: nothing heavy to keep off this process
    tracker = make_tracker(room, rec.camera, rec.imu_model, config)
    observers, url = _observers(out, room, rec.camera, rec.imu_model, config.to_dict())
    if url:
        print(f"rerun viewer: rerun {url}")
    status = StatusLine(rate_hz=config.runner.status_hz, enabled=out.status)
    runner = LiveRunner(tracker, observers=observers, config=config.runner,
                        camera_rate_hz=None if camera_less else rec.camera.rate_hz, status=status)
    length_s = (rec.t_end_ns - rec.t_start_ns) / 1e9 if duration_s is None else duration_s
    margin = length_s / player.speed + player.lead_s + 15.0
    receiver = open_imu_receiver(f"{imu_scheme}://{out.listen}:0", runner.imu_sink, config=config.imu_stream,
                                 deadline_s=margin + 120.0)
    host, port = receiver.address[:2]
    imu_url = f"{imu_scheme}://{host}:{port}"
    server = cam = None
    if player_process:
        sim = SimProcess(recording, imu_url, out.listen, config=player, duration_s=duration_s,
                         deadline_s=margin + 120.0)
        stream_url = sim.start()
    elif camera_less:
        sim = SimPlayer(rec, imu_url, None, config=player, duration_s=duration_s)
    else:
        server = MjpegServer(out.listen, 0, deadline_s=margin, client_queue=player.server_queue_frames).start()
        sim = SimPlayer(rec, imu_url, server, config=player, duration_s=duration_s)
        stream_url = server.url
    try:
        if not camera_less:
            cam = CameraStream(stream_url, runner.frame_sink, config=config.camera, deadline_s=margin + 120.0).start()
        if player_process:
            sim.go()
        else:
            connect_by = time.monotonic() + 5.0  # let VideoCapture connect before the first frame
            while server is not None and server.clients < 1 and time.monotonic() < connect_by:
                time.sleep(0.01)
            sim.start()
        report = runner.run(margin, until=_settled(runner, sim, cam),
                            extra=lambda: {"imu_stream": receiver.gate.stats(),
                                           "camera": None if cam is None else _camera_stats(cam),
                                           "player": sim.stats(), "viewer": url, "recording": str(recording)})
    finally:
        sim.stop()
        if cam is not None:
            cam.stop()
        if server is not None:
            server.stop()
        receiver.stop()
    if player_process:
        report.extra["player"] = sim.stats()
    return report


def _settled(runner: LiveRunner, sim, cam: CameraStream | None):
    """``until`` of the sim run: the player finished and every sent frame, sample and fix has
    come through the tracker (or 1 s passed since the player finished)."""
    done_at: list[float] = []

    def until() -> bool:
        finished = sim.poll() if hasattr(sim, "poll") else sim.finished.is_set()
        if not finished:
            return False
        if not done_at:
            done_at.append(time.monotonic())
        frames_in = cam is None or cam.frames >= sim.frames_sent
        fixes_in = runner.counts["fixes_processed"] + runner.counts["fixes_ignored"] >= getattr(sim, "fixes_sent", 0)
        all_in = frames_in and fixes_in and runner.counts["imu_processed"] >= sim.imu_sent
        return all_in or time.monotonic() - done_at[0] > 1.0

    return until
