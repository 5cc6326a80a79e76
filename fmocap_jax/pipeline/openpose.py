"""OpenPose JSON keypoint files: one file per frame, BODY_25 with hand keypoints.

OpenPose (`--write_json DIR --hand`) writes, per input image `NAME.ext`, a file
`NAME_keypoints.json`, and per frame `i` of a video `STEM.ext`, a file
`STEM_{i:012d}_keypoints.json`; each holds `{"version": 1.3, "people": [...]}` with, per person,
flat `[x0, y0, c0, x1, y1, c1, ...]` lists: `pose_keypoints_2d` (25 BODY_25 points),
`hand_left_keypoints_2d` and `hand_right_keypoints_2d` (21 points each). Coordinates are image
pixels (x right, y down), confidences in [0, 1]; OpenPose writes `0, 0, 0` for a point it did not
find. The three lists concatenated are `OPENPOSE_BODY25_HANDS` (67 keypoints).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from ..files.atomic_files import atomic_write_json
from ..errors import FmocapError
from ..integration.keypoints import OPENPOSE_BODY25_HANDS
from .detection import Detection, detection_from_keypoints

__all__ = ["OpenPoseFolder", "read_openpose_frame", "write_openpose_frame"]

_NUM_BODY = 25
_NUM_HAND = 21
_SUFFIX = "_keypoints.json"
_VIDEO_NAME = re.compile(r"^(?P<stem>.*)_(?P<index>\d{12})_keypoints\.json$")
_OTHER_BODY_MODELS = {18 * 3: "BODY_18/COCO (18 points)", 15 * 3: "MPI (15 points)", 19 * 3: "BODY_19 (19 points)",
                      135 * 3: "BODY_135 (135 points)"}


def write_openpose_frame(path: str | os.PathLike, people: list[np.ndarray]) -> None:
    """Writes one frame's people as an OpenPose JSON file, atomically.

    Args:
        path: the output file (OpenPose names it `NAME_keypoints.json`).
        people: per person a (67, 3) array `(x, y, confidence)` in `OPENPOSE_BODY25_HANDS` order,
            image pixels; non-finite rows are written as `0, 0, 0` (missing), as OpenPose does.
    """
    out = []
    for i, person in enumerate(people):
        kp = np.array(person, np.float64)
        if kp.shape != (OPENPOSE_BODY25_HANDS.num_keypoints, 3):
            raise ValueError(f"person {i}: expected ({OPENPOSE_BODY25_HANDS.num_keypoints}, 3) keypoints, "
                             f"got {kp.shape}")
        kp[~np.isfinite(kp).all(axis=1)] = 0.0
        flat = [float(v) for v in kp.reshape(-1)]
        body, left, right = (flat[:3 * _NUM_BODY], flat[3 * _NUM_BODY:3 * (_NUM_BODY + _NUM_HAND)],
                             flat[3 * (_NUM_BODY + _NUM_HAND):])
        out.append({
            "person_id": [-1],
            "pose_keypoints_2d": body,
            "face_keypoints_2d": [],
            "hand_left_keypoints_2d": left,
            "hand_right_keypoints_2d": right,
            "pose_keypoints_3d": [],
            "face_keypoints_3d": [],
            "hand_left_keypoints_3d": [],
            "hand_right_keypoints_3d": [],
        })
    atomic_write_json(path, {"version": 1.3, "people": out})


def _points(person: dict, key: str, count: int, where: str, required: bool) -> np.ndarray:
    """(count, 3) float64 from a flat OpenPose list; an absent or empty list gives zeros (missing)."""
    values = person.get(key)
    if values is None or (isinstance(values, list) and not values):
        if required and values is None:
            raise FmocapError(f"{where}: no {key!r} list")
        return np.zeros((count, 3), np.float64)
    if not isinstance(values, list):
        raise FmocapError(f"{where}: {key!r} is not a list of numbers")
    if len(values) != 3 * count:
        other = _OTHER_BODY_MODELS.get(len(values)) if key == "pose_keypoints_2d" else None
        hint = f" (a {other} file; only BODY_25 is supported)" if other else ""
        raise FmocapError(f"{where}: {key!r} has {len(values)} values, expected {3 * count}{hint}")
    if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values):
        raise FmocapError(f"{where}: {key!r} holds values that are not numbers")
    return np.array([math.nan if v is None else v for v in values], np.float64).reshape(count, 3)


def read_openpose_frame(path: str | os.PathLike, image_shape) -> list[Detection]:
    """The people of one OpenPose JSON file, largest body box first.

    Args:
        path: an OpenPose `*_keypoints.json` file (BODY_25; hand lists optional).
        image_shape: `(height, width[, channels])` of the frame, pixels (boxes are clipped to it).

    Returns:
        `Detection`s in `OPENPOSE_BODY25_HANDS` order, sorted by body-box area (w h), largest
        first (ties keep file order). Absent or empty hand lists, NaN / null values and points
        below the confidence threshold are missing; a person with too few confident body
        keypoints (`MIN_BODY_KEYPOINTS`) is dropped.

    Raises:
        FmocapError: one line naming the file, if it cannot be read, is not JSON, or its lists
            have the wrong lengths (e.g. a BODY_18/COCO file).
    """
    where = f"OpenPose file {os.fspath(path)!r}"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FmocapError(f"{where}: cannot read: {getattr(err, 'strerror', None) or err}") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise FmocapError(f"{where}: invalid JSON: {err.msg} (line {err.lineno}, column {err.colno})") from err
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise FmocapError(f"{where}: not an OpenPose keypoint file (no 'people' list)")
    detections = []
    for i, person in enumerate(data["people"]):
        at = f"{where}, person {i}"
        if not isinstance(person, dict):
            raise FmocapError(f"{at}: not a JSON object")
        kp = np.concatenate([
            _points(person, "pose_keypoints_2d", _NUM_BODY, at, required=True),
            _points(person, "hand_left_keypoints_2d", _NUM_HAND, at, required=False),
            _points(person, "hand_right_keypoints_2d", _NUM_HAND, at, required=False),
        ])
        det = detection_from_keypoints(kp, OPENPOSE_BODY25_HANDS, image_shape)
        if det is not None:
            detections.append(det)
    areas = [-float(d.body_box[2] * d.body_box[3]) for d in detections]
    return [detections[i] for i in np.argsort(areas, kind="stable")]


class OpenPoseFolder:
    """The OpenPose keypoint files of a run (`--keypoints DIR`), matched to input frames.

    Matching rule, per frame (first that applies):

    1. by name: `{frame_name}_keypoints.json` (an image `NAME.ext`'s output; `frame_name` may be
       given with or without its extension);
    2. by OpenPose's video naming `{stem}_{frame_index:012d}_keypoints.json`, when the folder's
       video-named files all share one `stem`;
    3. by position: the `frame_index`-th file in sorted name order (for files renamed or numbered
       by another tool), only when no file in the folder is video-named, `num_frames` (when
       given) equals the number of files, and `frame_index` is within them;
    4. none: `detections` returns None (the pipeline records the frame as empty, with a warning).

    `frame_index` is the frame's 0-based position in the input (the video frame number).
    """

    def __init__(self, directory: str | os.PathLike, num_frames: int | None = None):
        """
        Args:
            directory: the folder of `*_keypoints.json` files.
            num_frames: the number of input frames, when known; positional matching (rule 3) then
                requires as many files as frames.

        Raises:
            FmocapError: the folder is missing or holds no `*_keypoints.json` file.
        """
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise FmocapError(f"OpenPose keypoint folder {os.fspath(directory)!r} does not exist or is not a folder")
        self.files = sorted(p for p in self.directory.iterdir() if p.name.endswith(_SUFFIX) and p.is_file())
        if not self.files:
            raise FmocapError(f"OpenPose keypoint folder {os.fspath(directory)!r} holds no *{_SUFFIX} files")
        self._by_name = {p.name: p for p in self.files}
        video = [m for m in (_VIDEO_NAME.match(p.name) for p in self.files) if m]
        stems = {m["stem"] for m in video}
        self._by_video_index = {int(m["index"]): self._by_name[m.string] for m in video} if len(stems) == 1 else {}
        self._positional = not video and (num_frames is None or num_frames == len(self.files))

    def file_for(self, frame_index: int, frame_name: str) -> Path | None:
        """The keypoint file of a frame by the matching rule, or None."""
        for name in (frame_name, Path(frame_name).stem):
            found = self._by_name.get(f"{name}{_SUFFIX}")
            if found is not None:
                return found
        if self._by_video_index:
            return self._by_video_index.get(frame_index)
        if self._positional and 0 <= frame_index < len(self.files):
            return self.files[frame_index]
        return None

    def detections(self, frame_index: int, frame_name: str, image_shape) -> list[Detection] | None:
        """The people of a frame (see `read_openpose_frame`), or None when no file matches it.

        Args:
            frame_index: the frame's 0-based position in the input.
            frame_name: the frame's name (an image's file name or stem).
            image_shape: `(height, width[, channels])`, pixels.
        """
        path = self.file_for(frame_index, frame_name)
        return None if path is None else read_openpose_frame(path, image_shape)
