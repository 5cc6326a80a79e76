"""EFT pseudo ground truth for the body module's fine-tuning (paper section 4.1).

The paper fine-tunes the body module on EFT fits (Joo et al., Exemplar Fine-Tuning): SMPL parameters
fitted to the 2D keypoint annotations of COCO, MPII, LSPet, paired with those keypoints. It uses the
**pose parameters and the 2D keypoints only; the shape is ignored**. `EftFits` reads one of EFT's released
JSON fitting files (e.g. `COCO2014-All-ver01.json`, `MPII_ver01.json`, `LSPet_ver01.json`) with the
folder of the dataset's images and yields `training.body_losses.BodySample`s.

**The file** (facts from `facebookresearch/eft`: `docs/README_dataformat.md` lists the fields;
`demo/visEFTFit.py` reads them; `eft/utils/exportDB.py` writes them; `eft/cores/jointorders.py` gives the
joint orders): one JSON object `{"ver": ..., "data": [entry, ...], "meta": {...}}`; per entry

* `parm_pose`: (24, 3, 3) SMPL joint rotation matrices (joint 0 the global orientation, camera frame);
* `parm_shape`: (10,) betas: **not used** (the paper ignores EFT's shape);
* `parm_cam`: (3,) SPIN's weak-perspective camera `[s, tx, ty]` of the 224 crop: kept on the entry
  (`EftEntry.spin_camera`) but not used (SPIN's camera translates then scales; ours scales then
  translates, and EFT fits SMPL, not SMPL-X);
* `bbox_center` `[x, y]` and `bbox_scale`: SPIN's crop, the square of side `200 * bbox_scale` image
  pixels centred on `bbox_center`;
* `gt_keypoint_2d`: (49, 3) `[x, y, confidence]` in **original-image pixels**, SPIN's 49-joint order:
  25 OpenPose BODY_25 joints, then SPIN's 24 ground-truth joints (right ankle, knee, hip, left hip,
  knee, ankle, right wrist, elbow, shoulder, left shoulder, elbow, wrist, neck (LSP), head top (LSP),
  pelvis (MPII), thorax (MPII), spine, jaw, head (H36M), nose, left eye, right eye, left ear, right ear);
* `imageName`: the image's base name (joined to the image folder, as `visEFTFit.py` does); also
  `joint_validity_openpose18`, `smpltype`, `annotId` (COCO's annotation id), `subjectId` (optional).

**To our K = 25 BODY_25 keypoints** (`body_losses.BODY_KEYPOINT_NAMES`): a keypoint takes SPIN's
ground-truth joint of the same meaning where that joint is annotated (confidence > 0), weighted by
`gt_weight` (SPIN's `gt_train_weight`, 1), and otherwise the OpenPose joint weighted by
`openpose_weight` (SPIN's `openpose_train_weight`, default 0: SPIN does not train on OpenPose detections).
The correspondence is EFT's own `JOINT_MAP_SPIN24_TO_OPENPOSE18` (the 18 joints of OpenPose-18; SPIN's
"Neck (LSP)" is OpenPose's neck); MidHip and the six foot points exist only in the OpenPose part. With
`use_keypoint_weights` the confidences are also multiplied by `body_losses.BODY_KEYPOINT_WEIGHTS` (0.5 for
the hips and mid-hip, whose annotated positions are not SMPL-X's hip joints).

**The crop**: the SPIN square resampled to `crop_size` pixels by one bilinear `cv2.warpAffine` (zero
outside the image): crop pixel `u = r (x - x0)` with `r = crop_size / (200 * bbox_scale)` and
`x0 = bbox_center - 100 * bbox_scale`, continuous coordinates with the origin at a pixel's corner (the
OpenCV pixel-centre offset is accounted for). SPIN's integer-truncated crop corners are not reproduced
(within a pixel of this). The keypoints get the same map. The pose is `parm_pose[:22]` (SMPL joints 0-21,
what SMPL-X takes; FrankMocap drops the palms 22/23).

Uncertain (not verifiable without the files): whether EFT's image coordinates put the origin at a pixel's
corner or its centre (half a pixel in the image); they are taken as corner-origin here.

Errors: a missing or unreadable file, invalid JSON, or a top level that is not `{"data": [...]}` raises
`DatasetError` (one line naming the file). An entry with a missing, mis-shaped or non-finite field, or
with `parm_pose` not rotation matrices, is skipped and recorded in `EftFits.skipped` as
`(entry index, reason)`; a missing image raises `DatasetError` when that sample is read.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from ..geometry.camera import CropInfo
from ..errors import DatasetError
from .body_losses import (BODY_KEYPOINT_NAMES, BODY_KEYPOINT_WEIGHTS, NUM_BODY_KEYPOINTS, NUM_SUPERVISED_ROTATIONS,
                          BodySample)
from .datasets.readers import read_image_bgr, read_json, require_dir

__all__ = ["EFT_CROP_BOX_UNIT", "SPIN24_TO_BODY25", "SPIN_NUM_JOINTS", "SPIN_NUM_OPENPOSE", "SPIN_OPENPOSE_NAMES",
           "EftEntry", "EftFits",
           "eft_keypoints_to_body25", "parse_eft_entry"]

SPIN_NUM_JOINTS = 49
SPIN_NUM_OPENPOSE = 25
EFT_CROP_BOX_UNIT = 200.0
"""SPIN's box scale unit: the crop square's side is `200 * bbox_scale` pixels."""
_ROTATION_TOLERANCE = 1e-3

SPIN24_TO_BODY25: dict[str, int] = {
    "Nose": 19, "Neck": 12, "RShoulder": 8, "RElbow": 7, "RWrist": 6, "LShoulder": 9, "LElbow": 10,
    "LWrist": 11, "RHip": 2, "RKnee": 1, "RAnkle": 0, "LHip": 3, "LKnee": 4, "LAnkle": 5,
    "REye": 21, "LEye": 20, "REar": 23, "LEar": 22,
}
"""BODY_25 keypoint name -> index among SPIN's 24 ground-truth joints (`gt_keypoint_2d[25 + i]`), from
EFT's `jointorders.JOINT_MAP_SPIN24_TO_OPENPOSE18`."""
SPIN_OPENPOSE_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip", "RHip", "RKnee",
    "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel",
    "RBigToe", "RSmallToe", "RHeel",
)
"""SPIN's first 25 joints (`OP_Nose` ... `OP_RHeel` in EFT's `SPIN49_JOINT_NAMES`): BODY_25's order."""
assert SPIN_OPENPOSE_NAMES == BODY_KEYPOINT_NAMES
assert set(SPIN24_TO_BODY25) <= set(BODY_KEYPOINT_NAMES)

_GT_INDEX = np.array([SPIN_NUM_OPENPOSE + SPIN24_TO_BODY25[n] if n in SPIN24_TO_BODY25 else -1
                      for n in BODY_KEYPOINT_NAMES])


class EftEntry(NamedTuple):
    """One parsed EFT fit (numpy)."""

    image_name: str
    """Base name of the image file."""
    bbox_center: np.ndarray
    """(2,) float64 `[x, y]`, image pixels."""
    bbox_scale: float
    """SPIN's scale: the crop square's side is `200 * bbox_scale` pixels."""
    pose: np.ndarray
    """(24, 3, 3) float64 SMPL rotation matrices."""
    keypoints_49: np.ndarray
    """(49, 3) float64 `[x, y, confidence]` image pixels, SPIN's order."""
    spin_camera: np.ndarray | None
    """(3,) SPIN's `[s, tx, ty]` (`parm_cam`), or None; not used for training."""
    annot_id: Any = None
    """COCO's annotation id where given."""


def _array(entry: dict, key: str, shape: tuple[int, ...]) -> np.ndarray:
    if key not in entry:
        raise ValueError(f"missing {key!r}")
    try:
        value = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{key!r} is not numeric") from None
    if value.shape != shape and value.size == math.prod(shape) and value.ndim > 0:
        value = value.reshape(shape)  # a flattened list of the right length (EFT's readers reshape too)
    if value.shape != shape:
        raise ValueError(f"{key!r} has shape {value.shape}, expected {shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{key!r} has non-finite values")
    return value


def parse_eft_entry(entry: Any) -> EftEntry:
    """Check and convert one element of an EFT file's `data` list.

    Raises:
        ValueError: the reason the entry cannot be used (missing / mis-shaped / non-finite field, pose
            not rotation matrices, bad scale).
    """
    if not isinstance(entry, dict):
        raise ValueError(f"entry is a {type(entry).__name__}, not an object")
    name = entry.get("imageName")
    if not isinstance(name, str) or not name:
        raise ValueError("missing 'imageName'")
    pose = _array(entry, "parm_pose", (24, 3, 3))
    gram_error = np.abs(np.einsum("jki,jkl->jil", pose, pose) - np.eye(3)[None]).max()
    if gram_error > _ROTATION_TOLERANCE or np.any(np.linalg.det(pose) <= 0):
        raise ValueError(f"'parm_pose' is not rotation matrices (|R^T R - I| up to {gram_error:.3g})")
    keypoints = _array(entry, "gt_keypoint_2d", (SPIN_NUM_JOINTS, 3))
    center = _array(entry, "bbox_center", (2,))
    scale = _array(entry, "bbox_scale", ())
    if scale <= 0:
        raise ValueError(f"'bbox_scale' must be positive, got {float(scale)}")
    try:
        camera = _array(entry, "parm_cam", (3,))
    except ValueError:
        camera = None
    return EftEntry(image_name=os.path.basename(name), bbox_center=center, bbox_scale=float(scale), pose=pose,
                    keypoints_49=keypoints, spin_camera=camera, annot_id=entry.get("annotId"))


def eft_keypoints_to_body25(
    keypoints_49: np.ndarray, *, gt_weight: float = 1.0, openpose_weight: float = 0.0,
    use_keypoint_weights: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """SPIN's 49 keypoints to our 25 (see the module docstring).

    Args:
        keypoints_49: (49, 3) `[x, y, confidence]`.
        gt_weight: SPIN's `gt_train_weight` (1).
        openpose_weight: SPIN's `openpose_train_weight` (0).
        use_keypoint_weights: multiply by `BODY_KEYPOINT_WEIGHTS` (hips 0.5).

    Returns:
        `(points (25, 2), confidence (25,))`, same units as the input; points with confidence 0 are 0.
    """
    keypoints_49 = np.asarray(keypoints_49, np.float64)
    if keypoints_49.shape != (SPIN_NUM_JOINTS, 3):
        raise ValueError(f"expected (49, 3) SPIN keypoints, got {keypoints_49.shape}")
    openpose = keypoints_49[:SPIN_NUM_OPENPOSE]
    gt = keypoints_49[np.maximum(_GT_INDEX, 0)]
    use_gt = (_GT_INDEX >= 0) & (gt[:, 2] > 0)
    points = np.where(use_gt[:, None], gt[:, :2], openpose[:, :2])
    confidence = np.where(use_gt, gt_weight * gt[:, 2], openpose_weight * openpose[:, 2])
    confidence = np.maximum(confidence, 0.0)
    if use_keypoint_weights:
        confidence = confidence * BODY_KEYPOINT_WEIGHTS
    points = np.where((confidence > 0)[:, None], points, 0.0)
    return points, confidence


def _crop(image: np.ndarray, center: np.ndarray, scale: float, crop_size: int) -> tuple[np.ndarray, CropInfo]:
    """SPIN's square around `center` of side `200 scale`, resampled to `crop_size` (see module docstring)."""
    side = EFT_CROP_BOX_UNIT * scale
    ratio = crop_size / side
    top_left = center - 0.5 * side
    # continuous u = r (x - x0); OpenCV indexes pixel centres: u_i + 0.5 = r (x_i + 0.5 - x0)
    offset = ratio * (0.5 - top_left) - 0.5
    matrix = np.array([[ratio, 0.0, offset[0]], [0.0, ratio, offset[1]]])
    crop = cv2.warpAffine(image, matrix, (crop_size, crop_size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    return crop, CropInfo(scale_ratio=np.asarray(ratio), top_left=top_left)


class EftFits:
    """An EFT fitting file as `BodySample`s: pose (22 rotations) and 2D keypoints, no shape, no 3D.

    Args:
        json_path: EFT's JSON fitting file.
        image_dir: folder of the dataset's images (e.g. COCO's `train2014/`, MPII's `images/`).
        crop_size: side of the crops, pixels.
        gt_weight, openpose_weight, use_keypoint_weights: see `eft_keypoints_to_body25`.

    Attributes:
        entries: the usable `EftEntry`s, in file order.
        skipped: `(index in the file's data list, reason)` of the entries left out.
        version: the file's `ver` field (None if absent).

    Raises:
        DatasetError: missing or unreadable file, invalid JSON, not `{"data": [...]}`, missing image folder.
    """

    name = "eft"

    def __init__(self, json_path: str | os.PathLike[str], image_dir: str | os.PathLike[str], crop_size: int = 224, *,
                 gt_weight: float = 1.0, openpose_weight: float = 0.0, use_keypoint_weights: bool = True):
        self.json_path = Path(json_path)
        self.image_dir = require_dir(Path(image_dir), "EFT image folder")
        if int(crop_size) < 1:
            raise ValueError(f"crop_size must be positive, got {crop_size}")
        self.crop_size = int(crop_size)
        self.keypoint_options = {"gt_weight": gt_weight, "openpose_weight": openpose_weight,
                                 "use_keypoint_weights": use_keypoint_weights}
        raw = read_json(self.json_path)
        if not isinstance(raw, dict) or not isinstance(raw.get("data"), list):
            raise DatasetError(f"{self.json_path}: not an EFT fitting file (expected an object with a 'data' list)")
        self.version = raw.get("ver")
        self.entries: list[EftEntry] = []
        self.skipped: list[tuple[int, str]] = []
        for i, entry in enumerate(raw["data"]):
            try:
                self.entries.append(parse_eft_entry(entry))
            except ValueError as exc:
                self.skipped.append((i, str(exc)))

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, index: int) -> BodySample:
        entry = self.entries[index]
        image = read_image_bgr(self.image_dir / entry.image_name)
        crop, info = _crop(image, entry.bbox_center, entry.bbox_scale, self.crop_size)
        points, confidence = eft_keypoints_to_body25(entry.keypoints_49, **self.keypoint_options)
        points_crop = np.where((confidence > 0)[:, None], info.scale_ratio * (points - info.top_left[None, :]), 0.0)
        assert points_crop.shape == (NUM_BODY_KEYPOINTS, 2)
        sample_id = f"{entry.image_name}#{entry.annot_id}" if entry.annot_id not in (None, 0) else \
            f"{entry.image_name}#{index}"
        return BodySample(
            image=crop,
            keypoints_2d=points_crop.astype(np.float32),
            keypoint_confidence=confidence.astype(np.float32),
            body_pose=entry.pose[:NUM_SUPERVISED_ROTATIONS].astype(np.float32),
            dataset=self.name,
            sample_id=sample_id,
        )
