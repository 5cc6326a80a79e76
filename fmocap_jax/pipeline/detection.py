"""One detected person in one frame: 2D keypoints and the body and hand boxes derived from them.

Boxes are `(x, y, w, h)` in image pixels (x right, y down, top-left corner), FrankMocap's layout
(`docs/frankmocap-conventions.md` §2):

* body box: the bounding box of the confident body keypoints, enlarged by 5% of its width / height
  on each side and clipped to the image (`bodymocap/body_bbox_detector.py`);
* hand box: the bounding box of the confident hand points, `margin = int(0.2 max(w, h))` on each
  side, clipped (the fast mode's rule, used for detector hand keypoints and for the body model's
  projected hand joints alike); the hand crop then adds its own 30% (`preprocess.hand_crop`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from ..body.skeleton import HAND_ORDER
from ..integration.keypoints import KeypointSet

__all__ = [
    "BODY_BOX_MARGIN",
    "HAND_BOX_MARGIN",
    "MIN_BODY_KEYPOINTS",
    "MIN_HAND_KEYPOINTS",
    "Detection",
    "WorldLandmarks",
    "body_box_from_points",
    "detection_from_keypoints",
    "hand_box_from_points",
]

BODY_BOX_MARGIN = 0.05
HAND_BOX_MARGIN = 0.2
MIN_BODY_KEYPOINTS = 3
"""Confident body keypoints a person needs (fewer: no person)."""
MIN_HAND_KEYPOINTS = 3
"""Confident hand keypoints a hand box needs (fewer: the hand is missing)."""
CONFIDENCE_THRESHOLD = 0.05
"""Keypoints below this confidence are treated as missing for boxes (the fit weighs all by confidence)."""


class WorldLandmarks(NamedTuple):
    """A detector's 3D landmarks of one person, metres, in MediaPipe's world frames (axes of an
    OpenCV camera: x to the image's right, y down, z away from the camera; measured on scikit-image's
    astronaut, who faces the camera: her nose 0.61 m above her hips and 0.27 m in front of them)."""

    pose: np.ndarray
    """(33, 4) float64 `(x, y, z, visibility)`: MediaPipe's pose world landmarks, origin at the
    centre of the hips; visibility in 0..1."""
    left_hand: np.ndarray | None
    """(21, 3) float64: the person's left hand's world landmarks (origin near the hand's centre), or
    None (no hand found)."""
    right_hand: np.ndarray | None


@dataclasses.dataclass(frozen=True, eq=False)
class Detection:
    """One person in one frame."""

    keypoints: np.ndarray
    """(K, 3) float64 `(x, y, confidence)`, image pixels, in `keypoint_set` order; confidence 0 =
    missing."""
    keypoint_set: KeypointSet
    body_box: np.ndarray
    """(4,) float64 `(x, y, w, h)`."""
    hand_boxes: tuple[np.ndarray | None, np.ndarray | None]
    """`(left, right)`, each (4,) float64 `(x, y, w, h)` or None (hand not found)."""
    world_landmarks: WorldLandmarks | None = None
    """3D landmarks where the detector gives them (MediaPipe), else None."""
    follows: int | None = None
    """A detector that follows people through a video (MediaPipe in video mode): the id of the person
    followed, the same in consecutive frames while the detector keeps following them; else None."""
    found_by: dict[str, str] = dataclasses.field(default_factory=dict)
    """Where the detector found the person and each hand: keys `person`, `left_hand`, `right_hand`
    (a hand not found has no key), values the source's name (MediaPipe: `pose_detector`,
    `face_detector`, `edge_region`, `followed` for the person; `pose_wrist`, `palm_detector` for a
    hand); {} where the detector does not say (OpenPose files)."""


def _confident(points: np.ndarray) -> np.ndarray:
    ok = np.isfinite(points).all(axis=1) & (points[:, 2] > CONFIDENCE_THRESHOLD)
    return points[ok, :2]


def _clip_box(x0: float, y0: float, x1: float, y1: float, image_shape) -> np.ndarray | None:
    height, width = int(image_shape[0]), int(image_shape[1])
    x0, y0 = max(x0, 0.0), max(y0, 0.0)
    x1, y1 = min(x1, float(width)), min(y1, float(height))
    if x1 - x0 < 1.0 or y1 - y0 < 1.0:
        return None
    return np.array([x0, y0, x1 - x0, y1 - y0], np.float64)


def body_box_from_points(points: np.ndarray, image_shape) -> np.ndarray | None:
    """The body box of (N, 3) `(x, y, confidence)` points, or None with fewer than
    `MIN_BODY_KEYPOINTS` confident ones or an empty clipped box."""
    xy = _confident(np.asarray(points, np.float64))
    if len(xy) < MIN_BODY_KEYPOINTS:
        return None
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    mx, my = BODY_BOX_MARGIN * (x1 - x0), BODY_BOX_MARGIN * (y1 - y0)
    return _clip_box(x0 - mx, y0 - my, x1 + mx, y1 + my, image_shape)


def hand_box_from_points(points: np.ndarray, image_shape) -> np.ndarray | None:
    """The hand box of (N, 3) `(x, y, confidence)` points (N = 21 for a hand), or None with fewer
    than `MIN_HAND_KEYPOINTS` confident ones or an empty clipped box."""
    xy = _confident(np.asarray(points, np.float64))
    if len(xy) < MIN_HAND_KEYPOINTS:
        return None
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    margin = int(HAND_BOX_MARGIN * max(x1 - x0, y1 - y0))
    return _clip_box(x0 - margin, y0 - margin, x1 + margin, y1 + margin, image_shape)


def detection_from_keypoints(keypoints: np.ndarray, keypoint_set: KeypointSet, image_shape) -> Detection | None:
    """A `Detection` from a person's (K, 3) keypoints, or None when the body box cannot be formed.

    Non-finite keypoints get confidence 0 (missing)."""
    kp = np.array(keypoints, np.float64, copy=True)
    if kp.shape != (keypoint_set.num_keypoints, 3):
        raise ValueError(f"keypoint set {keypoint_set.name!r}: expected ({keypoint_set.num_keypoints}, 3) "
                         f"keypoints, got {kp.shape}")
    bad = ~np.isfinite(kp).all(axis=1)
    kp[bad] = 0.0
    kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
    body = body_box_from_points(kp[keypoint_set.part_mask("body")], image_shape)
    if body is None:
        return None
    hands = tuple(hand_box_from_points(kp[keypoint_set.part_mask(f"{side}_hand")], image_shape)
                  for side in HAND_ORDER)
    return Detection(keypoints=kp, keypoint_set=keypoint_set, body_box=body, hand_boxes=hands)
