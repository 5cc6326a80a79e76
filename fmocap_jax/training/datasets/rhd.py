"""RHD, the Rendered Hand Pose Dataset (Zimmermann & Brox 2017), read from its official layout.

Layout (`RHD_published_v2/`, as hand3d's `create_binary_db.py` reads it)::

    <root>/<split>/color/%05d.png            320 x 320 RGB renders (split: "training" 41258, "evaluation" 2728)
    <root>/<split>/mask/%05d.png             segmentation: 0 background, 1 person, 2-17 left hand, 18-33 right hand
    <root>/<split>/anno_<split>.pickle       {sample index (int): {"xyz", "uv_vis", "K"}}

Per index: `xyz` (42, 3) metres in the camera frame (x right, y down, z forward: `uv = K xyz / z`),
`uv_vis` (42, 3) pixel coordinates and a visibility flag (1 visible), `K` (3, 3). Keypoints 0-20 are the
left hand, 21-41 the right, each in RHD order: 0 wrist, then thumb, index, middle, ring, pinky, each
tip -> DIP -> PIP -> MCP (`RHD_TO_OPENPOSE` reorders to ours; `evaluation.metrics.RHD_ORDER` agrees).

**Which hands** (`hands=`):

* `"all"` (training): every hand with at least `min_visible` visible keypoints (flag 1 and inside the
  image), left and right of an image as two samples. Our rule: by default 11 of 21, a majority, so a
  hand that has mostly left the frame or is hidden behind the body is not trained on.
* `"dominant"` (hand3d's evaluation; public RHD preparation scripts by FrankMocap's first author also keep
  one hand per image, from a `hand_side` extracted with hand3d's reader): one hand per image, the one with
  more pixels in the segmentation mask (labels 2-17 left, 18-33 right; a tie goes to the right hand), as
  hand3d's `BinaryDbReader` decides it. Decided when the sample is read (the mask is
  read then), so construction stays cheap.
* `"most_visible"`: one hand per image, the one with more visible keypoints (a tie goes right). Not
  hand3d's rule (see above), but it needs no mask.

**Pixels.** RHD's `uv` are the pinhole projections of `xyz` with `K`, whose principal point is the image
centre (160, 160) of the 320-pixel renders: in our convention (origin at the top-left *corner*) the centre
of a 320-pixel image is at 160, so the renderer's uv are taken to be corner-origin already and
`pixel_offset` defaults to 0. (The principal-point value is from the annotation files as we remember them;
not verified here. Pass `pixel_offset=0.5` if your copy has it at 159.5.) `camera_matrix` gets the same
offset, so it projects `keypoints_3d` onto `keypoints_2d`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...body.skeleton import HAND_ORDER
from ...errors import DatasetError
from ...evaluation.metrics import OPENPOSE_MIDDLE_MCP, OPENPOSE_MIDDLE_PIP, OPENPOSE_WRIST, RHD_ORDER
from ..samples import NUM_HAND_KEYPOINTS, HandSample, check_hand_sample
from .readers import dataset_index, numeric_array, read_image_bgr, read_pickle, require_dir

__all__ = ["HAND_SELECTIONS", "RHD_IMAGE_SIZE", "RHD_SPLITS", "RHD_TO_OPENPOSE", "Rhd", "dominant_side_from_mask"]

RHD_SPLITS = ("training", "evaluation")
RHD_IMAGE_SIZE = 320
"""RHD renders are 320 x 320 pixels."""
HAND_SELECTIONS = ("all", "dominant", "most_visible")

RHD_TO_OPENPOSE: tuple[int, ...] = (0, 4, 3, 2, 1, 8, 7, 6, 5, 12, 11, 10, 9, 16, 15, 14, 13, 20, 19, 18, 17)
"""`ours = rhd[RHD_TO_OPENPOSE]`: OpenPose joint j is RHD joint `RHD_TO_OPENPOSE[j]` (fingers reversed)."""

assert (RHD_TO_OPENPOSE[OPENPOSE_WRIST], RHD_TO_OPENPOSE[OPENPOSE_MIDDLE_MCP], RHD_TO_OPENPOSE[OPENPOSE_MIDDLE_PIP]) \
    == (RHD_ORDER["wrist"], RHD_ORDER["middle_mcp"], RHD_ORDER["middle_pip"])

_SIDE_START = {"left": 0, "right": NUM_HAND_KEYPOINTS}
_LEFT_MASK_LABELS = (2, 17)  # inclusive
_RIGHT_MASK_FIRST = 18


def dominant_side_from_mask(mask: np.ndarray) -> str:
    """hand3d's dominant hand of an RHD image: the side with more mask pixels; ties go to "right".

    Args:
      mask: (H, W) integer segmentation (0 background, 1 person, 2-17 left hand, 18-33 right hand).
    """
    mask = np.asarray(mask)
    left = np.count_nonzero((mask >= _LEFT_MASK_LABELS[0]) & (mask <= _LEFT_MASK_LABELS[1]))
    right = np.count_nonzero(mask >= _RIGHT_MASK_FIRST)
    return "left" if left > right else "right"


def _entry_array(value, shape: tuple[int, ...], path: Path, index, key: str) -> np.ndarray:
    return numeric_array(value, shape, f"{path}: sample {index} key '{key}'")


class Rhd:
    """RHD hands as `HandSample`s (see the module docstring for the layout, hand rules and pixels).

    Args:
      root: the `RHD_published_v2` folder.
      split: "training" or "evaluation".
      hands: "all", "dominant" or "most_visible".
      min_visible: in `hands="all"`, the least number of visible keypoints a hand needs.
      pixel_offset: added to RHD's uv (and K's principal point) to reach our corner-origin pixels.

    Raises:
      DatasetError: a missing folder or annotation file, a corrupt pickle, or an entry of the wrong shape
        or with non-finite values (one line naming the file and the sample).
      UnsafePickleError: the annotation pickle names a global other than numpy's array types.
    """

    name = "rhd"

    def __init__(self, root, split: str = "training", hands: str = "all", min_visible: int = 11,
                 pixel_offset: float = 0.0):
        if split not in RHD_SPLITS:
            raise ValueError(f"split must be one of {RHD_SPLITS}, got {split!r}")
        if hands not in HAND_SELECTIONS:
            raise ValueError(f"hands must be one of {HAND_SELECTIONS}, got {hands!r}")
        self.root = Path(root)
        self.split = split
        self.hands = hands
        self.pixel_offset = float(pixel_offset)
        self.split_dir = require_dir(self.root / split, f"RHD {split} split")
        self.annotation_path = self.split_dir / f"anno_{split}.pickle"
        annotations = read_pickle(self.annotation_path)
        if not isinstance(annotations, dict) or not annotations:
            raise DatasetError(f"{self.annotation_path}: expected a non-empty dict of samples, "
                               f"got {type(annotations).__name__}")
        for index in annotations:
            if not isinstance(index, (int, np.integer)) or index < 0:
                raise DatasetError(f"{self.annotation_path}: sample key {index!r} is not a non-negative int")
        ids, xyz, uv, vis, camera = [], [], [], [], []
        for index in sorted(annotations):
            entry = annotations[index]
            if not isinstance(entry, dict):
                raise DatasetError(f"{self.annotation_path}: sample {index} is a {type(entry).__name__}, "
                                   "expected a dict")
            for key in ("xyz", "uv_vis", "K"):
                if key not in entry:
                    raise DatasetError(f"{self.annotation_path}: sample {index} has no key '{key}'")
            ids.append(int(index))
            xyz.append(_entry_array(entry["xyz"], (2 * NUM_HAND_KEYPOINTS, 3), self.annotation_path, index, "xyz"))
            uv_vis = _entry_array(entry["uv_vis"], (2 * NUM_HAND_KEYPOINTS, 3), self.annotation_path, index,
                                  "uv_vis")
            uv.append(uv_vis[:, :2])
            vis.append(uv_vis[:, 2] == 1)
            camera.append(_entry_array(entry["K"], (3, 3), self.annotation_path, index, "K"))
        self.image_ids = np.asarray(ids, dtype=np.int64)
        """(N,) the annotation indices, ascending (image `color/%05d.png`)."""
        self._xyz = np.stack(xyz).astype(np.float32)
        self._uv = (np.stack(uv) + self.pixel_offset).astype(np.float32)
        self._flag = np.stack(vis)
        self._camera = np.stack(camera).astype(np.float32)
        self._camera[:, 0, 2] += self.pixel_offset
        self._camera[:, 1, 2] += self.pixel_offset
        inside = np.all((self._uv >= 0.0) & (self._uv < RHD_IMAGE_SIZE), axis=-1)
        visible_count = {side: np.count_nonzero((self._flag & inside)[:, start:start + NUM_HAND_KEYPOINTS], axis=1)
                         for side, start in _SIDE_START.items()}
        if hands == "all":
            self.entries = [(row, side) for row in range(len(ids)) for side in HAND_ORDER
                            if visible_count[side][row] >= min_visible]
        elif hands == "most_visible":
            self.entries = [(row, "left" if visible_count["left"][row] > visible_count["right"][row] else "right")
                            for row in range(len(ids))]
        else:
            self.entries = [(row, None) for row in range(len(ids))]
        """Per sample: (row into `image_ids`, side), the side None until read in "dominant" mode."""

    def __len__(self) -> int:
        return len(self.entries)

    def image_path(self, image_id: int) -> Path:
        return self.split_dir / "color" / f"{image_id:05d}.png"

    def mask_path(self, image_id: int) -> Path:
        return self.split_dir / "mask" / f"{image_id:05d}.png"

    def __getitem__(self, index: int) -> HandSample:
        """The sample: RHD's image and one hand, reordered to OpenPose order, metres, our pixels."""
        row, side = self.entries[dataset_index(index, len(self), f"rhd {self.split}")]
        image_id = int(self.image_ids[row])
        if side is None:
            side = dominant_side_from_mask(read_image_bgr(self.mask_path(image_id))[..., 0])
        image = read_image_bgr(self.image_path(image_id))
        order = np.asarray(RHD_TO_OPENPOSE) + _SIDE_START[side]
        keypoints_2d = self._uv[row, order]
        height, width = image.shape[:2]
        inside = (keypoints_2d[:, 0] >= 0) & (keypoints_2d[:, 0] < width) & (keypoints_2d[:, 1] >= 0) \
            & (keypoints_2d[:, 1] < height)
        return check_hand_sample(HandSample(
            image=image,
            keypoints_2d=keypoints_2d.copy(),
            visible=self._flag[row, order] & inside,
            side=side,
            keypoints_3d=self._xyz[row, order].copy(),
            camera_matrix=self._camera[row].copy(),
            dataset=self.name,
            sample_id=f"{self.split}/{image_id:05d}_{side}",
        ))
