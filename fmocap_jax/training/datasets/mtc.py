"""MTC, the Monocular Total Capture hand data (Xiang et al. 2019; CMU Panoptic Studio), as the paper trains on it.

**Layout** (what we could verify; see "Verified / assumed" below)::

    <root>/annotation/annotation.pkl      {"training_data": [person, ...], "testing_data": [person, ...]}
    <root>/annotation/camera_data.pkl     {seqName: {camIdx: {"K", "R", "t", "distCoef", ...}}}
    <root>/hdImgs/<seqName>/<frame_str>/00_<camIdx:02d>_<frame_str>.jpg     HD frames (1920 x 1080)

(the two pickles are also looked for directly in `<root>/`). A `person` is a dict with `seqName`,
`frame_str`, `id`, `body`, and, for each hand that is valid in that frame, `left_hand` / `right_hand`:
`{"landmarks": 63 floats, "2D": {camIdx: {"insideImg": 21 flags, "occluded": 21 flags, "overlap": bool}}}`.
The landmarks are the hand's 21 joints in the Panoptic world frame, **centimetres**, in **OpenPose hand
order** (MTC's `keypoint_conversion.a4_to_main` reverses each finger to reach hand3d's order, so Panoptic's
own order is wrist, then each finger base -> tip). A camera maps world to camera with `x = R X + t`
(`t` (3, 1), centimetres), then OpenCV's lens distortion `distCoef = (k1, k2, p1, p2, k3)` and `K`
(`project_panoptic`).

**One sample per (person, hand, camera view)** that passes the paper's filter ("we filter out erroneous
samples where hands are not visible or too small"), made concrete as MTC's own hand reader does
(`DomeReader`, hand mode) plus a size rule:

* visible: all 21 keypoints `insideImg` (`require_all_inside`), at most `max_occluded` self-occluded ones
  (0, MTC's rule: skip a view if any is occluded), not `overlap`ping another hand (`skip_overlap`), every
  joint in front of the camera;
* not too small: the projected keypoints' bounding box has a longer side of at least `min_hand_px` pixels
  (our choice of default, 40 px: about the hand3d crop's minimum of 50 px, less the crop margin);
* optionally a manual-check file (`hand_check_file`, MTC's `a4_hands_annotated.txt`: lines
  `seqName frame_str left|righ True|False`) whose `False` hands are dropped; unlisted hands are kept.

Why each view was dropped is counted in `skipped`.

**Frames and pixels.** `keypoints_3d` = `(R X + t) / 100`: metres, that camera's frame (x right, y down, z
forward). `keypoints_2d` = the distorted projection (the HD frames are not undistorted) plus
`pixel_offset` (0.5: Panoptic's calibration is OpenCV's, pixel centres at integers). `camera_matrix` is K
with the same offset: the pinhole part only, so `K X` differs from `keypoints_2d` by the lens
distortion.

**Verified / assumed.** Verified from public code: the pickle structure and keys above, the image path
pattern, `R X + t` and the distortion model (MTC's `collect_a4.py`, `DomeReader.py`; public MTC
preparation scripts by FrankMocap's first author, which read `annotation/annotation.pkl`,
`annotation/camera_data.pkl` and `hdImgs/...` and project with distortion), the hand joint order
(`a4_to_main`), the view filter (`DomeReader`), and the training / testing split (`testing_data` =
sequences `171204_pose5`, `171204_pose6` in `collect_a4.py`). Assumed: centimetres (Panoptic's unit
for all its 3D keypoints and calibrations; not restated in the MTC code we read), the pixel-centre
convention, and the 40 px default. Panoptic's Python toolbox computes the tangential distortion with
`x^2 y^2` where OpenCV has `x y`; we use OpenCV's (the two differ only in the small tangential terms;
we did not measure by how much on real calibrations).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ...errors import DatasetError
from ..samples import NUM_HAND_KEYPOINTS, HandSample, check_hand_sample
from .readers import dataset_index, read_image_bgr, read_pickle, require_dir, require_file

__all__ = ["MTC_SPLITS", "Mtc", "MtcView", "PanopticCamera", "project_panoptic", "read_hand_check_file"]

MTC_SPLITS = ("training", "testing")
_HANDS = {"left": "left_hand", "right": "right_hand"}


class PanopticCamera(NamedTuple):
    """One Panoptic HD camera (world -> camera `x = R X + t`, centimetres; pixels, centres at integers)."""

    K: np.ndarray
    """(3, 3) intrinsics."""
    R: np.ndarray
    """(3, 3) world -> camera rotation."""
    t: np.ndarray
    """(3,) translation, centimetres."""
    dist_coef: np.ndarray
    """(5,) OpenCV distortion `(k1, k2, p1, p2, k3)`."""


class MtcView(NamedTuple):
    """One kept sample: a hand of a person seen by one camera."""

    sequence: str
    frame: str
    camera: int
    person: int
    side: str


def project_panoptic(points_world_cm, camera: PanopticCamera) -> tuple[np.ndarray, np.ndarray]:
    """World points into one camera: its frame (cm) and OpenCV-distorted pixels (centres at integers).

    Args:
      points_world_cm: (N, 3) Panoptic world frame, centimetres.
      camera: the camera.
    Returns:
      points_camera_cm: (N, 3) `R X + t`, centimetres, x right, y down, z forward.
      pixels: (N, 2) `K (distort(x / z, y / z))`, the camera's own pixel convention.
    """
    points_camera = np.asarray(points_world_cm, dtype=np.float64) @ camera.R.T + camera.t[None, :]
    x = points_camera[:, 0] / points_camera[:, 2]
    y = points_camera[:, 1] / points_camera[:, 2]
    k1, k2, p1, p2, k3 = camera.dist_coef
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    homogeneous = np.stack([xd, yd, np.ones_like(xd)], axis=1) @ camera.K.T
    return points_camera, homogeneous[:, :2] / homogeneous[:, 2:3]


def read_hand_check_file(path) -> dict[tuple[str, str, str], bool]:
    """MTC's manual hand check (`a4_hands_annotated.txt`): `(seqName, frame_str, side) -> is correct`.

    Each line is `seqName frame_str side flag`; side `left`, `right` or MTC's `righ`; flag `True`/`False`
    (or `1`/`0`). Returns sides as "left" / "right".
    """
    path = require_file(Path(path), "MTC hand check file")
    checks = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not readable text ({exc.__class__.__name__}: {exc})") from None
    for number, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields:
            continue
        side = {"left": "left", "right": "right", "righ": "right"}.get(fields[2]) if len(fields) == 4 else None
        flag = {"true": True, "1": True, "false": False, "0": False}.get(fields[3].lower()) if side else None
        if flag is None:
            raise DatasetError(f"{path}: line {number} is not 'seqName frame_str left|right True|False': {line!r}")
        checks[(fields[0], fields[1], side)] = flag
    return checks


def _find_file(root: Path, given, name: str, what: str) -> Path:
    if given is not None:
        return require_file(Path(given), what)
    candidates = (root / "annotation" / name, root / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise DatasetError(f"{what}: no such file {candidates[0]} (nor {candidates[1]})")


def _flags(value, path: Path, where: str, key: str) -> np.ndarray:
    try:
        flags = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: {where} '{key}' is not a list of flags") from None
    if flags.shape != (NUM_HAND_KEYPOINTS,) or not np.all(np.isfinite(flags)):
        raise DatasetError(f"{path}: {where} '{key}' must hold {NUM_HAND_KEYPOINTS} flags, got shape {flags.shape}")
    return flags != 0


class Mtc:
    """MTC hand samples (see the module docstring for layout, the filter, frames and what was verified).

    Args:
      root: the MTC data folder (holding `annotation/` and `hdImgs/`).
      split: "training" or "testing".
      min_hand_px: the least longer side of the projected keypoints' box, pixels.
      max_occluded: the most self-occluded keypoints a view may have.
      require_all_inside: keep only views whose 21 keypoints are all inside the image.
      skip_overlap: drop views where the hand overlaps another hand.
      hand_check_file: optional MTC manual-check file (see `read_hand_check_file`).
      annotation_file, calibration_file: explicit paths instead of the layout's.
      pixel_offset: added to Panoptic's pixels (and K's principal point) to reach our corner origin.

    Raises:
      DatasetError: missing or corrupt files, missing keys, wrong shapes or non-finite values (one line naming
        the file and the entry).
      UnsafePickleError: a pickle names a global other than numpy's array types.
    """

    name = "mtc"

    def __init__(self, root, split: str = "training", min_hand_px: float = 40.0, max_occluded: int = 0,
                 require_all_inside: bool = True, skip_overlap: bool = True, hand_check_file=None,
                 annotation_file=None, calibration_file=None, pixel_offset: float = 0.5):
        if split not in MTC_SPLITS:
            raise ValueError(f"split must be one of {MTC_SPLITS}, got {split!r}")
        self.root = require_dir(Path(root), "MTC dataset")
        self.split = split
        self.pixel_offset = float(pixel_offset)
        self.annotation_path = _find_file(self.root, annotation_file, "annotation.pkl", "MTC annotation")
        self.calibration_path = _find_file(self.root, calibration_file, "camera_data.pkl", "MTC calibration")
        annotations = read_pickle(self.annotation_path)
        key = f"{split}_data"
        if not isinstance(annotations, dict) or key not in annotations:
            raise DatasetError(f"{self.annotation_path}: expected a dict with key '{key}'")
        persons = annotations[key]
        if not isinstance(persons, (list, tuple)):
            raise DatasetError(f"{self.annotation_path}: '{key}' is a {type(persons).__name__}, expected a list")
        self._calibration = read_pickle(self.calibration_path)
        if not isinstance(self._calibration, dict):
            raise DatasetError(f"{self.calibration_path}: expected a dict {{seqName: {{camIdx: calibration}}}}")
        self._cameras: dict[tuple[str, int], PanopticCamera] = {}
        checks = read_hand_check_file(hand_check_file) if hand_check_file is not None else {}

        self.views: list[MtcView] = []
        """Per sample: which sequence, frame, camera, person and hand."""
        self.skipped: Counter[str] = Counter()
        """Why views were dropped: reason -> number of (person, hand, camera) views."""
        keypoints_3d, keypoints_2d, visible = [], [], []
        for number, person in enumerate(persons):
            where = f"{key}[{number}]"
            if not isinstance(person, dict) or not isinstance(person.get("seqName"), str) \
                    or not isinstance(person.get("frame_str"), str):
                raise DatasetError(f"{self.annotation_path}: {where} is not a dict with 'seqName' and 'frame_str'")
            sequence, frame = person["seqName"], person["frame_str"]
            person_id = person.get("id", 0)
            if not isinstance(person_id, (int, np.integer)):
                raise DatasetError(f"{self.annotation_path}: {where} 'id' is {person_id!r}, expected an int")
            for side, hand_key in _HANDS.items():
                if hand_key not in person:
                    continue
                hand = person[hand_key]
                hand_where = f"{where} ({sequence} {frame} {hand_key})"
                if not checks.get((sequence, frame, side), True):
                    self.skipped["manual check"] += len(hand.get("2D", {})) if isinstance(hand, dict) else 1
                    continue
                if not isinstance(hand, dict) or "landmarks" not in hand or not isinstance(hand.get("2D"), dict):
                    raise DatasetError(f"{self.annotation_path}: {hand_where} needs 'landmarks' and a '2D' dict")
                landmarks = self._landmarks(hand["landmarks"], hand_where)
                for camera_index, view in hand["2D"].items():
                    view_where = f"{hand_where} camera {camera_index}"
                    if not isinstance(view, dict) or "insideImg" not in view or "occluded" not in view:
                        raise DatasetError(f"{self.annotation_path}: {view_where} needs 'insideImg' and 'occluded'")
                    inside = _flags(view["insideImg"], self.annotation_path, view_where, "insideImg")
                    occluded = _flags(view["occluded"], self.annotation_path, view_where, "occluded")
                    if require_all_inside and not inside.all():
                        self.skipped["outside the image"] += 1
                        continue
                    if np.count_nonzero(occluded) > max_occluded:
                        self.skipped["occluded"] += 1
                        continue
                    if skip_overlap and bool(view.get("overlap", False)):
                        self.skipped["overlaps another hand"] += 1
                        continue
                    camera = self._camera(sequence, camera_index)
                    points_camera_cm, pixels = project_panoptic(landmarks, camera)
                    if not np.all(points_camera_cm[:, 2] > 0.0):
                        self.skipped["behind the camera"] += 1
                        continue
                    if np.max(np.ptp(pixels, axis=0)) < min_hand_px:
                        self.skipped["too small"] += 1
                        continue
                    self.views.append(MtcView(sequence, frame, int(camera_index), int(person_id), side))
                    keypoints_3d.append(points_camera_cm / 100.0)
                    keypoints_2d.append(pixels + self.pixel_offset)
                    visible.append(inside & ~occluded)
        self._keypoints_3d = np.asarray(keypoints_3d, np.float32).reshape(-1, NUM_HAND_KEYPOINTS, 3)
        self._keypoints_2d = np.asarray(keypoints_2d, np.float32).reshape(-1, NUM_HAND_KEYPOINTS, 2)
        self._visible = np.asarray(visible, bool).reshape(-1, NUM_HAND_KEYPOINTS)

    def _landmarks(self, value, where: str) -> np.ndarray:
        try:
            landmarks = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise DatasetError(f"{self.annotation_path}: {where} 'landmarks' is not numeric") from None
        if landmarks.shape != (3 * NUM_HAND_KEYPOINTS,):
            raise DatasetError(f"{self.annotation_path}: {where} 'landmarks' must hold {3 * NUM_HAND_KEYPOINTS} "
                               f"numbers, got {landmarks.size}")
        if not np.all(np.isfinite(landmarks)):
            raise DatasetError(f"{self.annotation_path}: {where} 'landmarks' has non-finite values")
        return landmarks.reshape(NUM_HAND_KEYPOINTS, 3)

    def _camera(self, sequence: str, camera_index) -> PanopticCamera:
        cache_key = (sequence, int(camera_index))
        if cache_key in self._cameras:
            return self._cameras[cache_key]
        where = f"{self.calibration_path}: sequence {sequence} camera {camera_index}"
        cameras = self._calibration.get(sequence)
        calibration = cameras.get(camera_index) if isinstance(cameras, dict) else None
        if not isinstance(calibration, dict):
            raise DatasetError(f"{where}: no calibration")
        arrays = {}
        for key, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,)), ("distCoef", (5,))):
            if key not in calibration:
                raise DatasetError(f"{where}: no key '{key}'")
            try:
                array = np.asarray(calibration[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise DatasetError(f"{where}: '{key}' is not numeric") from None
            if key == "t" and array.shape == (3, 1):
                array = array[:, 0]
            if array.shape != shape or not np.all(np.isfinite(array)):
                raise DatasetError(f"{where}: '{key}' must be a finite array of shape {shape}, got {array.shape}")
            arrays[key] = array
        camera = PanopticCamera(K=arrays["K"], R=arrays["R"], t=arrays["t"], dist_coef=arrays["distCoef"])
        self._cameras[cache_key] = camera
        return camera

    def __len__(self) -> int:
        return len(self.views)

    def image_path(self, index: int) -> Path:
        view = self.views[index]
        return self.root / "hdImgs" / view.sequence / view.frame / f"00_{view.camera:02d}_{view.frame}.jpg"

    def __getitem__(self, index: int) -> HandSample:
        """One view: the HD frame and the hand in OpenPose order (metres in that camera's frame, our pixels)."""
        index = dataset_index(index, len(self), f"mtc {self.split}")
        view = self.views[index]
        camera_matrix = self._cameras[(view.sequence, view.camera)].K.copy()
        camera_matrix[:2, 2] += self.pixel_offset
        return check_hand_sample(HandSample(
            image=read_image_bgr(self.image_path(index)),
            keypoints_2d=self._keypoints_2d[index].copy(),
            visible=self._visible[index].copy(),
            side=view.side,
            keypoints_3d=self._keypoints_3d[index].copy(),
            camera_matrix=camera_matrix.astype(np.float32),
            dataset=self.name,
            sample_id=f"{view.sequence}/{view.frame}/{view.camera:02d}/{view.person}/{view.side}",
        ))
