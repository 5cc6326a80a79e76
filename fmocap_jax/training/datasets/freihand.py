"""FreiHAND (Zimmermann et al., ICCV 2019) in its official v2 layout -> `HandSample`s.

Layout (`lmb-freiburg/freihand`: `README.md`, `utils/fh_utils.py`, `utils/model.py`, `eval.py`), `root` is
the folder the `training/` and `evaluation/` folders branch off:

    training/rgb/%08d.jpg      130240 images: 4 versions of each of the 32560 annotated samples
    training_K.json            [N][3][3]   camera intrinsics, pixels
    training_xyz.json          [N][21][3]  3D keypoints, metres, camera frame
    training_mano.json         [N][1][61]  MANO: pose 48, shape 10, root uv 2, scale 1
    training_verts.json        [N][778][3] MANO vertices (not read: `HandSample` carries no mesh)
    evaluation/rgb/%08d.jpg    3960 images, one version
    evaluation_K.json, evaluation_xyz.json, evaluation_mano.json (the evaluation annotations released
    with v2; `evaluation_mano.json` is optional here), evaluation_verts.json, evaluation_scale.json

Facts used:

* **Versions.** `fh_utils.sample_version`: image `idx + N * v` is version `v` of annotation `idx`, with
  versions 0 "gs" (green screen), 1 "hom" (homogenized), 2 "sample", 3 "auto" (colourised backgrounds);
  so the annotation of image `i` is `i % N`. The evaluation split has version 0 only.
* **Joint order.** FreiHAND's 21 keypoints are wrist, thumb1-3 + tip, index, middle, ring, pinky
  (`fh_utils.plot_hand`'s bones 0-1-2-3-4, 0-5-..., and `mano_utils.get_keypoints_from_mesh_ch`, which
  maps MANO's thumb to 1-3 and tips 4, 8, 12, 16, 20): already OpenPose hand order, no reordering.
* **Frame and units.** `xyz` is in the camera frame of an OpenCV pinhole camera (`uv = K xyz / z`,
  `fh_utils.projectPoints`; z > 0 forward, y down), in metres (the zero predictor's error is reported
  as 70.79 cm). Our camera frame is the same, so 3D passes unchanged.
* **2D keypoints** are not stored; they are the projection `K xyz / z`. FreiHAND draws them over the
  image with matplotlib's `imshow` (`view_samples.py`), whose pixel *centres* sit at integer
  coordinates (OpenCV's convention too), so we shift by +0.5 px to our corner origin
  (`project_to_pixels`).
* **MANO pose** (`utils/model.py`: `split_theta`, `HandModel(use_mean_pose=True)` ->
  `load_model(..., flat_hand_mean=not use_mean_pose)`): the 45 finger entries are **offsets from
  MANO's mean hand** (`flat_hand_mean=False`), the first 3 the global (wrist) rotation in the camera
  frame. Making them absolute needs MANO's `hands_mean` (`MANO_RIGHT.pkl`, licensed, not here): pass
  it as `mano_hands_mean`; without it `hand_pose` is None (`global_orient` is still given). Right
  hands only (FreiHAND has no left hands).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ...errors import DatasetError
from ..samples import NUM_HAND_KEYPOINTS, HandSample
from . import readers
from .mano import MANO_POSE_SIZE, mano_pose_to_hand_pose

__all__ = ["FREIHAND_SPLITS", "FREIHAND_VERSION_NAMES", "FreiHand", "project_to_pixels", "visible_in_image"]

FREIHAND_SPLITS = ("training", "evaluation")
FREIHAND_VERSION_NAMES = ("gs", "hom", "sample", "auto")
"""The 4 image versions of a training sample, in file order (`fh_utils.sample_version`)."""
_MANO_VECTOR_SIZE = 61  # pose 48, shape 10, root uv 2, scale 1


def project_to_pixels(points_3d: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """Pinhole projection into our corner-origin pixels: `(K X)[:2] / (K X)[2] + 0.5`.

    Args:
      points_3d: (N, 3) camera frame (x right, y down, z forward), any length unit.
      camera_matrix: (3, 3) intrinsics `K` in OpenCV's convention (pixel centres at integers).
    Returns:
      (N, 2) float64 pixels, origin at the top-left corner of the top-left pixel; NaN for points with
      z <= 0 (behind the camera: no projection).
    """
    points = np.asarray(points_3d, dtype=np.float64)
    homogeneous = points @ np.asarray(camera_matrix, dtype=np.float64).T
    depth = homogeneous[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = homogeneous[:, :2] / depth + 0.5
    return np.where(points[:, 2:3] > 0, pixels, np.nan)


def visible_in_image(keypoints_2d: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
    """(N,) bool: the (N, 2) corner-origin pixel lies inside the `(H, W, ...)` image, [0, W) x [0, H)."""
    height, width = image_shape[:2]
    x, y = keypoints_2d[:, 0], keypoints_2d[:, 1]
    with np.errstate(invalid="ignore"):
        return np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x < width) & (y >= 0) & (y < height)


def _json_array(path: Path, entry_shapes: Sequence[tuple[int, ...]], what: str) -> np.ndarray:
    """A JSON list of N equal-shaped numeric entries as (N, *shape) float64, checked.

    Raises:
      DatasetError: missing or corrupt file, entries of another shape, or non-finite values.
    """
    data = readers.read_json(path)
    if not isinstance(data, list):
        raise DatasetError(f"{path}: expected a JSON list of {what}, got a {type(data).__name__}")
    try:
        array = np.asarray(data, dtype=np.float64)
    except (ValueError, TypeError):
        raise DatasetError(f"{path}: {what} entries are not numeric arrays of one shape") from None
    if array.shape[1:] not in entry_shapes:
        expected = " or ".join(str(("N", *s)) for s in entry_shapes)
        raise DatasetError(f"{path}: {what} must have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = int(np.flatnonzero(~np.isfinite(array.reshape(len(array), -1)).all(axis=1))[0])
        raise DatasetError(f"{path}: {what} entry {bad} has non-finite values")
    return array.reshape((len(data), *entry_shapes[0]))


class FreiHand:
    """FreiHAND's training or evaluation set as `HandSample`s (right hands; module docstring).

    Sample `i` is version `versions[i // N]` of annotation `i % N` (N annotations), image
    `<split>/rgb/%08d.jpg` numbered `annotation + N * version`. Annotations are read once here, images
    on `__getitem__`.

    Args:
      root: the FreiHAND folder (holding `training/`, `evaluation/` and the `*.json` files).
      split: "training" or "evaluation".
      versions: which image versions (0 gs, 1 hom, 2 sample, 3 auto) to yield; None = all the split has
        ((0, 1, 2, 3) for training, (0,) for evaluation).
      mano_hands_mean: (45,) MANO's right `hands_mean` (radians), to make FreiHAND's relative finger
        poses absolute; None leaves `hand_pose` None.
      flat_hand_mean: set True only for a re-export whose MANO poses are absolute (FreiHAND's own are
        relative, `False`).

    Attributes:
      name: "freihand".
      num_annotations: N.
      annotation_ids: (len,) int64 annotation index of each sample (split by these, `splits.py`).
      image_ids: (len,) int64 image number of each sample.
    Raises:
      DatasetError: a missing folder or annotation file, a corrupt file, mismatched lengths, wrong
        shapes or non-finite values (one line naming the file).
      ValueError: a bad `split`, `versions` or `mano_hands_mean` argument.
    """

    name = "freihand"

    def __init__(self, root: str | Path, split: str = "training", *, versions: Sequence[int] | None = None,
                 mano_hands_mean=None, flat_hand_mean: bool = False):
        if split not in FREIHAND_SPLITS:
            raise ValueError(f"FreiHAND split must be one of {FREIHAND_SPLITS}, got {split!r}")
        available = tuple(range(len(FREIHAND_VERSION_NAMES))) if split == "training" else (0,)
        versions = available if versions is None else tuple(versions)
        if not versions or len(set(versions)) != len(versions) or not set(versions) <= set(available):
            raise ValueError(f"FreiHAND {split} versions must be distinct values of {available}, got {versions!r}")
        self.root = readers.require_dir(Path(root), "FreiHAND root")
        self.split = split
        self.versions = versions
        self.image_dir = readers.require_dir(self.root / split / "rgb", f"FreiHAND {split} images")

        k_path, xyz_path = self.root / f"{split}_K.json", self.root / f"{split}_xyz.json"
        mano_path = self.root / f"{split}_mano.json"
        camera_matrices = _json_array(k_path, [(3, 3)], "camera matrices")
        keypoints_3d = _json_array(xyz_path, [(NUM_HAND_KEYPOINTS, 3)], "3D keypoints")
        mano = None
        if split == "training" or mano_path.is_file():
            mano = _json_array(mano_path, [(_MANO_VECTOR_SIZE,), (1, _MANO_VECTOR_SIZE)], "MANO parameters")
        lengths = {k_path: len(camera_matrices), xyz_path: len(keypoints_3d)}
        if mano is not None:
            lengths[mano_path] = len(mano)
        if len(set(lengths.values())) != 1:
            listed = ", ".join(f"{path.name} {count}" for path, count in lengths.items())
            raise DatasetError(f"{self.root}: FreiHAND {split} annotation files differ in length ({listed})")

        self.num_annotations = len(camera_matrices)
        self._camera_matrices = camera_matrices
        self._keypoints_3d = keypoints_3d
        self._global_orient = None if mano is None else mano[:, :3].copy()
        self._hand_pose = None
        if mano is not None and (flat_hand_mean or mano_hands_mean is not None):
            self._hand_pose = mano_pose_to_hand_pose(mano[:, :MANO_POSE_SIZE], flat_hand_mean=flat_hand_mean,
                                                     mano_hands_mean=mano_hands_mean)
        elif mano_hands_mean is not None:  # no MANO file (evaluation): still check the argument
            mano_pose_to_hand_pose(np.zeros(45), flat_hand_mean=False, mano_hands_mean=mano_hands_mean)

        n = self.num_annotations
        self.annotation_ids = np.tile(np.arange(n, dtype=np.int64), len(versions))
        self.image_ids = np.repeat(np.asarray(versions, np.int64) * n, n) + self.annotation_ids

    def __len__(self) -> int:
        return len(self.annotation_ids)

    def image_path(self, index: int) -> Path:
        """`<root>/<split>/rgb/%08d.jpg` of sample `index`."""
        return self.image_dir / f"{int(self.image_ids[index]):08d}.jpg"

    def __getitem__(self, index: int) -> HandSample:
        index = readers.dataset_index(index, len(self), f"FreiHAND {self.split}")
        annotation = int(self.annotation_ids[index])
        image = readers.read_image_bgr(self.image_path(index))
        keypoints_3d = self._keypoints_3d[annotation]
        camera_matrix = self._camera_matrices[annotation]
        keypoints_2d = project_to_pixels(keypoints_3d, camera_matrix)
        f32 = lambda a: None if a is None else np.asarray(a, np.float32)  # noqa: E731
        return HandSample(
            image=image,
            keypoints_2d=f32(keypoints_2d),
            visible=visible_in_image(keypoints_2d, image.shape),
            side="right",
            keypoints_3d=f32(keypoints_3d),
            hand_pose=None if self._hand_pose is None else f32(self._hand_pose[annotation]),
            global_orient=None if self._global_orient is None else f32(self._global_orient[annotation]),
            camera_matrix=f32(camera_matrix),
            dataset=self.name,
            sample_id=f"{self.split}/{int(self.image_ids[index]):08d}",
        )
