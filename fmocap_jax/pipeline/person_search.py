"""The MediaPipe detector's person search on plain arrays: face boxes, the body region a face
implies, face agreement, and which pose landmarks a person's own mask shows (no mediapipe needed).

* Faces: BlazeFace full range's boxes from several windows (`merge_faces`: one box per face, the
  most confident, MediaPipe's own suppression overlap `FACE_OVERLAP`).
* A face's body region (`body_roi_from_face`): the alignment points (hip centre, top of the body
  circle) that the pose landmark model gave the people whose face a face box holds, in face sizes
  (`FACE_TO_HIP`, `FACE_TO_RADIUS`: medians of 10 people on grace_hopper, the astronaut, zidane,
  bus and t1), upright; where the landmark model's readings from there (its first pass, and its
  second from its own alignment points) find someone else, the most compact body measured
  (`FACE_BODIES`).
* Face agreement (`face_agrees`, `match_faces`): a person's pose face points (`FACE_POINTS`: nose,
  eyes, mouth) lie in one face box's region (`FACE_REGION_SCALE`); boxes and people are matched one to one.
* Seen landmarks (`mask_support`): the person's segmentation mask (the pose landmark model's
  person probability, projected on the whole image) at its largest within a square of
  `MASK_SAMPLE` body radii around each landmark; a landmark where even that is below
  `MASK_THRESHOLD` is not on the person's visible body (hidden by a table, another person, the
  frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .mediapipe_graphs import Roi

__all__ = [
    "FACE_BODIES",
    "FACE_MIN_SCORE",
    "FACE_POINTS",
    "FACE_REGION_SCALE",
    "FACE_OVERLAP",
    "FACE_TO_HIP",
    "FACE_TO_RADIUS",
    "MASK_SAMPLE",
    "MASK_THRESHOLD",
    "FaceBox",
    "body_roi_from_face",
    "face_agrees",
    "face_box_iou",
    "in_box",
    "mask_support",
    "match_faces",
    "merge_faces",
]

FACE_POINTS = [0, 1, 2, 3, 4, 5, 6, 9, 10]
"""The pose landmarks a face box holds: nose, eyes (inner, centre, outer), mouth corners (the ears
are left out: they lie on or beyond the box's sides, as on the tall man's face in t1)."""
FACE_MIN_SCORE = 0.5
"""The score a face detection needs to propose a person: MediaPipe's default
`min_detection_confidence` of its face detection (t1.jpg's six faces score 0.72-0.89 in at least
one search window; on the whole image one scores 0.37 and one is missed)."""
FACE_OVERLAP = 0.3
"""Two face boxes whose intersection over union exceeds this are one face (the overlap MediaPipe's
face detection graphs suppress at)."""
FACE_TO_HIP = 3.19
"""The hip centre lies this many face sizes (the face box's width) below the face box's centre,
along the face's up direction: the median over the 10 people with a face box found on
grace_hopper, the astronaut, zidane, bus and t1 (range 1.34 seated behind a table .. 4.59
standing; the sideways offsets, -0.92 .. 0.44, scatter both ways and are left out)."""
FACE_TO_RADIUS = 4.38
"""The body circle's radius (hip centre to the top alignment point) in face sizes: the median of
the same 10 people (2.73 .. 6.09)."""
FACE_BODIES = ((FACE_TO_HIP, FACE_TO_RADIUS), (1.34, 2.73))
"""The face-to-body geometries (`FACE_TO_HIP`, `FACE_TO_RADIUS`) tried in turn for a face: the
median body, then the most compact one measured (the smallest of both figures: people seated
behind a table or hidden behind someone, whose median region is centred on the person in front)."""
FACE_REGION_SCALE = 1.5
"""A face box's region for the pose face points: the box this much larger about its centre, the
scale MediaPipe's face landmark graphs turn a face detection into their face region with (the box
is tight round eyes, nose and mouth: zidane's man on the left, in profile, has his outer eye
points a few pixels outside it)."""
MASK_THRESHOLD = 0.5
"""A pixel is on the person where the segmentation mask's person probability is at least this
(even odds)."""
MASK_SAMPLE = 0.05
"""Half the side of the square a landmark's mask support is taken over, in body radii (hip centre
to the top alignment point): about half a limb's width, the farthest a joint centre (a shoulder)
lies inside the person's outline."""


class FaceBox(NamedTuple):
    """One face detection in image pixels."""

    score: float
    box: np.ndarray
    """(4,) float `(x0, y0, x1, y1)`."""
    points: np.ndarray
    """(6, 2) float: MediaPipe's face keypoints (right eye, left eye, nose tip, mouth centre, right
    ear, left ear)."""

    @property
    def size(self) -> float:
        return float(self.box[2] - self.box[0])

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.box[:2] + self.box[2:])


def face_box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two `(x0, y0, x1, y1)` boxes (0 where either is empty)."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return float(w * h / union) if union > 0 else 0.0


def merge_faces(faces: Sequence[FaceBox]) -> list[FaceBox]:
    """One box per face, most confident first: a box overlapping a more confident one by more
    than `FACE_OVERLAP` (the same face seen in another window) is left out."""
    kept: list[FaceBox] = []
    for face in sorted(faces, key=lambda f: -f.score):
        if all(face_box_iou(face.box, k.box) <= FACE_OVERLAP for k in kept):
            kept.append(face)
    return kept


def body_roi_from_face(face: FaceBox, to_hip: float = FACE_TO_HIP, to_radius: float = FACE_TO_RADIUS,
                       scale: float = 1.25) -> tuple[np.ndarray, Roi]:
    """The alignment points a face implies and their pose region (MediaPipe's rule: `2 * scale`
    radii across, centred on the hips): the hip centre `to_hip` face sizes straight below the face
    box's centre, the top `to_radius` face sizes above the hip centre; upright (a head's tilt is
    not the body's). Returns ((2, 2) hip centre and top, pixels; the region)."""
    hip = face.centre + np.array([0.0, to_hip * face.size])
    top = hip - np.array([0.0, to_radius * face.size])
    return np.array([hip, top]), Roi(float(hip[0]), float(hip[1]), float(2 * scale * to_radius * face.size), 0.0)


def in_box(points: np.ndarray, box: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N,) bool: which of the (N, >= 2) points (pixels) lie in the box `(x0, y0, x1, y1)` scaled
    by `scale` about its centre."""
    xy = np.asarray(points, np.float64)[:, :2]
    centre, half = 0.5 * (box[:2] + box[2:]), 0.5 * scale * (box[2:] - box[:2])
    return np.all(np.abs(xy - centre) <= half, axis=1)


def face_agrees(face_points: np.ndarray, box: np.ndarray) -> bool:
    """Whether a person's (N, >= 2) pose face points (pixels) all lie in the face box
    `(x0, y0, x1, y1)` scaled by `FACE_REGION_SCALE`."""
    return bool(in_box(face_points, box, FACE_REGION_SCALE).all())


def match_faces(people_face_points: Sequence[np.ndarray], faces: Sequence[FaceBox]) -> list[int | None]:
    """Each person's face box, one to one: of the pairs where the box holds all the person's face
    points (`face_agrees`), the closest (nose to box centre, in face sizes) are matched first.
    Returns per person an index into `faces`, or None."""
    pairs = []
    for i, points in enumerate(people_face_points):
        for j, face in enumerate(faces):
            if face_agrees(points, face.box):
                pairs.append((float(np.linalg.norm(points[0, :2] - face.centre)) / max(face.size, 1.0), i, j))
    matched: list[int | None] = [None] * len(people_face_points)
    used: set[int] = set()
    for _, i, j in sorted(pairs):
        if matched[i] is None and j not in used:
            matched[i] = j
            used.add(j)
    return matched


def mask_support(mask: np.ndarray, points: np.ndarray, half_side: float) -> np.ndarray:
    """(N,) the largest value of `mask` ((H, W) float person probability) in the square of half
    side `half_side` pixels (at least one pixel) around each of the (N, >= 2) points `(x, y)`,
    pixels: whether the person reaches within that distance; 0 for points whose square lies outside
    the image or that are not finite."""
    height, width = mask.shape[:2]
    half = max(1, int(round(half_side)))
    support = np.zeros(len(points))
    for n, (x, y) in enumerate(np.asarray(points, np.float64)[:, :2]):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        x0, x1 = max(int(round(x)) - half, 0), min(int(round(x)) + half + 1, width)
        y0, y1 = max(int(round(y)) - half, 0), min(int(round(y)) + half + 1, height)
        if x1 > x0 and y1 > y0:
            support[n] = float(mask[y0:y1, x0:x1].max())
    return support
