"""Synthetic whole-body clips with known truth, for testing and benchmarking the integration.

`synthetic_clip` draws plausible whole-body poses, images their keypoints with a weak-perspective
body camera (plus pixel noise), and makes regressor-like predictions of them: every body joint off
by a rotation of `joint_error_deg` about a random axis, the wrists by `wrist_error_deg` (the body
module's known weakness, paper section 3.3), the hands' global orientations by
`hand_orient_error_deg`, the fingers by `finger_error_deg`, the shape and camera slightly. It is
the "recovery" setting of `tests/test_integration_optimize.py` and `experiments/bench_integration.py`.

Every random draw has its own key. The frames are one jit-compiled program that takes the model as an
argument, so it compiles once per process for each frame count, dtype, keypoint set and error setting
(~25 s on the 2-core machine), whatever the key and the model (of the same sizes).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..body.skeleton import HAND_ORDER
from ..geometry.camera import DEFAULT_HAND_CAMERA, CropInfo, crop_to_image, project_body_weak_perspective
from ..body.hand_model import HandParams
from ..regressors.outputs import BodyPrediction, HandPrediction
from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle, perturb_rotations
from .copy_paste import WholeBody
from .keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from .kinematics import keypoints_3d
from .objective import KeypointObservation
from .wrist import wrist_global_rotmats

__all__ = ["SyntheticClip", "synthetic_clip", "wrist_global_error_deg"]

_J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}


class SyntheticClip(NamedTuple):
    """A clip of T frames (every field has a leading frame axis)."""

    truth: WholeBody
    body: BodyPrediction
    left_hand: HandPrediction
    """Un-flipped left-hand predictions (as `copy_and_paste` takes them)."""
    right_hand: HandPrediction
    hands_present: Bool[Array, "T 2"]
    observation: KeypointObservation


def _truth_params(model: SmplxModel, key, dtype) -> tuple[SmplxParams, Array, CropInfo]:
    keys = jax.random.split(key, 17)  # one key per draw
    u = lambda k, shape, lo, hi: jax.random.uniform(k, shape, dtype, lo, hi)  # noqa: E731
    body = jax.random.normal(keys[0], (21, 3), dtype) * 0.12
    set_ = lambda pose, name, comp, value: pose.at[_J[name] - 1, comp].add(value)  # noqa: E731
    body = set_(body, "left_knee", 0, u(keys[1], (), 0.0, 1.2))
    body = set_(body, "right_knee", 0, u(keys[2], (), 0.0, 1.2))
    body = set_(body, "left_elbow", 1, -u(keys[3], (), 0.1, 1.4))
    body = set_(body, "right_elbow", 1, u(keys[4], (), 0.1, 1.4))
    body = set_(body, "left_shoulder", 2, -u(keys[5], (), 0.0, 1.1))
    body = set_(body, "right_shoulder", 2, u(keys[6], (), 0.0, 1.1))
    yaw = u(keys[7], (), -0.5, 0.5)
    flip = axis_angle_to_matrix(jnp.array([np.pi, 0.0, 0.0], dtype))  # y up (model) -> y down (image)
    turn = axis_angle_to_matrix(jnp.stack([jnp.zeros((), dtype), yaw, jnp.zeros((), dtype)]))
    global_orient = matrix_to_axis_angle(flip @ turn)
    curl = jnp.zeros((15, 3), dtype).at[:12, 2].set(u(keys[8], (12,), -0.1, 0.7))
    right = curl + jax.random.normal(keys[9], (15, 3), dtype) * 0.05
    left = (curl + jax.random.normal(keys[10], (15, 3), dtype) * 0.05) * jnp.asarray([1.0, -1.0, -1.0], dtype)[None]
    betas = jax.random.normal(keys[11], (model.num_betas,), dtype) * 0.5
    params = SmplxParams.zeros(model, dtype)._replace(
        global_orient=global_orient, body_pose=body, left_hand_pose=left, right_hand_pose=right, betas=betas)
    camera = jnp.stack([u(keys[12], (), 0.8, 1.0), u(keys[13], (), -0.1, 0.1), u(keys[14], (), -0.1, 0.1)])
    side = u(keys[15], (), 300.0, 600.0)
    crop = CropInfo(scale_ratio=224.0 / side, top_left=u(keys[16], (2,), 0.0, 200.0))
    return params, camera, crop


def _frame(model, keypoints: KeypointSet, key, dtype, noise_px, joint_error_deg, wrist_error_deg,
           hand_orient_error_deg, finger_error_deg, missing_fraction):
    keys = jax.random.split(key, 12)  # one key per draw (per hand for the hands')
    truth, camera, crop = _truth_params(model, keys[0], dtype)
    joints = keypoints_3d(model, full_pose(model, truth), shape_coefficients(truth),
                          tuple(keypoints.model_joint_ids))
    points = crop_to_image(project_body_weak_perspective(joints, camera), crop)
    points = points + jax.random.normal(keys[1], points.shape, dtype) * noise_px
    confidence = jnp.where(jax.random.uniform(keys[2], (keypoints.num_keypoints,)) < missing_fraction, 0.0, 1.0)
    observation = KeypointObservation(points=points, confidence=confidence.astype(dtype), crop=crop)

    body_pose = perturb_rotations(keys[3], truth.body_pose, joint_error_deg)
    wrist_rows = np.array([skeleton.WRIST_JOINTS[s] - 1 for s in HAND_ORDER])
    body_pose = body_pose.at[wrist_rows].set(perturb_rotations(keys[4], truth.body_pose[wrist_rows], wrist_error_deg))
    global_orient = perturb_rotations(keys[5], truth.global_orient[None], min(joint_error_deg, 5.0))[0]
    rotmats = jax.vmap(axis_angle_to_matrix)(jnp.concatenate([global_orient[None], body_pose]))
    rotmats = jnp.concatenate([rotmats, jnp.broadcast_to(jnp.eye(3, dtype=dtype), (2, 3, 3))])
    betas = truth.betas + jax.random.normal(keys[6], truth.betas.shape, dtype) * 0.2
    cam_noise = jax.random.normal(keys[7], (3,), dtype) * jnp.asarray([0.02, 0.01, 0.01], dtype)
    body = BodyPrediction(rotmats=rotmats, betas=betas[:10] if betas.shape[0] >= 10 else betas,
                          camera=camera + cam_noise)

    truth_wrists = wrist_global_rotmats(truth)
    hands = []
    for i, side in enumerate(HAND_ORDER):
        wrist_global = truth_wrists[i]
        orient = perturb_rotations(keys[8 + i], matrix_to_axis_angle(wrist_global)[None], hand_orient_error_deg)[0]
        fingers = truth.left_hand_pose if side == "left" else truth.right_hand_pose
        fingers = perturb_rotations(keys[10 + i], fingers, finger_error_deg)
        hands.append(HandPrediction(camera=jnp.asarray(DEFAULT_HAND_CAMERA, dtype),
                                    params=HandParams(global_orient=orient, hand_pose=fingers, betas=truth.betas)))
    truth_wb = WholeBody(params=truth, camera=camera, hands_used=jnp.ones(2, bool))
    return truth_wb, body, hands[0], hands[1], jnp.ones(2, bool), observation


def synthetic_clip(
    model: SmplxModel,
    key: jax.Array,
    num_frames: int,
    keypoints: KeypointSet = OPENPOSE_BODY25_HANDS,
    *,
    noise_px: float = 2.0,
    joint_error_deg: float = 15.0,
    wrist_error_deg: float = 30.0,
    hand_orient_error_deg: float = 5.0,
    finger_error_deg: float = 10.0,
    missing_fraction: float = 0.0,
    dtype=jnp.float32,
) -> SyntheticClip:
    """`num_frames` independent synthetic frames (see the module docstring); errors in degrees,
    noise in image pixels; `missing_fraction` of the keypoints get confidence 0."""
    settings = tuple(float(x) for x in (noise_px, joint_error_deg, wrist_error_deg, hand_orient_error_deg,
                                        finger_error_deg, missing_fraction))
    return SyntheticClip(*_frames(model, jax.random.split(key, num_frames), keypoints, dtype, *settings))


@functools.partial(jax.jit, static_argnums=tuple(range(2, 10)))
def _frames(model, keys, keypoints, dtype, *settings):
    """`_frame` over a batch of keys, the model an argument (see the module docstring)."""
    return jax.vmap(lambda k: _frame(model, keypoints, k, dtype, *settings))(keys)


def wrist_global_error_deg(estimate: SmplxParams, truth: SmplxParams) -> Float[Array, "2"]:
    """Angle (degrees) between estimated and true global wrist rotations, left and right, one frame."""
    relative = jnp.einsum("hji,hjk->hik", wrist_global_rotmats(truth), wrist_global_rotmats(estimate))
    cos = jnp.clip((jnp.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return jnp.rad2deg(jnp.arccos(cos))
