"""The one sample format every hand dataset loader produces.

A loader reads a dataset's official on-disk layout and yields `HandSample`s: one hand of one image,
annotations already **in our hand skeleton's joint order** (OpenPose hand order, as
`hand_model.hand_joints` returns: wrist, thumb1-3, thumb tip, index1-3, index tip, middle..., ring...,
pinky...), in the image's own pixels and camera frame. What a dataset lacks is None (2D keypoints are
always given). Preprocessing for training (`training.preprocess`: left hands mirrored to right, 3D
rescaled by the middle knuckle, the crop) comes after, so a loader stays a faithful reader.

Frames and units:

* `keypoints_2d`: image pixels, continuous coordinates with the origin at the top-left *corner* of the
  top-left pixel (pixel (row, col) covers [col, col+1) x [row, row+1)), x right, y down.
* `keypoints_3d`: metres, the camera frame of that image (x right, y down, z forward), **not**
  rescaled: as the dataset gives them, converted to metres and to this frame.
* `hand_pose`: (15, 3) axis-angle in SMPL-X `right_hand_pose` / `left_hand_pose` order (index1-3,
  middle1-3, pinky1-3, ring1-3, thumb1-3), **absolute** ("flat hand" convention: a zero pose is the
  flat hand, not the mean hand), in radians. Mapping MANO poses here is the loader's job.
* `global_orient`: (3,) axis-angle of the wrist in the camera frame, where given.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numpy as np

from ..body.skeleton import HAND_ORDER

__all__ = ["NUM_HAND_KEYPOINTS", "HandDataset", "HandSample", "check_hand_sample"]

NUM_HAND_KEYPOINTS = 21


class HandSample(NamedTuple):
    """One annotated hand in one image (numpy; see the module docstring for frames and units)."""

    image: np.ndarray
    """(H, W, 3) uint8, **BGR** (as OpenCV reads it)."""
    keypoints_2d: np.ndarray
    """(21, 2) float32 image pixels, our joint order."""
    visible: np.ndarray
    """(21,) bool: the 2D keypoint is annotated and inside the image (occluded but annotated counts as
    visible when the dataset does not say otherwise)."""
    side: str
    """"right" or "left": the physical hand."""
    keypoints_3d: np.ndarray | None = None
    """(21, 3) float32 metres, camera frame, our joint order; None if the dataset has no 3D."""
    hand_pose: np.ndarray | None = None
    """(15, 3) float32 absolute finger axis-angles, SMPL-X hand order; None if not given."""
    global_orient: np.ndarray | None = None
    """(3,) float32 wrist orientation, camera frame; None if not given."""
    camera_matrix: np.ndarray | None = None
    """(3, 3) float32 intrinsics `K` (pixels), where given."""
    dataset: str = ""
    """The loader's name (`"freihand"`, `"rhd"`, ...)."""
    sample_id: str = ""
    """A stable, unique id inside the dataset (file stem, index, hand side)."""


class HandDataset(Protocol):
    """What a loader is: a sized, indexable collection of `HandSample`s read lazily from disk."""

    name: str

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> HandSample: ...


def check_hand_sample(sample: HandSample) -> HandSample:
    """Validate shapes, dtypes and finiteness of a sample; returns it unchanged.

    Raises:
        ValueError: one line naming the sample and what is wrong.
    """
    where = f"{sample.dataset or 'sample'} {sample.sample_id}".strip()

    def fail(msg: str):
        raise ValueError(f"{where}: {msg}")

    img = sample.image
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        fail(f"image must be an (H, W, 3) uint8 array, got {getattr(img, 'shape', None)} "
             f"{getattr(img, 'dtype', type(img).__name__)}")
    if sample.side not in HAND_ORDER:
        fail(f"side must be one of {HAND_ORDER}, got {sample.side!r}")
    shapes: Sequence[tuple[str, np.ndarray | None, tuple[int, ...]]] = (
        ("keypoints_2d", sample.keypoints_2d, (NUM_HAND_KEYPOINTS, 2)),
        ("visible", sample.visible, (NUM_HAND_KEYPOINTS,)),
        ("keypoints_3d", sample.keypoints_3d, (NUM_HAND_KEYPOINTS, 3)),
        ("hand_pose", sample.hand_pose, (15, 3)),
        ("global_orient", sample.global_orient, (3,)),
        ("camera_matrix", sample.camera_matrix, (3, 3)),
    )
    for name, value, shape in shapes:
        if value is None:
            if name in ("keypoints_2d", "visible"):
                fail(f"{name} is required")
            continue
        value = np.asarray(value)
        if value.shape != shape:
            fail(f"{name} must have shape {shape}, got {value.shape}")
        if name == "visible":
            if value.dtype != np.bool_:
                fail(f"visible must be bool, got {value.dtype}")
        elif not np.all(np.isfinite(value[sample.visible] if name == "keypoints_2d" else value)):
            fail(f"{name} has non-finite values")
    return sample

