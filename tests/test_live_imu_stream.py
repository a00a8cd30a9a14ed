"""IMU receivers of `refrec live`: every malformed or oversized packet is rejected and counted
by reason, over UDP and over the RFC 6455 WebSocket server; valid samples arrive bit-exact."""
from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from datasets.errors import ConfigError
from tools.live.imu_stream import (
    REJECT_REASONS,
    ImuGate,
    ImuStreamConfig,
    Rejected,
    UdpImuReceiver,
    UdpSender,
    WebSocketClient,
    WebSocketImuServer,
    encode_frame,
    format_line,
    open_imu_receiver,
    parse_line,
    websocket_accept,
)

CFG = ImuStreamConfig()


def _wait(predicate, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_format_and_parse_round_trip_bit_exact():
    rng = np.random.default_rng(7)
    g, a = rng.normal(0, 0.3, 3), rng.normal(0, 9.81, 3)
    s = parse_line(format_line(1_700_000_000_123_456_789, g, a), CFG, arrival_ns=42)
    assert s.t_ns == 1_700_000_000_123_456_789 and s.arrival_ns == 42
    assert np.array_equal(s.gyro_rad_s, g) and np.array_equal(s.accel_m_s2, a)  # repr floats round-trip


# (packet, reason) -- each packet is one datagram holding exactly one bad line.
BAD = [
    (b"x" * 600, "oversized"),  # one line longer than max_line_bytes (512)
    (b'{"t_ns": 5, "gyro": [0,0,0], "accel": [0,0,\xff]}', "encoding"),
    (b'{"t_ns": 5, "gyro": [0,0,0], "accel": [0,0,', "json"),
    (b"[1, 2, 3]", "schema"),
    (b'{"t_ns": 5, "gyro": [0,0,0]}', "schema"),  # missing key
    (b'{"t_ns": 5, "gyro": [0,0,0], "accel": [0,0,9.8], "mag": [1,2,3]}', "schema"),  # extra key
    (b'{"t_ns": 5.0, "gyro": [0,0,0], "accel": [0,0,9.8]}', "schema"),  # float time
    (b'{"t_ns": true, "gyro": [0,0,0], "accel": [0,0,9.8]}', "schema"),  # bool time
    (b'{"t_ns": -1, "gyro": [0,0,0], "accel": [0,0,9.8]}', "schema"),
    (b'{"t_ns": 5, "gyro": [0,0], "accel": [0,0,9.8]}', "schema"),  # 2-vector
    (b'{"t_ns": 5, "gyro": [0,"0",0], "accel": [0,0,9.8]}', "schema"),
    (b'{"t_ns": 5, "gyro": [0,0,1000], "accel": [0,0,9.8]}', "schema"),  # implausible rate
    (b'{"t_ns": 5, "gyro": [0,0,NaN], "accel": [0,0,9.8]}', "non_finite"),
    (b'{"t_ns": 5, "gyro": [0,0,0], "accel": [0,0,Infinity]}', "non_finite"),
    (b'{"t_ns": 5, "gyro": [0,0,0], "accel": [0,0,1e999]}', "non_finite"),  # overflows float64
]


@pytest.mark.parametrize("packet,reason", BAD)
def test_parse_line_rejects_with_reason(packet, reason):
    with pytest.raises(Rejected) as err:
        parse_line(packet, CFG)
    assert err.value.reason == reason


def test_gate_counts_by_reason_and_keeps_time_strictly_increasing():
    got = []
    gate = ImuGate(got.append, CFG)
    ok = [format_line(t, [0.01, 0.0, 0.0], [0.0, 0.0, 9.81]) for t in (100, 200, 300)]
    gate.feed(ok[0])
    gate.feed(ok[1] + b"\n" + ok[1] + b"\n" + format_line(150, [0, 0, 0], [0, 0, 9.81]))  # dup + backwards
    gate.feed(b"y" * (CFG.max_packet_bytes + 1))  # whole datagram over the limit
    for packet, _ in BAD:
        gate.feed(packet)
    gate.feed(ok[2])
    st = gate.stats()
    expected = {r: 0 for r in REJECT_REASONS}
    for _, reason in BAD:
        expected[reason] += 1
    expected["non_monotonic"] += 2
    expected["oversized"] += 1
    assert st["rejected"] == expected
    assert st["accepted"] == 3 and [s.t_ns for s in got] == [100, 200, 300]
    assert st["rejected_total"] == len(BAD) + 3 and st["packets"] == len(BAD) + 4


def test_udp_receiver_counts_malformed_and_oversized_datagrams():
    got = []
    with UdpImuReceiver(got.append, port=0, deadline_s=20.0) as rx:
        assert rx.address[0] == "127.0.0.1" and rx.address[1] > 0
        tx = UdpSender(rx.url)
        for k in range(5):
            tx.send(format_line(1_000 + k, [0, 0, 0.1 * k], [0, 0, 9.81]))
        tx.send(b"z" * 9000)  # datagram larger than max_packet_bytes (4096)
        for packet, _ in BAD:
            tx.send(packet)
        tx.send(format_line(1_003, [0, 0, 0], [0, 0, 9.81]))  # not after 1_004
        tx.send(format_line(2_000, [0, 0, 0], [0, 0, 9.81]))
        n_packets = 5 + 1 + len(BAD) + 2
        _wait(lambda: rx.gate.stats()["packets"] >= n_packets)
        tx.close()
    st = rx.gate.stats()
    assert st["packets"] == n_packets
    assert [s.t_ns for s in got] == [1_000, 1_001, 1_002, 1_003, 1_004, 2_000]
    assert [s.gyro_rad_s[2] for s in got[:5]] == [0.1 * k for k in range(5)]  # bit-exact
    assert st["rejected"]["oversized"] == 2  # the 9000-byte datagram and the 600-byte line
    assert st["rejected"]["non_monotonic"] == 1
    assert st["rejected"]["schema"] == sum(r == "schema" for _, r in BAD)
    assert st["rejected_total"] == len(BAD) + 2


def test_websocket_accept_key_of_rfc6455():
    # RFC 6455 section 1.3 worked example.
    assert websocket_accept("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="


def test_websocket_server_text_lines_fragments_and_protocol_violations():
    got = []
    with WebSocketImuServer(got.append, port=0, deadline_s=20.0) as srv:
        c = WebSocketClient(srv.url)
        c.send_text(format_line(10, [0, 0, 0], [0, 0, 9.81]) + b"\n" + format_line(20, [0, 0, 0], [0, 0, 9.81]))
        # A fragmented message: text frame without FIN, then a final continuation frame.
        line = format_line(30, [0.5, 0, 0], [0, 0, 9.81])
        first = bytearray(encode_frame(0x1, line[:10], mask=True))
        first[0] &= 0x7F  # clear FIN
        c.send_raw(bytes(first) + encode_frame(0x0, line[10:], mask=True))
        c.send_text(b'{"t_ns": 40, "gyro": [0,0,NaN], "accel": [0,0,9.8]}')
        c.send_raw(encode_frame(0x2, b"\x00\x01", mask=True))  # binary: not our protocol
        c.send_raw(encode_frame(0x9, b"hi", mask=True))  # ping is answered, not counted
        c.send_text(format_line(50, [0, 0, 0], [0, 0, 9.81]))
        _wait(lambda: srv.gate.stats()["accepted"] >= 4)
        c.close()
        # An oversized message: the server counts it and closes the connection (1009).
        big = WebSocketClient(srv.url)
        big.send_raw(encode_frame(0x1, b" " * (CFG.max_packet_bytes + 10), mask=True))
        # An unmasked client frame violates RFC 6455 section 5.1: counted, connection closed (1002).
        raw = socket.create_connection(srv.address)
        raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
        reply = raw.recv(4096)
        raw.sendall(encode_frame(0x1, format_line(60, [0, 0, 0], [0, 0, 9.81]), mask=False))
        _wait(lambda: srv.gate.stats()["rejected_total"] >= 4)
        closing = raw.recv(16)
        raw.close()
        big.close()
        # A plain HTTP request is not a WebSocket upgrade.
        bad = socket.create_connection(srv.address)
        bad.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        status = bad.recv(64)
        bad.close()
        _wait(lambda: srv.gate.stats()["rejected"]["protocol"] >= 3)
    st = srv.gate.stats()
    assert b"s3pPLMBiTxaQ9kYGzzhZRbK+xOo=" in reply
    assert closing[:2] == bytes([0x88, 2]) and struct.unpack(">H", closing[2:4])[0] == 1002
    assert status.startswith(b"HTTP/1.1 400")
    assert [s.t_ns for s in got] == [10, 20, 30, 50]
    assert got[2].gyro_rad_s[0] == 0.5
    assert st["rejected"]["non_finite"] == 1
    assert st["rejected"]["oversized"] == 1
    assert st["rejected"]["protocol"] == 3  # binary frame, unmasked frame, failed handshake
    assert st["accepted"] == 4


@pytest.mark.parametrize("scheme,kind", [("udp", socket.SOCK_DGRAM), ("ws", socket.SOCK_STREAM)])
def test_a_port_in_use_is_one_error_line_naming_the_endpoint(scheme, kind, capsys):
    from tools.cli import main

    with socket.socket(socket.AF_INET, kind) as busy:
        busy.bind(("127.0.0.1", 0))
        if kind == socket.SOCK_STREAM:
            busy.listen(1)
        port = busy.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"cannot listen on {scheme}://127.0.0.1:{port}: "):
            open_imu_receiver(f"{scheme}://127.0.0.1:{port}", lambda s: None)
        code = main(["live", "--imu", f"{scheme}://127.0.0.1:{port}", "--duration", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"cannot listen on {scheme}://127.0.0.1:{port}" in err[0]
    assert "Traceback" not in err[0]
