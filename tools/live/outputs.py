"""Outputs of a live run: the MCAP file (``tools.logs.McapRunWriter``) and a live rerun stream.

``LiveRerunObserver`` logs each datum as it comes (no batching: a viewer watches it live) to an
explicit ``rr.RecordingStream`` (STYLE.md point 7) whose sinks are a gRPC server bound to the
``--listen`` address (``rr.GrpcServerSink(bind_ip=...)``; ``RecordingStream.serve_grpc`` would
bind 0.0.0.0) and/or an ``.rrd`` file.  Connect a viewer with ``rerun rerun+http://127.0.0.1:PORT/proxy``.
Entities follow ``tools.logs.rerun_io``: ``world/leds``, ``world/body`` (fused pose),
``world/est/NAME/position``, ``world/body/camera/image`` (every n-th frame), timeline
``sensor_time`` (recording clock).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from datasets.records import CameraModel, ImuData, ImuModel, Recording, Room

TIMELINE = "sensor_time"
COLORS = {"fused": (230, 60, 60), "vlp": (60, 120, 255), "truth": (40, 200, 40)}


class LiveRerunObserver:
    """Observer (``tools.logs.observer`` hooks) writing to ``stream`` immediately."""

    def __init__(self, stream, *, room: Room | None = None, camera: CameraModel | None = None,
                 pose_every: int = 4):
        import rerun as rr

        self._rr = rr
        self.rec = stream
        self._pose_every = max(1, pose_every)
        self._n: dict[str, int] = {}
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if room is not None:
            (x0, y0), (x1, y1) = np.asarray(room.floor_bounds_m, dtype=float)
            h = float(room.ceiling_height_m)
            loop = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
            strips = [[(x, y, 0.0) for x, y in loop], [(x, y, h) for x, y in loop]]
            self.rec.log("world/room", rr.LineStrips3D(strips, radii=0.01, colors=[(100, 150, 255)]), static=True)
            self.rec.log("world/leds", rr.Points3D(room.led_positions_m, radii=0.06, colors=[(255, 215, 50)],
                                                   labels=[f"LED {l.id} ({l.frequency_hz:g} Hz)" for l in room.leds]),
                         static=True)
        if camera is not None:
            T = np.asarray(camera.T_body_from_camera, dtype=float)
            self.rec.log("world/body/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            self.rec.log("world/body/camera", rr.Pinhole(image_from_camera=camera.K,
                                                         resolution=[camera.width, camera.height],
                                                         camera_xyz=rr.ViewCoordinates.RDF,
                                                         image_plane_distance=0.3), static=True)

    def _at(self, t_ns: int) -> None:
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(t_ns), "ns"))

    def on_estimate(self, name: str, t_ns: int, p_m: Any, q_wxyz: Any = None, cov_p: Any = None) -> None:
        n = self._n.get(name, 0)
        self._n[name] = n + 1
        if name == "fused" and n % self._pose_every:
            return  # the IMU-rate output, decimated for the viewer (the MCAP has every one)
        rr = self._rr
        self._at(t_ns)
        p = np.asarray(p_m, dtype=float)
        self.rec.log(f"world/est/{name}/position", rr.Points3D([p], radii=0.03, colors=[COLORS.get(name, (200,) * 3)]))
        if name == "fused" and q_wxyz is not None:
            q = np.asarray(q_wxyz, dtype=float)
            self.rec.log("world/body", rr.Transform3D(translation=p, quaternion=q[[1, 2, 3, 0]]))

    def on_frame(self, t_ns: int, image: np.ndarray, encoded_png: bytes | None = None) -> None:
        self._at(t_ns)
        self.rec.log("world/body/camera/image", self._rr.Image(image))

    def on_vlp(self, result: Any) -> None:
        return None  # VLP fixes arrive as on_estimate("vlp", ...)

    def on_imu(self, t_ns: Any, gyro_rad_s: Any, accel_m_s2: Any) -> None:
        return None  # 200 Hz scalars would flood a live viewer; the MCAP keeps them

    def on_poi_intensities(self, t_ns: int, intensity: Any, layout: Any) -> None:
        return None  # every frame's POI means are the MCAP's (the replay's input), not a viewer's

    def on_message(self, topic: str, t_ns: int, payload: Any) -> None:
        self._at(t_ns)
        self.rec.log("events", self._rr.TextLog(f"{topic}: {payload}"))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def rerun_stream(*, rrd: str | Path | None, serve: bool, listen: str = "127.0.0.1", port: int = 0):
    """(stream, viewer URL or None): sinks = gRPC server on ``listen`` (``serve``) + ``rrd`` file."""
    import rerun as rr

    stream = rr.RecordingStream("refrec-live", send_properties=False)
    sinks = []
    url = None
    if serve:
        server = rr.GrpcServerSink(bind_ip=listen, port=port or _free_port(listen))
        url = server.uri
        sinks.append(server)
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    stream.set_sinks(*sinks)
    return stream, url


def _free_port(host: str) -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def mcap_writer(path: str | Path, *, room: Room | None, camera: CameraModel | None, imu_model: ImuModel,
                config: dict, max_path_poses: int = 2_000):
    """A ``McapRunWriter`` for a live run, primed with the configuration and models.

    ``McapRunWriter`` keeps every estimate for the ``/estimate/NAME/path`` messages written at
    close (~300 B each: 3.6 MB per minute of 200 Hz poses, without bound).  A live run may last
    hours, so this writer thins each kept path by 2 whenever it passes ``max_path_poses`` (the
    path message is decimated to ``MAX_PATH_POSES`` at close anyway; older parts of the path
    end up sparser); every estimate is still written to ``/estimate/NAME`` as it comes.  With
    2000 the kept path stays under ~0.6 MB per estimator.  (90-s sessions of the soak walk,
    out/live/diag_memory.py: RSS over the second half +0.03 MB/min without MCAP and kept poses,
    +4.0 / +3.0 MB/min with them at 10 000 / 2000; the kept poses are 0.8 MB/min, the rest of
    the growth is in the MCAP writer and not located yet.)
    """
    from tools.logs.mcap_io import McapRunWriter

    class LiveMcapWriter(McapRunWriter):
        def on_estimate(self, name, t_ns, p_m, q_wxyz=None, cov_p=None):
            super().on_estimate(name, t_ns, p_m, q_wxyz, cov_p)
            poses = self._paths.get(f"/estimate/{name}/path")
            if poses is not None and len(poses) > max_path_poses:
                self._paths[f"/estimate/{name}/path"] = poses[::2]

    writer = LiveMcapWriter(path)
    writer.on_config(config)
    empty = ImuData(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    writer.on_recording(Recording(path=None, imu_model=imu_model, imu=empty, room=room, camera=camera))
    return writer
