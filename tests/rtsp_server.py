"""A minimal RTSP server for loopback tests of ``refrec live --camera rtsp://...``: one
Motion-JPEG track sent as RTP/JPEG (RFC 2435) interleaved on the RTSP TCP connection
(RFC 2326 section 10.12), the transport FFmpeg (OpenCV's backend) asks for with
``rtsp_transport=tcp``.  Frames are colour baseline JPEGs with 4:2:0 chroma (RFC 2435 type 1)
and OpenCV's standard Huffman tables; the quantisation tables travel in-band (Q = 255)."""
from __future__ import annotations

import queue
import socket
import struct
import threading

import cv2
import numpy as np

RTP_JPEG_PT = 26
MAX_PAYLOAD = 1400


def _segments(jpeg: bytes) -> tuple[list[bytes], bytes, int, int]:
    """(quantisation tables in DQT order, entropy-coded scan, width, height) of a baseline JPEG."""
    tables: list[bytes] = []
    i, width, height = 2, 0, 0
    while i < len(jpeg):
        marker, length = jpeg[i + 1], struct.unpack(">H", jpeg[i + 2:i + 4])[0]
        body = jpeg[i + 4:i + 2 + length]
        if marker == 0xDB:  # DQT: one or more 8-bit tables, (Pq|Tq, 64 bytes)
            for k in range(0, len(body), 65):
                tables.append(body[k + 1:k + 65])
        elif marker == 0xC0:  # SOF0
            height, width = struct.unpack(">HH", body[1:5])
        elif marker == 0xDA:  # SOS: the scan runs to EOI
            scan = jpeg[i + 2 + length:]
            return tables, scan[:-2] if scan.endswith(b"\xff\xd9") else scan, width, height
        i += 2 + length
    raise ValueError("no scan in JPEG")


def rtp_jpeg_packets(jpeg: bytes, seq: int, timestamp: int, ssrc: int = 0x5EF0) -> list[bytes]:
    """RTP packets (RFC 3550 header + RFC 2435 JPEG header) of one frame; marker on the last."""
    tables, scan, width, height = _segments(jpeg)
    qt = b"".join(tables[:2])
    packets = []
    offset = 0
    while offset < len(scan) or not packets:
        head = struct.pack(">BBBBBBBB", 0, (offset >> 16) & 0xFF, (offset >> 8) & 0xFF, offset & 0xFF, 1, 255,
                           width // 8, height // 8)
        if offset == 0:
            head += struct.pack(">BBH", 0, 0, len(qt)) + qt
        chunk = scan[offset:offset + MAX_PAYLOAD]
        offset += len(chunk)
        last = offset >= len(scan)
        rtp = struct.pack(">BBHII", 0x80, (0x80 if last else 0) | RTP_JPEG_PT, (seq + len(packets)) & 0xFFFF,
                          timestamp & 0xFFFFFFFF, ssrc)
        packets.append(rtp + head + chunk)
    return packets


def colour_jpeg(gray: np.ndarray, quality: int = 95) -> bytes:
    """A 2-D uint8 frame as a colour 4:2:0 baseline JPEG (RFC 2435 has no grey type)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


class RtspJpegServer:
    """Serves the JPEGs given to ``publish`` at rtsp://127.0.0.1:PORT/live to one client at a time."""

    def __init__(self, port: int = 0) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", port))
        self._sock.listen(1)
        self._frames: queue.Queue[bytes] = queue.Queue()
        self.playing = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    @property
    def url(self) -> str:
        return f"rtsp://127.0.0.1:{self._sock.getsockname()[1]}/live"

    def start(self) -> "RtspJpegServer":
        self._thread.start()
        return self

    def publish(self, jpeg: bytes) -> None:
        self._frames.put(jpeg)

    def stop(self) -> None:
        self._stop.set()
        self._sock.close()
        self._thread.join(timeout=3.0)

    def _serve(self) -> None:
        try:
            conn, _ = self._sock.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(0.05)
            buf = b""
            seq, n = 0, 0
            while not self._stop.is_set():
                try:
                    data = conn.recv(4096)
                except socket.timeout:
                    data = None  # no request pending: go on streaming
                except OSError:
                    return
                if data == b"":
                    return  # the client closed the connection
                buf += data or b""
                while b"\r\n\r\n" in buf:
                    request, buf = buf.split(b"\r\n\r\n", 1)
                    conn.sendall(self._reply(request.decode("latin-1")))
                if self.playing.is_set():
                    try:
                        jpeg = self._frames.get(timeout=0.01)
                    except queue.Empty:
                        continue
                    packets = rtp_jpeg_packets(jpeg, seq, n * 1800)  # 90 kHz clock, 50 fps
                    for pkt in packets:
                        conn.sendall(b"$\x00" + struct.pack(">H", len(pkt)) + pkt)
                    seq += len(packets)
                    n += 1

    def _reply(self, request: str) -> bytes:
        lines = request.split("\r\n")
        method = lines[0].split(" ")[0]
        headers = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:]) if k}
        cseq = headers.get("cseq", "0")
        extra, body = "", ""
        if method == "OPTIONS":
            extra = "Public: OPTIONS, DESCRIBE, SETUP, PLAY, TEARDOWN\r\n"
        elif method == "DESCRIBE":
            body = ("v=0\r\no=- 0 0 IN IP4 127.0.0.1\r\ns=refrec\r\nc=IN IP4 127.0.0.1\r\nt=0 0\r\n"
                    "m=video 0 RTP/AVP 26\r\na=rtpmap:26 JPEG/90000\r\na=control:track0\r\n")
            extra = f"Content-Base: {self.url}/\r\nContent-Type: application/sdp\r\nContent-Length: {len(body)}\r\n"
        elif method == "SETUP":
            if "TCP" not in headers.get("transport", ""):
                return f"RTSP/1.0 461 Unsupported Transport\r\nCSeq: {cseq}\r\n\r\n".encode()
            extra = "Transport: RTP/AVP/TCP;unicast;interleaved=0-1\r\nSession: 1234\r\n"
        elif method == "PLAY":
            extra = "Session: 1234\r\nRange: npt=0.000-\r\n"
            self.playing.set()
        elif method == "TEARDOWN":
            self.playing.clear()
        return f"RTSP/1.0 200 OK\r\nCSeq: {cseq}\r\n{extra}\r\n{body}".encode()
