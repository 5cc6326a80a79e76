"""A training run's records: JSON-lines step log, CSV of evaluations, a progress bar with the step rate.

Both logs are append-only text files flushed after every record, so a killed run loses nothing it has
written. On resume, `truncate_after(step)` drops the records of steps after the checkpoint (they are
recomputed, identically), so a resumed run's logs equal an uninterrupted run's.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import IO

from ..files.atomic_files import atomic_write_text

__all__ = ["CsvLog", "JsonlLog", "ProgressBar"]


def _jsonable(value):
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


class JsonlLog:
    """One JSON object per line, each with a `"step"`."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def append(self, record: dict) -> None:
        line = json.dumps({k: _jsonable(v) for k, v in record.items()}, sort_keys=False)
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()

    def records(self) -> list[dict]:
        """Every complete record (a torn last line, from a kill mid-write, is ignored)."""
        if not self.path.exists():
            return []
        out = []
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def truncate_after(self, step: int) -> None:
        """Keep only the records with `step <= step` (atomically rewritten)."""
        if self.path.exists():
            kept = [r for r in self.records() if int(r.get("step", 0)) <= step]
            atomic_write_text(self.path, "".join(json.dumps(r) + "\n" for r in kept))


class CsvLog:
    """A CSV with a fixed header (written with the first row)."""

    def __init__(self, path: str | os.PathLike, fieldnames: list[str]):
        self.path = Path(path)
        self.fieldnames = list(fieldnames)

    def append(self, row: dict) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a", encoding="utf-8", newline="") as fh:
            writer = csv.DictWriter(fh, self.fieldnames, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: _jsonable(v) for k, v in row.items()})
            fh.flush()

    def truncate_after(self, step: int) -> None:
        if not self.path.exists():
            return
        with open(self.path, encoding="utf-8", newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if int(float(r.get("step") or 0)) <= step]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, self.fieldnames, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(self.path, buffer.getvalue())


class ProgressBar:
    """`[#####.....] 120/400  3.1 step/s  loss 0.1234  eta 1m30s` on one line of `stream`.

    Redrawn in place at most every `interval` seconds on a terminal; elsewhere (a log file, CI) a
    plain line every tenth of the run. The rate is measured from the first update (compilation
    excluded once the first step is through).
    """

    def __init__(self, total: int, start: int = 0, stream: IO[str] | None = None, interval: float = 0.5,
                 enabled: bool = True):
        self.total, self.start = int(total), int(start)
        self.stream = sys.stderr if stream is None else stream
        self.interval = interval
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._t0: float | None = None
        self._s0 = start
        self._last_draw = 0.0
        self._next_line = start

    def rate(self, step: int) -> float:
        if self._t0 is None or step <= self._s0:
            return 0.0
        return (step - self._s0) / max(time.perf_counter() - self._t0, 1e-9)

    def update(self, step: int, loss: float | None = None) -> None:
        if self._t0 is None:
            self._t0, self._s0 = time.perf_counter(), step
        if not self.enabled:
            return
        now = time.perf_counter()
        done = step >= self.total
        if self.tty:
            if not done and now - self._last_draw < self.interval:
                return
        elif not done and step < self._next_line:
            return
        self._last_draw = now
        self._next_line = step + max(self.total // 10, 1)
        rate = self.rate(step)
        frac = min(max(step / max(self.total, 1), 0.0), 1.0)
        bar = "#" * int(frac * 20) + "." * (20 - int(frac * 20))
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        eta_text = f"{int(eta // 60)}m{int(eta % 60):02d}s" if math.isfinite(eta) else "?"
        loss_text = "" if loss is None else f"  loss {loss:.4g}"
        text = f"[{bar}] {step}/{self.total}  {rate:.2f} step/s{loss_text}  eta {eta_text}"
        self.stream.write(("\r" + text + ("\n" if done else "")) if self.tty else text + "\n")
        self.stream.flush()
