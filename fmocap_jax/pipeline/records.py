"""Per-frame records: what the pipeline has finished, one atomic `.npz` per frame.

`DIR/frames/{index:06d}.npz` holds one frame's people as arrays with a leading person axis (P,
possibly 0) and a JSON `meta` string (the frame's name, size, problems, timings and, per person, the
boxes, modules and errors). A record is written only when its frame is complete and is moved into
place atomically, so a crash loses no finished frame and `--resume` continues after the last one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..files.atomic_files import atomic_write
from ..body.body_model import SmplxParams

__all__ = ["FrameRecord", "PARAM_FIELDS", "read_frame_record", "record_path", "write_frame_record"]

PARAM_FIELDS = SmplxParams._fields
_ARRAYS = ("keypoints", "body_box", "hand_boxes", "camera", "crop_scale", "crop_top_left", "hands_used",
           "reproj_px", *PARAM_FIELDS)


class FrameRecord(NamedTuple):
    """One frame's record."""

    meta: dict
    """`index`, `name`, `image_size` `[H, W]` (or None), `problem` (or None), `timings_s`, and
    `people`: per person `{bbox, hand_boxes, modules, reproj_px, reproj_px_init}`."""
    arrays: dict[str, np.ndarray]
    """Per-person arrays with a leading P axis: `keypoints` (P, K, 3) image pixels + confidence,
    `body_box` (P, 4) and `hand_boxes` (P, 2, 4) `(x, y, w, h)` (NaN: no hand), the SMPL-X parameter
    fields (`PARAM_FIELDS`, axis-angle radians), `camera` (P, 3) body camera, `crop_scale` (P,) and
    `crop_top_left` (P, 2) of the body crop, `hands_used` (P, 2), `reproj_px` (P,) (NaN: none)."""

    @property
    def num_people(self) -> int:
        return len(self.meta["people"])


def record_path(out_dir: str | os.PathLike, index: int) -> Path:
    return Path(out_dir) / "frames" / f"{index:06d}.npz"


def write_frame_record(out_dir: str | os.PathLike, record: FrameRecord) -> Path:
    """Write a frame's record atomically; returns its path."""
    missing = [k for k in _ARRAYS if k not in record.arrays]
    if missing:
        raise ValueError(f"frame record lacks {missing}")
    path = record_path(out_dir, record.meta["index"])
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = np.array(json.dumps(record.meta, allow_nan=False))

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, meta=meta, **{k: np.asarray(record.arrays[k]) for k in _ARRAYS})

    atomic_write(path, write)
    return path


def read_frame_record(path: str | os.PathLike) -> FrameRecord | None:
    """A frame's record, or None when the file is missing or unreadable (then the frame is redone)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in _ARRAYS}
    except (OSError, ValueError, KeyError, EOFError, json.JSONDecodeError):
        return None
    if not isinstance(meta, dict) or "people" not in meta or any(len(a) != len(meta["people"]) for a in arrays.values()):
        return None
    return FrameRecord(meta, arrays)
