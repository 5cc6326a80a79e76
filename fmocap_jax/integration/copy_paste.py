"""Copy-and-paste integration (paper eq. 7-8): one SMPL-X body from the body and hand modules.

    phi_w = phi_b,   beta_w = beta_b,   c_w = c_b                         (eq. 7)
    body pose: the body module's, except the wrists
    finger poses: the hand modules'
    wrists: Γ_l(theta_b, phi_lh), Γ_r(theta_b, phi_rh)                    (eq. 8, `wrist.py`)

A hand that was not found (`hands_present` False) keeps the body module's wrist and the mean hand
pose; `WholeBody.hands_used` records which hands were pasted. The hand modules' betas and cameras
are not used (the body's shape and camera hold for the whole body), as in FrankMocap.

The finger poses are pasted unchanged: the hand module predicts offsets from the model's mean hand
(`hands_mean*`), which is what `SmplxParams.*_hand_pose` holds when the model is loaded with
`flat_hand_mean=False` (the default, and FrankMocap's setting).

Written for one frame; batch frames with `jax.vmap(copy_and_paste, in_axes=(None, 0, 0, 0, 0))`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams
from ..regressors.outputs import BodyPrediction, HandPrediction, body_prediction_to_smplx
from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from .wrist import wrist_global_to_local

__all__ = ["WholeBody", "copy_and_paste"]



class WholeBody(NamedTuple):
    """A whole-body estimate of one frame: SMPL-X parameters and the body crop's camera."""

    params: SmplxParams
    """Axis-angle radians, relative to the parent; hand poses are offsets from the mean hand."""
    camera: Float[Array, "3"]
    """`[s, tx, ty]`, the body module's weak-perspective camera of its 224 crop (scale then
    translate, `camera.project_body_weak_perspective`)."""
    hands_used: Bool[Array, "2"]
    """Whether the left / right hand prediction was pasted (`HAND_ORDER`)."""


def _paste_hand(body_pose, hand_pose_field, body_rotmats, hand: HandPrediction, present, side, convert):
    wrist_row = skeleton.WRIST_JOINTS[side] - 1  # body_pose holds joints 1..21
    if convert:
        local = wrist_global_to_local(body_rotmats, axis_angle_to_matrix(hand.params.global_orient), side)
        wrist = jnp.where(present, matrix_to_axis_angle(local), body_pose[wrist_row])
        body_pose = body_pose.at[wrist_row].set(wrist)
    fingers = jnp.where(present, hand.params.hand_pose.astype(hand_pose_field.dtype), hand_pose_field)
    return body_pose, fingers


@functools.partial(jax.jit, static_argnames="convert_wrists")
def copy_and_paste(
    model: SmplxModel,
    body: BodyPrediction,
    left_hand: HandPrediction,
    right_hand: HandPrediction,
    hands_present: Bool[Array, "2"],
    convert_wrists: bool = True,
) -> WholeBody:
    """Whole-body parameters of one frame by copy-and-paste (paper eq. 7-8).

    Args:
      model: the body model (sizes the betas; its mean hand is what the finger poses are offsets from).
      body: the body module's prediction (`BodyPrediction`, camera frame).
      left_hand: the left hand module's prediction, **un-flipped** (`preprocess.unflip_left_hand_output`).
      right_hand: the right hand module's prediction.
      hands_present: (2,) bool, whether each hand (`HAND_ORDER`: left, right) was found. An absent
        hand's prediction is ignored (any finite placeholder will do).
      convert_wrists: static. True: the wrists from Γ (copy-and-paste proper). False: the body
        module's wrists are kept (the optimisation's initialisation, paper section 3.4).
    Returns:
      `WholeBody`: global orientation, body pose, betas and camera from the body; fingers from the
      hands; wrists from Γ; jaw, eyes and expression zero; `hands_used = hands_present`.
    """
    hands_present = jnp.asarray(hands_present, bool)
    if hands_present.shape != (2,):
        raise ValueError(f"hands_present must be (2,) (left, right) for one frame, got {hands_present.shape}")
    params = body_prediction_to_smplx(model, body)
    body_rotmats = body.rotmats[: 1 + params.body_pose.shape[0]].astype(params.body_pose.dtype)
    body_pose = params.body_pose
    body_pose, left_pose = _paste_hand(body_pose, params.left_hand_pose, body_rotmats, left_hand,
                                       hands_present[0], "left", convert_wrists)
    body_pose, right_pose = _paste_hand(body_pose, params.right_hand_pose, body_rotmats, right_hand,
                                        hands_present[1], "right", convert_wrists)
    params = params._replace(body_pose=body_pose, left_hand_pose=left_pose, right_hand_pose=right_pose)
    return WholeBody(params=params, camera=body.camera.astype(params.body_pose.dtype), hands_used=hands_present)
