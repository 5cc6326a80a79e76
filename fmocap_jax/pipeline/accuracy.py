"""Accuracy of a track against a known truth (the demo's table and the end-to-end tests).

* body: mean 3D error of the 22 SMPL-X body joints (pelvis to wrists) after aligning the pelvis,
  millimetres (MPJPE; no rotation or scale alignment);
* hands: mean 3D error of the 2 x 21 OpenPose hand keypoints (SMPL-X finger joints and fingertip
  vertices) after aligning each hand's wrist, millimetres;
* 2D: mean image distance of the 67 `OPENPOSE_BODY25_HANDS` keypoints from the true ones
  (before detector noise), pixels.

Both the estimate and the truth are in the body camera's frame (x right, y down), where the
weak-perspective camera leaves only depth unobserved; the joints come from the same body model.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..integration.keypoints import OPENPOSE_BODY25_HANDS
from ..integration.kinematics import keypoints_3d
from .records import PARAM_FIELDS

__all__ = ["track_accuracy"]

_HAND_IDS = (*skeleton.LEFT_HAND_OPENPOSE_JOINTS, *skeleton.RIGHT_HAND_OPENPOSE_JOINTS)
_IDS = tuple(range(22)) + _HAND_IDS


@jax.jit
def _joints(model: SmplxModel, params: SmplxParams) -> jax.Array:
    one = lambda p: keypoints_3d(model, full_pose(model, p), shape_coefficients(p), _IDS)  # noqa: E731
    return jax.vmap(one)(params)


def track_accuracy(model: SmplxModel, track: dict[str, np.ndarray], truth: SmplxParams,
                   truth_keypoints_image: np.ndarray) -> dict[str, float]:
    """Errors of a track (`exports.read_track`) against the truth of every frame.

    Args:
      model: the body model of both.
      track: the track's arrays (`frame_index` (T,), the SMPL-X fields, `joints_image` (T, 127, 2)).
      truth: the true parameters of every frame of the clip (leading axis: frame index).
      truth_keypoints_image: (N, 67, 2) the true keypoints in image pixels, every frame.
    Returns:
      `{"body_mpjpe_mm", "hand_mpjpe_mm", "keypoints_px", "frames"}`.
    """
    frames = np.asarray(track["frame_index"])
    estimate = SmplxParams(*(jnp.asarray(track[f], jnp.float32) for f in PARAM_FIELDS))
    true = SmplxParams(*(jnp.asarray(np.asarray(getattr(truth, f))[frames], jnp.float32) for f in PARAM_FIELDS))
    est, ref = np.asarray(_joints(model, estimate), np.float64), np.asarray(_joints(model, true), np.float64)
    body = lambda j: j[:, :22] - j[:, :1]  # noqa: E731
    hands = lambda j: np.concatenate([j[:, 22:43] - j[:, 22:23], j[:, 43:64] - j[:, 43:44]], axis=1)  # noqa: E731
    ids = OPENPOSE_BODY25_HANDS.model_joint_ids
    keypoints = np.asarray(track["joints_image"])[:, ids]
    return {
        "body_mpjpe_mm": 1000.0 * float(np.linalg.norm(body(est) - body(ref), axis=-1).mean()),
        "hand_mpjpe_mm": 1000.0 * float(np.linalg.norm(hands(est) - hands(ref), axis=-1).mean()),
        "keypoints_px": float(np.linalg.norm(keypoints - np.asarray(truth_keypoints_image)[frames], axis=-1).mean()),
        "frames": int(len(frames)),
    }
