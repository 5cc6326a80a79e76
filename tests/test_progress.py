"""`pipeline/progress.py`: the run's progress lines (rates without the compiling first step, the time
left, each stage's start and end; one updating line on a terminal) and Ctrl-C that is never lost."""

from __future__ import annotations

import gc
import io
import os
import signal

import pytest

from fmocap_jax.pipeline.progress import InterruptGuard, RunProgress, duration_text, stage_line


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_duration_text():
    assert [duration_text(s) for s in (0.2, 12.4, 65, 3599, 7620)] == ["0 s", "12 s", "1 min 05 s", "59 min 59 s",
                                                                     "2 h 07 min"]


def test_stage_line_before_and_after_a_rate():
    assert stage_line("frames", "frames", 8, 120, None, ("first chunk", 31.2)) == \
        "frames 8/120, the first chunk took 31 s (compiling included)"
    line = stage_line("render", "frames", 40, 120, (32, 8.0), ("first frame", 5.0))
    assert line == ("render 40/120 frames, 4.00 frames/s over the last 32 (the first frame, 5 s with compiling, "
                    "left out), about 20 s left")
    assert "left" not in stage_line("frames", "frames", 40, None, (32, 8.0), None).split("/s")[1]  # size unknown


def test_lines_off_a_terminal_leave_out_the_compiling_first_chunk():
    clock, stream = _Clock(), io.StringIO()
    progress = RunProgress(stream=stream, clock=clock)
    progress.begin("frames", 48, "frames", first_step="first chunk")
    clock.now += 30.0  # the first chunk compiles
    progress.advance(8)
    for done in (16, 24, 32, 40):
        clock.now += 2.0  # 4 frames/s from then on
        progress.advance(done)
    progress.end()
    lines = stream.getvalue().splitlines()
    assert lines[0] == "fmocap: frames started: 48 frames"
    assert lines[1] == "fmocap: frames 8/48, the first chunk took 30 s (compiling included)"
    assert "4.00 frames/s over the last 32" in lines[-2] and "about 2 s left" in lines[-2]  # 8 frames left
    assert lines[-1] == "fmocap: frames done: 40 frames in 38 s (4.00 frames/s after the first chunk)"
    assert all("\r" not in line for line in lines)


def test_lines_off_a_terminal_come_at_tenths_or_after_a_long_gap():
    clock, stream = _Clock(), io.StringIO()
    progress = RunProgress(stream=stream, clock=clock)
    progress.begin("render", 100, "frames")
    for done in range(1, 100):
        clock.now += 0.1
        progress.advance(done)
    clock.now += 60.0
    progress.advance(100)
    progress.end()
    counts = [line.split()[2] for line in stream.getvalue().splitlines() if line.startswith("fmocap: render ")
              and "/100" in line]
    assert counts == [f"{n}/100" for n in (1, 11, 21, 31, 41, 51, 61, 71, 81, 91)]


def test_a_terminal_gets_one_updating_line():
    clock, stream = _Clock(), _Terminal()
    progress = RunProgress(stream=stream, clock=clock)
    progress.begin("frames", 4, "frames")
    clock.now += 1.0
    progress.advance(2)
    progress.begin("render", 4, "frames")  # the next stage rewrites the same line
    progress.advance(4)
    text = stream.getvalue()
    assert "\n" not in text and text.count("\r") >= 4 and "render 4/4 frames" in text
    progress.close()
    assert stream.getvalue().endswith("\n")


def test_quiet_prints_nothing_but_still_checks():
    calls = []
    stream = io.StringIO()
    progress = RunProgress(enabled=False, stream=stream, check=lambda: calls.append(1))
    progress.begin("export", 2, "tracks")
    progress.advance(1)
    progress.advance(2)
    progress.end()
    assert stream.getvalue() == "" and len(calls) == 3


def test_ctrl_c_inside_a_gc_callback_is_not_lost(capfd):
    """A SIGINT that lands in a garbage-collection callback (as in JAX's `_xla_gc_callback`) would be
    printed as 'Exception ignored' and dropped; under the guard it stops the work at the next check."""
    sent = []

    def callback(phase, info):
        if phase == "start" and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    gc.callbacks.append(callback)
    try:
        with pytest.raises(KeyboardInterrupt):
            with InterruptGuard() as guard:
                gc.collect()
                assert sent and guard.requested  # the signal came, and nothing was raised into gc
                reached = True
                guard.check()
                reached = False
    finally:
        gc.callbacks.remove(callback)
    assert reached
    assert "Exception ignored" not in capfd.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is put back


def test_ctrl_c_elsewhere_raises_at_once():
    with pytest.raises(KeyboardInterrupt):
        with InterruptGuard():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
            pytest.fail("not interrupted")
