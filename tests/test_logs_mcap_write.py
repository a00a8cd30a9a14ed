"""tools.logs.mcap_write.ChunkedMcapWriter: for the same calls, the bytes of mcap's own Writer
(records, chunking, indexes, summary, CRCs), whether messages come one by one or in bulk; and
mcap's readers (streaming with CRC checks, and indexed through the summary) read it back."""
from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from tools.logs.mcap_write import ChunkedMcapWriter, message_record


def _calls(writer, rng, *, bulk: bool):
    """A run's shape: metadata, schemas and channels registered between messages, messages
    out of time order, chunks closed mid-series, metadata between chunks."""
    writer.start(profile="", library="test")
    writer.add_metadata("refrec.run", {"format": "x"})
    s1 = writer.register_schema("a", "jsonschema", b'{"type":"object"}')
    c1 = writer.register_channel("/imu", "json", s1)
    series = []
    for k in range(3):
        t = rng.integers(0, 10**12, int(rng.integers(200, 900))).tolist()
        data = [rng.integers(32, 127, int(rng.integers(5, 300))).astype(np.uint8).tobytes() for _ in t]
        series.append((t, data))
    t, data = series[0]
    if bulk:
        writer.add_messages(c1, t, data)
    else:
        for ti, d in zip(t, data):
            writer.add_message(c1, log_time=ti, data=d, publish_time=ti)
    s2 = writer.register_schema("b", "jsonschema", b"{}")
    c2 = writer.register_channel("/tf", "json", s2)
    writer.add_metadata("refrec.config", {"json": "{}"})
    for cid, (t, data) in ((c2, series[1]), (c1, series[2])):
        pub = [ti + 7 for ti in t]
        if bulk:
            writer.add_messages(cid, t, data, pub)
        else:
            for ti, d, p in zip(t, data, pub):
                writer.add_message(cid, log_time=ti, data=d, publish_time=p)
    writer.add_message(c2, log_time=3, data=b"{}", publish_time=3)
    writer.finish()
    return series


@pytest.mark.parametrize("bulk", [False, True])
@pytest.mark.parametrize("chunk_size", [1024, 20_000, 1 << 20])
def test_same_bytes_as_mcap_writer_and_readable(bulk, chunk_size):
    ref, ours = io.BytesIO(), io.BytesIO()
    _calls(Writer(ref, chunk_size=chunk_size, compression=CompressionType.ZSTD), np.random.default_rng(3), bulk=False)
    series = _calls(ChunkedMcapWriter(ours, chunk_size=chunk_size, compression="zstd", zstd_level=3),
                    np.random.default_rng(3), bulk=bulk)
    assert ours.getvalue() == ref.getvalue()  # zstd level 3 is mcap's (zstandard's default)
    ours.seek(0)
    reader = make_reader(ours)
    summary = reader.get_summary()
    n = sum(len(t) for t, _ in series) + 1
    assert summary.statistics.message_count == n
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) >= (2 if chunk_size < 1 << 20 else 1)
    got = [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    assert len(got) == n
    want_imu = sorted(zip(series[0][0] + series[2][0], series[0][1] + series[2][1]))
    assert sorted((t, d) for topic, t, _, d in got if topic == "/imu") == want_imu
    assert all(p == t + 7 for topic, t, p, _ in got if topic == "/tf" and t != 3)
    ours.seek(0)
    records = list(StreamReader(ours, skip_magic=False, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Message" for r in records) == n


def test_zstd_level_and_message_record_layout():
    a, b = io.BytesIO(), io.BytesIO()
    _calls(ChunkedMcapWriter(a, chunk_size=1 << 20, zstd_level=1), np.random.default_rng(5), bulk=True)
    _calls(ChunkedMcapWriter(b, chunk_size=1 << 20, compression=""), np.random.default_rng(5), bulk=True)
    a.seek(0), b.seek(0)
    assert ([m.data for _, _, m in make_reader(a).iter_messages()] == [m.data for _, _, m in make_reader(b).iter_messages()])
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    builder = RecordBuilder()
    Message(channel_id=7, log_time=2**40 + 3, data=b"xyz", publish_time=5, sequence=9).write(builder)
    assert message_record(7, 2**40 + 3, 5, b"xyz", sequence=9) == builder.end()
    with pytest.raises(ValueError, match="compression"):
        ChunkedMcapWriter(io.BytesIO(), compression="lz4")
