"""What `fmocap run` tells the user while it works, and Ctrl-C that is never lost.

A run has stages, each counting its own steps: `frames` (decode .. write, a chunk at a time),
`export` (tracks), `meshes`, `pkl` and `render` (frames). `RunProgress` reports them on stderr:

* on a terminal, one line rewritten in place (`\\r`) for every stage;
* elsewhere (a log file, a pipe), whole lines: when a stage starts and when it ends, and in
  between at every tenth of the stage's steps or every `LOG_EVERY_S` seconds, whichever comes first.

Rates are over the recent steps (the last `RECENT_STEPS`), never counting a stage's first step:
the first chunk of frames compiles the programs (and the first rendered frame compiles the mesh
program), so its time says nothing of the speed to come. Until a second step is done a line says
how long the first took instead; the time left is the steps left over that rate, given only when
the stage's size is known.

While XLA compiles a program (not where it loads one from the persistent compilation cache), the
line says so: `compiling, first run only; cached for the next` where the cache keeps it, plain
`compiling` where it does not (`--no-compile-cache`, or a program under the cache's minimum
compile time). Compiles are seen through `jax.monitoring` (`CompileCount` counts them too); the
note appears when the step's first compile ends (the line is redrawn then) and lasts for the step.

`InterruptGuard` makes Ctrl-C reliable: Python raises `KeyboardInterrupt` wherever the interpreter
happens to be, and where that is a callback whose exceptions are ignored (JAX's garbage-collection
callback, `Exception ignored in: _xla_gc_callback`, or a `__del__`) the interrupt used to vanish
and the run went on. The guard's handler sets a flag and raises at once, except inside such a
callback, where raising would only print a traceback and be lost; `check()` (called at every
progress step, and when the guard is left) raises `KeyboardInterrupt` for the flag, so a run stops
at its next step at the latest.
"""

from __future__ import annotations

import gc
import shutil
import signal
import sys
import threading
import time
import weakref
from collections import Counter, deque
from collections.abc import Callable
from typing import TextIO

__all__ = ["block_interrupts_in_this_thread", "CompileCount", "COMPILING_CACHED", "LOG_EVERY_S", "RECENT_STEPS",
           "InterruptGuard", "RunProgress", "compile_cache_keeps", "duration_text", "stage_line"]

LOG_EVERY_S = 15.0
"""Longest gap between two progress lines of a stage when stderr is not a terminal."""
RECENT_STEPS = 4
"""Steps (chunks of frames, tracks, rendered frames) the rate is measured over."""
_BAR_WIDTH = 24
COMPILING_CACHED = "compiling, first run only; cached for the next"
"""What a line adds while a program compiles that the persistent compilation cache keeps."""
COMPILING = "compiling"
"""... and while one compiles that it does not keep (the cache off, or a program under its minimum)."""
_BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
"""`jax.monitoring` duration of one program's build: compiled, or loaded from the persistent cache."""
_CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
"""`jax.monitoring` event within a build that loads the program from the persistent cache."""


def duration_text(seconds: float) -> str:
    """`seconds` as `12 s`, `3 min 05 s` or `2 h 07 min`."""
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


def stage_line(stage: str, unit: str, done: int, total: int | None, rate: tuple[int, float] | None,
               first_step: tuple[str, float] | None, compact: bool = False) -> str:
    """One progress line of a stage (no `fmocap:` prefix).

    Args:
      stage: the stage's name (`frames`, `export`, `render`, ...).
      unit: what its steps count (`frames`, `tracks`).
      done, total: steps done, and the stage's size (None: unknown).
      rate: `(steps, seconds)` over the recent steps, the first step left out; None before a second
        step.
      first_step: `(what, seconds)` of the first step (`"first chunk"`, 31.2), said while there is
        no rate yet and, once there is one, as what the rate leaves out.
      compact: the terminal's short form (`frames 40/120, 4.10 frames/s, about 20 s left`).
    Returns:
      e.g. `frames 40/120, 4.10 frames/s over the last 32 (the first chunk, 31 s compiling, left out),
      about 20 s left`.
    """
    count = f"{done}/{total}" if total is not None else f"{done}"
    line = f"{stage} {count} {unit}" if stage != unit else f"{stage} {count}"
    if rate is None or rate[1] <= 0:
        if first_step is not None:
            line += f", the {first_step[0]} took {duration_text(first_step[1])} (compiling included)"
        return line
    steps, seconds = rate
    per_second = steps / seconds
    line += f", {per_second:.2f} {unit}/s" + ("" if compact else f" over the last {steps}")
    if first_step is not None and not compact:
        line += f" (the {first_step[0]}, {duration_text(first_step[1])} with compiling, left out)"
    if total is not None and done < total:
        left = (total - done) / per_second
        line += f", about {duration_text(left)} left" if left >= 1 else ", under 1 s left"
    return line


def compile_cache_keeps(compile_seconds: float) -> bool:
    """Whether JAX's persistent compilation cache, as configured now, keeps a program that took
    `compile_seconds` to compile (on, with a folder, and over its minimum compile time)."""
    import jax

    return bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir
                and compile_seconds >= jax.config.jax_persistent_cache_min_compile_time_secs)


_watchers: "weakref.WeakSet" = weakref.WeakSet()
"""The live `CompileCount`s and running `RunProgress` stages told of every program built."""
_thread_hit = threading.local()
_listening = threading.Lock()
_installed = False


def _on_event(event: str, **_) -> None:
    if event == _CACHE_HIT_EVENT:
        _thread_hit.value = True  # the build under way in this thread loads, not compiles


def _on_duration(event: str, seconds: float, **kwargs) -> None:
    if event != _BACKEND_COMPILE_EVENT:
        return
    loaded, _thread_hit.value = getattr(_thread_hit, "value", False), False
    for watcher in list(_watchers):
        watcher._program_built(str(kwargs.get("fun_name", "?")), seconds, loaded)


def _watch(watcher) -> None:
    """Tell `watcher._program_built(name, seconds, loaded)` of every program built from now on
    (until it is garbage or `_unwatch`ed); JAX's listeners are installed once per process."""
    global _installed
    with _listening:
        if not _installed:
            import jax.monitoring

            jax.monitoring.register_event_listener(_on_event)
            jax.monitoring.register_event_duration_secs_listener(_on_duration)
            _installed = True
        _watchers.add(watcher)


def _unwatch(watcher) -> None:
    with _listening:
        _watchers.discard(watcher)


class CompileCount:
    """The XLA programs this process builds inside the block (every thread): a work count.

    Attributes:
      compiled: programs XLA compiled, by function name (`Counter`).
      loaded: programs loaded from the persistent compilation cache instead, by function name.
      compile_seconds: the compiles' total wall time.
    """

    def __init__(self):
        self.compiled: Counter[str] = Counter()
        self.loaded: Counter[str] = Counter()
        self.compile_seconds = 0.0

    def __enter__(self) -> "CompileCount":
        _watch(self)
        return self

    def __exit__(self, *exc) -> None:
        _unwatch(self)

    def _program_built(self, name: str, seconds: float, loaded: bool) -> None:
        if loaded:
            self.loaded[name] += 1
        else:
            self.compiled[name] += 1
            self.compile_seconds += seconds


def _in_swallowing_callback(frame) -> bool:
    """Whether `frame` runs inside a garbage-collection callback or a `__del__`, where Python prints
    an exception ("Exception ignored in ...") and drops it."""
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def block_interrupts_in_this_thread() -> None:
    """For a worker thread, first thing: block SIGINT in it, so that Ctrl-C always lands on the main
    thread (the kernel may hand a process's signal to any thread that does not block it, and Python's
    handler then runs only once that thread is next scheduled: late, on a loaded machine)."""
    if threading.current_thread() is not threading.main_thread():
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


class InterruptGuard:
    """Ctrl-C (SIGINT) that cannot be swallowed (see the module docstring).

    Use as a context manager around the work; call `check()` at safe points. Only installs its
    handler in the main thread and only over Python's default one (a caller's own handler is
    left alone). Leaving the block normally after a Ctrl-C raises `KeyboardInterrupt`.
    """

    def __init__(self):
        self.requested = False
        """Whether Ctrl-C was pressed inside the block."""
        self._previous = None

    def __enter__(self) -> "InterruptGuard":
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.requested = True
        if not _in_swallowing_callback(frame):
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise `KeyboardInterrupt` if Ctrl-C was pressed (even if its first raise was lost)."""
        if self.requested:
            raise KeyboardInterrupt

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        if exc_type is None:
            self.check()


class RunProgress:
    """A run's progress on stderr, stage by stage (see the module docstring).

    Args:
      enabled: print anything at all (`--quiet`: no).
      stream: where to print (default `sys.stderr`); a terminal gets one updating line.
      check: called at every step, e.g. `InterruptGuard.check` (it may raise `KeyboardInterrupt`).
      clock: seconds, monotonic (tests pass their own).
    """

    def __init__(self, enabled: bool = True, stream: TextIO | None = None,
                 check: Callable[[], None] | None = None, clock: Callable[[], float] = time.perf_counter):
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = enabled and bool(getattr(self.stream, "isatty", lambda: False)())
        self.check = check or (lambda: None)
        self.clock = clock
        self.stage: str | None = None
        self._line_open = False
        self.compiling: str | None = None
        """The note of a compile in the current step (`COMPILING_CACHED` or `COMPILING`), or None."""

    # --- a stage ------------------------------------------------------------------------------

    def begin(self, stage: str, total: int | None, unit: str = "frames", first_step: str = "first step",
              detail: str = "", start: int = 0) -> None:
        """Start a stage of `total` steps (None: unknown) counted in `unit`, `start` of them done
        already (a resumed run); `first_step` names its first step in the lines (`"first chunk"`);
        `detail` is added to the start line."""
        self.check()
        if self.stage is not None:
            self.end()
        self.stage, self.unit, self.total, self.first_name = stage, unit, total, first_step
        self.started = self.last_print = self.clock()
        self.done, self.start, self.first_step = start, start, None
        self._recent: deque[tuple[float, int]] = deque(maxlen=RECENT_STEPS + 1)
        self._next_tenth = max(total // 10, 1) if total else 0
        self.compiling = None
        if self.enabled:
            _watch(self)
        if self.tty:
            self._show(stage_line(stage, unit, start, total, None, None))
        elif self.enabled:
            size = f"{total} {unit}" if total is not None else f"{unit}: count unknown"
            self._print(f"{stage} started: {size}" + (f" ({detail})" if detail else ""))

    def advance(self, done: int) -> None:
        """`done` steps of the current stage are finished (cumulative)."""
        now = self.clock()
        if self.first_step is None and done > self.start:
            self.first_step = (self.first_name, now - self.started)
        self.done = done
        self.compiling = None
        self._recent.append((now, done))
        if self.tty:
            self._show(self._line())
        elif self.enabled and self._due(now):
            self._print(self._line())
            self.last_print = now
        self.check()

    def end(self, detail: str = "") -> None:
        """Finish the current stage: its end line (steps and time)."""
        if self.stage is None:
            return
        seconds = self.clock() - self.started
        line = f"{self.stage} done: {self.done} {self.unit} in {duration_text(seconds)}"
        rate = self.rate()
        if rate is not None:
            line += f" ({rate[0] / rate[1]:.2f} {self.unit}/s after the {self.first_name})"
        line += f"; {detail}" if detail else ""
        if self.tty:
            self._show(line)
        elif self.enabled:
            self._print(line)
        self.stage = None
        _unwatch(self)

    def _program_built(self, name: str, seconds: float, loaded: bool) -> None:
        """A program was built (`_watch`): a compile, once per step, is said at once."""
        if loaded or self.stage is None or self.compiling == COMPILING_CACHED:
            return
        note = COMPILING_CACHED if compile_cache_keeps(seconds) else COMPILING
        if note == self.compiling:
            return
        self.compiling = note
        if self.tty:
            self._show(self._line())
        else:
            self._print(f"{self.stage}: {note}")

    def close(self) -> None:
        """End the terminal's line (after the last stage, or on the way out of an error)."""
        if self._line_open:
            print(file=self.stream, flush=True)
            self._line_open = False

    # --- the lines ----------------------------------------------------------------------------

    def rate(self) -> tuple[int, float] | None:
        """`(steps, seconds)` over the recent steps after the first; None before a second step."""
        if self.first_step is None:
            return None
        first_end = self.started + self.first_step[1]  # the first step's end is the window's earliest start
        recent = [(t, d) for t, d in self._recent if t >= first_end]
        if len(recent) < 2 or recent[-1][0] <= recent[0][0]:
            return None
        return recent[-1][1] - recent[0][1], recent[-1][0] - recent[0][0]

    def _line(self) -> str:
        line = stage_line(self.stage, self.unit, self.done, self.total, self.rate(), self.first_step,
                          compact=self.tty)
        return f"{line}, {self.compiling}" if self.compiling else line

    def _due(self, now: float) -> bool:
        """Whether a non-terminal line is due: the first step, each tenth, the end, or a long gap."""
        if self.total is not None and self.done >= self.total:
            return False  # the end line says it
        due = (len(self._recent) == 1 or now - self.last_print >= LOG_EVERY_S
               or bool(self.total and self.done >= self._next_tenth))
        if due and self.total:
            self._next_tenth = self.done + max(self.total // 10, 1)
        return due

    def _show(self, text: str) -> None:
        """The terminal's one line, rewritten."""
        bar = ""
        if self.total:
            frac = min(self.done / self.total, 1.0)
            bar = f"[{'#' * int(_BAR_WIDTH * frac):<{_BAR_WIDTH}}] "
        width = shutil.get_terminal_size((100, 24)).columns - 1  # a wrapped line could not be rewritten
        print(f"\r\033[K{(bar + text)[:width]}", end="", file=self.stream, flush=True)
        self._line_open = True

    def _print(self, text: str) -> None:
        print(f"fmocap: {text}", file=self.stream, flush=True)
