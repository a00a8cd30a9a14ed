"""Frame bytes for the logs: lossless PNG pass-through, JPEG previews, and which frames get one.

Decoding a 640x360 PNG costs several milliseconds, so the writers never decode a frame the
pipeline has decoded already: the replay driver (or the VLP stage) passes each decoded frame to
``on_frame``, and the writers only JPEG-encode every ``frame_every``-th one.  When no stage
calls ``on_frame``, the writers decode those frames themselves at ``close`` (slower, same
result).  The raw PNG channel always gets the frame files' own bytes, not a re-encode.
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


class PngFrameLoader:
    """``CameraFrames.loader`` over in-memory PNG bytes; ``encoded(i)`` gives the bytes back."""

    def __init__(self, pngs: tuple[bytes, ...], camera: CameraModel | None, source: str):
        self.pngs, self.camera, self.source = pngs, camera, source

    def encoded(self, i: int) -> bytes:
        return self.pngs[i]

    def __call__(self, i: int) -> np.ndarray:
        image = decode_png(self.pngs[i])
        if self.camera is not None and image.shape != (self.camera.height, self.camera.width):
            raise RecordingError(self.source, f"logged frame {i} is {image.shape}, the camera model says "
                                 f"{(self.camera.height, self.camera.width)}")
        return image


class PreviewSchedule:
    """Frame ``i`` of the recording gets a preview iff ``i % frame_every == 0``.

    Frames not in the recording (a live stream) count in arrival order.  ``owed()`` lists the
    recording's preview frames nobody streamed, for a writer to decode at ``close``.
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

    def owed(self) -> list[tuple[int, int]]:
        """(t_ns, index) of preview frames still missing; none once any frame was streamed."""
        if self.streamed or self.frames is None:
            return []
        out = [(int(self.frames.t_ns[i]), i) for i in range(0, len(self.frames), self.frame_every)]
        return [(t, i) for t, i in out if t not in self.done]

    def load(self, i: int) -> np.ndarray:
        frames = self.frames
        if frames.folder is not None or hasattr(frames.loader, "encoded"):
            return decode_png(encoded_png(frames, i))
        return frames.load(i)

