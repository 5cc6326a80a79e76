"""Training checkpoints: atomic, exactly resumable (parameters, optimiser state, data order, step).

One `.npz` holds every leaf of the `TrainState` (`leaf_00000`, ... in `jax.tree` order) and a JSON
`__metadata__` (a 0-d unicode array): the format name and version, the step, the run's configuration
fingerprint, the leaves' shapes and dtypes, the tree structure's text, and the data order
(`DataOrder.to_json`). It is read with `np.load(allow_pickle=False)` (no code runs) into a *template*
state the caller builds from the same configuration, so a checkpoint of another configuration, a
truncated file or a changed tree is refused with one line (`TrainingStateError`) instead of being
loaded into the wrong slots. Writes go through `atomic_files.atomic_write` (a temporary file beside
the target, flushed to disk, then renamed onto it): a run killed while saving keeps the previous
checkpoint intact.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..files.atomic_files import atomic_write
from ..errors import TrainingStateError

__all__ = ["CHECKPOINT_FORMAT", "config_fingerprint", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "fmocap_jax.train_state"
CHECKPOINT_VERSION = 1
_META = "__metadata__"


def config_fingerprint(config_json: dict) -> str:
    """A short hash of a JSON-able configuration (keys sorted): what a resume must match."""
    text = json.dumps(config_json, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_checkpoint(path: str | Path, state: Any, *, fingerprint: str, data_order: dict,
                    extra: dict | None = None) -> None:
    """Write `state` (any pytree of arrays) and the data order to `path`, atomically.

    Args:
        path: the `.npz` file (replaced).
        state: the training state; its arrays are copied to the host.
        fingerprint: `config_fingerprint` of the run's configuration.
        data_order: JSON-able position of the data stream (`DataOrder.to_json()`).
        extra: more JSON-able metadata (e.g. the last metrics).
    """
    leaves, treedef = jax.tree.flatten(state)
    host = [np.asarray(jax.device_get(x)) for x in leaves]
    meta = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "fingerprint": fingerprint,
        "treedef": str(treedef),
        "leaves": [[list(a.shape), a.dtype.str] for a in host],
        "data_order": data_order,
        "extra": extra or {},
    }
    arrays = {f"leaf_{i:05d}": a for i, a in enumerate(host)}
    arrays[_META] = np.asarray(json.dumps(meta))

    def write(tmp: str) -> None:  # straight to the file: no second in-memory copy of the state
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write(path, write)


def read_checkpoint_metadata(path: str | Path) -> dict:
    """The checkpoint's metadata alone (step, fingerprint, data order, ...).

    Raises:
        TrainingStateError: missing, unreadable, or not one of our checkpoints.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data[_META]))
    except FileNotFoundError:
        raise TrainingStateError(f"{path}: no such checkpoint") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as exc:
        raise TrainingStateError(f"{path}: not a readable training checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise TrainingStateError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    if meta.get("version") != CHECKPOINT_VERSION:
        raise TrainingStateError(f"{path}: checkpoint version {meta.get('version')}, this code reads "
                                 f"{CHECKPOINT_VERSION}")
    return meta


def load_checkpoint(path: str | Path, template: Any, *, fingerprint: str) -> tuple[Any, dict]:
    """Read a checkpoint into the structure of `template`.

    Args:
        path: the `.npz` written by `save_checkpoint`.
        template: a state of the same configuration (e.g. freshly initialised); only its structure,
            shapes and dtypes are used.
        fingerprint: the current run's `config_fingerprint`; it must match the checkpoint's.

    Returns:
        `(state, metadata)`: the state as numpy-backed arrays in `template`'s tree; the metadata
        (`data_order`, `extra`, ...).

    Raises:
        TrainingStateError: missing, corrupt, another configuration, or another tree.
    """
    path = Path(path)
    meta = read_checkpoint_metadata(path)
    if meta.get("fingerprint") != fingerprint:
        raise TrainingStateError(
            f"{path}: checkpoint of another configuration (fingerprint {meta.get('fingerprint')}, this run "
            f"{fingerprint}); start a new run folder or use the same options")
    leaves, treedef = jax.tree.flatten(template)
    want = [[list(np.shape(x)), np.dtype(getattr(x, "dtype", np.asarray(x).dtype)).str] for x in leaves]
    if meta.get("leaves") != want or meta.get("treedef") != str(treedef):
        raise TrainingStateError(f"{path}: the checkpoint's arrays do not match this model and optimiser")
    try:
        with np.load(path, allow_pickle=False) as data:
            host = [np.array(data[f"leaf_{i:05d}"]) for i in range(len(leaves))]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise TrainingStateError(f"{path}: corrupt training checkpoint ({exc.__class__.__name__})") from None
    for a, (shape, dtype) in zip(host, want):
        if list(a.shape) != shape or a.dtype.str != dtype:
            raise TrainingStateError(f"{path}: corrupt training checkpoint (an array's shape or dtype changed)")
    return jax.tree.unflatten(treedef, host), meta
