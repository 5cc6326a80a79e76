"""STB, the Stereo Hand Pose Tracking Benchmark (Zhang et al., ICIP 2017), read from its official layout.

Facts, from the dataset's own readme (as reproduced in public repositories) unless said otherwise:

* 12 sequences, 6 backgrounds x {Counting, Random} (`B1Counting` ... `B6Random`), 1500 frames each.
  Images `<seq>/SK_color_%d.png` (Intel RealSense F200 colour, 640 x 480) and `<seq>/BB_left_%d.png`,
  `BB_right_%d.png` (Point Grey Bumblebee2 stereo pair), frame numbers from 0, under `<root>/images/`
  (the readme's layout) or directly under `<root>/`. Labels `<root>/labels/<seq>_SK.mat` and
  `<seq>_BB.mat`, each holding `handPara` (3, 21, 1500): the 3D joints in **millimetres**.
* Joint order (readme): palm centre (not the wrist), then little (pinky), ring, middle, index, thumb, each
  MCP -> PIP -> DIP -> tip (`STB_JOINT_NAMES`; hand3d's `BinaryDbReaderSTB.convert_kp` reverses indices
  1-20 to reach RHD's tip -> MCP order, which confirms it). `STB_TO_OPENPOSE` reorders to ours.
* Only **left** hands (hand3d: "this dataset only contains left hands"); every sample has `side="left"`.
* Cameras (readme): SK colour `fx 607.92271, fy 607.88192, cx 314.78337, cy 236.42484`; the rotation
  vector `(0.00531, -0.01196, 0.00301)` and translation `(-24.0381, -0.4563, -1.2326)` mm "transform the
  coordinates relative to color camera to those relative to depth camera", i.e. `depth = R color + T`
  (R by Rodrigues' formula); the readme's own projection script computes `colorXYZ = R \\ (depthXYZ - T)`.
  The `_SK` labels are in the depth camera's frame (how hand3d's and bihand's SK readers treat them), so
  we map them to the colour camera with `R^T (p - T)`. Bumblebee: `fx = fy = 822.79041, cx 318.47345,
  cy 250.31296`, baseline 120.054 mm; the `_BB` labels are in the left camera's frame and the right
  camera sees `p - (baseline, 0, 0)` (hand3d's `create_db.m`).

**Root.** The paper moves the root from the palm centre to the wrist "following the practice of Cai et al.
2018 and Ge et al. 2019": joint 0 becomes `hand_preprocess.wrist_from_palm(palm, ring MCP)` (`root_joint=
"wrist"`, the default). hand3d's evaluation keeps the palm centre as the root (`root_joint="palm"`);
`palm_centres_3d` always holds it.

**Split.** The common one (Cai et al. 2018, Ge et al. 2019; the bihand / Minimal-hand STB readers;
FrankMocap's first author's preparation scripts): train on B2-B6 (15000 frames, the paper's "15,000 training
samples"), test on B1 (3000, the paper's "3,000 testing samples"); hand3d evaluates on B1 too.

**Pixels.** 2D keypoints are the pinhole projections of the 3D joints with the camera's K (the readme gives
no distortion) plus `pixel_offset` (0.5 by default: the calibration, made with Bouguet-style tools as the
readme's `rodrigues` suggests, puts pixel centres at integers; ours puts them at +0.5). `camera_matrix`
is K in our convention (principal point + offset), so it projects `keypoints_3d` onto `keypoints_2d`.
Note: public STB preparation scripts by FrankMocap's first author use the `BB_left` images and labels
(`camera="BB_left"` here), with B1 as the validation set.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy.io
from scipy.spatial.transform import Rotation

from ...errors import DatasetError
from ..hand_preprocess import wrist_from_palm
from ..samples import NUM_HAND_KEYPOINTS, HandSample, check_hand_sample
from .readers import dataset_index, read_image_bgr, require_dir, require_file

__all__ = [
    "BB_BASELINE_MM",
    "BB_CAMERA_MATRIX",
    "SK_COLOR_CAMERA_MATRIX",
    "SK_ROTATION_VECTOR",
    "SK_TRANSLATION_MM",
    "STB_CAMERAS",
    "STB_JOINT_NAMES",
    "STB_PALM",
    "STB_RING_MCP",
    "STB_SEQUENCES",
    "STB_TEST_SEQUENCES",
    "STB_TO_OPENPOSE",
    "STB_TRAIN_SEQUENCES",
    "Stb",
    "sk_depth_to_color",
]

STB_SEQUENCES: tuple[str, ...] = tuple(f"B{b}{kind}" for b in range(1, 7) for kind in ("Counting", "Random"))
STB_TRAIN_SEQUENCES: tuple[str, ...] = STB_SEQUENCES[2:]
"""B2-B6, Counting and Random (15000 frames)."""
STB_TEST_SEQUENCES: tuple[str, ...] = STB_SEQUENCES[:2]
"""B1Counting, B1Random (3000 frames)."""

STB_JOINT_NAMES: tuple[str, ...] = ("palm_centre", *(f"{finger}_{joint}" for finger in
                                                      ("little", "ring", "middle", "index", "thumb")
                                                      for joint in ("mcp", "pip", "dip", "tip")))
STB_PALM = 0
STB_RING_MCP = 5

# OpenPose hand order: wrist, then thumb, index, middle, ring, pinky, each base -> tip.
STB_TO_OPENPOSE: tuple[int, ...] = (STB_PALM, 17, 18, 19, 20, 13, 14, 15, 16, 9, 10, 11, 12, 5, 6, 7, 8, 1, 2, 3, 4)
"""`ours = stb[STB_TO_OPENPOSE]` (joint 0 is then the palm centre, before the root move)."""

SK_COLOR_CAMERA_MATRIX = np.array([[607.92271, 0.0, 314.78337], [0.0, 607.88192, 236.42484], [0.0, 0.0, 1.0]])
"""RealSense F200 colour intrinsics (readme), pixel centres at integers."""
SK_ROTATION_VECTOR = np.array([0.00531, -0.01196, 0.00301])
SK_TRANSLATION_MM = np.array([-24.0381, -0.4563, -1.2326])
BB_CAMERA_MATRIX = np.array([[822.79041, 0.0, 318.47345], [0.0, 822.79041, 250.31296], [0.0, 0.0, 1.0]])
"""Bumblebee2 intrinsics (readme), both cameras, pixel centres at integers."""
BB_BASELINE_MM = 120.054

STB_CAMERAS = ("SK", "BB_left", "BB_right")
_IMAGE_PREFIX = {"SK": "SK_color", "BB_left": "BB_left", "BB_right": "BB_right"}
_LABEL_SUFFIX = {"SK": "SK", "BB_left": "BB", "BB_right": "BB"}
_CAMERA_MATRIX = {"SK": SK_COLOR_CAMERA_MATRIX, "BB_left": BB_CAMERA_MATRIX, "BB_right": BB_CAMERA_MATRIX}
_MATLAB_READ_ERRORS = (OSError, ValueError, TypeError, KeyError, IndexError, NotImplementedError, EOFError,
                       scipy.io.matlab.MatReadError)


def sk_depth_to_color(points_mm) -> np.ndarray:
    """STB `_SK` label points (depth-camera frame) in the colour camera's frame: `R^T (p - T)`, millimetres.

    Args:
      points_mm: (..., 3) millimetres, RealSense depth-camera frame.
    Returns:
      (..., 3) float64 millimetres, colour-camera frame (x right, y down, z forward).
    """
    rotation = Rotation.from_rotvec(SK_ROTATION_VECTOR).as_matrix()
    points = np.asarray(points_mm, dtype=np.float64)
    # Row vectors: (p - T) R is R^T (p - T) per point.
    return (points - SK_TRANSLATION_MM) @ rotation


def _labels_to_camera_mm(points_mm: np.ndarray, camera: str) -> np.ndarray:
    if camera == "SK":
        return sk_depth_to_color(points_mm)
    if camera == "BB_right":
        return points_mm - np.array([BB_BASELINE_MM, 0.0, 0.0])
    return points_mm


def _project(points: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) pixels with the pinhole `camera_matrix`."""
    homogeneous = points @ camera_matrix.T
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def _read_hand_para(path: Path) -> np.ndarray:
    """`handPara` (3, 21, N) of one label file, as (N, 21, 3) float64 millimetres (the file's frame)."""
    require_file(path, "STB label file")
    try:
        contents = scipy.io.loadmat(str(path))
    except _MATLAB_READ_ERRORS as exc:
        raise DatasetError(f"{path}: not a readable MATLAB file ({exc.__class__.__name__}: {exc})") from None
    if "handPara" not in contents:
        raise DatasetError(f"{path}: has no variable 'handPara'")
    try:
        hand_para = np.asarray(contents["handPara"], dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: 'handPara' is not numeric") from None
    if hand_para.ndim != 3 or hand_para.shape[:2] != (3, NUM_HAND_KEYPOINTS) or hand_para.shape[2] < 1:
        raise DatasetError(f"{path}: 'handPara' must have shape (3, {NUM_HAND_KEYPOINTS}, frames), "
                           f"got {hand_para.shape}")
    if not np.all(np.isfinite(hand_para)):
        raise DatasetError(f"{path}: 'handPara' has non-finite values")
    return np.transpose(hand_para, (2, 1, 0))


class Stb:
    """STB frames as left-hand `HandSample`s (see the module docstring for layout, frames and the root move).

    Args:
      root: the STB folder (holding `labels/` and `images/<seq>/` or `<seq>/`).
      split: "train" (B2-B6) or "test" (B1); ignored when `sequences` is given.
      sequences: the sequence names to read, in this order.
      camera: "SK" (RealSense colour, default), "BB_left" or "BB_right".
      root_joint: "wrist" (joint 0 extrapolated, the paper's choice) or "palm" (STB's palm centre).
      pixel_offset: added to the projected pixels and K's principal point (see "Pixels").

    Raises:
      DatasetError: a missing folder or label file, an unreadable `.mat`, or a `handPara` of the wrong
        shape or with non-finite values (one line naming the file).
    """

    name = "stb"

    def __init__(self, root, split: str = "train", sequences: Sequence[str] | None = None, camera: str = "SK",
                 root_joint: str = "wrist", pixel_offset: float = 0.5):
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        if camera not in STB_CAMERAS:
            raise ValueError(f"camera must be one of {STB_CAMERAS}, got {camera!r}")
        if root_joint not in ("wrist", "palm"):
            raise ValueError(f"root_joint must be 'wrist' or 'palm', got {root_joint!r}")
        self.root = require_dir(Path(root), "STB dataset")
        self.sequences = tuple(sequences) if sequences is not None else \
            (STB_TRAIN_SEQUENCES if split == "train" else STB_TEST_SEQUENCES)
        if not self.sequences:
            raise ValueError("sequences must name at least one STB sequence")
        self.camera = camera
        self.root_joint = root_joint
        camera_matrix = _CAMERA_MATRIX[camera].copy()
        camera_matrix[:2, 2] += float(pixel_offset)
        self.camera_matrix = camera_matrix.astype(np.float32)
        """(3, 3) K in our corner-origin pixels."""
        labels_dir = require_dir(self.root / "labels", "STB labels")
        self.image_dirs: dict[str, Path] = {}
        frames, points = [], []
        for sequence in self.sequences:
            candidates = (self.root / "images" / sequence, self.root / sequence)
            image_dir = next((c for c in candidates if c.is_dir()), None)
            if image_dir is None:
                raise DatasetError(f"STB sequence {sequence}: no image folder {candidates[0]} or {candidates[1]}")
            self.image_dirs[sequence] = image_dir
            hand_para = _read_hand_para(labels_dir / f"{sequence}_{_LABEL_SUFFIX[camera]}.mat")
            points.append(_labels_to_camera_mm(hand_para, camera) / 1000.0)
            frames.extend((sequence, frame) for frame in range(len(hand_para)))
        stb_points = np.concatenate(points)  # (N, 21, 3) metres, camera frame, STB order
        self.frames: list[tuple[str, int]] = frames
        """Per sample: (sequence, frame number)."""
        self.palm_centres_3d = stb_points[:, STB_PALM].astype(np.float32)
        """(N, 3) STB's palm centre, metres, camera frame (the hand3d protocol's root)."""
        keypoints = stb_points[:, list(STB_TO_OPENPOSE)]
        if root_joint == "wrist":
            keypoints[:, 0] = wrist_from_palm(stb_points[:, STB_PALM], stb_points[:, STB_RING_MCP])
        self._keypoints_3d = keypoints.astype(np.float32)
        self._keypoints_2d = (_project(keypoints, _CAMERA_MATRIX[camera]) + float(pixel_offset)).astype(np.float32)
        self._in_front = keypoints[..., 2] > 0.0

    def __len__(self) -> int:
        return len(self.frames)

    def image_path(self, index: int) -> Path:
        sequence, frame = self.frames[index]
        return self.image_dirs[sequence] / f"{_IMAGE_PREFIX[self.camera]}_{frame}.png"

    def __getitem__(self, index: int) -> HandSample:
        """One frame: the image, and the left hand in OpenPose order (metres, colour/left camera frame)."""
        index = dataset_index(index, len(self), "stb")
        image = read_image_bgr(self.image_path(index))
        height, width = image.shape[:2]
        keypoints_2d = self._keypoints_2d[index]
        visible = self._in_front[index] & (keypoints_2d[:, 0] >= 0) & (keypoints_2d[:, 0] < width) \
            & (keypoints_2d[:, 1] >= 0) & (keypoints_2d[:, 1] < height)
        sequence, frame = self.frames[index]
        return check_hand_sample(HandSample(
            image=image,
            keypoints_2d=keypoints_2d.copy(),
            visible=visible,
            side="left",
            keypoints_3d=self._keypoints_3d[index].copy(),
            camera_matrix=self.camera_matrix.copy(),
            dataset=self.name,
            sample_id=f"{sequence}/{_IMAGE_PREFIX[self.camera]}_{frame}",
        ))
