"""The paper's hand-data preprocessing (section 3.2, "Datasets Preprocessing"): pure numpy, load-time work.

FrankMocap trains one right-hand module on many datasets whose skeletons differ in scale and root. Two
steps make them consistent with our hand model (`hand_model.py`), applied after a loader
(`training.datasets.*`) has read a dataset into `HandSample`s in our joint order:

1. **Rescale** every 3D annotation so that its middle finger's knuckle bone has our model's length
   (`middle_knuckle_length`, `rescale_to_knuckle`, `reference_knuckle_length`). The paper's footnote
   names "the skeleton between the 4-th and 5-th joints" of its hand figure, whose joints are numbered
   as SMPL-X's hand hierarchy (0 wrist, 1-3 index1-3, 4-6 middle1-3, ...): joints 4 and 5 are middle1
   and middle2, the middle finger's MCP -> PIP bone. In OpenPose hand order (ours) those are joints 9
   and 10 (`evaluation.metrics.OPENPOSE_MIDDLE_MCP` / `OPENPOSE_MIDDLE_PIP`); in RHD order they are 12
   and 11, the bone hand3d calls `index_root_bone_length` (`kp[12] - kp[11]`, `RHD_ORDER`).
2. **Left hands become right hands** (paper section 3.2: "the images and annotations for the left hand
   are used after [horizontal] flipping"): `mirror_sample_to_right`.

STB annotates the palm centre instead of the wrist; `wrist_from_palm` is the extrapolation hand3d and
Ge et al. use to move the root (conventions doc section 5).

Frames and units are `training.samples`' (image pixels with the origin at the top-left corner of the
top-left pixel; metres in the camera frame, x right, y down, z forward).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..evaluation.metrics import OPENPOSE_MIDDLE_MCP, OPENPOSE_MIDDLE_PIP, OPENPOSE_WRIST
from ..body.hand_model import MIRROR_AXIS_ANGLE_SIGNS, HandParams, hand_joints
from .samples import NUM_HAND_KEYPOINTS, HandSample

__all__ = [
    "KNUCKLE_BONE",
    "camera_matrix_mirrored",
    "middle_knuckle_length",
    "mirror_sample",
    "mirror_sample_to_right",
    "reference_knuckle_length",
    "rescale_to_knuckle",
    "wrist_from_palm",
]

KNUCKLE_BONE = (OPENPOSE_MIDDLE_MCP, OPENPOSE_MIDDLE_PIP)
"""The paper's reference bone in OpenPose hand order: middle MCP (9) -> middle PIP (10)."""


def _keypoints_3d(keypoints_3d, what: str = "keypoints_3d") -> np.ndarray:
    points = np.asarray(keypoints_3d, dtype=np.float64)
    if points.shape != (NUM_HAND_KEYPOINTS, 3):
        raise ValueError(f"{what} must have shape ({NUM_HAND_KEYPOINTS}, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{what} has non-finite values")
    return points


def middle_knuckle_length(keypoints_3d) -> float:
    """Length of the middle finger's MCP -> PIP bone (`KNUCKLE_BONE`), the paper's scale reference.

    Args:
      keypoints_3d: (21, 3) in OpenPose hand order, any length unit.
    Returns:
      The bone length, in the unit of `keypoints_3d`.
    Raises:
      ValueError: wrong shape or non-finite values.
    """
    points = _keypoints_3d(keypoints_3d)
    mcp, pip = KNUCKLE_BONE
    return float(np.linalg.norm(points[pip] - points[mcp]))


def rescale_to_knuckle(keypoints_3d, reference_length: float, root: int = OPENPOSE_WRIST) -> np.ndarray:
    """Scale the keypoints about `keypoints_3d[root]` so that `middle_knuckle_length` becomes `reference_length`.

    `out = p_root + (reference_length / middle_knuckle_length(p)) * (p - p_root)`: the root stays where it
    is, directions from it are kept, every length is multiplied by the same factor.

    Args:
      keypoints_3d: (21, 3) in OpenPose hand order (metres for our samples).
      reference_length: the target bone length, same unit (`reference_knuckle_length` for our model).
      root: the joint that stays fixed (0, the wrist, by default).
    Returns:
      (21, 3) float64.
    Raises:
      ValueError: wrong shape, non-finite values, a non-positive reference, a root outside 0..20, or a
        degenerate (zero-length) knuckle bone.
    """
    points = _keypoints_3d(keypoints_3d)
    reference_length = float(reference_length)
    if not (np.isfinite(reference_length) and reference_length > 0.0):
        raise ValueError(f"reference_length must be a positive finite length, got {reference_length}")
    if not 0 <= root < NUM_HAND_KEYPOINTS:
        raise ValueError(f"root must be a joint index in 0..{NUM_HAND_KEYPOINTS - 1}, got {root}")
    length = middle_knuckle_length(points)
    if not length > 1e-12:
        raise ValueError(f"the middle knuckle bone (joints {KNUCKLE_BONE}) has zero length; cannot rescale")
    pivot = points[root]
    return pivot[None, :] + (reference_length / length) * (points - pivot[None, :])


def reference_knuckle_length(model, hand) -> float:
    """Our hand model's middle knuckle length at rest: zero pose, zero betas (metres).

    The bone is a skeleton bone, so posing does not change it; the betas do (here zero, the mean shape).

    Args:
      model: a `body_model.SmplxModel`.
      hand: a `hand_model.HandModel` (either side; a symmetric model gives the same length).
    Returns:
      The length of joints 9 -> 10 of `hand_model.hand_joints` (OpenPose order), metres.
    """
    dtype = jnp.asarray(model.v_template).dtype
    params = HandParams(global_orient=jnp.zeros(3, dtype), hand_pose=jnp.zeros((15, 3), dtype),
                        betas=jnp.zeros(model.num_betas, dtype))
    return middle_knuckle_length(np.asarray(hand_joints(model, hand, params), dtype=np.float64))


def wrist_from_palm(palm_centre, ring_mcp):
    """The wrist extrapolated from STB's palm centre: `ring_mcp + 2 (palm_centre - ring_mcp)`.

    hand3d (`BinaryDbReaderSTB`: `kp[16] + 2 (kp[0] - kp[16])` in RHD order, where 16 is the ring MCP and
    0 the palm) and Ge et al. 2019 (`ring_mcp + 2.0 (palm - ring_mcp)`) use this rule; FrankMocap follows
    Ge et al. (paper section 4.2). Works for 3D points and for pixels alike (it is affine).

    Args:
      palm_centre: (..., D) the palm centre.
      ring_mcp: (..., D) the ring finger's MCP, same frame and unit.
    Returns:
      (..., D) float64, the wrist.
    """
    palm_centre = np.asarray(palm_centre, dtype=np.float64)
    ring_mcp = np.asarray(ring_mcp, dtype=np.float64)
    if palm_centre.shape != ring_mcp.shape:
        raise ValueError(f"palm_centre and ring_mcp shapes differ: {palm_centre.shape} vs {ring_mcp.shape}")
    return 2.0 * palm_centre - ring_mcp


def camera_matrix_mirrored(camera_matrix, image_width: int) -> np.ndarray:
    """The intrinsics of the horizontally flipped image, for 3D points mirrored by x -> -x.

    With `A = [[-1, 0, W], [0, 1, 0], [0, 0, 1]]` (pixels, corner origin: u -> W - u) and
    `M = diag(-1, 1, 1)` (camera frame), `K' = A K M`: `K' (M X) ~ A (K X)`, so the mirrored points
    project onto the mirrored pixels. For a plain `K` this is `cx -> W - cx` (and the skew negated).

    Args:
      camera_matrix: (3, 3) intrinsics, pixels, our corner convention.
      image_width: W, pixels.
    Returns:
      (3, 3) float64.
    """
    camera_matrix = np.asarray(camera_matrix, dtype=np.float64)
    if camera_matrix.shape != (3, 3):
        raise ValueError(f"camera_matrix must have shape (3, 3), got {camera_matrix.shape}")
    flip_pixels = np.array([[-1.0, 0.0, float(image_width)], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return flip_pixels @ camera_matrix @ np.diag([-1.0, 1.0, 1.0])


def mirror_sample(sample: HandSample) -> HandSample:
    """The sample seen in a mirror (x -> -x): the physical side swaps. Applying it twice gives the sample back.

    * image: flipped horizontally (`image[:, ::-1]`);
    * keypoints_2d: `x -> W - x` (exact in our corner convention: pixel column c goes to W - 1 - c, its
      span [c, c + 1) to [W - 1 - c, W - c)); y unchanged; `visible` unchanged;
    * keypoints_3d: `x -> -x` in the camera frame;
    * hand_pose, global_orient: rotation vectors `(x, y, z) -> (x, -y, -z)` (`MIRROR_AXIS_ANGLE_SIGNS`,
      the rotation `M R M`), as FrankMocap un-flips its left hands;
    * camera_matrix: `camera_matrix_mirrored`, so it still projects the 3D onto the 2D keypoints;
    * side: "right" <-> "left".

    Returns:
      A new `HandSample` (float32 arrays, a contiguous image); the input is not modified.
    """
    image = np.asarray(sample.image)
    width = image.shape[1]
    keypoints_2d = np.array(sample.keypoints_2d, dtype=np.float32, copy=True)
    keypoints_2d[:, 0] = np.float32(width) - keypoints_2d[:, 0]
    signs = MIRROR_AXIS_ANGLE_SIGNS.astype(np.float32)

    def mirrored(value, factor):
        return None if value is None else (np.asarray(value, dtype=np.float32) * factor).astype(np.float32)

    camera_matrix = None if sample.camera_matrix is None else \
        camera_matrix_mirrored(sample.camera_matrix, width).astype(np.float32)
    return sample._replace(
        image=np.ascontiguousarray(image[:, ::-1]),
        keypoints_2d=keypoints_2d,
        visible=np.array(sample.visible, dtype=bool, copy=True),
        side="left" if sample.side == "right" else "right",
        keypoints_3d=mirrored(sample.keypoints_3d, np.array([-1.0, 1.0, 1.0], np.float32)[None, :]),
        hand_pose=mirrored(sample.hand_pose, signs[None, :]),
        global_orient=mirrored(sample.global_orient, signs),
        camera_matrix=camera_matrix,
    )


def mirror_sample_to_right(sample: HandSample) -> HandSample:
    """A left hand mirrored into a right hand (`mirror_sample`); a right hand is returned unchanged.

    This is how the paper trains its single right-hand module on both hands (section 3.2).
    """
    if sample.side == "right":
        return sample
    if sample.side != "left":
        raise ValueError(f"{sample.dataset} {sample.sample_id}: side must be 'right' or 'left', got {sample.side!r}")
    return mirror_sample(sample)
