"""The newest frame of a camera, a stream or a video file, read in a background thread.

`NewestFrame` opens `cv2.VideoCapture` on an OpenCV camera index (`"0"`, `1`) or a path / URL and
reads frames in a daemon thread into a one-slot buffer: a frame not taken before the next one
arrives is replaced, and counted in `dropped`. So whoever processes the frames always gets the
newest one, memory stays one frame whatever the speed of either side, and latency never grows with
a queue. A video file stands in for a camera: it is played at its own frame rate (`paced`), so a
slow consumer drops frames as it would with a real camera; a camera or a stream is read as fast as
it delivers (its own pace).

The end: a file that has played to its end sets `ended` (and `lost` stays False); a camera or a
stream that stops delivering after it started sets `ended` and `lost` (the caller warns, keeps what
it has and finishes). One that cannot be opened at all raises `CaptureError` (an `FmocapError`:
one line, `fmocap live` exits 2).
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from pathlib import Path

import numpy as np

from ..errors import FmocapError

__all__ = ["CaptureError", "CapturedFrame", "NewestFrame", "parse_camera"]

DEFAULT_FILE_FPS = 30.0
"""A file's pace where its container gives no frame rate."""
LOST_AFTER_FAILURES = 30
"""A camera or stream is taken as lost after this many failed reads in a row."""


class CaptureError(FmocapError):
    """A camera index or a stream / file that cannot be opened (one line)."""


@dataclasses.dataclass(frozen=True, eq=False)
class CapturedFrame:
    """One frame as captured."""

    index: int
    """0-based position among the frames the source delivered (dropped ones included)."""
    image: np.ndarray
    """(H, W, 3) uint8 BGR."""
    captured: float
    """`time.perf_counter()` when it was read (for a paced file: when it was due)."""


def parse_camera(camera: str | int) -> int | str:
    """An int for a camera index (`"0"` -> 0), else the path or URL as given."""
    if isinstance(camera, int):
        return camera
    text = str(camera).strip()
    return int(text) if text.isdigit() else text


def _is_stream(target: str) -> bool:
    return "://" in target


class NewestFrame:
    """The newest frame of `camera` (module docstring); a context manager (`close` on exit).

    Args:
      camera: an OpenCV camera index or a video file / stream URL (see `parse_camera`).
      paced: play a file at its frame rate (None: files paced, cameras and streams not).
      fps: the pace of a paced source (None: the container's, else `DEFAULT_FILE_FPS`).
      start: start reading now; False: at `start()` (the first frame is read at once either way,
        `first`, to fail early and to warm programs up on).
    Raises:
      CaptureError: nothing at that index, a missing file, a stream or file OpenCV cannot open or
        read a first frame from.
    """

    def __init__(self, camera: str | int, *, paced: bool | None = None, fps: float | None = None,
                 start: bool = True):
        import cv2

        target = parse_camera(camera)
        self.target = target
        self.kind = "camera" if isinstance(target, int) else ("stream" if _is_stream(target) else "video")
        if self.kind == "video" and not Path(target).is_file():
            raise CaptureError(f"--camera {target}: no such file (give a camera index, a video file or a stream URL)")
        quiet = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # OpenCV's own WARN lines: ours is one
        try:
            capture = cv2.VideoCapture(target) if isinstance(target, int) else cv2.VideoCapture(os.fspath(target))
        finally:
            cv2.utils.logging.setLogLevel(quiet)
        if not capture.isOpened():
            capture.release()
            what = f"no camera at index {target}" if self.kind == "camera" else f"cannot open {target}"
            raise CaptureError(f"--camera {target}: {what}")
        ok, first = capture.read()
        if not ok or first is None or first.ndim != 3:
            capture.release()
            what = (f"the camera at index {target} gives no frames" if self.kind == "camera"
                    else f"{target} gives no frames (not a video OpenCV can decode?)")
            raise CaptureError(f"--camera {target}: {what}")
        container_fps = capture.get(cv2.CAP_PROP_FPS)
        self.source_fps: float | None = float(container_fps) if container_fps and 0 < container_fps < 1000 else None
        self.paced = (self.kind == "video") if paced is None else bool(paced)
        self.fps = fps or self.source_fps or DEFAULT_FILE_FPS
        self.image_size = first.shape[:2]
        self.first = first
        self._capture = capture
        self._cond = threading.Condition()
        self._slot: CapturedFrame | None = None
        self._stop = threading.Event()
        self.captured = 0
        """Frames the source delivered so far."""
        self.dropped = 0
        """Frames replaced in the slot before anyone took them."""
        self.taken = 0
        self.ended = False
        self.lost = False
        self.error: str | None = None
        self._started = None
        self._thread = threading.Thread(target=self._read, name="fmocap-capture", daemon=True)
        if start:
            self.start()

    def start(self) -> None:
        """Start reading (the first frame, read at opening, is the first delivered, captured now)."""
        if self._started is not None:
            return
        self._started = time.perf_counter()
        self._put(self.first, self._started)
        self._thread.start()

    def _put(self, image: np.ndarray, captured: float) -> None:
        with self._cond:
            if self._slot is not None:
                self.dropped += 1
            self._slot = CapturedFrame(self.captured, image, captured)
            self.captured += 1
            self._cond.notify_all()

    def _read(self) -> None:
        from ..pipeline.progress import block_interrupts_in_this_thread

        block_interrupts_in_this_thread()
        failures = 0
        try:
            while not self._stop.is_set():
                if self.paced:  # the next frame is due at its time in the file
                    due = self._started + self.captured / self.fps
                    wait = due - time.perf_counter()
                    if wait > 0 and self._stop.wait(wait):
                        break
                ok, image = self._capture.read()
                if not ok or image is None:
                    if self.kind == "video":
                        break
                    failures += 1
                    if failures >= LOST_AFTER_FAILURES:
                        with self._cond:
                            self.lost = True
                        break
                    time.sleep(0.01)
                    continue
                failures = 0
                self._put(image, time.perf_counter())
        except Exception as err:  # noqa: BLE001 - a driver error ends the capture like a lost camera
            self.error = f"{type(err).__name__}: {err}"
            self.lost = True
        finally:
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def take(self, timeout: float | None = None) -> CapturedFrame | None:
        """The newest frame not taken yet (waiting for one up to `timeout` seconds, None: as long
        as it takes), or None at the end (`ended`) or on timeout."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            while self._slot is None:
                if self.ended:
                    return None
                left = None if deadline is None else deadline - time.perf_counter()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left if left is not None else 0.5)
            frame, self._slot = self._slot, None
            self.taken += 1
            return frame

    def close(self) -> None:
        """Stop the thread and release the capture (safe to call twice)."""
        self._stop.set()
        with self._cond:
            if self._started is None:
                self.ended = True
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._capture.release()

    def __enter__(self) -> "NewestFrame":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
