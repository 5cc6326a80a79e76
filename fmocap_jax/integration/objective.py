"""The integration objective (paper eq. 9), `F = F_2d + F_pri`, written as residuals.

Levenberg-Marquardt minimises `0.5 * sum(r**2)`, so every term is a residual vector whose squared
norm is the term's cost. Units: 2D errors are in **body-crop pixels** (the 224 crop of the body
module, whose camera the whole body shares), so the weights do not depend on the image size;
rotations in radians; shape coefficients unitless.

F_2d, one residual pair per keypoint k (detector keypoint `x_k`, confidence `c_k`, table weight
`t_k`, part weight `w_part`):

    e_k   = Pi(c_w, J_w[k]) - x_k                                   (body camera, crop pixels)
    r_k   = sqrt(w_part t_k c_k) * rho(e_k)
    rho(e) = e * sigma / sqrt(|e|^2 + sigma^2)  (Geman-McClure: |rho(e)|^2 = sigma^2 |e|^2 / (|e|^2 + sigma^2))

F_pri, the regressors' outputs as a prior, a shape regulariser and joint-angle limits:

    body pose      sqrt(w_bp) (theta_w - theta_b)      global orientation + body joints, wrists excluded
    hand pose      sqrt(w_hp) (z + (theta_init - theta_h) B^T)   finger-pose coordinates z (see below)
    hand orient    sqrt(w_ho) (G_wrist(theta_w) - R(phi_h))      Frobenius, each hand that was found
    shape          sqrt(w_s + w_sr) (beta_w - beta*),  beta* = w_s beta_b / (w_s + w_sr)
                   (the sum of closeness to the body module's beta and a pull toward zero)
    joint limits   sqrt(w_lim) (relu(lo - a) + relu(a - hi))  per limited axis-angle component a
    upright        sqrt(w_up) u relu(cos(45 deg) - up(phi_w) . up_cam)     one residual
                   (u = 1 where the person's legs are unseen, else 0; see below)

The upright term holds a person whose legs are unseen (every knee and ankle keypoint of confidence
0: legs behind a table, a portrait cut at the waist) from tipping over. The hips do not count:
MediaPipe reports a seated person's hips seen at the table's edge (a group photo of six seated
people: every hip at confidence 1, four people with neither knee nor ankle seen, tilted up to
67 degrees without this term). Such a body's
root orientation is barely constrained by the keypoints left (shoulders, arms, face), and the
optimisation can turn it far toward or away from the camera, or onto its side. `up(phi_w)` is the
body's up axis (the model frame's +y) turned by the global orientation into the camera frame,
`up_cam` the camera's up (`geometry.camera.UPRIGHT` applied to +y: image up); their dot product is
the cosine of the body's tilt from upright. Up to `UPRIGHT_FREE_DEG` (45 degrees) the term is zero,
so leaning and turning stay free; beyond it the residual grows with the cosine's shortfall. Where a
leg keypoint is seen, the legs place the body and the term is off.

Each term is one function here, the only place it is written: `keypoint_residuals` (F_2d, or
`keypoint_residuals_from_joints` given the model keypoints), `body_pose_prior`, `hand_pose_prior`,
`hand_orient_prior`, `shape_prior`, `joint_limit_prior` and `upright_prior`. `optimize` stacks them into the
solver's residual vector and differentiates them (its closed-form Jacobian composes the same
functions with the kinematics' derivatives).

The fingers are fitted in `k` coordinates per hand: `theta_hand = theta_init + z B` with `B` the
model's first k hand-PCA components (`hands_components*`, orthonormal rows) or, for k = 45, the
identity. The hand-pose prior is written in those coordinates (the projection of the distance to
the hand module's pose on the span, exact when the initial fingers are the hand module's, as they
are here).

The joint limits bound the axis-angle components of the full pose (mean hand included) of the
knees (flexion about x), the elbows (about y) and the four fingers of each hand (about z),
in the SMPL-X rest frame (y up, T-pose, palms down). Axis-angle components equal Euler angles only
to first order; as limits they are meant to stop hyperextension, not to model anatomy exactly.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..body.skeleton import HAND_ORDER
from ..geometry.camera import UPRIGHT, CropInfo, image_to_crop, project_body_weak_perspective
from ..geometry.rotation import axis_angle_to_matrix
from .keypoints import KeypointSet
from .kinematics import fitting_keypoints

__all__ = [
    "FitWeights",
    "JOINT_LIMITS",
    "KeypointObservation",
    "LEG_JOINTS",
    "UPRIGHT_FREE_DEG",
    "WRIST_POSE_ROWS",
    "as_weight",
    "body_pose_prior",
    "geman_mcclure",
    "hand_orient_prior",
    "hand_pose_prior",
    "joint_limit_prior",
    "joint_limit_residuals",
    "keypoint_residuals",
    "keypoint_residuals_from_joints",
    "keypoint_weights",
    "mean_reprojection_px",
    "reprojection_errors",
    "safe_sqrt",
    "sanitize_observation",
    "shape_prior",
    "upright_prior",
    "legs_unseen",
]


def as_weight(x) -> Array:
    """A traced float leaf of the default float dtype (the converter of every weight field).
    A Python or numpy number is cast in numpy and copied to the device (no XLA program)."""
    dtype = jnp.result_type(float)
    if isinstance(x, jax.Array):  # tracers included
        return jnp.asarray(x, dtype=dtype)
    return jax.device_put(np.asarray(x, dtype=dtype))


class FitWeights(eqx.Module):
    """The objective's weights: array leaves (traced under jit, so changing one never recompiles;
    differentiable, so gradients with respect to them are available)."""

    body_keypoints: Array = eqx.field(default=1.0, converter=as_weight)
    """Per body keypoint, per body-crop pixel squared."""
    hand_keypoints: Array = eqx.field(default=1.0, converter=as_weight)
    """Per hand keypoint, per body-crop pixel squared."""
    robust_scale: Array = eqx.field(default=8.0, converter=as_weight)
    """Geman-McClure sigma, body-crop pixels: errors well above it count little."""
    body_pose: Array = eqx.field(default=100.0, converter=as_weight)
    """Closeness of the global orientation and body pose (wrists excluded) to the body module, per rad^2."""
    hand_pose: Array = eqx.field(default=10.0, converter=as_weight)
    """Closeness of the finger poses to the hand modules, per rad^2."""
    hand_orient: Array = eqx.field(default=100.0, converter=as_weight)
    """Closeness of the wrists' global orientation to the hand modules' (squared Frobenius distance)."""
    shape: Array = eqx.field(default=10.0, converter=as_weight)
    """Closeness of the betas to the body module's."""
    shape_regularizer: Array = eqx.field(default=1.0, converter=as_weight)
    """Pull of the betas toward the mean shape (zero)."""
    joint_limits: Array = eqx.field(default=1.0e4, converter=as_weight)
    """Per rad^2 beyond a joint limit."""
    upright: Array = eqx.field(default=1.0e3, converter=as_weight)
    """Of the upright term (a person whose legs are unseen), per unit of the tilt's cosine below
    cos(45 deg), squared: at 60 degrees of tilt (shortfall 0.21) its squared norm is 43, what a
    3.8 crop-pixel error on each of 3 keypoints costs at the default keypoint weight and 35 times
    what the landmark body's pose prior (weight 10) charges for turning the root 20 degrees: it
    overrules the prior's root but not clear 2D evidence."""


class KeypointObservation(NamedTuple):
    """The 2D keypoints of one person in one frame."""

    points: Float[Array, "K 2"]
    """`(x, y)` original-image pixels, in the keypoint set's order."""
    confidence: Float[Array, "K"]
    """Detector confidence in [0, 1]; 0 marks a missing keypoint (its point is then ignored)."""
    crop: CropInfo
    """The body crop (`preprocess.body_crop`): the body camera's pixels in the image."""


def _rad(deg: float) -> float:
    return float(np.deg2rad(deg))


def _finger_limits() -> list[tuple[int, int, float, float]]:
    rows = []
    for side, joints in (("left", skeleton.LEFT_HAND_JOINTS), ("right", skeleton.RIGHT_HAND_JOINTS)):
        sign = 1.0 if side == "right" else -1.0  # right fingers curl about +z, left (mirrored) about -z
        for joint in joints[:12]:  # index, middle, pinky, ring (the thumbs are left free)
            lo, hi = -_rad(25.0), _rad(110.0)
            rows.append((joint, 2, lo, hi) if sign > 0 else (joint, 2, -hi, -lo))
    return rows


JOINT_LIMITS: tuple[tuple[int, int, float, float], ...] = (
    (skeleton.JOINT_NAMES.index("left_knee"), 0, -_rad(5.0), _rad(160.0)),
    (skeleton.JOINT_NAMES.index("right_knee"), 0, -_rad(5.0), _rad(160.0)),
    (skeleton.JOINT_NAMES.index("left_elbow"), 1, -_rad(160.0), _rad(5.0)),
    (skeleton.JOINT_NAMES.index("right_elbow"), 1, -_rad(5.0), _rad(160.0)),
    *_finger_limits(),
)
"""`(joint, axis-angle component, lower, upper)` radians, on the full pose (mean hand included)."""


def geman_mcclure(errors: Float[Array, "K 2"], scale: Float[Array, ""]) -> Float[Array, "K 2"]:
    """Residual form of the Geman-McClure penalty: `e sigma / sqrt(|e|^2 + sigma^2)` per 2D error.

    Its squared norm is `sigma^2 |e|^2 / (|e|^2 + sigma^2)`: |e|^2 for small errors, at most sigma^2.
    Smooth everywhere (no square root of |e| alone), so the gradient is finite at zero error.
    """
    squared = jnp.sum(errors * errors, axis=-1, keepdims=True)
    return errors * (scale / jnp.sqrt(squared + scale * scale))


def safe_sqrt(x: Array) -> Array:
    """sqrt with a zero (not infinite) derivative at 0, for weights that switch a term off."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def sanitize_observation(observation: KeypointObservation) -> tuple[Array, Array]:
    """Points with missing or non-finite entries zeroed, and their confidences set to 0."""
    points = jnp.asarray(observation.points)
    conf = jnp.asarray(observation.confidence)
    ok = jnp.all(jnp.isfinite(points), axis=-1) & jnp.isfinite(conf) & (conf > 0)
    return jnp.where(ok[:, None], points, 0.0), jnp.where(ok, jnp.clip(conf, 0.0, 1.0), 0.0)


def keypoint_weights(weights: FitWeights, keypoints: KeypointSet, conf: Float[Array, "K"]) -> Float[Array, "K"]:
    """Per-keypoint weight `w_part * t_k * c_k` of the 2D term."""
    hand = keypoints.part_mask("left_hand") | keypoints.part_mask("right_hand")
    part = jnp.where(jnp.asarray(hand), weights.hand_keypoints, weights.body_keypoints)
    return part * jnp.asarray(keypoints.weight_array, conf.dtype) * conf


def reprojection_errors(
    joints: Float[Array, "K 3"], camera: Float[Array, "3"], observation: KeypointObservation
) -> Float[Array, "K 2"]:
    """`Pi(c, J) - x` in body-crop pixels for the model keypoints `joints` (keypoint-set order)."""
    points, _ = sanitize_observation(observation)
    return project_body_weak_perspective(joints, camera) - image_to_crop(points, observation.crop)


def mean_reprojection_px(
    joints: Float[Array, "K 3"], camera: Float[Array, "3"], observation: KeypointObservation,
    keypoints: KeypointSet,
) -> Float[Array, ""]:
    """Mean 2D error in original-image pixels over the observed, mapped keypoints (0 if none)."""
    _, conf = sanitize_observation(observation)
    used = (conf > 0) & jnp.asarray(keypoints.weight_array > 0)
    err = jnp.linalg.norm(reprojection_errors(joints, camera, observation), axis=-1) / observation.crop.scale_ratio
    count = jnp.sum(used)
    return jnp.where(count > 0, jnp.sum(jnp.where(used, err, 0.0)) / jnp.maximum(count, 1), 0.0)


def joint_limit_residuals(full_pose: Float[Array, "55 3"]) -> Float[Array, "L"]:
    """`relu(lo - a) + relu(a - hi)` for each `JOINT_LIMITS` row."""
    joints = np.array([r[0] for r in JOINT_LIMITS])
    comps = np.array([r[1] for r in JOINT_LIMITS])
    lo = jnp.asarray([r[2] for r in JOINT_LIMITS], full_pose.dtype)
    hi = jnp.asarray([r[3] for r in JOINT_LIMITS], full_pose.dtype)
    a = full_pose[joints, comps]
    return jax.nn.relu(lo - a) + jax.nn.relu(a - hi)


WRIST_POSE_ROWS: tuple[int, ...] = tuple(skeleton.WRIST_JOINTS[side] - 1 for side in HAND_ORDER)
"""`body_pose` rows of the wrists (`HAND_ORDER`), which the body-pose prior leaves free."""

_BODY_PRIOR_ROWS = np.array([r for r in range(skeleton.NUM_BODY_JOINTS) if r not in WRIST_POSE_ROWS], np.int32)


def body_pose_prior(
    weights: FitWeights, global_orient: Float[Array, "3"], body_pose: Float[Array, "21 3"], prior: SmplxParams
) -> Float[Array, "20 3"]:
    """`sqrt(w_bp) (theta_w - theta_b)`: the global orientation and the body joints but the wrists
    (axis-angle, radians) against the body module's (`prior`). Row 0 the global orientation."""
    body = jnp.concatenate([global_orient[None], body_pose[_BODY_PRIOR_ROWS]])
    body_prior = jnp.concatenate([prior.global_orient[None], prior.body_pose[_BODY_PRIOR_ROWS]])
    return safe_sqrt(weights.body_pose) * (body - body_prior)


def hand_pose_prior(
    weights: FitWeights, coords: Float[Array, "2 k"], init_hand_pose: Float[Array, "2 15 3"],
    prior_hand_pose: Float[Array, "2 15 3"], bases: Float[Array, "2 k 45"],
) -> Float[Array, "2 k"]:
    """`sqrt(w_hp) (z + (theta_init - theta_h) B^T)` per hand (`HAND_ORDER`): the fitted finger
    coordinates `coords` (the fingers are `theta_init + z B`) against the hand module's pose
    `prior_hand_pose`, projected on the span of the basis `B` (orthonormal rows)."""
    start = (init_hand_pose - prior_hand_pose).reshape(2, -1)
    return safe_sqrt(weights.hand_pose) * (coords + jnp.einsum("hp,hkp->hk", start, bases))


def hand_orient_prior(
    weights: FitWeights, wrist_rotmats: Float[Array, "2 3 3"], target_rotmats: Float[Array, "2 3 3"],
    hands_used: Float[Array, "2"],
) -> Float[Array, "2 3 3"]:
    """`sqrt(w_ho) (G_wrist - R(phi_h))` per hand (`HAND_ORDER`): the wrists' global rotations
    against the hand modules' (camera frame), zero for a hand without a prediction (`hands_used`
    False). Linear in `wrist_rotmats`."""
    scale = safe_sqrt(weights.hand_orient) * jnp.asarray(hands_used, wrist_rotmats.dtype)
    return scale[:, None, None] * (wrist_rotmats - target_rotmats)


def shape_prior(weights: FitWeights, betas: Float[Array, "B"], prior_betas: Float[Array, "B"]) -> Float[Array, "B"]:
    """`sqrt(w_s + w_sr) (beta_w - beta*)`, `beta* = w_s beta_b / (w_s + w_sr)`: closeness to the
    body module's betas (`prior_betas`) and a pull toward zero in one residual (equal to their sum
    up to a constant); zero where both weights are."""
    total = weights.shape + weights.shape_regularizer
    target = jnp.where(total > 0, weights.shape / jnp.where(total > 0, total, 1.0), 0.0) * prior_betas
    return safe_sqrt(total) * (betas - target)


def joint_limit_prior(weights: FitWeights, full_pose: Float[Array, "55 3"]) -> Float[Array, "L"]:
    """`sqrt(w_lim) (relu(lo - a) + relu(a - hi))` for each `JOINT_LIMITS` row of the full pose
    (mean hand included, axis-angle radians)."""
    return safe_sqrt(weights.joint_limits) * joint_limit_residuals(full_pose)


LEG_JOINTS = ("left_knee", "right_knee", "left_ankle", "right_ankle")
"""The skeleton joints whose keypoints say that a person's legs are seen (any of them of confidence
above 0: the upright term is off); the hips are the torso's (see the module docstring)."""
UPRIGHT_FREE_DEG = 45.0
"""Tilt from upright, degrees, that the upright term leaves free (a seated person leans, a bowing
one bends at the hips, not at the root, in the model)."""
_LEG_JOINT_IDS = frozenset(skeleton.JOINT_NAMES.index(name) for name in LEG_JOINTS)


def legs_unseen(keypoints: KeypointSet, observation: KeypointObservation) -> Float[Array, ""]:
    """1.0 where the set has leg keypoints (`LEG_JOINTS`) and every one of them is unseen
    (confidence 0 or not finite) in `observation`, else 0.0 (the upright term's switch)."""
    rows = np.array([k for k, j in enumerate(keypoints.joint_ids) if j in _LEG_JOINT_IDS], np.int32)
    _, conf = sanitize_observation(observation)
    if not len(rows):
        return jnp.zeros((), conf.dtype)
    return jnp.all(conf[rows] <= 0).astype(conf.dtype)


def upright_prior(weights: FitWeights, global_orient: Float[Array, "3"], unseen: Float[Array, ""]
                  ) -> Float[Array, "1"]:
    """`sqrt(w_up) u relu(cos(UPRIGHT_FREE_DEG) - up(phi) . up_cam)`: zero while the body's up axis
    (model +y turned by `global_orient`, axis-angle, camera frame) is within 45 degrees of the
    camera's up (`UPRIGHT` applied to +y), growing with the tilt's cosine beyond; `unseen` is
    `legs_unseen` (0 switches the term off)."""
    body_up = axis_angle_to_matrix(global_orient)[:, 1]
    camera_up = jnp.asarray(UPRIGHT[:, 1], global_orient.dtype)
    shortfall = jax.nn.relu(float(np.cos(np.deg2rad(UPRIGHT_FREE_DEG))) - body_up @ camera_up)
    return (safe_sqrt(weights.upright) * unseen * shortfall)[None]


def keypoint_residuals(
    model: SmplxModel, params: SmplxParams, camera: Float[Array, "3"], observation: KeypointObservation,
    weights: FitWeights, keypoints: KeypointSet, robust: bool = True,
) -> Float[Array, "K 2"]:
    """F_2d as residuals: `sqrt(w_part t_k c_k) rho(Pi(c, J_k) - x_k)` per keypoint (body-crop pixels).

    The model keypoints come from `kinematics.fitting_keypoints` (closed-form Jacobian); `robust`
    (static) selects Geman-McClure, else plain errors.
    """
    joints = fitting_keypoints(model, full_pose(model, params), shape_coefficients(params),
                               tuple(keypoints.model_joint_ids))
    return keypoint_residuals_from_joints(joints, camera, observation, weights, keypoints, robust)


def keypoint_residuals_from_joints(
    joints: Float[Array, "K 3"], camera: Float[Array, "3"], observation: KeypointObservation,
    weights: FitWeights, keypoints: KeypointSet, robust: bool = True,
) -> Float[Array, "K 2"]:
    """`keypoint_residuals` given the model keypoints. Residual k depends on joint k and the camera
    only (the fit's Jacobian relies on this)."""
    errors = reprojection_errors(joints, camera, observation)
    if robust:
        errors = geman_mcclure(errors, weights.robust_scale)
    _, conf = sanitize_observation(observation)
    return safe_sqrt(keypoint_weights(weights, keypoints, conf))[:, None] * errors
