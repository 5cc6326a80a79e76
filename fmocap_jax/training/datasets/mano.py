"""MANO hand poses -> our hand pose convention: pure numpy, load-time work.

Facts this module relies on (checked against public sources, cited):

* **MANO's 16 pose joints** are the wrist (the global rotation, entries 0-2 of a 48-vector) and then
  index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3 (entries 3-47, 3 per joint). FreiHAND's
  `utils/mano_utils.py` (`lmb-freiburg/freihand`) maps MANO joints 1-3 to its index keypoints, 4-6 to
  middle, 7-9 to pinky, 10-12 to ring and 13-15 to thumb; HO-3D's `joint_order.png` and
  `jointsMapManoToSimple` (`shreyashampali/ho3d`, `vis_HO3D.py`) say the same.
* **SMPL-X's `right_hand_pose` / `left_hand_pose`** are in the same order (`skeleton.JOINT_NAMES`
  40-54: right_index1-3, right_middle1-3, right_pinky1-3, right_ring1-3, right_thumb1-3;
  `docs/smplx-format.md`: the same order as MANO's 15 pose joints). So the 45 finger
  entries map one to one, no reordering.
* **Mean hand.** A MANO pose is either absolute (`flat_hand_mean=True`: zero is the flat hand) or an
  offset from MANO's `hands_mean` (`flat_hand_mean=False`: the rotations applied are
  `hands_mean + pose[3:]`). Which one a dataset uses is the loader's knowledge (`freihand.py`,
  `ho3d.py`): FreiHAND's offsets are from the mean, HO-3D's poses are absolute.

The sample format (`training.samples.HandSample.hand_pose`) holds **absolute** finger rotations;
`hand_pose_to_model_offsets` turns them into what our networks regress (`hand_model.HandParams`:
offsets from the body model's mean hand unless the model has `flat_hand_mean`).

Not done here: the wrist (global) rotation is passed through by the loaders in MANO's own rest frame;
that MANO's rest-hand axes coincide with SMPL-X's right hand in its T-pose (SMPL-X's hands are MANO's)
is assumed, not checked against model files (none are available here).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MANO_FINGER_JOINT_NAMES",
    "MANO_POSE_SIZE",
    "NUM_FINGER_JOINTS",
    "hand_pose_to_model_offsets",
    "mano_pose_to_hand_pose",
    "mano_global_orient",
]

NUM_FINGER_JOINTS = 15
MANO_POSE_SIZE = 3 * (NUM_FINGER_JOINTS + 1)  # 48: wrist + 15 finger joints
MANO_FINGER_JOINT_NAMES: tuple[str, ...] = tuple(
    f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3))
"""MANO's 15 finger joints in pose order, which is also SMPL-X's hand order (module docstring)."""


def _finger_block(values, what: str) -> np.ndarray:
    """(15, 3) float64 from a (45,) or (15, 3) array; ValueError (one line) otherwise or if not finite."""
    array = np.asarray(values, dtype=np.float64)
    if array.shape not in ((45,), (15, 3)):
        raise ValueError(f"{what} must have shape (45,) or (15, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} has non-finite values")
    return array.reshape(NUM_FINGER_JOINTS, 3)


def mano_pose_to_hand_pose(mano_pose, *, flat_hand_mean: bool, mano_hands_mean=None) -> np.ndarray:
    """A MANO pose as absolute finger axis-angles in SMPL-X hand order.

    Args:
      mano_pose: (48,) the full MANO pose (wrist 3 + fingers 45, radians, axis-angle) or (45,) the
        fingers alone; leading batch axes are allowed, `(..., 48)` / `(..., 45)`.
      flat_hand_mean: True if the pose is absolute (MANO loaded with `flat_hand_mean=True`, zero =
        flat hand); False if it is an offset from MANO's mean hand.
      mano_hands_mean: (45,) or (15, 3) MANO's `hands_mean` (radians, the model file's key); required
        when `flat_hand_mean` is False, ignored (may be None) when True.
    Returns:
      (..., 15, 3) float64 absolute axis-angles (radians): index1-3, middle1-3, pinky1-3, ring1-3,
      thumb1-3, each relative to its parent joint, zero = the flat hand. MANO's finger order is
      SMPL-X's, so this is `pose[..., 3:]` (+ the mean) reshaped.
    Raises:
      ValueError: wrong shape, non-finite values, or a relative pose without `mano_hands_mean`.
    """
    pose = np.asarray(mano_pose, dtype=np.float64)
    if pose.ndim == 0 or pose.shape[-1] not in (MANO_POSE_SIZE, 45):
        raise ValueError(f"a MANO pose must have shape (..., 48) or (..., 45), got {pose.shape}")
    fingers = pose[..., -45:].reshape(*pose.shape[:-1], NUM_FINGER_JOINTS, 3)
    if not np.all(np.isfinite(fingers)):
        raise ValueError("the MANO pose has non-finite values")
    if flat_hand_mean:
        return fingers.copy()
    if mano_hands_mean is None:
        raise ValueError("the MANO pose is relative to MANO's mean hand (flat_hand_mean=False): "
                         "pass mano_hands_mean (MANO_RIGHT's hands_mean, 45 values)")
    return fingers + _finger_block(mano_hands_mean, "mano_hands_mean")


def mano_global_orient(mano_pose) -> np.ndarray:
    """The wrist (global) rotation of a (48,) MANO pose: its first 3 entries, float64 radians.

    Raises:
      ValueError: not a finite (48,) array.
    """
    pose = np.asarray(mano_pose, dtype=np.float64)
    if pose.shape != (MANO_POSE_SIZE,):
        raise ValueError(f"a MANO pose must have shape (48,), got {pose.shape}")
    if not np.all(np.isfinite(pose[:3])):
        raise ValueError("the MANO global rotation has non-finite values")
    return pose[:3].copy()


def hand_pose_to_model_offsets(absolute_hand_pose, model_hand_mean) -> np.ndarray:
    """Absolute finger rotations -> the offsets our hand model and networks use.

    `hand_model.HandParams.hand_pose` (and FrankMocap's 61-vector) holds offsets from the body
    model's mean hand: the model adds `right_hand_mean` / `left_hand_mean` back. For a model loaded
    with `flat_hand_mean=True` those means are zero and the offsets equal the absolute pose.

    Args:
      absolute_hand_pose: (15, 3) or (45,) absolute axis-angles (radians), SMPL-X hand order.
      model_hand_mean: (15, 3) or (45,) the model's mean hand of the same side
        (`SmplxModel.right_hand_mean`, zeros when `flat_hand_mean`).
    Returns:
      (15, 3) float64 `absolute - model_hand_mean`.
    Raises:
      ValueError: wrong shapes or non-finite values.
    """
    return _finger_block(absolute_hand_pose, "the absolute hand pose") - _finger_block(
        model_hand_mean, "model_hand_mean")
