"""A fast exact decoder for the plain grayscale PNGs that camera frames are stored as.

The simulator (and most tools) write 8/16-bit gray PNGs with Sub-filtered rows; decoding those
with libdeflate and a vectorised filter undo is about 2x faster than OpenCV's, libspng's
(pyspng) or imagecodecs' decoders on 640x360 frames (1.1 vs 2.4-2.5 ms per frame measured
on the demo's paper-walk frames), and replay is bound by frame decoding.  Anything this does
not handle returns None and the caller asks OpenCV, so no image is ever decoded differently.
"""
from __future__ import annotations

import struct

import cv2
import numpy as np

_U32 = struct.Struct(">I")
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
    if data[:8] != _PNG_SIGNATURE:
        return None
    pos, idat, ihdr = 8, [], None
    view, size, unpack = memoryview(data), len(data), _U32.unpack_from  # (slices of a view copy nothing)
    while pos + 12 <= size:
        n, = unpack(data, pos)
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + n
        if kind not in _PNG_SAFE_CHUNKS or end > size:
            return None
        if crc32(view[pos + 4:end - 4]) != unpack(data, end - 4)[0]:
            return None
        if kind == b"IDAT":
            idat.append(view[pos + 8:end - 4])
        elif kind == b"IHDR":
            ihdr = data[pos + 8:end - 4]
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
        return _unfilter_rows(filtered, np.asarray(rows, dtype=np.intp), width, bpp)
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


def _unfilter_rows(filtered: np.ndarray, wanted: np.ndarray, width: int, bpp: int) -> np.ndarray | None:
    """Rows ``wanted`` of the frame from its filtered rows ((H, 1 + W * bpp) uint8), others 0;
    None when an Average/Paeth row (or an unknown filter type) is on a needed chain."""
    height = filtered.shape[0]
    if len(wanted) and (wanted.min() < 0 or wanted.max() >= height):
        raise ValueError(f"rows must lie in 0..{height - 1}")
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
    if bpp == 1:
        return out
    result = np.zeros((height, width), dtype=np.uint16)
    result[chain] = out[chain].view(">u2")
    return result
