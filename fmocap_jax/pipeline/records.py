"""Per-frame records: what the pipeline has finished, one atomic `.npz` per frame.

`DIR/frames/{index:06d}.npz` holds one frame's people as arrays with a leading person axis (P,
possibly 0) and a JSON `meta` string (the frame's name, size, problems, timings and, per person, the
boxes, modules and errors). A record is written only when its frame is complete and is moved into
place atomically, so a crash loses no finished frame and `--resume` continues after the last one.

Besides the integrated body, a record keeps what the networks themselves output (`ModuleOutputs`:
the body network's wrists and palms, each hand network's orientation, camera, betas and crop), which
FrankMocap's saved pkl carries beside the integrated body. Records written before these existed are
refused with one line (`OlderRecordError`), not silently redone or misread.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import FmocapError
from ..files.atomic_files import atomic_write
from ..body.body_model import SmplxParams

__all__ = ["FrameRecord", "ModuleOutputs", "OlderRecordError", "PARAM_FIELDS", "read_frame_record", "record_path",
           "write_frame_record"]

PARAM_FIELDS = SmplxParams._fields


class ModuleOutputs(NamedTuple):
    """One person's network outputs, as the networks gave them (numpy, float32 but the crops' float64;
    NaN where that network did not run: no weights, a simulated module, a missing hand). Per-hand
    arrays are left, right. Axis-angle radians in the body-camera frame (x right, y down)."""

    body_wrist_local: np.ndarray
    """(2, 3) the body network's wrist rotations relative to the elbows (SPIN joints 20, 21)."""
    body_wrist_global: np.ndarray
    """(2, 3) the same wrists' global orientations: the body network's chain, `R0 R3 ... R18|19 R20|21`."""
    body_palms: np.ndarray
    """(2, 3) the body network's SPIN joints 22, 23 (the palms; SMPL-X has no such joints)."""
    hand_global_orient: np.ndarray
    """(2, 3) the hand network's wrist orientation (the left hand's un-flipped)."""
    hand_local_orient: np.ndarray
    """(2, 3) Γ of it on the body prediction's chain (what copy-and-paste pastes as the wrist)."""
    hand_camera: np.ndarray
    """(2, 3) the hand network's camera `[s, tx, ty]` of its crop (the left hand's un-flipped)."""
    hand_betas: np.ndarray
    """(2, 10) the hand network's shape coefficients."""
    hand_crop_scale: np.ndarray
    """(2,) the hand crop's `224 / S`."""
    hand_crop_top_left: np.ndarray
    """(2, 2) the hand crop's top-left corner, image pixels."""

    @classmethod
    def missing(cls) -> "ModuleOutputs":
        """Every output NaN (no network ran)."""
        shapes = {"hand_betas": (2, 10), "hand_crop_scale": (2,), "hand_crop_top_left": (2, 2)}
        return cls(**{name: np.full(shapes.get(name, (2, 3)), np.nan,
                                    np.float64 if name.startswith("hand_crop") else np.float32)
                      for name in cls._fields})


_ARRAYS = ("keypoints", "body_box", "hand_boxes", "camera", "crop_scale", "crop_top_left", "hands_used",
           "reproj_px", *PARAM_FIELDS, *ModuleOutputs._fields)
_OLDER_ARRAYS = _ARRAYS[: -len(ModuleOutputs._fields)]
"""What records held before `ModuleOutputs`."""


class OlderRecordError(FmocapError):
    """A frame record written by an older fmocap_jax, which lacks arrays this version needs."""


class FrameRecord(NamedTuple):
    """One frame's record."""

    meta: dict
    """`index`, `name`, `image_size` `[H, W]` (or None), `problem` (or None), `timings_s`, and
    `people`: per person `{bbox, hand_boxes, modules, reproj_px, reproj_px_init}`."""
    arrays: dict[str, np.ndarray]
    """Per-person arrays with a leading P axis: `keypoints` (P, K, 3) image pixels + confidence,
    `body_box` (P, 4) and `hand_boxes` (P, 2, 4) `(x, y, w, h)` (NaN: no hand), the SMPL-X parameter
    fields (`PARAM_FIELDS`, axis-angle radians), `camera` (P, 3) body camera, `crop_scale` (P,) and
    `crop_top_left` (P, 2) of the body crop, `hands_used` (P, 2), `reproj_px` (P,) (NaN: none), and
    the `ModuleOutputs` fields with a leading P axis."""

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
    """A frame's record, or None when the file is missing or unreadable (then the frame is redone).

    Raises:
      OlderRecordError: a readable record of an older version (no `ModuleOutputs`).
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if set(_OLDER_ARRAYS) <= set(data.files) and not set(_ARRAYS) <= set(data.files):
                raise OlderRecordError(f"{path} was written by an older fmocap_jax (it lacks the networks' own "
                                       f"outputs): run again into a new --out")
            arrays = {k: data[k] for k in _ARRAYS}
    except (OSError, ValueError, KeyError, EOFError, json.JSONDecodeError):
        return None
    if not isinstance(meta, dict) or "people" not in meta or any(len(a) != len(meta["people"]) for a in arrays.values()):
        return None
    return FrameRecord(meta, arrays)
