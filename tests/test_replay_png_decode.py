"""The frame loader's own PNG decoder (datasets/png.py ``decode_gray_png``): the pixels of
``cv2.imdecode(..., IMREAD_UNCHANGED)`` exactly, for every filter and depth it takes on; None
(OpenCV then decodes) for what it does not; the loader's errors unchanged."""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from datasets.errors import RecordingError
from datasets.png import decode_gray_png as _decode_gray_png, png_codec as _png_codec
from datasets.recording import read_recording
from test_logs_helpers import make_walk

CODECS = {"zlib": ((lambda d, n: zlib.decompress(d, bufsize=n)), zlib.crc32)}
try:
    import deflate

    CODECS["libdeflate"] = (deflate.zlib_decompress, deflate.crc32)
except ImportError:  # the standard-library path is tested either way
    deflate = None


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png(image: np.ndarray, filters: list[int], *, idat_parts: int = 3) -> bytes:
    """A grayscale PNG written by hand with the given filter type per row (PNG spec 9.2)."""
    h, w = image.shape
    bpp = image.dtype.itemsize
    raw = image.astype(">u2").view(np.uint8).reshape(h, w * 2) if bpp == 2 else image
    rows, prev = [], np.zeros(w * bpp, dtype=np.int64)
    for r in range(h):
        cur = raw[r].astype(np.int64)
        left = np.concatenate([np.zeros(bpp, np.int64), cur[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int64), prev[:-bpp]])
        f = filters[r]
        if f == 0:
            out = cur
        elif f == 1:
            out = cur - left
        elif f == 2:
            out = cur - prev
        elif f == 3:
            out = cur - (left + prev) // 2
        else:  # Paeth
            p = left + prev - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - prev), np.abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
            out = cur - pred
        rows.append(bytes([f]) + (out % 256).astype(np.uint8).tobytes())
        prev = cur
    stream = zlib.compress(b"".join(rows), 6)
    cut = np.linspace(0, len(stream), idat_parts + 1).astype(int)
    ihdr = struct.pack(">IIBBBBB", w, h, 8 * bpp, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
            + b"".join(_chunk(b"IDAT", stream[a:b]) for a, b in zip(cut[:-1], cut[1:])) + _chunk(b"IEND", b""))


def _image(rng, dtype, h=23, w=31):
    top = 255 if dtype == np.uint8 else 65535
    return rng.integers(0, top + 1, (h, w)).astype(dtype)


@pytest.mark.parametrize("codec", sorted(CODECS))
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_none_sub_up_rows_decode_exactly_and_others_go_to_opencv(codec, dtype):
    rng = np.random.default_rng(5)
    image = _image(rng, dtype)
    h = image.shape[0]
    cases = {"none": [0] * h, "sub": [1] * h, "up": [2] * h, "none+sub": list(rng.integers(0, 2, h)),
             "avg": [3] * h, "paeth": [4] * h, "sub+up": [1, 2] * (h // 2) + [1]}
    decoded = {}
    for name, filters in cases.items():
        data = png(image, filters)
        ref = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert ref.dtype == dtype and np.array_equal(ref, image)  # the hand-made PNG is a valid PNG
        out = _decode_gray_png(data, *CODECS[codec], {})
        decoded[name] = out is not None
        if out is not None:
            assert out.dtype == dtype and out.flags.writeable and np.array_equal(out, image)
    assert decoded == {"none": True, "sub": True, "up": True, "none+sub": True, "avg": False, "paeth": False,
                       "sub+up": False}


def test_opencv_written_frames_and_the_reused_work_buffer():
    rng = np.random.default_rng(1)
    work: dict = {}
    for shape in ((360, 640), (17, 9), (360, 640)):  # the buffer follows the frame size
        image = _image(rng, np.uint8, *shape)
        for level in (0, 1, 9):
            ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level,
                                                   cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB])
            out = _decode_gray_png(buf.tobytes(), *_png_codec()[:2], work)
            assert out is not None and np.array_equal(out, image)
    assert work["sum"].shape == (361, 641)


def test_damaged_or_foreign_files_are_left_to_opencv():
    rng = np.random.default_rng(2)
    data = bytearray(png(_image(rng, np.uint8), [1] * 23))
    inflate, crc = CODECS["zlib"]
    bad_crc = bytearray(data)
    bad_crc[45] ^= 0xFF  # inside the first IDAT's data: its CRC no longer matches
    assert _decode_gray_png(bytes(bad_crc), inflate, crc) is None
    assert _decode_gray_png(bytes(data[:-30]), inflate, crc) is None  # truncated
    assert _decode_gray_png(b"not a png at all", inflate, crc) is None
    ok, rgb = cv2.imencode(".png", np.zeros((4, 5, 3), np.uint8))
    assert _decode_gray_png(rgb.tobytes(), inflate, crc) is None  # colour type 2


def test_loader_errors_are_unchanged(tmp_path: Path):
    root = make_walk(tmp_path / "walk")
    rec = read_recording(root)
    frame = Path(rec.frames.folder) / rec.frames.filenames[2]
    frame.write_bytes(frame.read_bytes()[:60])
    with pytest.raises(RecordingError, match="cannot decode the image"):
        rec.frames.load(2)
    cv2.imwrite(str(frame), np.zeros((5, 7), np.uint8))
    with pytest.raises(RecordingError, match="frame is 7x5 but cam0/sensor.yaml says 48x32"):
        rec.frames.load(2)
    cv2.imwrite(str(frame), np.zeros((32, 48, 3), np.uint8))
    with pytest.raises(RecordingError, match="expected a single-channel frame, got 3 channels"):
        rec.frames.load(2)
    assert np.array_equal(rec.frames.load(0), cv2.imread(str(Path(rec.frames.folder) / rec.frames.filenames[0]),
                                                        cv2.IMREAD_UNCHANGED))


def _chain_has_avg_or_paeth(filters: list[int], wanted: np.ndarray) -> bool:
    """Independently of the decoder: does some wanted row depend (through Up rows) on an
    Average / Paeth row, or is one itself?"""
    for r in wanted.tolist():
        while True:
            if filters[r] in (3, 4):
                return True
            if filters[r] != 2 or r == 0:
                break
            r -= 1
    return False


@pytest.mark.parametrize("codec", sorted(CODECS))
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_partial_decode_equals_opencv_on_the_asked_rows_for_every_filter_mix(codec, dtype):
    """rows=...: the asked rows bit for bit as cv2.imdecode, every other row 0 unless a chain of
    Up rows passed it (then its true value); None exactly when an Average/Paeth row is on a
    needed chain (OpenCV then decodes)."""
    rng = np.random.default_rng(21)
    h = 29
    image = _image(rng, dtype, h=h, w=19)
    mixes = [[0] * h, [1] * h, [2] * h, [3] * h, [4] * h, [1, 2] * 14 + [1], [2] * 10 + [1] * 19]
    mixes += [rng.integers(0, 3, h).tolist() for _ in range(4)] + [rng.integers(0, 5, h).tolist() for _ in range(8)]
    subsets = [np.array([0]), np.array([h - 1]), np.arange(h), np.array([3, 4, 5, 17, 18]),
               np.unique(rng.integers(0, h, 6)), np.array([], dtype=int)]
    seen = {"exact": 0, "opencv": 0}
    for filters in mixes:
        data = png(image, filters)
        ref = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(ref, image)
        for wanted in subsets:
            out = _decode_gray_png(data, *CODECS[codec], {}, rows=wanted)
            if _chain_has_avg_or_paeth(filters, wanted):
                assert out is None
                seen["opencv"] += 1
                continue
            assert out is not None and out.dtype == dtype and out.shape == image.shape
            assert np.array_equal(out[wanted], ref[wanted])
            others = np.setdiff1d(np.arange(h), wanted)
            assert np.all((out[others] == 0) | (out[others] == ref[others]))  # 0, or a chain's true row
            seen["exact"] += 1
    assert seen["exact"] > 60 and seen["opencv"] > 10  # both outcomes really exercised


def test_partial_decode_of_opencv_written_frames_and_the_loader(tmp_path: Path):
    """OpenCV's own encoder with each filter flag; and the folder loader's ``rows=`` (what
    the replay uses), which falls back to a whole cv2 decode where the partial one refuses."""
    rng = np.random.default_rng(4)
    image = _image(rng, np.uint8, 360, 640)
    wanted = np.r_[24:56, 164:196, 304:336]
    inflate, crc = _png_codec()[:2]
    for flag in ("NONE", "SUB", "UP", "AVG", "PAETH"):
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_FILTER, getattr(cv2, f"IMWRITE_PNG_FILTER_{flag}")])
        out = _decode_gray_png(buf.tobytes(), inflate, crc, {}, rows=wanted)
        assert out is None or np.array_equal(out[wanted], image[wanted]), flag
    root = make_walk(tmp_path / "walk", depth=16)
    rec = read_recording(root)
    load = rec.frames.loader
    assert getattr(load, "accepts_rows", False)
    rows = np.array([0, 5, 6, 31])
    for i in range(3):
        whole = rec.frames.load(i)
        part = load(i, rows=rows)
        assert part.dtype == np.uint16 and np.array_equal(part[rows], whole[rows]) and not part[1:5].any()
    paeth = Path(rec.frames.folder) / rec.frames.filenames[1]
    ok, buf = cv2.imencode(".png", rec.frames.load(1), [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH])
    paeth.write_bytes(buf.tobytes())
    assert np.array_equal(load(1, rows=rows)[rows], rec.frames.load(1)[rows])  # partial or OpenCV's whole frame


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_partial_decode_with_a_reused_work_dict_and_any_bytes_like_input(dtype):
    """The loader's way of calling (one ``work`` dict for every frame, the file in a reused
    buffer: a memoryview of a larger bytearray): the Sub-only shortcut, the general path and
    cv2 agree on the asked rows, across frames of other sizes, other rows and filter mixes
    (a non-Sub asked row leaves the shortcut for the general path)."""
    rng = np.random.default_rng(8)
    work: dict = {}
    inflate, crc = _png_codec()[:2]
    cases = []
    for h, w in ((29, 19), (29, 19), (12, 40), (29, 19)):
        image = _image(rng, dtype, h=h, w=w)
        for filters in ([1] * h, [1] * (h - 3) + [2, 0, 1], [0] + [1] * (h - 1), [2] * h,
                        rng.integers(0, 3, h).tolist()):
            for wanted in (np.arange(2, 9), np.array([0, h - 1]), np.r_[1:4, h - 5:h - 2], np.array([5, 2, 3]),
                           np.array([2, 2, 7])):  # (unsorted or repeated rows: the general path)
                cases.append((image, filters, wanted))
    shortcut = 0
    for image, filters, wanted in cases:
        data = png(image, filters)
        ref = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        buf = bytearray(b"\x00" * 7 + data + b"\xff" * 50)  # the file inside a larger reused buffer
        for blob in (data, bytearray(data), memoryview(buf)[7:7 + len(data)]):
            out = _decode_gray_png(blob, inflate, crc, work, rows=wanted)
            plain = _decode_gray_png(data, inflate, crc, None, rows=wanted)  # no work dict: the general path
            assert out is not None and out.dtype == dtype and out.shape == image.shape
            assert np.array_equal(out[wanted], ref[wanted]) and np.array_equal(out, plain)
            assert not np.delete(out, wanted, axis=0).any() or any(filters[r] == 2 for r in wanted.tolist())
        shortcut += all(filters[r] == 1 for r in wanted.tolist())
    assert shortcut >= 20 and work["rows"][0][0] == 29  # the shortcut ran; its plan follows the frame


def test_partial_decode_rejects_rows_outside_the_frame_with_or_without_work():
    rng = np.random.default_rng(9)
    data = png(_image(rng, np.uint8, h=10, w=8), [1] * 10)
    inflate, crc = _png_codec()[:2]
    for work in (None, {}):
        with pytest.raises(ValueError, match="rows must lie in 0..9"):
            _decode_gray_png(data, inflate, crc, work, rows=np.array([3, 10]))
        with pytest.raises(ValueError, match="rows must lie in 0..9"):
            _decode_gray_png(data, inflate, crc, work, rows=np.array([-1, 3]))
