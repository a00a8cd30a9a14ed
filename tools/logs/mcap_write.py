"""A chunked MCAP writer with a bulk message path (``ChunkedMcapWriter``).

``mcap.writer.Writer`` builds a ``Message`` dataclass, a ``RecordBuilder`` record (six
``struct.pack`` and ``BytesIO`` writes) and updates its statistics for every message: about
10 us a message on this machine, 0.1 s for the 10,000 messages of 10 s of walk, where the
replay's whole budget is 1 s.  This writer lays out the same file (MCAP spec v0: magic,
Header, Metadata records, zstd Chunks each followed by its MessageIndex records, DataEnd,
then the summary: Schemas, Channels, Statistics, ChunkIndexes, MetadataIndexes,
SummaryOffsets, Footer with the summary CRC, magic), using ``mcap.records`` for every record
but Message, whose 31-byte head (opcode, length, channel, sequence, log time, publish time)
it packs with one ``struct`` call.  ``add_messages`` takes a whole topic's series at once
(16 messages or more: the heads packed by numpy in one structured array, the chunk breaks found
with one cumulative sum; 14,000 JSON messages in 9.4-10.0 ms against 11.4-13.8 ms one head at a
time, measured session 4).

As with ``mcap.writer.Writer``: schemas and channels go into the chunk in progress when first
registered (and again in the summary), a chunk is closed once its uncompressed records pass
``chunk_size`` bytes, chunk CRCs are written, the data-section CRC is 0 ("not computed", as
``Writer``'s default ``enable_data_crcs=False``), no attachments (an empty index group, as ``Writer`` writes).  For the same calls the bytes equal
``Writer``'s (a test compares them).  Each closed chunk goes to the stream at once, so a killed process leaves a
file readable up to its last whole chunk.
"""
from __future__ import annotations

import struct
import zlib
from typing import IO, Iterable, Mapping

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel_id, sequence, log_time, publish_time
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size  # 31
_HEAD_FIELDS = 2 + 4 + 8 + 8  # the Message record's fixed fields, counted in its length
_pack_head = _MESSAGE_HEAD.pack


def _crc32_function():
    """CRC-32 (the zlib / MCAP polynomial) from libdeflate when the ``deflate`` package is
    installed (about 20x faster than zlib's on the 1 MB chunks: 0.02 against 0.35 ms per 1.5 MB
    here), else ``zlib.crc32``; the same value either way."""
    try:
        from deflate import crc32
    except ImportError:
        return zlib.crc32
    return crc32


def message_record(channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> bytes:
    """One MCAP Message record (opcode 0x05), as ``mcap.records.Message.write`` lays it out."""
    return _pack_head(Opcode.MESSAGE, _HEAD_FIELDS + len(data), channel_id, sequence, log_time, publish_time) + data


# the Message record heads of a bulk add, packed by numpy at once (no padding: 31 bytes each)
_HEADS = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                   ("log_time", "<u8"), ("publish_time", "<u8")])
_BULK_MIN = 16  # fewer messages than this go through the plain loop (numpy's set-up costs more)


def _message_index(channel_id: int, records: tuple[list[int], list[int]]) -> bytes:
    """A MessageIndex record (``mcap.records.MessageIndex.write``'s layout: channel id, then the
    (log time, offset) pairs as u64), packed at once; ``records``: (log times, offsets)."""
    pairs = np.column_stack([np.asarray(records[0], dtype="<u8"), np.asarray(records[1], dtype="<u8")]).tobytes()
    return struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs), channel_id, len(pairs)) + pairs


class ChunkedMcapWriter:
    """Writes an MCAP file to a binary ``stream`` (left open by ``finish``).

    ``compression``: "zstd" (level ``zstd_level``) or "" (none).  Call ``start`` first and
    ``finish`` last; ``add_message`` / ``add_messages`` between, on registered channels."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1 << 20, compression: str = "zstd",
                 zstd_level: int = 3):
        if compression not in ("zstd", ""):
            raise ValueError(f"compression must be 'zstd' or '', got {compression!r}")
        self._stream = stream
        self._offset = 0  # bytes written to the stream
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self._compress = None
        self._crc32 = _crc32_function()  # the chunk CRCs
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor(level=int(zstd_level)).compress
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._metadata_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._reset_chunk()

    # -- chunk in progress ----------------------------------------------------------------------
    def _reset_chunk(self) -> None:
        self._pieces: list[bytes] = []
        self._size = 0  # uncompressed bytes of the chunk in progress
        self._index: dict[int, tuple[list[int], list[int]]] = {}  # channel -> (log times, offsets in chunk)
        self._chunk_messages = 0

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    @staticmethod
    def _record(record) -> bytes:
        builder = RecordBuilder()
        record.write(builder)
        return builder.end()

    def _add_to_chunk(self, data: bytes) -> None:
        self._pieces.append(data)
        self._size += len(data)
        if self._size > self.chunk_size:
            self._finish_chunk()  # (as Writer: only a chunk with messages is closed)

    # -- public API ----------------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        self._write(self._record(Header(profile=profile, library=library)))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A Metadata record outside the chunks (indexed in the summary)."""
        record = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record), name=name))
        self._metadata_count += 1
        self._write(record)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._add_to_chunk(self._record(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._add_to_chunk(self._record(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        self.add_messages(channel_id, (log_time,), (data,), (publish_time,))

    def add_messages(self, channel_id: int, log_times: Iterable[int], datas: Iterable[bytes],
                     publish_times: Iterable[int] | None = None) -> None:
        """Messages of one channel in the given order (log times need not be sorted); the
        publish time is the log time where ``publish_times`` is None.  Times: ints >= 0.  As
        in ``mcap.writer.Writer``, the chunk is closed after the message that takes it past
        ``chunk_size``."""
        cid = int(channel_id)
        pubs = log_times if publish_times is None else publish_times
        if not isinstance(datas, (list, tuple)) or len(datas) >= _BULK_MIN:
            self._add_bulk(cid, list(log_times), list(pubs), list(datas))
            return
        append, (times, offsets) = self._pieces.append, self._index.setdefault(cid, ([], []))
        size, n, limit = self._size, 0, self.chunk_size
        for t, p, data in zip(log_times, pubs, datas):
            times.append(t)
            offsets.append(size)
            append(_pack_head(5, _HEAD_FIELDS + len(data), cid, 0, t, p))
            append(data)
            size += _MESSAGE_HEAD_SIZE + len(data)
            n += 1
            if size > limit:
                self._size = size
                self._count(cid, n)
                self._finish_chunk()
                append, (times, offsets) = self._pieces.append, self._index.setdefault(cid, ([], []))
                size, n = 0, 0
        self._size = size
        self._count(cid, n)

    def _add_bulk(self, cid: int, log_times: list[int], pubs: list[int], datas: list[bytes]) -> None:
        """``add_messages``' loop for many messages: the same records and chunk breaks (a chunk
        closes after the message that takes it past ``chunk_size``), heads packed by numpy."""
        n_all = min(len(log_times), len(pubs), len(datas))
        if n_all == 0:
            return
        lengths = np.fromiter(map(len, datas[:n_all]), dtype=np.int64, count=n_all)
        record = lengths + _MESSAGE_HEAD_SIZE
        heads = np.zeros(n_all, dtype=_HEADS)
        heads["op"] = 5
        heads["length"] = lengths + _HEAD_FIELDS
        heads["channel"] = cid
        heads["log_time"] = np.asarray(log_times[:n_all], dtype=np.uint64)
        heads["publish_time"] = np.asarray(pubs[:n_all], dtype=np.uint64)
        packed = heads.tobytes()
        a = 0
        while a < n_all:
            ends = self._size + np.cumsum(record[a:])  # chunk size after each message
            over = int(np.searchsorted(ends, self.chunk_size, side="right"))  # first message past the limit
            b = a + min(over + 1, n_all - a)
            times, offsets = self._index.setdefault(cid, ([], []))
            times.extend(log_times[a:b])
            offsets.extend((ends[:b - a] - record[a:b]).tolist())
            pieces = self._pieces
            for i in range(a, b):
                pieces.append(packed[31 * i:31 * i + 31])
                pieces.append(datas[i])
            self._size = int(ends[b - a - 1])
            self._count(cid, b - a)
            if self._size > self.chunk_size:
                self._finish_chunk()
            a = b

    def _count(self, cid: int, n: int) -> None:
        self._channel_counts[cid] = self._channel_counts.get(cid, 0) + n
        self._message_count += n
        self._chunk_messages += n

    def _finish_chunk(self) -> None:
        if self._chunk_messages == 0:
            return  # (a chunk with schemas/channels only is kept for the next one, as Writer does)
        data = b"".join(self._pieces)
        start = min(min(times) for times, _ in self._index.values() if times)
        end = max(max(times) for times, _ in self._index.values() if times)
        compressed = self._compress(data) if self._compress is not None else data
        crc = self._crc32(data)
        # the Chunk record (mcap.records.Chunk.write's layout), its data not copied into a builder
        name = self.compression.encode("utf-8")
        head = struct.pack(f"<BQQQQI I{len(name)}sQ".replace(" ", ""), Opcode.CHUNK,
                           8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(compressed), start, end, len(data),
                           crc, len(name), name, len(compressed))
        chunk_offset = self._offset
        self._write(head)
        self._write(compressed)
        chunk_length = len(head) + len(compressed)
        index_start = self._offset
        offsets, parts, pos = {}, [], index_start
        for cid, records in self._index.items():
            if not records[0]:
                continue
            rec = _message_index(cid, records)
            offsets[cid] = pos
            parts.append(rec)
            pos += len(rec)
        self._write(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=pos - index_start,
            compression=self.compression, compressed_size=len(compressed), uncompressed_size=len(data)))
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._reset_chunk()

    def flush(self) -> None:
        """Closes the chunk in progress (if it has messages) and flushes the stream."""
        self._finish_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """The last chunk, DataEnd, the summary and the footer (the stream stays open)."""
        self._finish_chunk()
        self._write(self._record(DataEnd(data_section_crc=0)))
        summary_start = self._offset
        groups: list[tuple[int, bytes]] = [
            (Opcode.SCHEMA, b"".join(self._record(s) for s in self._schemas)),
            (Opcode.CHANNEL, b"".join(self._record(c) for c in self._channels)),
            (Opcode.STATISTICS, self._record(Statistics(
                message_count=self._message_count, schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=0, metadata_count=self._metadata_count,
                chunk_count=len(self._chunk_indexes), message_start_time=self._start_time or 0,
                message_end_time=self._end_time, channel_message_counts=dict(self._channel_counts)))),
            (Opcode.CHUNK_INDEX, b"".join(self._record(c) for c in self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, b""),  # none (an empty group, as Writer writes it)
            (Opcode.METADATA_INDEX, b"".join(self._record(m) for m in self._metadata_indexes)),
        ]
        summary, pos = [], summary_start
        offsets = []
        for opcode, data in groups:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=pos, group_length=len(data)))
            summary.append(data)
            pos += len(data)
        summary_offset_start = pos
        summary.extend(self._record(o) for o in offsets)
        body = b"".join(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                         zlib.crc32(body))
        self._write(body)
        self._write(self._record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                        summary_crc=crc)))
        self._write(MAGIC)
