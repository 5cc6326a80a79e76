"""Atomic file writes: a reader never sees a half-written file, and a failed write leaves any
earlier file untouched (what makes the pipeline's outputs resumable after a crash)."""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable
from pathlib import Path

from ..errors import FmocapError

__all__ = ["OutputWriteError", "atomic_write", "atomic_write_bytes", "atomic_write_json", "atomic_write_text"]


class OutputWriteError(FmocapError, OSError):
    """An output file could not be written; the one-line message names the path and the cause."""


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Runs `write(tmp)` on a new temporary file beside `path`, then moves it onto `path`.

    The temporary file is created with mode 0o666 less the umask, as `open` would, and is removed
    if anything fails.

    Raises:
        OutputWriteError: with a one-line message if any step fails with an OSError.
    """
    target = Path(path)
    tmp = os.fspath(target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp")
    try:
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        write(tmp)
        os.replace(tmp, target)
    except OSError as err:
        raise OutputWriteError(f"cannot write {os.fspath(path)!r}: {err.strerror or err}") from err
    finally:
        if os.path.lexists(tmp):
            os.remove(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    """`obj` as indented JSON (NaN / inf are refused: write None for a missing number)."""
    atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False) + "\n")
