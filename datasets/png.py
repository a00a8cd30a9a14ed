"""A fast exact decoder for the plain grayscale PNGs that camera frames are stored as.

The simulator (and most tools) write 8/16-bit gray PNGs with Sub-filtered rows; decoding those
with libdeflate and a vectorised filter undo is about 2x faster than OpenCV's, libspng's
(pyspng) or imagecodecs' decoders on 640x360 frames (1.1 vs 2.4-2.5 ms per frame measured
on the demo's paper-walk frames), and replay is bound by frame decoding.  Anything this does
not handle returns None and the caller asks OpenCV, so no image is ever decoded differently.

Replay reads most frames only on the VLP stage's POI rows (``rows=``).  Inflating the whole
stream stays the floor (the POIs reach row 335 of 360, and libdeflate's one-shot inflate is
faster than stopping a streaming one early: 0.94 ms against 1.54 ms with zlib-ng and 1.13 ms
with ISA-L on these frames, measured session 4); what is around it is kept small: the file
read into a reused buffer (``read_frame_file``), one ``struct`` call per chunk, and for the
common case of Sub-filtered POI rows one gather and one integral image (``_sub_rows``), about
0.25 ms a frame besides the inflate (0.31 ms before).
"""
from __future__ import annotations

import errno
import os
import stat
import struct

import cv2
import numpy as np

from datasets.errors import ConfigError

_U32 = struct.Struct(">I")
_CHUNK_HEAD = struct.Struct(">I4s")  # length, type
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_SAFE_CHUNKS = frozenset((b"IHDR", b"IDAT", b"IEND", b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"))


def png_codec():
    """(inflate(data, size) -> bytes, crc32, name): libdeflate (the ``deflate`` package) when
    installed, about 2x faster than zlib on noisy camera frames, else the standard library."""
    try:
        import deflate

        return deflate.zlib_decompress, deflate.crc32, "libdeflate"
    except ImportError:
        import zlib

        return (lambda data, size: zlib.decompress(data, bufsize=size)), zlib.crc32, "zlib"


def png_write_params(png_compression: int) -> list[int]:
    """OpenCV ``imwrite`` flags of a frame PNG at zlib level ``png_compression`` (0..9).

    Level 0 (the writers' default) stores the rows unfiltered in stored deflate blocks: a
    simulated or real camera frame is dominated by sensor noise, so deflate saves only about
    30 % of the bytes (231 kB against 162 kB for a 640x360 frame) while inflating them is most
    of a replay's CPU time (about 1 ms against 0.1 ms a frame, ``refrec bench --only replay``).
    Levels 1..9 use Sub-filtered rows, which ``datasets.png`` decodes on its fast path too
    (OpenCV's own choice at an explicit level is an adaptive Average/Paeth mix, which it does
    not)."""
    if isinstance(png_compression, bool) or not isinstance(png_compression, (int, np.integer)) \
            or not 0 <= int(png_compression) <= 9:
        raise ConfigError(f"png_compression must be an integer in 0..9, got {png_compression!r}")
    level = int(png_compression)
    row_filter = cv2.IMWRITE_PNG_FILTER_NONE if level == 0 else cv2.IMWRITE_PNG_FILTER_SUB
    return [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_FILTER, row_filter]


_NOT_A_FILE = frozenset((errno.ENOENT, errno.ENOTDIR, errno.EBADF, errno.ELOOP))  # pathlib's is_file() False


def read_frame_file(path: str | os.PathLike, work: dict) -> memoryview | None:
    """The bytes of ``path`` in a buffer kept in ``work`` between calls (no fresh 200 kB
    object per frame), valid until the next call; None where ``Path(path).is_file()`` is False
    (missing, not a regular file, a broken link).  Other errors raise as ``read_bytes`` would.
    Where the OS has no ``readv`` (Windows), ``is_file`` and ``read_bytes`` themselves."""
    if not hasattr(os, "readv"):
        from pathlib import Path

        return memoryview(Path(path).read_bytes()) if Path(path).is_file() else None
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # (a FIFO does not block the open)
    except OSError as err:
        if err.errno in _NOT_A_FILE:
            return None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            return None
        buf = work.get("file")
        if buf is None or len(buf) <= info.st_size:
            buf = work["file"] = bytearray(info.st_size + 65536)
        size = 0
        while True:  # to the end of the file, as read_bytes (it may have grown since fstat)
            with memoryview(buf) as view:
                got = os.readv(fd, [view[size:]])
            if got == 0:
                break
            size += got
            if size == len(buf):
                buf = work["file"] = buf + bytearray(len(buf))
    finally:
        os.close(fd)
    return memoryview(buf)[:size]


def png_size(data) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk (the first chunk, bytes 16..24), or None when
    ``data`` does not start like a PNG."""
    view = memoryview(data).cast("B")
    if len(view) < 24 or view[:8] != _PNG_SIGNATURE or view[12:16] != b"IHDR":
        return None
    return int.from_bytes(view[16:20], "big"), int.from_bytes(view[20:24], "big")


def png_problem(data, crc32) -> str | None:
    """What is structurally wrong with a file that starts like a PNG: a chunk that runs past
    the end of the file (a truncated file), a chunk whose CRC does not match (a corrupt byte),
    no IDAT or no IEND chunk; None for a sound chunk structure or a file that is not a PNG at
    all (PNG spec, section 5: signature, then chunks of length, type, data, CRC-32 of type and
    data).  Checked before OpenCV sees the file, whose libpng would print its own complaint on
    stderr besides the reader's one error line."""
    view = memoryview(data).cast("B")
    if view[:8] != _PNG_SIGNATURE:
        return None
    pos, size, seen = 8, len(view), set()
    while pos < size:
        if pos + 12 > size:
            return f"truncated PNG file: {size} bytes, the chunk at byte {pos} is cut off"
        n, kind = _CHUNK_HEAD.unpack_from(view, pos)
        end = pos + 12 + n
        name = kind.decode("latin-1")
        if end > size:
            return f"truncated PNG file: {size} bytes, the {name!r} chunk at byte {pos} needs {end}"
        if crc32(view[pos + 4:end - 4]) != _U32.unpack_from(view, end - 4)[0]:
            return f"corrupt PNG file: CRC mismatch in the {name!r} chunk at byte {pos}"
        seen.add(kind)
        if kind == b"IEND":
            break
        pos = end
    if b"IDAT" not in seen:
        return "corrupt PNG file: no 'IDAT' chunk (no image data)"
    if b"IEND" not in seen:
        return f"truncated PNG file: {size} bytes, no 'IEND' chunk"
    return None


def decode_gray_png(data: bytes, inflate, crc32, work: dict | None = None,
                    rows: np.ndarray | None = None) -> np.ndarray | None:
    """A non-interlaced 8/16-bit grayscale PNG with rows filtered None/Sub or all Up, decoded
    exactly like ``cv2.imdecode(..., IMREAD_UNCHANGED)`` (chunk CRCs checked), else None (the
    caller then asks OpenCV).  PNG spec: zlib stream of rows [filter byte, bytes...]; Sub adds
    the byte ``bpp`` to the left, Up the byte above, modulo 256: a prefix sum, done exactly
    with an int32 integral image (255 x 640 x 360 << 2^31).  ``work`` keeps that image's buffer
    between calls (a fresh 1 MB array per frame costs more in page faults than the sums).

    ``rows`` (sorted row indices): a partial decode for a reader of those rows only (the VLP
    stage's POI rows).  The whole stream is still inflated (and checked), but the filters are
    undone only on the asked rows and the rows they depend on: a None or Sub row depends on
    no other row, an Up row on the row above (followed up to the nearest None/Sub row), and
    Average / Paeth rows in that chain send the frame to the caller (None).  The result has
    the frame's shape and dtype; the asked rows equal a full decode bit for bit, every other
    row is 0 (or, where a chain passed it, its true value)."""
    view = memoryview(data).cast("B")  # (slices of a view copy nothing; any bytes-like ``data``)
    if view[:8] != _PNG_SIGNATURE:
        return None
    pos, idat, ihdr = 8, [], None
    size, head, unpack = len(view), _CHUNK_HEAD.unpack_from, _U32.unpack_from
    while pos + 12 <= size:
        n, kind = head(view, pos)
        end = pos + 12 + n
        if kind not in _PNG_SAFE_CHUNKS or end > size:
            return None
        if crc32(view[pos + 4:end - 4]) != unpack(view, end - 4)[0]:
            return None
        if kind == b"IDAT":
            idat.append(view[pos + 8:end - 4])
        elif kind == b"IHDR":
            ihdr = bytes(view[pos + 8:end - 4])
        elif kind == b"IEND":
            break
        pos = end
    if ihdr is None or len(ihdr) != 13 or ihdr[9:13] != b"\x00\x00\x00\x00" or ihdr[8] not in (8, 16):
        return None  # not gray (colour type 0), or compressed/filtered/interlaced other than plain
    width, height, bpp = int.from_bytes(ihdr[0:4], "big"), int.from_bytes(ihdr[4:8], "big"), ihdr[8] // 8
    if width == 0 or height == 0 or width * height > (1 << 31) // 255 // bpp:
        return None
    stride = width * bpp
    try:
        raw = inflate(b"".join(idat), height * (stride + 1))
    except Exception:  # noqa: BLE001 (zlib.error, deflate.DeflateError: OpenCV reports it)
        return None
    if len(raw) != height * (stride + 1):
        return None
    filtered = np.frombuffer(raw, np.uint8).reshape(height, stride + 1)
    if rows is not None:
        wanted = np.asarray(rows, dtype=np.intp)
        if work is not None:  # the same rows frame after frame: checked once, one plan
            key = (height, wanted.tobytes())
            plan = work.get("rows")
            if plan is None or plan[0] != key:
                _check_rows(wanted, height)
                ordered = len(wanted) < 2 or bool(np.all(wanted[1:] > wanted[:-1]))  # (sorted, no repeats)
                plan = work["rows"] = (key, b"\x01" * len(wanted), _runs(wanted) if ordered else None)
            out = None if plan[2] is None else _sub_rows(filtered, wanted, plan[1], plan[2], width, bpp)
            if out is not None:
                return out
        return _unfilter_rows(filtered, wanted, width, bpp)
    kinds, body = filtered[:, 0], filtered[:, 1:]
    if np.all(kinds == 0):
        out = body.copy()
    elif np.all(kinds <= 2) and (np.all(kinds <= 1) or np.all(kinds == 2)):
        planes = body if bpp == 1 else body.reshape(height, width, bpp)
        # integral image modulo 256 (cast first: uint8 differences wrap exactly, and stay small)
        shape = (height + 1, width + 1) + ((bpp,) if bpp > 1 else ())
        work = {} if work is None else work
        if work.get("sum") is None or work["sum"].shape != shape:
            work["sum"] = np.empty(shape, np.int32)
        s = cv2.integral(np.ascontiguousarray(planes), work["sum"], sdepth=cv2.CV_32S).astype(np.uint8)
        s = s.reshape(height + 1, (width + 1) * bpp)
        if kinds[0] == 2:  # Up: running sum down each column
            out = s[1:, bpp:] - s[1:, :-bpp]
        else:  # Sub: running sum along each row (None rows kept as they are)
            out = s[1:, bpp:] - s[:-1, bpp:]
            if not np.all(kinds == 1):
                out = np.where(kinds[:, None] == 1, out, body)
    else:
        return None  # Average / Paeth / mixed Up rows: OpenCV
    if bpp == 1:
        return out
    return out.view(">u2").astype(np.uint16)


def _check_rows(wanted: np.ndarray, height: int) -> None:
    if len(wanted) and (wanted.min() < 0 or wanted.max() >= height):
        raise ValueError(f"rows must lie in 0..{height - 1}")


def _as_frame(out: np.ndarray, rows: np.ndarray, bpp: int) -> np.ndarray:
    """(H, W * bpp) bytes of the decoded rows ``rows`` as the frame's dtype (others 0)."""
    if bpp == 1:
        return out
    result = np.zeros((out.shape[0], out.shape[1] // 2), dtype=np.uint16)
    result[rows] = out[rows].view(">u2")
    return result


def _runs(wanted: np.ndarray) -> tuple[tuple[int, int, int], ...]:
    """(first row, end row, index in ``wanted``) of each run of consecutive rows in ``wanted``."""
    if not len(wanted):
        return ()
    breaks = np.flatnonzero(np.diff(wanted) != 1) + 1
    starts = np.concatenate([[0], breaks]).tolist()
    ends = np.concatenate([breaks, [len(wanted)]]).tolist()
    return tuple((int(wanted[a]), int(wanted[b - 1]) + 1, a) for a, b in zip(starts, ends))


def _sub_rows(filtered: np.ndarray, wanted: np.ndarray, every_sub: bytes, runs: tuple, width: int,
              bpp: int) -> np.ndarray | None:
    """``_unfilter_rows`` when every wanted row is Sub-filtered (OpenCV's default frames) or
    every one is None-filtered (the simulator's stored frames): no row depends on another, one
    gather (and for Sub one integral image); else None.
    ``every_sub``: ``b"\x01" * len(wanted)``, the filter bytes of that case; ``runs``:
    ``_runs(wanted)`` (each run's rows are written at once; ``wanted`` sorted, no repeats)."""
    picked = filtered[wanted]  # (n, 1 + W * bpp), a copy
    if not len(wanted):
        return None
    kinds = picked[:, 0].tobytes()
    if kinds != every_sub:
        if kinds.count(0) != len(kinds):
            return None
        out = np.zeros((filtered.shape[0], width * bpp), dtype=np.uint8)  # every wanted row None-filtered:
        out[wanted] = picked[:, 1:]  # the bytes themselves (the simulator's stored frames)
        return _as_frame(out, wanted, bpp)
    planes = picked[:, 1:]
    if bpp > 1:
        planes = planes.reshape(len(wanted), width, bpp)
    s = cv2.integral(planes, sdepth=cv2.CV_32S).astype(np.uint8).reshape(len(wanted) + 1, (width + 1) * bpp)
    out = np.zeros((filtered.shape[0], width * bpp), dtype=np.uint8)
    for r0, r1, k in runs:  # row prefix sums mod 256: differences of the integral image's rows
        np.subtract(s[k + 1:k + 1 + r1 - r0, bpp:], s[k:k + r1 - r0, bpp:], out=out[r0:r1])
    return _as_frame(out, wanted, bpp)


def _unfilter_rows(filtered: np.ndarray, wanted: np.ndarray, width: int, bpp: int) -> np.ndarray | None:
    """Rows ``wanted`` of the frame from its filtered rows ((H, 1 + W * bpp) uint8), others 0;
    None when an Average/Paeth row (or an unknown filter type) is on a needed chain."""
    height = filtered.shape[0]
    _check_rows(wanted, height)
    kinds = filtered[:, 0]
    chain, k = wanted, kinds[wanted]
    if k.max(initial=0) > 1:  # a chain of Up rows reaches back to the nearest None/Sub row (or row 0)
        anchor = np.maximum.accumulate(np.where(kinds != 2, np.arange(height), -1))[wanted]
        need = np.zeros(height + 1, dtype=np.int32)
        np.add.at(need, np.maximum(anchor, 0), 1)
        np.add.at(need, wanted + 1, -1)
        chain = np.flatnonzero(np.cumsum(need[:-1]) > 0)  # every row some wanted row depends on
        k = kinds[chain]
        if k.max(initial=0) > 2:
            return None  # Average / Paeth (or not PNG): OpenCV decodes the whole frame
    out = np.zeros((height, width * bpp), dtype=np.uint8)
    every_sub = not len(k) or (int(k.min()) == 1 and int(k.max()) == 1)
    sub = chain if every_sub else chain[k == 1]
    if len(sub):  # row prefix sums (mod 256) of the Sub rows, stacked: the integral image's row differences
        planes = filtered[sub, 1:]  # (a copy, contiguous)
        if bpp > 1:
            planes = planes.reshape(len(sub), width, bpp)
        s = cv2.integral(planes, sdepth=cv2.CV_32S).astype(np.uint8).reshape(len(sub) + 1, (width + 1) * bpp)
        out[sub] = s[1:, bpp:] - s[:-1, bpp:]
    if not every_sub:
        plain = chain[k == 0]
        out[plain] = filtered[plain, 1:]
        for r in chain[k == 2].tolist():  # in increasing order: the row above is done
            out[r] = filtered[r, 1:] if r == 0 else out[r - 1] + filtered[r, 1:]
    return _as_frame(out, chain, bpp)
