"""Decoding and detection one chunk ahead, in a background thread.

MediaPipe's graphs use one core each and release the GIL while they run, so on a 2-core machine the
next chunk's frames can be decoded and detected while this chunk is regressed, integrated and
written: a run then takes about the longer of the two per frame, not their sum. The detector is
still called on one frame after the other (video mode follows people from frame to frame).

At most one detected chunk waits (plus the one being detected), so memory stays one or two chunks
of images whatever the speed of either side. An error in the thread is raised in the caller's
thread at the chunk it happened in; leaving the loop early (an error downstream, Ctrl-C) stops the
thread at its next frame and waits for it, so the detector can then be closed safely.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator

from ..errors import FmocapError
from .detection import Detection
from .progress import block_interrupts_in_this_thread
from .sources import Frame

__all__ = ["DetectedChunk", "detected_chunks"]

_POLL_S = 0.1
"""How often a waiting thread looks whether it should stop."""


@dataclasses.dataclass(frozen=True)
class DetectedChunk:
    """Up to `chunk` consecutive frames with their detections."""

    frames: list[Frame]
    detections: list[list[Detection]]
    """Per frame, the people found (at most `max_people`); empty where `problems` says why."""
    problems: list[str | None]
    """Per frame, why it has no detections (unreadable, no keypoint file, a detector error), or None."""
    decode_s: float
    detect_s: float


def _detect_chunk(frames: list[Frame], detect: Callable[[Frame], list[Detection] | None],
                  max_people: int | None, decode_s: float) -> DetectedChunk:
    t0 = time.perf_counter()
    detections, problems = [], []
    for frame in frames:
        problem, dets = frame.problem, []
        if frame.image is not None:
            try:
                found = detect(frame)
            except FmocapError as err:  # e.g. a corrupt keypoint file: this frame is skipped, the run goes on
                found, problem = [], f"skipped: {err}"
            if found is None:
                problem = "no keypoint file matches this frame"
            else:
                dets = list(found)[:max_people] if max_people else list(found)
        detections.append(dets)
        problems.append(problem)
    return DetectedChunk(frames, detections, problems, decode_s, time.perf_counter() - t0)


def _chunks(frames: Iterable[Frame], chunk: int) -> Iterator[tuple[list[Frame], float]]:
    """Consecutive frames in lists of `chunk` (the last may be shorter), with their decoding seconds."""
    frames = iter(frames)
    while True:
        t0 = time.perf_counter()
        batch = []
        for frame in frames:
            batch.append(frame)
            if len(batch) == chunk:
                break
        if not batch:
            return
        yield batch, time.perf_counter() - t0
        if len(batch) < chunk:
            return


def detected_chunks(frames: Iterable[Frame], detect: Callable[[Frame], list[Detection] | None], chunk: int,
                    max_people: int | None = None, *, background: bool = True) -> Iterator[DetectedChunk]:
    """The frames in chunks of `chunk`, each frame run through `detect` (None: no keypoints for it).

    With `background`, decoding and detection run one chunk ahead in a thread (module docstring);
    without, in the caller's thread when each chunk is asked for.
    """
    if not background:
        for batch, decode_s in _chunks(frames, chunk):
            yield _detect_chunk(batch, detect, max_people, decode_s)
        return
    ready: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        block_interrupts_in_this_thread()
        try:
            for batch, decode_s in _chunks(frames, chunk):
                if stop.is_set() or not put(_detect_chunk(batch, detect, max_people, decode_s)):
                    return
            put(None)
        except BaseException as err:  # noqa: BLE001 -- raised again in the caller's thread
            put(err)

    thread = threading.Thread(target=work, name="fmocap-detect", daemon=True)
    thread.start()
    try:
        while True:
            try:
                item = ready.get(timeout=_POLL_S)  # a timeout: Ctrl-C is seen while waiting
            except queue.Empty:
                continue
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join()
