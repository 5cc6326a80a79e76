"""MPII+NZSL, CMU's "Hands with Manual Keypoint Annotations" (Simon et al. 2017), read from its official layout.

Layout (`hand_labels.zip` from the CMU Panoptic hand database)::

    <root>/hand_labels/manual_train/<name>.jpg + <name>.json     1912 hands (MPII images)
    <root>/hand_labels/manual_test/<name>.jpg  + <name>.json     846 hands (MPII and NZSL images)

(`<root>` may also be the `hand_labels` folder itself). Each JSON holds `hand_pts`: 21 `[x, y, visible]` in
**OpenPose hand order** (MTC's `tsimon_to_main` maps this set exactly as it maps Panoptic's OpenPose-order
hands), and `is_left` (1 / true for a left hand). One hand per file; 2D only: no 3D, no camera.

The paper only evaluates on it (2D PCK / AUC over 0-30 px in the original image, no alignment;
`evaluation.metrics.hand_benchmark_2d`), never trains on it. `visible` is the file's flag and the point
lying inside the image; invisible points keep the coordinates the file gives (often zeros).

**Pixels.** The labels are image coordinates with pixel centres at integers (as OpenPose's tools use; an
assumption, the dataset does not say), so `pixel_offset` = 0.5 is added to reach our corner origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import DatasetError
from ..samples import NUM_HAND_KEYPOINTS, HandSample, check_hand_sample
from .readers import dataset_index, numeric_array, read_image_bgr, read_json, require_dir

__all__ = ["MPII_NZSL_SPLITS", "MpiiNzsl"]

MPII_NZSL_SPLITS = ("manual_train", "manual_test")


class MpiiNzsl:
    """MPII+NZSL hands as 2D-only `HandSample`s (see the module docstring).

    Args:
      root: the folder holding `hand_labels/` (or `hand_labels/` itself).
      split: "manual_train" or "manual_test".
      pixel_offset: added to the labels to reach our corner-origin pixels.

    Raises:
      DatasetError: a missing folder, a folder without annotations, or a JSON file that is unreadable,
        lacks `hand_pts` / `is_left`, or holds the wrong shape or non-finite values (one line naming it).
    """

    name = "mpii_nzsl"

    def __init__(self, root, split: str = "manual_test", pixel_offset: float = 0.5):
        if split not in MPII_NZSL_SPLITS:
            raise ValueError(f"split must be one of {MPII_NZSL_SPLITS}, got {split!r}")
        root = Path(root)
        base = root / "hand_labels" if (root / "hand_labels").is_dir() else root
        self.split = split
        self.split_dir = require_dir(base / split, f"MPII+NZSL {split}")
        self.annotation_paths = sorted(self.split_dir.glob("*.json"))
        """Per sample: its JSON file (the image is the same name with `.jpg`)."""
        if not self.annotation_paths:
            raise DatasetError(f"{self.split_dir}: no *.json annotation files")
        keypoints, flags, sides = [], [], []
        for path in self.annotation_paths:
            contents = read_json(path)
            if not isinstance(contents, dict) or "hand_pts" not in contents or "is_left" not in contents:
                raise DatasetError(f"{path}: expected a JSON object with 'hand_pts' and 'is_left'")
            points = numeric_array(contents["hand_pts"], (NUM_HAND_KEYPOINTS, 3), f"{path}: 'hand_pts'")
            if contents["is_left"] not in (0, 1, True, False):
                raise DatasetError(f"{path}: 'is_left' must be 0 or 1, got {contents['is_left']!r}")
            keypoints.append(points[:, :2] + float(pixel_offset))
            flags.append(points[:, 2] == 1)
            sides.append("left" if contents["is_left"] else "right")
        self._keypoints_2d = np.asarray(keypoints, np.float32)
        self._flags = np.asarray(flags, bool)
        self.sides: list[str] = sides
        """Per sample: "left" or "right"."""

    def __len__(self) -> int:
        return len(self.annotation_paths)

    def image_path(self, index: int) -> Path:
        return self.annotation_paths[index].with_suffix(".jpg")

    def __getitem__(self, index: int) -> HandSample:
        """One hand: its image and the 21 labelled points (OpenPose order, our pixels)."""
        index = dataset_index(index, len(self), f"mpii_nzsl {self.split}")
        image = read_image_bgr(self.image_path(index))
        height, width = image.shape[:2]
        keypoints_2d = self._keypoints_2d[index]
        inside = (keypoints_2d[:, 0] >= 0) & (keypoints_2d[:, 0] < width) & (keypoints_2d[:, 1] >= 0) \
            & (keypoints_2d[:, 1] < height)
        return check_hand_sample(HandSample(
            image=image,
            keypoints_2d=keypoints_2d.copy(),
            visible=self._flags[index] & inside,
            side=self.sides[index],
            dataset=self.name,
            sample_id=f"{self.split}/{self.annotation_paths[index].stem}",
        ))
