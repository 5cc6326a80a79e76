"""The body module's fine-tuning losses: SPIN's, with our SMPL-X (paper section 4.1).

The paper fine-tunes SPIN's HMR (`regressors.frankmocap.BodyRegressor`) with SMPL-X as the body model. The losses
are SPIN's (`nkolot/SPIN: train/trainer.py`, `Trainer.train_step` and its `keypoint_loss`,
`keypoint_3d_loss`, `smpl_losses`), evaluated on our SMPL-X posed by the predicted rotations:

    L = scale * ( w_kp * L_2D + w_kp * L_3D + w_pose * L_pose + w_beta * L_betas + L_cam )

* `L_2D`: `mean_{k, c} conf_k (P(J_k)_c - j_kc)^2` over the K keypoints and both coordinates, in
  normalised crop coordinates `(u - S/2) / (S/2)` in [-1, 1] (SPIN's `2 u / S - 1`; independent of the
  crop's resolution). `P` is our body camera (scale then translate, `camera.project_body_weak_perspective`),
  which in normalised coordinates is `(s X + tx, s Y + ty)`. SPIN averages over every keypoint of every
  example (an unannotated keypoint has confidence 0 and still counts in the mean); so does this term:
  a plain mean over the batch, no mask.
* `L_3D`: `mean_{k, c} ((J_k - pelvis) - (J^_k - pelvis^))_c^2`, both skeletons centred on the midpoint
  of their two hips (SPIN's pelvis, `(j[2] + j[3]) / 2` in its 24-joint order; here BODY_25's RHip (9)
  and LHip (12)), metres, over the examples with `has_3d`.
* `L_pose`: `mean ||R_j - R^_j||^2` over the 22 SMPL-X body rotations (root and 21 body joints) and their
  9 entries (SPIN's `MSELoss` on the rotation matrices), over the examples with `has_pose`. SMPL's
  joints 22/23 (the palms) do not exist in SMPL-X (FrankMocap drops them) and are not supervised.
* `L_betas`: `mean_i (beta_i - beta^_i)^2` over the 10 coefficients, examples with `has_betas` (EFT's
  pseudo ground truth has none: the paper ignores its shape).
* `L_cam`: `exp(-10 s)^2`, SPIN's term that keeps the camera scale `s` positive; a plain batch mean.

Masked batch terms are `sum_i m_i l_i / max(sum_i m_i, 1)` over the per-example means `l_i`, so a
batch without an annotation contributes 0 to that term (SPIN returns 0 there too) and a dataset without
it does not dilute it. For the examples that have it this equals SPIN's mean over the valid rows.

Weights (`BodyLossWeights`) default to SPIN's `utils/train_options.py` defaults: `keypoint_loss_weight`
5.0 (2D and 3D alike), `pose_loss_weight` 1.0, `beta_loss_weight` 0.001, `shape_loss_weight` 0 (its
per-vertex shape loss is therefore left out here) and the final `loss *= 60` of `train_step` (Adam is
almost invariant to that factor; it matters for logged values and for plain SGD). SPIN also weights its
25 OpenPose keypoints by `openpose_train_weight` 0 and its 24 ground-truth keypoints by
`gt_train_weight` 1: that choice belongs to the loader that fills the confidences (`training.eft`).

**Keypoints.** K = 25, OpenPose BODY_25 order (`integration.keypoints.OPENPOSE_BODY25_HANDS`, its
body rows): nose, neck, right shoulder/elbow/wrist, left shoulder/elbow/wrist, mid hip, right
hip/knee/ankle, left hip/knee/ankle, right/left eye, right/left ear, left big toe/small toe/heel, right
big toe/small toe/heel; each is a SMPL-X skeleton joint or vertex joint (`BODY_KEYPOINT_JOINT_IDS`,
indices into the 127 joints of `body_model.smplx_joints`). OpenPose's MidHip and hips sit a little off
SMPL-X's pelvis and hip joints; loaders of real data may lower their confidence
(`BODY_KEYPOINT_WEIGHTS`), synthetic bodies are exact. 3D joints use the same K joints.

**Frames.** 3D points are in the crop's camera frame (x right, y down, z away from the camera,
metres): SMPL-X posed with the network's root rotation, which includes the half turn about x that
makes the model (y up) upright in the image (`regressors.frankmocap.body_init_pose`). No translation: the
weak-perspective camera absorbs it.

Everything is written for one example and batched with `jax.vmap`; `body_loss` runs the network in
training mode (batch-statistics BN under the vmapped axis "batch") and returns the BN statistics for
`resnet.update_running_stats`. The predicted joints are computed from the rotation matrices directly
(`body_keypoints_3d`), not through axis-angle: the root is a half turn (angle pi) for every upright
body, where the matrix -> axis-angle map is not smooth.

The training samples (`BodySample`, numpy) that loaders produce (`training.eft.EftFits`,
`training.datasets.synthetic_bodies.SyntheticBodies`) become stacked `BodyBatch` arrays with
`body_training_batch`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..body import skeleton
from ..body.body_model import SmplxModel, blend_shapes, pose_correctives, pose_features, rest_joints, rigid_transform, skin
from ..integration.keypoints import OPENPOSE_BODY25_HANDS
from ..regressors.preprocess import body_network_input
from ..regressors.outputs import BodyPrediction, fit_betas
from ..regressors.frankmocap import BodyRegressor, body_regressor_train_single
from ..geometry.rotation import axis_angle_to_matrix
from .masks import masked_mean

__all__ = [
    "BODY_KEYPOINT_JOINT_IDS",
    "BODY_KEYPOINT_NAMES",
    "BODY_KEYPOINT_WEIGHTS",
    "NUM_BODY_KEYPOINTS",
    "NUM_SUPERVISED_ROTATIONS",
    "BodyBatch",
    "BodyLossWeights",
    "BodySample",
    "body_keypoints_3d",
    "body_loss",
    "body_loss_from_predictions",
    "body_loss_terms",
    "body_regressor_train_single",
    "body_training_batch",
    "hip_centred",
    "check_body_sample",
    "combine_body_terms",
    "normalised_body_projection",
]

NUM_BODY_KEYPOINTS = 25
"""K: OpenPose BODY_25 keypoints, each with a SMPL-X counterpart."""

BODY_KEYPOINT_NAMES: tuple[str, ...] = OPENPOSE_BODY25_HANDS.keypoint_names[:NUM_BODY_KEYPOINTS]
"""The K keypoints' names, BODY_25 order (`Nose`, `Neck`, `RShoulder`, ...)."""

BODY_KEYPOINT_JOINT_IDS: tuple[int, ...] = tuple(int(j) for j in OPENPOSE_BODY25_HANDS.joint_ids[:NUM_BODY_KEYPOINTS])
"""SMPL-X joint (index into the 127 joints; all < 76: skeleton or vertex joints) per keypoint."""

BODY_KEYPOINT_WEIGHTS: np.ndarray = OPENPOSE_BODY25_HANDS.weight_array[:NUM_BODY_KEYPOINTS].astype(np.float32)
"""(K,) 1 for exact correspondences, 0.5 for OpenPose's MidHip / RHip / LHip (approximate). Read-only."""
BODY_KEYPOINT_WEIGHTS.setflags(write=False)

NUM_SUPERVISED_ROTATIONS = 22
"""The pose loss compares SMPL joints 0-21 (root + 21 body joints): what SMPL-X takes from SPIN's 24."""

_RIGHT_HIP_KEYPOINT = BODY_KEYPOINT_NAMES.index("RHip")
_LEFT_HIP_KEYPOINT = BODY_KEYPOINT_NAMES.index("LHip")
_CAMERA_REG_RATE = 10.0  # SPIN: exp(-10 s)^2

assert all(j is not None for j in OPENPOSE_BODY25_HANDS.joint_ids[:NUM_BODY_KEYPOINTS])
assert BODY_KEYPOINT_NAMES[0] == "Nose" and BODY_KEYPOINT_NAMES[-1] == "RHeel"


# --------------------------------------------------------------------------------------------------
# Pytrees
# --------------------------------------------------------------------------------------------------


class BodyLossWeights(NamedTuple):
    """Loss weights; defaults SPIN's (`nkolot/SPIN: utils/train_options.py`, `train/trainer.py`)."""

    keypoints_2d: float = 5.0
    """SPIN `keypoint_loss_weight`."""
    joints_3d: float = 5.0
    """SPIN uses `keypoint_loss_weight` for the 3D keypoints as well."""
    pose: float = 1.0
    """SPIN `pose_loss_weight` (its `train_step` adds the pose term unweighted, i.e. with 1.0)."""
    betas: float = 0.001
    """SPIN `beta_loss_weight`."""
    camera: float = 1.0
    """The `exp(-10 s)^2` regulariser (SPIN adds it with weight 1)."""
    scale: float = 60.0
    """SPIN multiplies the total by 60 (`loss *= 60`)."""


class BodyBatch(NamedTuple):
    """One training example, arrays only; a batch is the same with a leading axis (`body_training_batch`)."""

    image: Float[Array, "S S 3"]
    """The square crop, **RGB**, `x / 255` then ImageNet mean / std (the body network's input)."""
    keypoints_2d: Float[Array, "K 2"]
    """(K, 2) normalised crop coordinates `(u - S/2) / (S/2)`, x right, y down; BODY_25 order."""
    keypoint_confidence: Float[Array, "K"]
    """(K,) per-keypoint weight >= 0 (0: not annotated)."""
    joints_3d: Float[Array, "K 3"]
    """(K, 3) metres, the crop's camera frame, BODY_25 order (zeros where `has_3d` is 0)."""
    has_3d: Float[Array, ""]
    body_pose: Float[Array, "22 3 3"]
    """(22, 3, 3) SMPL(-X) joint 0-21 rotations relative to the parent, joint 0 the global orientation in
    the camera frame (identities where `has_pose` is 0)."""
    has_pose: Float[Array, ""]
    betas: Float[Array, "10"]
    """(10,) shape coefficients (zeros where `has_betas` is 0)."""
    has_betas: Float[Array, ""]


class BodySample(NamedTuple):
    """One annotated body crop (numpy), what the body loaders yield. None: not annotated."""

    image: np.ndarray
    """(S, S, 3) uint8 **BGR** square crop (OpenCV order), the body roughly centred."""
    keypoints_2d: np.ndarray
    """(K, 2) float32 crop pixels, continuous, origin at the top-left *corner* of the top-left pixel
    (pixel (row, col) covers [col, col+1) x [row, row+1)), x right, y down; BODY_25 order."""
    keypoint_confidence: np.ndarray
    """(K,) float32 >= 0; 0 where not annotated."""
    joints_3d: np.ndarray | None = None
    """(K, 3) float32 metres, the crop's camera frame (x right, y down, z forward)."""
    body_pose: np.ndarray | None = None
    """(22, 3, 3) float32 rotation matrices, SMPL joints 0-21 (see `BodyBatch.body_pose`)."""
    betas: np.ndarray | None = None
    """(10,) float32 shape coefficients."""
    camera: np.ndarray | None = None
    """(3,) float32 `[s, tx, ty]`, our body camera of this crop, where known (synthetic data)."""
    dataset: str = ""
    sample_id: str = ""


def check_body_sample(sample: BodySample) -> BodySample:
    """Validate a sample's shapes, dtypes and finiteness; returns it unchanged.

    Raises:
        ValueError: one line naming the sample and what is wrong.
    """
    where = f"{sample.dataset or 'body sample'} {sample.sample_id}".strip()
    img = sample.image
    if (not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3
            or img.shape[0] != img.shape[1]):
        raise ValueError(f"{where}: image must be a square (S, S, 3) uint8 array, got "
                         f"{getattr(img, 'shape', None)} {getattr(img, 'dtype', type(img).__name__)}")
    k = NUM_BODY_KEYPOINTS
    fields = (("keypoints_2d", sample.keypoints_2d, (k, 2), True),
              ("keypoint_confidence", sample.keypoint_confidence, (k,), True),
              ("joints_3d", sample.joints_3d, (k, 3), False),
              ("body_pose", sample.body_pose, (NUM_SUPERVISED_ROTATIONS, 3, 3), False),
              ("betas", sample.betas, (10,), False),
              ("camera", sample.camera, (3,), False))
    for name, value, shape, required in fields:
        if value is None:
            if required:
                raise ValueError(f"{where}: {name} is required")
            continue
        value = np.asarray(value)
        if value.shape != shape:
            raise ValueError(f"{where}: {name} must have shape {shape}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: {name} has non-finite values")
    if np.any(np.asarray(sample.keypoint_confidence) < 0):
        raise ValueError(f"{where}: keypoint_confidence must be >= 0")
    return sample


# --------------------------------------------------------------------------------------------------
# Model keypoints and projection
# --------------------------------------------------------------------------------------------------


@jax.jit
def body_keypoints_3d(
    model: SmplxModel, rotmats: Float[Array, "R 3 3"], betas: Float[Array, "n"]
) -> Float[Array, "25 3"]:
    """The K = 25 BODY_25 keypoints of SMPL-X posed by body rotation matrices (no axis-angle round trip).

    SMPL-X as FrankMocap's body module builds it: `rotmats[0]` the global orientation, `rotmats[1:22]`
    the body joints (any further rows, SMPL's palms 22/23, are ignored), jaw and eyes at rest, both hands
    at the model's mean pose, expression zero. Equals `smplx_joints(model, body_prediction_to_smplx(...))`
    at `BODY_KEYPOINT_JOINT_IDS` (pose correctives included; `tests/test_body_training.py`).

    Args:
        model: the body model.
        rotmats: (R, 3, 3), R >= 22, rotations relative to the parent (joint 0 in the camera frame).
        betas: (n,) shape coefficients, trimmed or zero-padded to `model.num_betas`.

    Returns:
        (25, 3) keypoints, metres, the frame of `rotmats[0]` (the crop's camera frame), no translation.
    """
    if rotmats.ndim != 3 or rotmats.shape[0] < NUM_SUPERVISED_ROTATIONS or rotmats.shape[1:] != (3, 3):
        raise ValueError(f"expected (R >= 22, 3, 3) rotation matrices of one body, got {rotmats.shape}; "
                         "batch with jax.vmap")
    dtype = rotmats.dtype
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (3, 3, 3))  # jaw, left eye, right eye
    hands = jax.vmap(axis_angle_to_matrix)(
        jnp.concatenate([model.left_hand_mean, model.right_hand_mean]).astype(dtype))
    full = jnp.concatenate([rotmats[:NUM_SUPERVISED_ROTATIONS], eye, hands])  # (55, 3, 3)
    coeffs = jnp.concatenate([fit_betas(betas.astype(dtype), model.num_betas),
                              jnp.zeros(model.num_expression, dtype)])
    posed_joints, transforms = rigid_transform(full, rest_joints(model, coeffs), model.parents)
    nv = len(skeleton.VERTEX_JOINT_IDS)  # the model's first 21 keypoint vertices are the vertex joints
    v_shaped = model.keypoint_v_template[:nv] + blend_shapes(coeffs, model.keypoint_shapedirs[:, :nv])
    v_posed = v_shaped + pose_correctives(pose_features(full), model.keypoint_posedirs[:, :nv])
    vertex_joints = skin(v_posed, transforms, model.keypoint_skin_joints[:nv], model.keypoint_skin_weights[:nv])
    return jnp.concatenate([posed_joints, vertex_joints])[np.asarray(BODY_KEYPOINT_JOINT_IDS)]


def normalised_body_projection(points: Float[Array, "N 3"], camera: Float[Array, "3"]) -> Float[Array, "N 2"]:
    """Our body camera in normalised crop coordinates: `(s X + tx, s Y + ty)`.

    This is `(project_body_weak_perspective(points, camera, S) - S/2) / (S/2)` for any crop side S.

    Args:
        points: (N, 3) metres, the crop's camera frame.
        camera: (3,) `[s, tx, ty]`.

    Returns:
        (N, 2) normalised crop coordinates in [-1, 1] across the crop.
    """
    return camera[0] * points[:, :2] + camera[None, 1:]


# --------------------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------------------


def hip_centred(points: Float[Array, "... K 3"]) -> Float[Array, "... K 3"]:
    """Keypoints relative to the midpoint of the two hips (SPIN's pelvis); any leading axes, jax or numpy."""
    pelvis = 0.5 * (points[..., _RIGHT_HIP_KEYPOINT, :] + points[..., _LEFT_HIP_KEYPOINT, :])
    return points - pelvis[..., None, :]


def body_loss_terms(model: SmplxModel, outputs: BodyPrediction, batch: BodyBatch) -> dict[str, Float[Array, ""]]:
    """SPIN's unweighted per-example terms for one network output (see the module docstring).

    Args:
        model: the body model (SMPL-X).
        outputs: one example's prediction: rotmats (24, 3, 3) (or at least 22 rows), betas (10,),
            camera (3,) `[s, tx, ty]`.
        batch: one example's annotations (`BodyBatch` without a batch axis).

    Returns:
        Scalars `{"keypoints_2d", "joints_3d", "pose", "betas", "camera"}` and the masks
        `{"has_3d", "has_pose", "has_betas"}` (floats 0 / 1).
    """
    rotmats, betas, camera = outputs
    joints = body_keypoints_3d(model, rotmats, betas)  # (K, 3)

    uv = normalised_body_projection(joints, camera)
    kp_err = jnp.mean(batch.keypoint_confidence[:, None] * (uv - batch.keypoints_2d) ** 2)

    joints_err = jnp.mean((hip_centred(joints) - hip_centred(batch.joints_3d)) ** 2)
    pose_err = jnp.mean((rotmats[:NUM_SUPERVISED_ROTATIONS] - batch.body_pose) ** 2)
    betas_err = jnp.mean((betas - batch.betas) ** 2)
    camera_reg = jnp.exp(-_CAMERA_REG_RATE * camera[0]) ** 2

    dtype = kp_err.dtype
    return {
        "keypoints_2d": kp_err,
        "joints_3d": joints_err,
        "pose": pose_err,
        "betas": betas_err,
        "camera": camera_reg,
        "has_3d": jnp.asarray(batch.has_3d, dtype),
        "has_pose": jnp.asarray(batch.has_pose, dtype),
        "has_betas": jnp.asarray(batch.has_betas, dtype),
    }


def combine_body_terms(
    terms: dict[str, Float[Array, "B"]], weights: BodyLossWeights = BodyLossWeights()
) -> tuple[Float[Array, ""], dict[str, Float[Array, ""]]]:
    """Batch terms (plain or masked means of the per-example terms) and the weighted total.

    Args:
        terms: `body_loss_terms` over a batch (each entry (B,)).
        weights: the weights.

    Returns:
        `(loss, batch_terms)`: the scalar `scale * sum_t w_t term_t`; batch_terms the five unweighted
        batch means `{"keypoints_2d", "joints_3d", "pose", "betas", "camera"}`.
    """
    batch = {
        "keypoints_2d": jnp.mean(terms["keypoints_2d"]),
        "joints_3d": masked_mean(terms["joints_3d"], terms["has_3d"]),
        "pose": masked_mean(terms["pose"], terms["has_pose"]),
        "betas": masked_mean(terms["betas"], terms["has_betas"]),
        "camera": jnp.mean(terms["camera"]),
    }
    loss = (weights.keypoints_2d * batch["keypoints_2d"] + weights.joints_3d * batch["joints_3d"]
            + weights.pose * batch["pose"] + weights.betas * batch["betas"] + weights.camera * batch["camera"])
    return weights.scale * loss, batch


@jax.jit
def body_loss_from_predictions(
    model: SmplxModel, predictions: BodyPrediction, batch: BodyBatch,
    weights: BodyLossWeights = BodyLossWeights(),
) -> tuple[Float[Array, ""], dict[str, Float[Array, ""]]]:
    """The batch loss of given predictions (no network): `vmap(body_loss_terms)` then `combine_body_terms`.

    Args:
        model: the body model.
        predictions: `BodyPrediction` with a leading batch axis B (rotmats (B, 24, 3, 3), ...).
        batch: `BodyBatch` with the same leading axis.
        weights: the weights.

    Returns:
        `(loss, batch_terms)` as `combine_body_terms`.
    """
    terms = jax.vmap(lambda p, b: body_loss_terms(model, p, b))(predictions, batch)
    return combine_body_terms(terms, weights)


def body_loss(
    model: SmplxModel, net: BodyRegressor, batch: BodyBatch, weights: BodyLossWeights = BodyLossWeights(),
) -> tuple[Float[Array, ""], tuple[dict[str, Float[Array, ""]], dict]]:
    """SPIN's loss on a batch, the network in training mode; pure, for `jax.jit` / `jax.value_and_grad`.

    Args:
        model: the body model (constants; no gradient is taken with respect to it).
        net: the body network (unfolded BN parameters).
        batch: `BodyBatch` with a leading batch axis B (B >= 1; the BN statistics are the batch's).
        weights: the loss weights.

    Returns:
        `(loss, (batch_terms, batch_stats))`: the scalar loss; the five unweighted batch terms; the BN
        batch statistics (apply with `resnet.update_running_stats`).
    """
    def one(image):
        return body_regressor_train_single(net, image, axis_name="batch")

    (rotmats, betas, camera), stats = jax.vmap(one, axis_name="batch", out_axes=(0, None))(batch.image)
    loss, batch_terms = body_loss_from_predictions(model, BodyPrediction(rotmats, betas, camera), batch, weights)
    return loss, (batch_terms, stats)


# --------------------------------------------------------------------------------------------------
# Samples -> batch arrays (numpy, load-time work)
# --------------------------------------------------------------------------------------------------


def _normalise_image(image_bgr: np.ndarray, size: int | None) -> np.ndarray:
    if size is not None and image_bgr.shape[0] != size:
        interpolation = cv2.INTER_AREA if size < image_bgr.shape[0] else cv2.INTER_LINEAR
        image_bgr = cv2.resize(image_bgr, (size, size), interpolation=interpolation)
    return body_network_input(image_bgr[:, :, ::-1])


def body_training_batch(
    samples: Sequence[BodySample], image_size: int | None = None, dtype=np.float32
) -> BodyBatch:
    """Stack body samples (synthetic or EFT) into the loss's `BodyBatch` arrays.

    Crops are turned into the network's input (BGR -> RGB, `x / 255`, ImageNet mean / std) and, if
    `image_size` is given, resized to it first (`cv2.INTER_AREA` down, bilinear up). Keypoints become
    normalised crop coordinates `u / (S/2) - 1`, which a square resize leaves unchanged. Missing
    annotations become zeros (identity rotations for the pose) with their `has_*` flag 0.

    Args:
        samples: B >= 1 samples; their crops must all have one size unless `image_size` is given.
        image_size: side of the network input, pixels; None keeps the samples' size.
        dtype: float dtype of every array.

    Returns:
        `BodyBatch` with a leading axis B (numpy arrays; `jnp.asarray` or a jit boundary moves them).

    Raises:
        ValueError: no samples, mixed crop sizes without `image_size`, or a malformed sample.
    """
    if len(samples) == 0:
        raise ValueError("body_training_batch needs at least one sample")
    for s in samples:
        check_body_sample(s)
    sizes = {s.image.shape[0] for s in samples}
    if image_size is None and len(sizes) > 1:
        raise ValueError(f"samples have crops of different sizes {sorted(sizes)}; pass image_size")
    k = NUM_BODY_KEYPOINTS
    identity = np.broadcast_to(np.eye(3), (NUM_SUPERVISED_ROTATIONS, 3, 3))

    def field(s: BodySample, name: str, empty: np.ndarray) -> tuple[np.ndarray, float]:
        value = getattr(s, name)
        return (empty, 0.0) if value is None else (np.asarray(value), 1.0)

    rows = []
    for s in samples:
        half = s.image.shape[0] / 2.0
        joints, has_3d = field(s, "joints_3d", np.zeros((k, 3)))
        pose, has_pose = field(s, "body_pose", identity)
        betas, has_betas = field(s, "betas", np.zeros(10))
        rows.append(BodyBatch(
            image=_normalise_image(s.image, image_size),
            keypoints_2d=np.asarray(s.keypoints_2d, np.float64) / half - 1.0,
            keypoint_confidence=np.asarray(s.keypoint_confidence),
            joints_3d=joints, has_3d=np.asarray(has_3d),
            body_pose=pose, has_pose=np.asarray(has_pose),
            betas=betas, has_betas=np.asarray(has_betas)))
    return BodyBatch(*(np.stack([np.asarray(getattr(r, f), dtype) for r in rows]) for f in BodyBatch._fields))
