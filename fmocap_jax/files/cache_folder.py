"""The project's cache folder: `$FMOCAP_CACHE`, else `~/.cache/fmocap_jax`.

It holds what is built once and reused by every later process: the embedded synthetic SMPL-X model
(`body.synthetic.default_model_path`) and JAX's persistent compilation cache (`xla/`, set up by
the command line, `cli.py`).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_root"]

CACHE_ENV = "FMOCAP_CACHE"
"""The environment variable naming the cache folder."""


def cache_root() -> Path:
    """The cache folder: `$FMOCAP_CACHE` where set (and not empty), else `~/.cache/fmocap_jax`.
    Not created here; each user creates what it writes."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "fmocap_jax")
