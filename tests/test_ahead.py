"""Decoding and detection one chunk ahead (`pipeline/ahead.py`): the same chunks, detections and
problems as in the caller's thread, errors raised at their chunk, and an early stop that leaves the
thread finished before the detector is closed."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from fmocap_jax.errors import FmocapError
from fmocap_jax.pipeline.ahead import detected_chunks
from fmocap_jax.pipeline.sources import Frame


def _frames(n, unreadable=()):
    for i in range(n):
        image = None if i in unreadable else np.full((4, 4, 3), i, np.uint8)
        yield Frame(i, f"f{i}", image, "unreadable" if i in unreadable else None)


def _detect(frame):
    """Frame i: i % 3 "people" (ints stand in for detections); frame 4 has no keypoint file; frame 5 a
    corrupt one."""
    if frame.index == 4:
        return None
    if frame.index == 5:
        raise FmocapError("f5.json: not JSON")
    return list(range(frame.index % 3))


@pytest.mark.parametrize("background", [True, False])
def test_chunks_detections_and_problems(background):
    chunks = list(detected_chunks(_frames(11, unreadable={2}), _detect, 4, max_people=1, background=background))
    assert [[f.index for f in c.frames] for c in chunks] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10]]
    detections = [d for c in chunks for d in c.detections]
    assert detections == [[], [0], [], [], [], [], [], [0], [0], [], [0]]  # at most max_people
    problems = [p for c in chunks for p in c.problems]
    assert problems[2] == "unreadable"
    assert problems[4] == "no keypoint file matches this frame"
    assert problems[5] == "skipped: f5.json: not JSON"
    assert [i for i, p in enumerate(problems) if p is not None] == [2, 4, 5]
    assert all(c.decode_s >= 0 and c.detect_s >= 0 for c in chunks)


def test_detection_runs_ahead_in_another_thread():
    threads = []

    def detect(frame):
        threads.append(threading.current_thread())
        return []

    chunks = detected_chunks(_frames(8), detect, 2)
    next(chunks)
    deadline = time.monotonic() + 5
    while len(threads) < 4 and time.monotonic() < deadline:  # the next chunk is detected meanwhile
        time.sleep(0.01)
    assert len(threads) >= 4 and all(t is not threading.main_thread() for t in threads)
    assert len(threads) <= 6  # at most one chunk waiting and one being detected
    chunks.close()


def test_an_error_in_the_thread_is_raised_at_its_chunk():
    def detect(frame):
        if frame.index == 5:
            raise RuntimeError("detector crashed")
        return []

    seen = []
    with pytest.raises(RuntimeError, match="detector crashed"):
        for chunk in detected_chunks(_frames(10), detect, 2):
            seen.append(chunk.frames[0].index)
    assert seen == [0, 2]


def test_stopping_early_finishes_the_thread():
    calls = []

    def detect(frame):
        calls.append(frame.index)
        time.sleep(0.01)
        return []

    before = threading.active_count()
    for chunk in detected_chunks(_frames(1000), detect, 4):
        break
    assert threading.active_count() == before  # joined: the detector may be closed now
    assert len(calls) <= 16


def test_the_thread_leaves_ctrl_c_to_the_main_thread():
    import signal

    masks = []

    def detect(frame):
        masks.append(signal.pthread_sigmask(signal.SIG_BLOCK, []))
        return []

    list(detected_chunks(_frames(2), detect, 2))
    assert masks and all(signal.SIGINT in m for m in masks)
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
