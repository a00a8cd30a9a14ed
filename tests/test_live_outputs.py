"""The live rerun viewer stream (``refrec live --serve``): a gRPC server bound to the --listen
address only (127.0.0.1 by default), accepting connections while the run logs to it."""
from __future__ import annotations

import socket

import numpy as np


def _non_loopback_ipv4() -> str | None:
    """This machine's outward IPv4 address (a UDP 'connect' sends nothing), or None."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            ip = s.getsockname()[0]
        except OSError:
            return None
    return None if ip.startswith("127.") else ip


def test_serve_binds_localhost_only_and_accepts_viewers():
    from tools.live.outputs import LiveRerunObserver, rerun_stream
    from vlp.synthetic import paper_camera, paper_room

    stream, url = rerun_stream(rrd=None, serve=True, listen="127.0.0.1")
    obs = LiveRerunObserver(stream, room=paper_room(), camera=paper_camera(resolution=(64, 36)))
    try:
        assert url.startswith("rerun+http://127.0.0.1:") and url.endswith("/proxy")
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        for k in range(8):  # the fused output is decimated by 4 for the viewer; nothing raises
            obs.on_estimate("fused", 1_000_000_000 + k * 5_000_000, np.array([1.0, 2.0, 1.2]), np.array([1.0, 0, 0, 0]))
        obs.on_frame(1_000_000_000, np.zeros((36, 64), np.uint8))
        obs.on_message("/live/imu_gap", 1_000_000_000, {"kind": "imu_gap"})
        assert obs._n["fused"] == 8
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as conn:  # a viewer can connect
            assert conn.getpeername() == ("127.0.0.1", port)
        ip = _non_loopback_ipv4()
        if ip is not None:  # not reachable from outside the machine
            probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            probe.settimeout(2.0)
            try:
                assert probe.connect_ex((ip, port)) != 0
            finally:
                probe.close()
    finally:
        obs.close()
