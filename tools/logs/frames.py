"""Frame bytes for the logs: lossless PNG pass-through, JPEG previews, and which frames get one.

Decoding a 640x360 PNG costs a millisecond or more, so the writers never decode a frame the
pipeline has decoded already: the replay driver passes each decoded frame to ``on_frame``, and
the writers only JPEG-encode every ``frame_every``-th one.  When no stage calls ``on_frame``,
the writers decode those frames themselves at ``close`` (slower, same result).  The raw PNG
channel (every ``raw_every``-th frame) gets the frame files' own bytes, not a re-encode.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from datasets.errors import RecordingError, RefrecError
from datasets.records import CameraFrames, CameraModel


def encoded_png(frames: CameraFrames, i: int, png_compression: int = 1) -> bytes:
    """The PNG bytes of frame ``i``: the file itself, the log's bytes, or a fresh lossless encode."""
    if frames.folder is not None:
        return (Path(frames.folder) / frames.filenames[i]).read_bytes()
    encoded = getattr(frames.loader, "encoded", None)
    if encoded is not None:
        return encoded(i)
    return png_bytes(frames.load(i), png_compression)


def png_bytes(image: np.ndarray, png_compression: int = 1) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)])
    if not ok:
        raise RefrecError("could not PNG-encode a frame")
    return buf.tobytes()


def decode_png(data: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise RefrecError("a logged frame is not a decodable PNG")
    return image


def preview_jpeg(image: np.ndarray, quality: int) -> bytes:
    """8-bit JPEG of a 2-D uint8/uint16 frame (16-bit frames keep their high byte)."""
    img8 = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image
    ok, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RefrecError("could not JPEG-encode a preview frame")
    return buf.tobytes()


class JpegPreviews:
    """Preview JPEGs shared by the writers of one run: both logs take the same frames' previews
    at the same quality, so the second asks for the bytes the first encoded (0.7 ms a frame
    here).  Keeps only the last frame's encoding (and that frame, so it is not another array
    at the same address).  Give one instance to each writer (``previews=``)."""

    def __init__(self) -> None:
        self._key: tuple[int, int] | None = None
        self._image: np.ndarray | None = None
        self._jpeg = b""

    def jpeg(self, t_ns: int, image: np.ndarray, quality: int) -> bytes:
        key = (int(t_ns), int(quality))
        if key != self._key or image is not self._image:
            self._jpeg, self._key, self._image = preview_jpeg(image, quality), key, image
        return self._jpeg


class PngFrameLoader:
    """``CameraFrames.loader`` of a log: decodes the logged PNG bytes (``encoded(i)`` gives them back).

    ``pngs`` holds every frame (a sequence) or only some (a mapping frame index -> bytes, the
    decimated ``/cam0/raw`` of a log that keeps ``poi_intensities`` instead); ``available(i)``
    tells which.  ``poi_intensities`` (T, P) are the VLP stage's exact per-frame inputs and
    ``poi_layout`` what they were taken with (``refrec.PoiIntensities``).
    """

    def __init__(self, pngs, camera: CameraModel | None, source: str, *, poi_intensities: np.ndarray | None = None,
                 poi_layout: dict | None = None, raw_every: int | None = None):
        self.pngs = dict(pngs) if isinstance(pngs, dict) else dict(enumerate(pngs))
        self.camera, self.source = camera, source
        self.poi_intensities, self.poi_layout, self.raw_every = poi_intensities, poi_layout, raw_every

    def available(self, i: int) -> bool:
        return int(i) in self.pngs

    def _missing(self, i: int) -> RecordingError:
        every = f"every {self.raw_every}-th" if self.raw_every else "only some"
        return RecordingError(self.source, f"frame {i} is not in the log: it keeps {every} raw frame and every "
                              "frame's POI intensities; replay it with its logged VLP POI settings "
                              "(poi_layout, poi_size_px, linearize)")

    def encoded(self, i: int) -> bytes:
        if int(i) not in self.pngs:
            raise self._missing(i)
        return self.pngs[int(i)]

    def __call__(self, i: int) -> np.ndarray:
        image = decode_png(self.encoded(i))
        if self.camera is not None and image.shape != (self.camera.height, self.camera.width):
            raise RecordingError(self.source, f"logged frame {i} is {image.shape}, the camera model says "
                                 f"{(self.camera.height, self.camera.width)}")
        return image


def frame_available(frames: CameraFrames, i: int) -> bool:
    """Whether frame ``i`` can be loaded (a log may keep only every k-th raw frame)."""
    available = getattr(frames.loader, "available", None)
    return True if available is None else bool(available(i))


class PreviewSchedule:
    """Frame ``i`` of the recording gets a preview (or a raw copy) iff ``i % frame_every == 0``.

    Frames not in the recording (a live stream) count in arrival order.  ``owed()`` lists the
    recording's preview frames nobody streamed (and that can be loaded), for a writer to decode
    at ``close``.
    """

    def __init__(self, frame_every: int):
        self.frame_every = int(frame_every)
        self.frames: CameraFrames | None = None
        self._index: dict[int, int] = {}
        self._arrivals = 0
        self.done: set[int] = set()
        self.streamed = False

    def set_recording(self, frames: CameraFrames | None) -> None:
        self.frames = frames
        self._index = {} if frames is None else {int(t): i for i, t in enumerate(frames.t_ns)}

    def wants(self, t_ns: int) -> bool:
        """For a frame passed to ``on_frame``: does it get a preview (and not one already)?"""
        self.streamed = True
        t_ns = int(t_ns)
        i = self._index.get(t_ns)
        if i is None:
            i = self._arrivals
            self._arrivals += 1
        if i % self.frame_every or t_ns in self.done:
            return False
        self.done.add(t_ns)
        return True

    def would_want(self, t_ns: int) -> bool:
        """What ``wants`` would answer for this frame, without counting it as passed (a frame
        not in the recording: yes, its place in the arrival order is not known yet)."""
        i = self._index.get(int(t_ns))
        if i is None:
            return True
        return i % self.frame_every == 0 and int(t_ns) not in self.done

    def owed(self) -> list[tuple[int, int]]:
        """(t_ns, index) of preview frames still missing; none once any frame was streamed."""
        if self.streamed or self.frames is None:
            return []
        out = [(int(self.frames.t_ns[i]), i) for i in range(0, len(self.frames), self.frame_every)
               if frame_available(self.frames, i)]
        return [(t, i) for t, i in out if t not in self.done]

    def load(self, i: int) -> np.ndarray:
        frames = self.frames
        if frames.folder is not None or hasattr(frames.loader, "encoded"):
            return decode_png(encoded_png(frames, i))
        return frames.load(i)

