"""The regressors' raw outputs turned into model parameters and geometry in the crop and the image.

`docs/frankmocap-conventions.md` §1 (hand), §3 (body) and §5 (cameras).

* **Hand**: the 61-vector `[s, tx, ty | wrist aa | 15 x 3 finger aa | 10 betas]` is a
  `HandPrediction` (`hand_prediction_from_vector`); `hand_prediction_geometry` poses the hand
  (`hand_model.hand_forward`: vertices and OpenPose-order joints relative to `*_index1`, model frame,
  metres) and images it with the hand camera (translate then scale) in the 224 crop, then in the
  original image (`camera.crop_to_image`). A **left** hand is regressed from a mirrored crop; pass
  the un-flipped vector (`preprocess.unflip_left_hand_output`) and the left `HandModel` with the
  `CropInfo` of `preprocess.hand_crop` (which describes the unmirrored square): the un-flipped
  geometry then lands on the left hand in the image (`tests/test_regressor_outputs.py`).
* **Body**: SPIN's `(rotmats (24, 3, 3), betas (10,), camera (3,))` is a `BodyPrediction`
  (`BodyPrediction(*body_regressor_single(net, crop))`); `body_prediction_to_smplx` gives SMPL-X
  parameters (SMPL joints 0-21: global orient and body pose; SMPL joints 22/23, the palms, dropped;
  hands at the mean pose); `body_prediction_joints_image` images the 127 SMPL-X joints with the body
  camera (scale then translate) and `camera.crop_to_image`.

Every function takes one example; batch predictions (and crops) with
`jax.vmap(fn, in_axes=(None, None, 0, 0))` (hand) or `jax.vmap(fn, in_axes=(None, 0, 0))` (body).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..body.body_model import SmplxModel, SmplxParams, smplx_joints
from ..geometry.camera import CropInfo, crop_to_image, project_body_weak_perspective, project_hand_weak_perspective_3d
from ..body.hand_model import HandModel, HandParams, hand_forward, hand_params_from_vector
from ..geometry.rotation import matrix_to_axis_angle

__all__ = [
    "BodyPrediction",
    "HandGeometry",
    "HandPrediction",
    "body_prediction_joints_image",
    "body_prediction_to_smplx",
    "fit_betas",
    "hand_prediction_from_vector",
    "hand_prediction_geometry",
]

SMPLX_BODY_JOINTS = 22
"""SMPL joints SMPL-X takes from SPIN's 24: the root (global orient) and body joints 1-21."""


class HandPrediction(NamedTuple):
    """The hand regressor's output for one crop, split."""

    camera: Float[Array, "3"]
    """`[s, tx, ty]`: the hand weak-perspective camera (translate then scale) of the 224 crop."""
    params: HandParams
    """Wrist orientation, 15 finger rotations (offsets from the mean hand), 10 betas."""


class HandGeometry(NamedTuple):
    """A predicted hand in the model frame, the crop and the original image."""

    vertices: Float[Array, "Nh 3"]
    """Hand vertices relative to `*_index1`, model frame, metres (`HandModel.vertex_ids` order)."""
    joints: Float[Array, "21 3"]
    """Joints in OpenPose hand order relative to `*_index1`, model frame, metres."""
    vertices_crop: Float[Array, "Nh 3"]
    """`(u, v, w)` in crop pixels (x right, y down, origin at the crop's top-left); w: depth, pixels."""
    joints_crop: Float[Array, "21 2"]
    """`(u, v)` crop pixels."""
    vertices_image: Float[Array, "Nh 3"]
    """`(x, y, z)` in original-image pixels (z: depth in image pixels, no offset)."""
    joints_image: Float[Array, "21 2"]
    """`(x, y)` original-image pixels."""


class BodyPrediction(NamedTuple):
    """The body regressor's (SPIN HMR) output for one crop."""

    rotmats: Float[Array, "24 3 3"]
    """SMPL joint rotations relative to the parent (joint 0: global orientation, camera frame)."""
    betas: Float[Array, "10"]
    """Shape coefficients."""
    camera: Float[Array, "3"]
    """`[s, tx, ty]`: the body weak-perspective camera (scale then translate) of the 224 crop."""


def fit_betas(betas: Float[Array, "n"], num_betas: int) -> Float[Array, "num_betas"]:
    """The first `num_betas` coefficients, zero-padded when fewer are given."""
    betas = betas[:num_betas]
    return jnp.concatenate([betas, jnp.zeros(num_betas - betas.shape[0], betas.dtype)])


def hand_prediction_from_vector(vector: Float[Array, "61"]) -> HandPrediction:
    """Split one hand regressor output (`hand_model.hand_params_from_vector`).

    Args:
        vector: (61,) `[s, tx, ty | wrist aa (3) | 15 x 3 finger aa | 10 betas]`; for a left hand the
            un-flipped vector (`preprocess.unflip_left_hand_output`).

    Returns:
        The `HandPrediction`.
    """
    camera, params = hand_params_from_vector(vector)
    return HandPrediction(camera=camera, params=params)


@jax.jit
def hand_prediction_geometry(
    model: SmplxModel, hand: HandModel, prediction: HandPrediction, crop: CropInfo
) -> HandGeometry:
    """Pose a predicted hand and image it in its crop and in the original image.

    Args:
        model: the body model (the hand is posed on the whole body, as FrankMocap does).
        hand: the hand submodel of the predicted side.
        prediction: one hand's prediction; for a left hand the un-flipped one. Its betas are trimmed
            or zero-padded to `model.num_betas`.
        crop: where the (unmirrored) hand crop lies in the image (`preprocess.hand_crop`).

    Returns:
        `HandGeometry`: model-frame vertices (Nh, 3) and joints (21, 3) relative to `*_index1`
        (metres); their hand-camera images `u = 112 s (X + tx) + 112` in the crop; and in the image
        `x = u / r + x0`.
    """
    params = prediction.params._replace(betas=fit_betas(prediction.params.betas, model.num_betas))
    posed = hand_forward(model, hand, params)
    vertices_crop = project_hand_weak_perspective_3d(posed.vertices, prediction.camera)
    joints_crop = project_hand_weak_perspective_3d(posed.joints, prediction.camera)[:, :2]
    return HandGeometry(vertices=posed.vertices, joints=posed.joints,
                        vertices_crop=vertices_crop, joints_crop=joints_crop,
                        vertices_image=crop_to_image(vertices_crop, crop),
                        joints_image=crop_to_image(joints_crop, crop))


def body_prediction_to_smplx(model: SmplxModel, prediction: BodyPrediction) -> SmplxParams:
    """SMPL-X parameters of a body prediction, as FrankMocap's body module builds them.

    Args:
        model: the body model (sizes the betas and expression).
        prediction: one body's prediction.

    Returns:
        `SmplxParams` (axis-angle, radians): `global_orient = aa(rotmats[0])`,
        `body_pose = aa(rotmats[1:22])` (SMPL joints 22/23 dropped); hands at the mean pose (zero
        offsets), jaw, eyes and expression zero; betas trimmed or zero-padded to `model.num_betas`.
    """
    if prediction.rotmats.shape != (24, 3, 3) or prediction.camera.shape != (3,):
        raise ValueError(f"expected rotmats (24, 3, 3) and camera (3,) of one body, got "
                         f"{prediction.rotmats.shape} and {prediction.camera.shape}; batch with jax.vmap")
    axis_angles = jax.vmap(matrix_to_axis_angle)(prediction.rotmats[:SMPLX_BODY_JOINTS])
    rest = SmplxParams.zeros(model, dtype=prediction.rotmats.dtype)
    return rest._replace(global_orient=axis_angles[0], body_pose=axis_angles[1:],
                         betas=fit_betas(prediction.betas, model.num_betas).astype(rest.betas.dtype))


@jax.jit
def body_prediction_joints_image(
    model: SmplxModel, prediction: BodyPrediction, crop: CropInfo
) -> Float[Array, "127 2"]:
    """The 127 SMPL-X joints of a body prediction in original-image pixels.

    Args:
        model: the body model.
        prediction: one body's prediction.
        crop: where the body crop lies in the image (`preprocess.body_crop`).

    Returns:
        (127, 2) `(x, y)` image pixels: the body camera `u = 112 (s X + tx) + 112` (X in metres, model
        frame rotated by the predicted global orientation), then `x = u / r + x0`.
    """
    joints = smplx_joints(model, body_prediction_to_smplx(model, prediction))
    return crop_to_image(project_body_weak_perspective(joints, prediction.camera), crop)
