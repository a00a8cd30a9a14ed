"""``refrec live --sim SCENARIO``: play a recording in real time through the network path.

``SimPlayer`` takes a recording folder (simulated with ``datasets.sim.simulate`` or given with
``--recording DIR``) and plays it on the wall clock, recording time t mapped to
``wall_start + (t - t_start) / speed``:

- IMU samples as UDP JSON lines (``tools.live.imu_stream`` format) to the receiver on
  127.0.0.1 (or WebSocket text messages when the receiver is ``ws://``), one sample per
  datagram, sent when due;
- the recording's external fixes (vlp0), if any, as fix lines on the IMU channel, each sent
  just before the first IMU sample at or after its instant (the sample at which the offline
  replay hands it to the filter, ``fusion.run.run_fused``);
- frames as grey JPEGs (quality ``jpeg_quality``, default 100: the JPEG error of the VLP
  amplitudes then stays below their noise, tests/test_live_camera_stream.py) published on a local ``MjpegServer``
  (``http://127.0.0.1:PORT/stream.mjpg``), read back by ``cv2.VideoCapture`` (FFMPEG) in
  ``camera_stream.CameraStream``; each JPEG carries its exact ``t_ns`` in the timestamp strip
  (``camera_stream`` docstring), so live frames describe the offline instants.  A frame is
  published when its exposure has ended (t + exposure).

``imu_cut_s`` / ``camera_cut_s`` silence the IMU / the camera for a window of the recording
clock (the stream-drop drills: the camera's HTTP read times out and ``CameraStream`` reconnects,
the frame hole restarts the VLP window; an IMU hole restarts the filter).
JPEG is lossy: ``jpeg_amplitude_error`` measures what it does to the VLP amplitudes.
"""
from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from datasets.errors import ConfigError
from datasets.records import Recording
from tools.live.camera_stream import MjpegServer, encode_jpeg
from tools.live.imu_stream import UdpSender, WebSocketClient, format_fix_line, format_line


PREFETCH = 25  # frames encoded ahead of their publishing time (0.5 s at 50 Hz)


@dataclass(frozen=True)
class PlayerConfig:
    jpeg_quality: int = 100  # amplitude error < the noise at 100 (tests/test_live_camera_stream.py)
    speed: float = 1.0  # 1 = real time
    imu_cut_s: tuple[float, float] | None = None  # (start, length) after the recording start, IMU silent
    camera_cut_s: tuple[float, float] | None = None  # (start, length) after the recording start, no frames
    lead_s: float = 0.3  # wall time between start() and the recording's first instant
    # Frames the MJPEG server holds for a client that falls behind (then drops the oldest,
    # counted): 128 = 2.6 s at 50 Hz.  32 lost 14 frames (two VLP window restarts) in a 2-min
    # soak with the load average at 7 on 2 cores; a phone's camera app buffers too.
    server_queue_frames: int = 128

    def __post_init__(self) -> None:
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        if not self.speed > 0 or self.lead_s < 0 or self.server_queue_frames < 1:
            raise ConfigError("PlayerConfig needs speed > 0, lead_s >= 0 and server_queue_frames >= 1")
        for name in ("imu_cut_s", "camera_cut_s"):
            cut = getattr(self, name)
            if cut is not None and not (len(cut) == 2 and cut[0] >= 0 and cut[1] > 0):
                raise ConfigError(f"{name} must be (start >= 0, length > 0), got {cut}")

    def cut_ns(self, name: str, t0_ns: int) -> tuple[int, int] | None:
        """[start, end) on the recording clock of the cut ``name`` ("imu" or "camera")."""
        cut = getattr(self, f"{name}_cut_s")
        return None if cut is None else (t0_ns + int(cut[0] * 1e9), t0_ns + int((cut[0] + cut[1]) * 1e9))


class SimPlayer:
    """Plays ``rec`` to ``imu_url`` and ``server`` (two threads, bounded by the recording)."""

    def __init__(self, rec: Recording, imu_url: str, server: MjpegServer | None, *,
                 config: PlayerConfig | None = None, duration_s: float | None = None):
        self.rec, self.config, self.server = rec, config or PlayerConfig(), server
        self.imu_url = imu_url
        self.t0_ns = rec.t_start_ns
        end = rec.t_end_ns if duration_s is None else min(rec.t_end_ns, self.t0_ns + int(duration_s * 1e9))
        self.t_end_ns = end
        self._stop = threading.Event()
        self._wall0: float | None = None
        self.imu_sent = 0
        self.fixes_sent = 0
        self.frames_sent = 0
        self.max_send_lag_ms = 0.0  # how late the player itself was (CPU starvation shows here)
        self.max_send_lag_at_s = 0.0  # recording time (from the start) of that worst send
        self.late_sends = 0  # sends more than 20 ms behind schedule
        self._threads = [threading.Thread(target=self._play_imu, name="SimImu", daemon=True)]
        if server is not None and rec.frames is not None and len(rec.frames):
            self._threads.append(threading.Thread(target=self._play_frames, name="SimFrames", daemon=True))
        self.finished = threading.Event()

    @property
    def duration_s(self) -> float:
        return (self.t_end_ns - self.t0_ns) / 1e9 / self.config.speed

    def start(self) -> "SimPlayer":
        self._wall0 = time.monotonic() + self.config.lead_s
        for t in self._threads:
            t.start()
        threading.Thread(target=self._watch, daemon=True).start()
        return self

    def _watch(self) -> None:
        for t in self._threads:
            t.join()
        self.finished.set()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(3.0)

    def _wait_until(self, t_ns: int) -> bool:
        """Sleep until recording time ``t_ns`` is due; False when stopped."""
        due = self._wall0 + (t_ns - self.t0_ns) / 1e9 / self.config.speed
        delay = due - time.monotonic()
        if delay > 0:
            return not self._stop.wait(delay)
        if -delay * 1e3 > self.max_send_lag_ms:
            self.max_send_lag_ms = -delay * 1e3
            self.max_send_lag_at_s = (t_ns - self.t0_ns) / 1e9
        self.late_sends += delay < -0.020
        return not self._stop.is_set()

    def _play_imu(self) -> None:
        imu = self.rec.imu
        cut_ns = self.config.cut_ns("imu", self.t0_ns)
        ws = self.imu_url.startswith("ws://")
        sender = WebSocketClient(self.imu_url) if ws else UdpSender(self.imu_url)
        send = sender.send_text if ws else sender.send
        fixes = self.rec.vlp
        n_fix = 0 if fixes is None else len(fixes)
        k = 0  # the next fix to send
        try:
            for t, g, a in zip(imu.t_ns.tolist(), imu.gyro_rad_s, imu.accel_m_s2):
                if t > self.t_end_ns:
                    break
                if cut_ns is not None and cut_ns[0] <= t < cut_ns[1]:
                    continue
                if not self._wait_until(t):
                    return
                while k < n_fix and int(fixes.t_ns[k]) <= t:
                    send(format_fix_line(int(fixes.t_ns[k]), fixes.p_m[k], fixes.sigma_m[k]))
                    self.fixes_sent += 1
                    k += 1
                send(format_line(t, g, a))
                self.imu_sent += 1
        finally:
            sender.close()

    def _play_frames(self) -> None:
        """Publish each frame when due; a prefetch thread decodes the PNGs and encodes the JPEGs
        up to ``PREFETCH`` frames ahead, so encoding bursts do not delay the publishing."""
        frames, cam = self.rec.frames, self.rec.camera
        cut_ns = self.config.cut_ns("camera", self.t0_ns)
        exposure_ns = int(round((cam.exposure_s or 0.0) * 1e9)) if cam is not None else 0
        ready: deque = deque()
        room = threading.Semaphore(PREFETCH)
        have = threading.Semaphore(0)

        def produce() -> None:
            for i, t in enumerate(frames.t_ns.tolist()):
                if t > self.t_end_ns or self._stop.is_set():
                    break
                if cut_ns is not None and cut_ns[0] <= t < cut_ns[1]:
                    continue
                while not room.acquire(timeout=0.1):
                    if self._stop.is_set():
                        return
                ready.append((t, encode_jpeg(frames.load(i), self.config.jpeg_quality, t)))
                have.release()
            ready.append(None)
            have.release()

        producer = threading.Thread(target=produce, name="SimEncode", daemon=True)
        producer.start()
        try:
            while True:
                while not have.acquire(timeout=0.1):
                    if self._stop.is_set():
                        return
                item = ready.popleft()
                room.release()
                if item is None:
                    return
                t, jpeg = item
                if not self._wait_until(t + exposure_ns):
                    return
                self.server.publish(jpeg)
                self.frames_sent += 1
        finally:
            producer.join(2.0)

    def stats(self) -> dict:
        return {"imu_sent": self.imu_sent, "fixes_sent": self.fixes_sent, "frames_sent": self.frames_sent,
                "max_send_lag_ms": self.max_send_lag_ms, "max_send_lag_at_s": self.max_send_lag_at_s,
                "late_sends_20ms": self.late_sends,
                "server_skipped": None if self.server is None else self.server.skipped}


def jpeg_amplitude_error(rec: Recording, quality: int, n_frames: int | None = None) -> dict:
    """VLP amplitudes of the first window from the PNG frames vs the same frames through JPEG."""
    import cv2

    from vlp.config import VlpConfig
    from vlp.estimator import VlpEstimator

    cfg = VlpConfig()
    n = cfg.window_frames if n_frames is None else n_frames
    a, b = VlpEstimator(rec.room, rec.camera, cfg), VlpEstimator(rec.room, rec.camera, cfg)
    for i in range(min(n, len(rec.frames))):
        t = int(rec.frames.t_ns[i])
        frame = rec.frames.load(i)
        a.push(t, frame)
        j = cv2.imdecode(np.frombuffer(encode_jpeg(frame, quality), np.uint8), cv2.IMREAD_GRAYSCALE)
        b.push(t, j if frame.dtype == np.uint8 else j.astype(np.uint16) << 8)
    amp_a, sig_a, _ = a.spectrum()
    amp_b, _, _ = b.spectrum()
    rel = np.abs(amp_b / amp_a - 1.0)
    return {"quality": quality, "median_rel": float(np.median(rel)), "max_rel": float(rel.max()),
            "max_abs_over_noise": float(np.max(np.abs(amp_b - amp_a) / sig_a)),
            "bytes_per_frame": len(encode_jpeg(rec.frames.load(0), quality))}


# ---- where the recording comes from ---------------------------------------------------------

def simulated_recording(scenario: str, out_dir: str | Path, *, seed: int = 0,
                        duration_s: float | None = None) -> Path:
    """``datasets.sim.simulate`` into ``out_dir`` (the project simulator)."""
    try:
        from datasets.sim import simulate
    except ImportError as err:
        raise ConfigError(f"--sim needs the simulator (datasets.sim.simulate): {err}") from None
    return Path(simulate(scenario, out_dir, seed=seed, duration_s=duration_s, progress=False))


def render_static_frames(room, camera, p_m, R_world_from_body, t_ns: np.ndarray, rng: np.random.Generator, *,
                         depth: float = 0.5, full_scale: float = 1.2, noise_std: float = 1.0) -> np.ndarray:
    """(T, H, W) uint8 frames of a still phone, the model of ``vlp.synthetic.render_frames`` for a
    global shutter and linear tone curve, vectorised over time: with no row delay each LED's
    modulation is one number per frame, so a frame is gain * E @ m(t) (fast enough for tests)."""
    from vlp.joint import floor_points_from_pose
    from vlp.pose import undistort_pixels
    from vlp.synthetic import lambertian_irradiance

    if camera.line_time_s or camera.tone_curve != "linear":
        raise ConfigError("render_static_frames needs a global-shutter, linear camera")
    w, h = camera.width, camera.height
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    pix = np.column_stack([uu.ravel(), vv.ravel()])
    pts, hits = floor_points_from_pose(camera, p_m, R_world_from_body, undistort_pixels(camera, pix))
    E = lambertian_irradiance(room, pts[:, :2]) * 0.8 / full_scale  # albedo 0.8, as render_frames
    E[~hits] = 0.0
    f = room.led_frequencies_hz
    ph = np.array([0.0 if led.phase_rad is None else led.phase_rad for led in room.leds])
    tau = camera.exposure_s or 0.0
    t_mid = np.asarray(t_ns, dtype=np.int64)[:, None] * 1e-9 + tau / 2.0
    mod = 1.0 + depth * np.sinc(f * tau) * np.sin(2.0 * np.pi * f * t_mid + ph)  # (T, K)
    code = (mod @ E.T).astype(np.float32) * np.float32(255.0)
    code += np.float32(noise_std) * rng.standard_normal((len(t_mid), w * h), dtype=np.float32)
    return np.clip(np.round(code), 0, 255).astype(np.uint8).reshape(-1, h, w)


@dataclass(frozen=True)
class StaticStreams:
    """In-memory streams of a still phone (``static_streams``)."""

    room: Any
    camera: Any
    imu_model: Any
    frame_t_ns: np.ndarray
    frames: np.ndarray  # (T, H, W) uint8
    imu: Any  # ImuData
    p_m: np.ndarray
    R_world_from_body: np.ndarray


def static_streams(*, duration_s: float = 3.0, seed: int = 0, resolution: tuple[int, int] = (320, 180),
                   p_m=(2.0, 1.8, 1.2), ypr_deg=(30.0, 4.0, -3.0), imu_rate_hz: float = 200.0,
                   full_scale: float = 0.4, t0_ns: int = 1_000_000_000) -> StaticStreams:
    """A phone held still under the paper's room (``vlp.synthetic``), for tests.

    Frames: ``render_static_frames`` (Lambertian LEDs, noise 1 code); IMU: the specific force of
    rest, R^T (0, 0, g), and zero rate, plus white noise of the ImuModel densities.  Not the
    project simulator (no walk, no floor materials, no rolling shutter).
    """
    from datasets.frames import GRAVITY_M_S2
    from datasets.records import ImuData, ImuModel
    from vlp.synthetic import paper_camera, paper_room, pose_from_ypr_deg

    rng = np.random.default_rng(seed)
    room, camera = paper_room(), paper_camera(resolution=resolution)
    p, R = pose_from_ypr_deg(p_m, *ypr_deg)
    n_frames = int(round(duration_s * camera.rate_hz))
    t_frames = t0_ns + np.round(np.arange(n_frames) * 1e9 / camera.rate_hz).astype(np.int64)
    frames = render_static_frames(room, camera, p, R, t_frames, rng, full_scale=full_scale)
    model = ImuModel(imu_rate_hz, 1.2e-4, 2.0e-5, 1.6e-3, 3.0e-4)
    n_imu = int(round(duration_s * imu_rate_hz))
    t_imu = t0_ns + np.round(np.arange(n_imu) * 1e9 / imu_rate_hz).astype(np.int64)
    s = np.sqrt(imu_rate_hz)
    gyro = rng.normal(0.0, model.gyroscope_noise_density * s, (n_imu, 3))
    accel = R.T @ np.array([0.0, 0.0, GRAVITY_M_S2]) + rng.normal(0.0, model.accelerometer_noise_density * s, (n_imu, 3))
    return StaticStreams(room, camera, model, t_frames, frames, ImuData(t_imu, gyro, accel), p, R)


def static_recording(out_dir: str | Path, **kwargs) -> Path:
    """``static_streams(**kwargs)`` written as a recording folder (with ground truth)."""
    from scipy.spatial.transform import Rotation

    from datasets.recording import RecordingWriter
    from datasets.records import GroundTruth

    st = static_streams(**kwargs)
    n = len(st.imu)
    q_wxyz = Rotation.from_matrix(st.R_world_from_body).as_quat()[[3, 0, 1, 2]]
    gt = GroundTruth(st.imu.t_ns, np.tile(st.p_m, (n, 1)), np.tile(q_wxyz, (n, 1)), np.zeros((n, 3)),
                     np.zeros((n, 3)), np.zeros((n, 3)))
    writer = RecordingWriter(out_dir, room=st.room, camera=st.camera, imu_model=st.imu_model,
                             camera_comment="tools.live.sim_source.static_recording (still phone)")
    for t, f in zip(st.frame_t_ns, st.frames):
        writer.add_frame(int(t), f)
    return writer.finish(st.imu, groundtruth=gt)


# ---- the player in a process of its own ---------------------------------------------------------

def _sim_main(conn, recording: str, imu_url: str, host: str, config: PlayerConfig,
              duration_s: float | None, deadline_s: float) -> None:
    """Child process: MJPEG server + ``SimPlayer``; talks to ``SimProcess`` over ``conn``."""
    from datasets.recording import read_recording

    rec = read_recording(recording)
    server = MjpegServer(host, 0, deadline_s=deadline_s, client_queue=config.server_queue_frames).start()
    player = None
    try:
        conn.send(("url", server.url))
        if not conn.poll(deadline_s) or conn.recv() != "go":
            return
        connect_by = time.monotonic() + 10.0  # the camera connects before the first frame
        while server.clients < 1 and time.monotonic() < connect_by:
            time.sleep(0.01)
        player = SimPlayer(rec, imu_url, server, config=config, duration_s=duration_s).start()
        end_by = time.monotonic() + deadline_s
        while not player.finished.wait(0.1) and time.monotonic() < end_by:
            if conn.poll() and conn.recv() == "stop":
                break
        player.stop()
    finally:
        stats = {} if player is None else player.stats()
        server.stop()
        conn.send(("done", stats))
        conn.close()


class SimProcess:
    """``SimPlayer`` and its ``MjpegServer`` in a spawned process: like a phone, the player does
    not share this process's CPU time (GIL) with the receivers and the tracker."""

    def __init__(self, recording: str | Path, imu_url: str, host: str = "127.0.0.1", *,
                 config: PlayerConfig | None = None, duration_s: float | None = None, deadline_s: float = 3600.0):
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_sim_main, name="SimPlayer", daemon=True,
                                 args=(child, str(recording), imu_url, host, config or PlayerConfig(), duration_s,
                                       deadline_s))
        self.finished = threading.Event()
        self.player_stats: dict = {}
        self.url: str | None = None

    def start(self, timeout_s: float = 120.0) -> str:
        """Spawn; returns the MJPEG URL once the child's server listens."""
        self._proc.start()
        if not self._conn.poll(timeout_s):
            self.stop()
            raise ConfigError("the simulated player process did not start")
        kind, self.url = self._conn.recv()
        return self.url

    def go(self) -> None:
        self._conn.send("go")

    def poll(self) -> bool:
        """True once the player has finished (its stats are then in ``player_stats``)."""
        if not self.finished.is_set() and self._conn.poll():
            kind, stats = self._conn.recv()
            if kind == "done":
                self.player_stats = stats
                self.finished.set()
        if not self.finished.is_set() and not self._proc.is_alive():
            self.finished.set()  # died without a word
        return self.finished.is_set()

    @property
    def frames_sent(self) -> int:
        return int(self.player_stats.get("frames_sent", 0))

    @property
    def imu_sent(self) -> int:
        return int(self.player_stats.get("imu_sent", 0))

    def stats(self) -> dict:
        return dict(self.player_stats)

    def stop(self) -> None:
        if self._proc.is_alive():
            with contextlib.suppress(OSError, ValueError):
                self._conn.send("stop")
            deadline = time.monotonic() + 5.0
            while self._proc.is_alive() and time.monotonic() < deadline:
                self.poll()
                time.sleep(0.02)
            self.poll()
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()  # our own child, by its handle
            self._proc.join(2.0)
