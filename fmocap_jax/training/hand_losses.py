"""The hand module's training losses (paper section 3.2, equations 10-12), with per-sample masks.

    L = w_pose L_theta + w_3d L_3D + w_2d L_2D + w_reg L_reg          (eq. 12; 10, 100, 10, 0.1)

Per example (one `HandExample`, one network output), each term is:

* `L_theta` (eq. 10): the finger pose, `mean_j ||theta_j - theta^_j||^2` over the 15 finger joints
  (axis-angle, radians; offsets from the model's mean hand on both sides, so the regressed vector is
  compared directly). The wrist orientation is not part of theta_h in the paper and is not supervised
  by this term.
* `L_3D` (eq. 10): `mean_k ||(J_k - J_0) - (J^_k - J^_0)||^2` over the 21 joints, both skeletons
  wrist-relative, metres, the crop's camera frame (the hand model's output frame is that frame: the
  network's camera images its x, y directly). The ground truth is rescaled to our hand model by the
  middle knuckle beforehand (`training.hand_examples`).
* `L_2D` (eq. 10, a norm, not squared): `mean_k ||P(J_k) - j^_k||` over the visible keypoints, in
  normalised crop coordinates `(u - S/2) / (S/2)` (so the loss does not depend on the training
  resolution), `P` the network's weak-perspective camera (`camera.project_hand_weak_perspective`).
  The norm is `sqrt(d^2 + eps^2) - eps` (eps 1e-6), finite in its gradient at zero error.
* `L_reg` (eq. 11): `||beta||^2` of the 10 predicted shape coefficients.

Batch terms average the per-example terms over the examples that carry the annotation: `sum_i m_i
l_i / max(sum_i m_i, 1)` (m = `has_pose`, `has_3d`, "any keypoint visible"; `L_reg` over all), so a
dataset without 3D neither adds to nor dilutes the 3D term. Everything is written for one example and
batched with `jax.vmap`; `hand_loss` puts the network in training mode (BN statistics over the batch).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..body.body_model import SmplxModel
from ..geometry.camera import project_hand_weak_perspective
from ..body.hand_model import HandModel, hand_joints
from ..regressors.outputs import fit_betas, hand_prediction_from_vector
from ..regressors.frankmocap import HandRegressor, hand_regressor_train_single
from .masks import masked_mean

__all__ = ["HandExample", "HandLossWeights", "combine_hand_terms", "hand_loss", "hand_loss_terms"]

_NORM_EPS = 1e-6


class HandLossWeights(NamedTuple):
    """The lambdas of eq. 12 (paper: 10, 100, 10, 0.1)."""

    pose: float = 10.0
    joints_3d: float = 100.0
    keypoints_2d: float = 10.0
    shape_reg: float = 0.1


class HandExample(NamedTuple):
    """One training example, arrays only (a batch is the same with a leading axis)."""

    image: Float[Array, "S S 3"]
    """The crop, BGR, `(x/255 - 0.5)/0.5` (the hand network's input), right hand (lefts mirrored)."""
    keypoints_2d: Float[Array, "21 2"]
    """Normalised crop coordinates `(u - S/2)/(S/2)`, OpenPose hand order."""
    visible: Float[Array, "21"]
    """1 where the 2D keypoint is annotated and visible, else 0."""
    keypoints_3d: Float[Array, "21 3"]
    """Metres, the crop's camera frame, rescaled by the middle knuckle (zeros where `has_3d` is 0)."""
    has_3d: Float[Array, ""]
    hand_pose: Float[Array, "15 3"]
    """Finger axis-angles as offsets from the model's mean hand (zeros where `has_pose` is 0)."""
    has_pose: Float[Array, ""]


def _safe_norm(x: Float[Array, "... D"]) -> Float[Array, "..."]:
    return jnp.sqrt(jnp.sum(x * x, axis=-1) + _NORM_EPS**2) - _NORM_EPS


def hand_loss_terms(
    model: SmplxModel, hand: HandModel, vector: Float[Array, "61"], example: HandExample,
    *, use_shape: bool = True,
) -> dict[str, Float[Array, ""]]:
    """The unweighted per-example terms of eq. 10-11 for one network output.

    Args:
        model, hand: the body model and its right-hand submodel (the network predicts right hands).
        vector: (61,) the network's output.
        example: the annotations (see `HandExample`).
        use_shape: False for table 2's "no-shape-params": the betas are replaced by zeros before
            posing (and `L_reg` is then 0).

    Returns:
        `{"pose", "joints_3d", "keypoints_2d", "shape_reg"}` (scalars) and the masks
        `{"has_pose", "has_3d", "has_2d"}`.
    """
    prediction = hand_prediction_from_vector(vector)
    betas = prediction.params.betas if use_shape else jnp.zeros_like(prediction.params.betas)
    params = prediction.params._replace(betas=fit_betas(betas, model.num_betas))
    joints = hand_joints(model, hand, params)  # (21, 3), relative to index1, crop camera frame

    pose_err = jnp.mean(jnp.sum((prediction.params.hand_pose - example.hand_pose) ** 2, axis=-1))
    rel_pred = joints - joints[:1]
    rel_gt = example.keypoints_3d - example.keypoints_3d[:1]
    joints_err = jnp.mean(jnp.sum((rel_pred - rel_gt) ** 2, axis=-1))

    size = example.image.shape[0]
    half = size / 2.0
    uv = (project_hand_weak_perspective(joints, prediction.camera, crop_size=size) - half) / half
    dist = _safe_norm(uv - example.keypoints_2d)
    n_visible = jnp.sum(example.visible)
    kp_err = jnp.sum(example.visible * dist) / jnp.maximum(n_visible, 1.0)

    return {
        "pose": pose_err,
        "joints_3d": joints_err,
        "keypoints_2d": kp_err,
        "shape_reg": jnp.sum(betas**2),
        "has_pose": example.has_pose,
        "has_3d": example.has_3d,
        "has_2d": (n_visible > 0).astype(vector.dtype),
    }


def combine_hand_terms(terms: dict[str, Float[Array, "B"]], weights: HandLossWeights):
    """Batch terms (masked means) and the weighted total of eq. 12.

    Returns:
        `(loss, batch_terms)`; batch_terms holds the four unweighted means.
    """
    batch = {
        "pose": masked_mean(terms["pose"], terms["has_pose"]),
        "joints_3d": masked_mean(terms["joints_3d"], terms["has_3d"]),
        "keypoints_2d": masked_mean(terms["keypoints_2d"], terms["has_2d"]),
        "shape_reg": jnp.mean(terms["shape_reg"]),
    }
    loss = (weights.pose * batch["pose"] + weights.joints_3d * batch["joints_3d"]
            + weights.keypoints_2d * batch["keypoints_2d"] + weights.shape_reg * batch["shape_reg"])
    return loss, batch


def hand_loss(
    net: HandRegressor, model: SmplxModel, hand: HandModel, batch: HandExample,
    weights: HandLossWeights = HandLossWeights(), *, use_shape: bool = True,
) -> tuple[Float[Array, ""], tuple[dict[str, Float[Array, ""]], dict]]:
    """Eq. 12 on a batch, the network in training mode.

    Args:
        net: the hand network (unfolded BN).
        model, hand: the body model and its right-hand submodel.
        batch: `HandExample` with a leading batch axis B.
        weights: the lambdas.
        use_shape: see `hand_loss_terms`.

    Returns:
        `(loss, (terms, batch_stats))`: the scalar loss; the four unweighted batch terms; the BN batch
        statistics (`resnet.update_running_stats`).
    """
    def one(image):
        return hand_regressor_train_single(net, image, axis_name="batch")

    vectors, stats = jax.vmap(one, axis_name="batch", out_axes=(0, None))(batch.image)
    terms = jax.vmap(lambda v, e: hand_loss_terms(model, hand, v, e, use_shape=use_shape))(vectors, batch)
    loss, batch_terms = combine_hand_terms(terms, weights)
    return loss, (batch_terms, stats)
