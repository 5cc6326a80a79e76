"""HO-3D (Hampali et al., CVPR 2020), v2 and v3 layouts, training split -> `HandSample`s.

Layout (`shreyashampali/ho3d`: `README.md`, `vis_HO3D.py`, `utils/vis_utils.py`, `pred.py`), `root` is the
folder `train/` and `evaluation/` branch off:

    train/<SEQ>/rgb/%04d.png (v2) or %04d.jpg (v3: "all the rgb images are now in 'jpg' format")
    train/<SEQ>/meta/%04d.pkl    a dict per frame: handPose (48,), handBeta (10,), handTrans (3,),
                                 handJoints3D (21, 3), camMat (3, 3), object keys (objRot, objName, ...)
    train.txt                    optional: the frames "SEQ/FRAME" of the split, one a line (`pred.py`
                                 reads `<split>.txt` the same way); without it every meta file is a frame

Facts used (cited from that repository):

* **Coordinates.** Annotations are in OpenGL camera coordinates: "hand is along negative z-axis in a
  right-handed coordinate system with origin at camera optic center" (README); `project_3D_points`
  (`utils/vis_utils.py`) multiplies by `diag(1, -1, -1)` before applying `camMat` (an OpenCV `K`).
  So our frame (x right, y down, z forward) is `X_ours = diag(1, -1, -1) X_gl`, and the MANO wrist
  rotation becomes `R_ours = diag(1, -1, -1) R_gl` (a rotation by pi about x, applied on the left;
  `geometry.camera.UPRIGHT`).
  Units are metres (the zero predictor's mean joint error is reported as 56.87 cm).
* **Joint order** of `handJoints3D`: MANO's 16 joints (wrist, index1-3, middle1-3, pinky1-3, ring1-3,
  thumb1-3) then the tips thumb, index, middle, ring, pinky (`joint_order.png`, commit fba504b; the
  patched MANO `lbs.py` in `setup_mano.py` appends tip vertices 744, 333, 444, 555, 672 "THUMB, INDEX,
  MIDDLE, RING, PINKY"). `vis_HO3D.py`'s `jointsMapManoToSimple = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5,
  6, 18, 10, 11, 12, 19, 7, 8, 9, 20]` reorders it to the thumb-to-pinky order, which is OpenPose's:
  `HO3D_TO_OPENPOSE` below.
* **MANO pose.** `vis_HO3D.forwardKinematics` loads MANO with `flat_hand_mean=True` and the patched
  loader makes `fullpose` a free array set to `handPose` directly, so **`handPose` is absolute** (zero =
  flat hand): `flat_hand_mean=True` is the default here.
* **Unannotated frames.** Some frames' meta hold None for the annotations (`vis_HO3D.py`: "does not have
  annotations"); third-party loaders report NaN camera matrices in some frames (not confirmed in the
  official scripts). Such frames are not an error: they are listed in `skipped` with the reason, and
  left out. A frame without `handPose` keeps its joints, with `hand_pose` and `global_orient` None.
* Right hands only: "The HO-3D dataset contains sequences of right hand interacting with an object"
  (README). Only the training split has the 21 joints (the evaluation split's meta holds the root
  joint and a box), so only `split="train"` is read.
* The 2D keypoints are the projection of the 3D joints with `camMat`, +0.5 px to our corner origin
  (`freihand.project_to_pixels`).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from ...errors import DatasetError
from ...geometry.camera import UPRIGHT
from ..samples import NUM_HAND_KEYPOINTS, HandSample
from . import readers
from .freihand import project_to_pixels, visible_in_image
from .mano import MANO_POSE_SIZE, mano_pose_to_hand_pose

__all__ = ["HO3D_SPLITS", "HO3D_TO_OPENPOSE", "Ho3d", "SkippedFrame", "opengl_to_opencv_rotation"]

HO3D_SPLITS = ("train",)
HO3D_TO_OPENPOSE: tuple[int, ...] = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
"""`ours = handJoints3D[HO3D_TO_OPENPOSE]`: HO-3D's (MANO + tips) joint order -> OpenPose hand order."""
_IMAGE_EXTENSIONS = (".jpg", ".png")  # v3, v2


class SkippedFrame(NamedTuple):
    """A frame left out at construction."""

    sample_id: str
    """`SEQ/FRAME`."""
    reason: str
    """Why, e.g. "handJoints3D is None"."""


def opengl_to_opencv_rotation(axis_angle_gl: np.ndarray) -> np.ndarray:
    """Axis-angle rotations from HO-3D's OpenGL camera frame to ours: `R_ours = diag(1,-1,-1) R_gl`.

    Args:
      axis_angle_gl: (..., 3) radians, rotating the MANO rest hand into the OpenGL camera frame.
    Returns:
      (..., 3) float64 radians, the same rotation followed by the change of axes (our camera frame).
    """
    vectors = np.asarray(axis_angle_gl, dtype=np.float64)
    matrices = UPRIGHT @ Rotation.from_rotvec(vectors.reshape(-1, 3)).as_matrix()
    return Rotation.from_matrix(matrices).as_rotvec().reshape(vectors.shape)


def _meta_array(meta: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray | None:
    """`meta[key]` as float64 of `shape`; None if the key is missing or None.

    Raises:
      DatasetError: present but not a numeric array of that shape.
    """
    value = meta.get(key)
    return None if value is None else readers.numeric_array(value, shape, f"{path}: {key}", finite=False)


def _read_frame_list(path: Path) -> list[tuple[str, str]]:
    """`(sequence, frame)` pairs from a split file of `SEQ/FRAME` lines (blank lines ignored)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise DatasetError(f"{path}: cannot read the frame list ({type(error).__name__}: {error})") from None
    frames = []
    for number, line in enumerate(lines, start=1):
        line = line.strip()
        if not line:
            continue
        parts = line.split("/")
        if len(parts) != 2 or not all(parts):
            raise DatasetError(f"{path}:{number}: expected 'SEQUENCE/FRAME', got {line!r}")
        frames.append((parts[0], parts[1]))
    return frames


class Ho3d:
    """HO-3D's training frames as `HandSample`s (right hands; module docstring).

    Annotations (every frame's meta pickle, through the restricted unpickler) are read once here,
    images on `__getitem__`.

    Args:
      root: the HO-3D folder (v2 or v3) holding `train/`.
      split: "train".
      use_split_file: read the frames from `<root>/train.txt` when it exists (the official list of
        annotated frames); otherwise, or when False, every `train/*/meta/*.pkl`, sequences and frames
        in sorted order.
      flat_hand_mean: True (HO-3D's convention) if `handPose` is absolute; False if it were relative to
        MANO's mean, which then needs `mano_hands_mean` ((45,) radians), else `hand_pose` is None.

    Attributes:
      name: "ho3d".
      sequences: (len,) per-sample sequence names (split by these, `splits.split_by_group`).
      frame_ids: (len,) per-sample `(sequence, frame)`.
      skipped: frames left out for lack of hand annotations, as `SkippedFrame(sample_id, reason)`.
    Raises:
      DatasetError: a missing folder or listed meta file, a corrupt pickle, a meta that is not a dict
        or holds a mis-shaped annotation (one line naming the file).
      UnsafePickleError: a meta pickle naming a global other than numpy array types.
      ValueError: a bad `split` or `mano_hands_mean` argument.
    """

    name = "ho3d"

    def __init__(self, root: str | Path, split: str = "train", *, use_split_file: bool = True,
                 flat_hand_mean: bool = True, mano_hands_mean=None):
        if split not in HO3D_SPLITS:
            raise ValueError(f"HO-3D split must be one of {HO3D_SPLITS} (the evaluation split has no 21-joint "
                             f"annotations), got {split!r}")
        self.root = readers.require_dir(Path(root), "HO-3D root")
        self.split = split
        self.split_dir = readers.require_dir(self.root / split, f"HO-3D {split} split")
        if not flat_hand_mean and mano_hands_mean is not None:
            mano_pose_to_hand_pose(np.zeros(45), flat_hand_mean=False, mano_hands_mean=mano_hands_mean)

        split_file = self.root / f"{split}.txt"
        frames = _read_frame_list(split_file) if use_split_file and split_file.is_file() else self._scan_frames()

        self.skipped: list[SkippedFrame] = []
        kept, joints, cameras, poses = [], [], [], []
        for sequence, frame in frames:
            sample_id = f"{sequence}/{frame}"
            path = self.split_dir / sequence / "meta" / f"{frame}.pkl"
            meta = readers.read_pickle(path)
            if not isinstance(meta, dict):
                raise DatasetError(f"{path}: expected a dict of annotations, got a {type(meta).__name__}")
            hand_joints = _meta_array(meta, "handJoints3D", (NUM_HAND_KEYPOINTS, 3), path)
            camera = _meta_array(meta, "camMat", (3, 3), path)
            pose = _meta_array(meta, "handPose", (MANO_POSE_SIZE,), path)
            reason = None
            for key, value in (("handJoints3D", hand_joints), ("camMat", camera), ("handPose", pose)):
                if value is None and key != "handPose":
                    reason = f"{key} is missing or None"
                elif value is not None and not np.all(np.isfinite(value)):
                    reason = f"{key} has non-finite values"
                if reason:
                    break
            if reason:
                self.skipped.append(SkippedFrame(sample_id, reason))
                continue
            kept.append((sequence, frame))
            joints.append(hand_joints)
            cameras.append(camera)
            poses.append(np.full(MANO_POSE_SIZE, np.nan) if pose is None else pose)

        self.frame_ids: list[tuple[str, str]] = kept
        self.sequences: list[str] = [sequence for sequence, _ in kept]
        count = len(kept)
        joints_gl = np.reshape(joints, (count, NUM_HAND_KEYPOINTS, 3))
        self._keypoints_3d = (joints_gl @ UPRIGHT.T)[:, list(HO3D_TO_OPENPOSE)]
        self._camera_matrices = np.reshape(cameras, (count, 3, 3))
        poses = np.reshape(poses, (count, MANO_POSE_SIZE))
        self._has_pose = np.isfinite(poses).all(axis=1)
        finite_poses = np.where(self._has_pose[:, None], poses, 0.0)
        self._global_orient = opengl_to_opencv_rotation(finite_poses[:, :3])
        self._hand_pose = None
        if flat_hand_mean or mano_hands_mean is not None:
            self._hand_pose = mano_pose_to_hand_pose(finite_poses, flat_hand_mean=flat_hand_mean,
                                                     mano_hands_mean=mano_hands_mean)

    def _scan_frames(self) -> list[tuple[str, str]]:
        sequence_dirs = sorted(d for d in self.split_dir.iterdir() if d.is_dir())
        if not sequence_dirs:
            raise DatasetError(f"{self.split_dir}: no sequence folders")
        frames = []
        for sequence_dir in sequence_dirs:
            meta_dir = readers.require_dir(sequence_dir / "meta", f"HO-3D sequence {sequence_dir.name} annotations")
            frames.extend((sequence_dir.name, path.stem) for path in sorted(meta_dir.glob("*.pkl")))
        return frames

    def __len__(self) -> int:
        return len(self.frame_ids)

    def image_path(self, index: int) -> Path:
        """`train/<SEQ>/rgb/<FRAME>.jpg` (v3) if it exists, else `.png` (v2).

        Raises:
          DatasetError: neither exists.
        """
        sequence, frame = self.frame_ids[index]
        rgb_dir = self.split_dir / sequence / "rgb"
        for extension in _IMAGE_EXTENSIONS:
            path = rgb_dir / f"{frame}{extension}"
            if path.is_file():
                return path
        raise DatasetError(f"image: no such file {rgb_dir / frame}.jpg or .png")

    def __getitem__(self, index: int) -> HandSample:
        index = readers.dataset_index(index, len(self), f"HO-3D {self.split}")
        image = readers.read_image_bgr(self.image_path(index))
        keypoints_3d = self._keypoints_3d[index]
        camera_matrix = self._camera_matrices[index]
        keypoints_2d = project_to_pixels(keypoints_3d, camera_matrix)
        has_pose = bool(self._has_pose[index])
        f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
        return HandSample(
            image=image,
            keypoints_2d=f32(keypoints_2d),
            visible=visible_in_image(keypoints_2d, image.shape),
            side="right",
            keypoints_3d=f32(keypoints_3d),
            hand_pose=f32(self._hand_pose[index]) if has_pose and self._hand_pose is not None else None,
            global_orient=f32(self._global_orient[index]) if has_pose else None,
            camera_matrix=f32(camera_matrix),
            dataset=self.name,
            sample_id="/".join(self.frame_ids[index]),
        )
