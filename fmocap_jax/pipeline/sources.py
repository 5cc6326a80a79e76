"""Frame sources: an image, a folder of images or a video, streamed one frame at a time.

A source is opened once (`open_source`), says how many frames it has when it knows
(`num_frames`), and yields `Frame`s in order. Frames are decoded lazily, so memory stays bounded
however long the video. What cannot be read at all (a missing path, a file that is neither an
image nor a video OpenCV can decode) raises `FmocapError` with one line naming the file; in a
folder, a file that does not decode as an image is skipped with a warning (`Frame.image` None) and
the rest is processed.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..errors import FmocapError

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "Frame", "FrameSource", "open_source"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a source."""

    index: int
    """0-based position in the source."""
    name: str
    """A stable name: the image file's stem, or `{video stem}_{index:012d}` (OpenPose's naming)."""
    image: np.ndarray | None
    """(H, W, 3) uint8 BGR, or None when the frame could not be decoded (`problem` says why)."""
    problem: str | None = None


def _read_image(path: Path) -> np.ndarray | None:
    data = np.fromfile(path, np.uint8) if path.is_file() else None
    if data is None or data.size == 0:
        return None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return image if image is not None and image.ndim == 3 and image.size else None


class FrameSource:
    """Frames of an image, a folder of images or a video file (see the module docstring)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise FmocapError(f"input not found: {self.path}")
        self.fps: float | None = None
        if self.path.is_dir():
            self.kind = "folder"
            files = sorted(p for p in self.path.iterdir() if p.is_file() and not p.name.startswith("."))
            if not files:
                raise FmocapError(f"input folder is empty: {self.path}")
            self._files = files
            self.num_frames: int | None = len(files)
        elif self.path.suffix.lower() in IMAGE_SUFFIXES:
            self.kind = "image"
            if _read_image(self.path) is None:
                raise FmocapError(f"cannot read image {self.path}: not a readable or supported image")
            self._files = [self.path]
            self.num_frames = 1
        else:
            self.kind = "video"
            capture = cv2.VideoCapture(os.fspath(self.path))
            ok, _ = capture.read() if capture.isOpened() else (False, None)
            if not ok:
                capture.release()
                raise FmocapError(f"cannot read video {self.path}: not a video OpenCV can decode "
                                  f"(image suffixes: {', '.join(IMAGE_SUFFIXES)})")
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            fps = float(capture.get(cv2.CAP_PROP_FPS))
            capture.release()
            self.num_frames = count if count > 0 else None
            self.fps = fps if np.isfinite(fps) and fps > 0 else None

    def frames(self, start: int = 0) -> Iterator[Frame]:
        """The frames from index `start` on, decoded one at a time."""
        if self.kind != "video":
            for index, path in enumerate(self._files[start:], start):
                image = _read_image(path)
                problem = None if image is not None else f"skipped {path.name}: not a readable image"
                yield Frame(index, path.stem, image, problem)
            return
        capture = cv2.VideoCapture(os.fspath(self.path))
        try:
            index = 0
            while True:
                if index < start:  # grab() skips decoding
                    if not capture.grab():
                        return
                    index += 1
                    continue
                ok, image = capture.read()
                if not ok:
                    return
                yield Frame(index, f"{self.path.stem}_{index:012d}", image)
                index += 1
        finally:
            capture.release()


def open_source(path: str | os.PathLike) -> FrameSource:
    """A `FrameSource` for `path`; raises `FmocapError` (one line) when nothing can be read."""
    return FrameSource(path)
