"""The rest hand of the body model (joints, anatomical axes, palm orientation) and the posable hand+forearm rig."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from ....body import skeleton
from ....body.body_model import (
    SmplxModel,
    SmplxParams,
    blend_shapes,
    full_pose,
    pose_correctives,
    pose_features,
    rest_joints,
    rigid_transform,
    shape_coefficients,
    skin,
    smplx_joints,
)
from ....body.hand_model import HandModel, local_faces
from ....geometry.rotation import axis_angle_to_matrix
from ...samples import NUM_HAND_KEYPOINTS

_OPENPOSE_WRIST, _OPENPOSE_INDEX1, _OPENPOSE_MIDDLE1, _OPENPOSE_PINKY1 = 0, 5, 9, 17
_ARM_JOINTS = {side: (skeleton.JOINT_NAMES.index(f"{side}_shoulder"), skeleton.JOINT_NAMES.index(f"{side}_elbow"))
               for side in skeleton.HAND_ORDER}  # (shoulder, elbow) SMPL-X joints of each side


# ----------------------------------------------------------------------------------------------
# The rest hand: joints, anatomical axes, palm orientation (load-time numpy)


def unit_vectors(vector: np.ndarray) -> np.ndarray:
    """(..., 3) vectors scaled to unit length (no guard: a zero vector gives NaN)."""
    return vector / np.linalg.norm(vector, axis=-1, keepdims=True)


def rest_hand_joints(model: SmplxModel, side: str) -> np.ndarray:
    """The 21 joints of one hand in the flat rest pose (all joints 0, flat fingers, betas 0).

    Returns:
      (21, 3) float64, OpenPose hand order, model frame (y up, +z front), metres, absolute (not
      relative to `*_index1`).
    """
    rest = SmplxParams.zeros(model)._replace(right_hand_pose=-model.right_hand_mean,
                                             left_hand_pose=-model.left_hand_mean)
    joints = np.asarray(smplx_joints(model, rest), np.float64)
    ids = skeleton.RIGHT_HAND_OPENPOSE_JOINTS if side == "right" else skeleton.LEFT_HAND_OPENPOSE_JOINTS
    return joints[np.asarray(ids)]


def _palm_normal(joints: np.ndarray, side: str) -> np.ndarray:
    """Unit normal out of the palm, from wrist, index1 and pinky1 of (..., 21, 3) joints."""
    to_index = joints[..., _OPENPOSE_INDEX1, :] - joints[..., _OPENPOSE_WRIST, :]
    to_pinky = joints[..., _OPENPOSE_PINKY1, :] - joints[..., _OPENPOSE_WRIST, :]
    normal = np.cross(to_index, to_pinky) if side == "right" else np.cross(to_pinky, to_index)
    return unit_vectors(normal)


def _finger_frame(bone: np.ndarray, palm: np.ndarray) -> np.ndarray:
    """Columns: flexion `b x n` (n: palm normal orthogonal to the unit bone b), abduction `-n`, twist `b`."""
    palm_side = unit_vectors(palm - (palm @ bone) * bone)
    return np.stack([np.cross(bone, palm_side), -palm_side, bone], axis=1)


def wrist_joint_frame(rest_joints: np.ndarray) -> np.ndarray:
    """The wrist's anatomical axes at rest (right hand), as `finger_joint_frames` builds a finger's.

    Columns: flexion (positive towards the palm), deviation (positive towards the thumb side), twist,
    for the "bone" wrist -> middle1. Returns (3, 3) float64, model frame.
    """
    rest_joints = np.asarray(rest_joints, np.float64)
    bone = unit_vectors(rest_joints[_OPENPOSE_MIDDLE1] - rest_joints[_OPENPOSE_WRIST])
    return _finger_frame(bone, _palm_normal(rest_joints, "right"))


def finger_joint_frames(rest_joints: np.ndarray) -> np.ndarray:
    """Anatomical axes of the 15 finger joints of a right hand at rest, as rotation-vector bases.

    For joint k (SMPL-X hand order) with bone direction `b` (to its child joint or fingertip) the
    columns of `frames[k]` are three unit rotation axes (model frame): for the four fingers,
    flexion `a = b x n` (n: palm normal made orthogonal to b; a positive angle moves the bone towards
    the palm side), abduction `-n` (positive towards the thumb side) and twist `b`; for the thumb,
    flexion towards the little finger's knuckle `u` (`b x u`, u orthogonal to b), palmar abduction
    (positive towards the palm side) and twist `b`. The absolute rotation vector of joint k is
    `frames[k] @ (flexion, abduction, twist)` in radians: SMPL-X joint rotations act in the parent's
    rest-aligned frame, so these axes stay anatomical down each finger.

    Args:
      rest_joints: (21, 3) right-hand joints in the flat rest pose (`rest_hand_joints`), OpenPose order.
    Returns:
      (15, 3, 3) float64.
    """
    rest_joints = np.asarray(rest_joints, np.float64)
    if rest_joints.shape != (NUM_HAND_KEYPOINTS, 3) or not np.all(np.isfinite(rest_joints)):
        raise ValueError(f"rest_joints must be finite with shape (21, 3), got {rest_joints.shape}")
    palm = _palm_normal(rest_joints, "right")
    # OpenPose rows: wrist, then per finger (thumb, index, middle, ring, pinky) 3 joints and the tip.
    openpose_finger = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "pinky": 17}
    smplx_order = ("index", "middle", "pinky", "ring", "thumb")
    frames = np.zeros((15, 3, 3))
    for finger_index, finger in enumerate(smplx_order):
        first = openpose_finger[finger]
        for joint in range(3):
            bone = unit_vectors(rest_joints[first + joint + 1] - rest_joints[first + joint])
            if finger != "thumb":
                frame = _finger_frame(bone, palm)
            else:
                target = rest_joints[_OPENPOSE_PINKY1] - rest_joints[first + joint]
                across = unit_vectors(target - (target @ bone) * bone)
                flexion = np.cross(bone, across)
                # Rotating about -s * across moves the bone towards s * flexion; s: the palm's side.
                palmar_sign = 1.0 if flexion @ palm >= 0.0 else -1.0
                frame = np.stack([flexion, -palmar_sign * across, bone], axis=1)
            frames[3 * finger_index + joint] = frame
    return frames


def palm_to_camera_rotation(rest_joints: np.ndarray) -> np.ndarray:
    """The rotation that turns a right rest hand's palm to the camera, fingers up in the image.

    Maps the palm normal to -z (towards a camera at the origin looking along +z) and the direction
    wrist -> middle1 (made orthogonal to the normal) to -y (up in the image).

    Args:
      rest_joints: (21, 3) right-hand joints at rest, OpenPose order.
    Returns:
      (3, 3) float64 rotation matrix (model frame -> camera frame).
    """
    palm = _palm_normal(np.asarray(rest_joints, np.float64), "right")
    up = rest_joints[_OPENPOSE_MIDDLE1] - rest_joints[_OPENPOSE_WRIST]
    up = unit_vectors(up - (up @ palm) * palm)
    source = np.stack([up, palm, np.cross(up, palm)], axis=1)
    target = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]).T  # -y, -z, x
    return target @ source.T


class RestHandAxes(NamedTuple):
    """The right rest hand's axes the draws are built on (`rest_hand_axes`); model frame."""

    finger_frames: np.ndarray
    """(15, 3, 3) `finger_joint_frames`."""
    wrist_frame: np.ndarray
    """(3, 3) `wrist_joint_frame`."""
    palm_rotation: np.ndarray
    """(3, 3) `palm_to_camera_rotation`."""
    forearm_direction: np.ndarray
    """(3,) unit vector from the right wrist to the right elbow at rest."""


def rest_hand_axes(model: SmplxModel) -> RestHandAxes:
    """The axes of the model's right hand at rest (flat fingers, betas 0)."""
    rest = rest_hand_joints(model, "right")
    joints = np.asarray(model.J_template, np.float64)
    elbow, wrist = _ARM_JOINTS["right"][1], skeleton.WRIST_JOINTS["right"]
    return RestHandAxes(finger_frames=finger_joint_frames(rest), wrist_frame=wrist_joint_frame(rest),
                        palm_rotation=palm_to_camera_rotation(rest),
                        forearm_direction=unit_vectors(joints[elbow] - joints[wrist]))


def _rest_joint_radii(model: SmplxModel, hand: HandModel) -> np.ndarray:
    """(21,) distance of each joint to the nearest rest-hand vertex (fingertips: their parent's)."""
    joints = rest_hand_joints(model, hand.side)
    vertices = np.asarray(model.v_template, np.float64)[np.asarray(hand.vertex_ids)]
    radii = np.array([np.sqrt(((vertices - joint) ** 2).sum(axis=1).min()) for joint in joints])
    tips = np.array([4, 8, 12, 16, 20])
    radii[tips] = radii[tips - 1]
    return radii


def forearm_vertex_ids(model: SmplxModel, side: str) -> np.ndarray:
    """Body-mesh ids of one forearm: vertices whose nearest rest joint is the side's elbow and that
    lie on the wrist's side of it (ascending int64)."""
    vertices = np.asarray(model.v_template, np.float64)
    joints = np.asarray(model.J_template, np.float64)
    distance2 = (joints * joints).sum(axis=1)[None, :] - 2.0 * vertices @ joints.T
    elbow = _ARM_JOINTS[side][1]
    wrist = skeleton.WRIST_JOINTS[side]
    towards_wrist = (vertices - joints[elbow]) @ (joints[wrist] - joints[elbow]) > 0.0
    return np.flatnonzero((np.argmin(distance2, axis=1) == elbow) & towards_wrist)


class HandRig(NamedTuple):
    """The mesh one side renders, with the model's arrays restricted to it (`make_hand_rig`).

    Nr skinned vertices: the hand model's (first, in its order), the forearm's when rendered, and
    any fingertip vertex not among them.
    """

    hand: HandModel
    """The side's hand model."""
    vertex_ids: np.ndarray
    """(Nr,) int64 body-mesh ids of the skinned vertices."""
    faces: np.ndarray
    """(Fr, 3) int64 body faces among the hand's and forearm's vertices, indexing `vertex_ids`."""
    v_template: jax.Array
    """(Nr, 3) `model.v_template` rows."""
    shapedirs: jax.Array
    """(S, Nr, 3) `model.shapedirs` columns."""
    posedirs: jax.Array | None
    """(486, Nr, 3) `model.posedirs` columns; None when they are all zero (the embedded model)."""
    skin_joints: jax.Array
    """(Nr, K) `model.skin_joints` rows."""
    skin_weights: jax.Array
    """(Nr, K) `model.skin_weights` rows."""
    keypoint_rows: jax.Array
    """(21,) int32 rows of `concat(55 posed joints, Nr skinned vertices)` that are the OpenPose keypoints."""
    joint_radii: np.ndarray
    """(21,) float64 rest radius of each keypoint for the occlusion test, metres."""


def make_hand_rig(model: SmplxModel, hand: HandModel, render_forearm: bool = True) -> HandRig:
    """The rendered mesh of one side (the hand model's vertices, plus the forearm's when asked).

    Load-time numpy work: the model's per-vertex arrays restricted to these vertices, so that a
    sample skins ~2k vertices instead of the whole body.
    """
    ids = np.asarray(hand.vertex_ids, np.int64)
    if render_forearm:
        forearm = forearm_vertex_ids(model, hand.side)
        ids = np.concatenate([ids, forearm[~np.isin(forearm, ids)]])
    faces = local_faces(np.asarray(model.faces), ids)
    keypoint_rows = []
    for joint in hand.openpose_joint_ids:
        if joint < skeleton.NUM_JOINTS:
            keypoint_rows.append(joint)
            continue
        vertex = skeleton.VERTEX_JOINT_IDS[joint - skeleton.NUM_JOINTS]
        if vertex not in ids:
            ids = np.append(ids, vertex)
        keypoint_rows.append(skeleton.NUM_JOINTS + int(np.flatnonzero(ids == vertex)[0]))
    posedirs = np.asarray(model.posedirs)[:, ids]
    return HandRig(
        hand=hand, vertex_ids=ids, faces=faces,
        v_template=jnp.asarray(np.asarray(model.v_template)[ids]),
        shapedirs=jnp.asarray(np.asarray(model.shapedirs)[:, ids]),
        posedirs=jnp.asarray(posedirs) if np.any(posedirs) else None,
        skin_joints=jnp.asarray(np.asarray(model.skin_joints)[ids]),
        skin_weights=jnp.asarray(np.asarray(model.skin_weights)[ids]),
        keypoint_rows=jnp.asarray(keypoint_rows, jnp.int32),
        joint_radii=_rest_joint_radii(model, hand))


def arm_pose_params(model: SmplxModel, side: str, hand_pose_offset: np.ndarray, global_orient: np.ndarray,
                    wrist_bend: np.ndarray, betas: np.ndarray) -> SmplxParams:
    """Whole-body parameters that pose the hand as `hand_model.hand_to_smplx_params` does, with the arm.

    The wrist's global rotation is `phi_h = global_orient` in both: here the shoulder gets
    `R_phi R_bend^T` and the wrist the local bend `R_bend` (elbow and all other body joints 0), so the
    hand and every joint and vertex skinned to it are the same up to a translation, while the arm
    follows the hand rigidly, bent at the wrist by `wrist_bend`.

    Args:
      model: the body model.
      side: "right" or "left".
      hand_pose_offset: (15, 3) finger pose as an offset from the side's mean hand.
      global_orient: (3,) `phi_h`, axis-angle.
      wrist_bend: (3,) local wrist rotation, axis-angle.
      betas: (num_betas,) shape.
    Returns:
      `SmplxParams` of numpy float32 arrays.
    """
    dtype = np.float32
    shoulder = (Rotation.from_rotvec(np.asarray(global_orient, np.float64))
                * Rotation.from_rotvec(np.asarray(wrist_bend, np.float64)).inv()).as_rotvec()
    body_pose = np.zeros((21, 3), dtype)
    body_pose[_ARM_JOINTS[side][0] - 1] = shoulder
    body_pose[skeleton.WRIST_JOINTS[side] - 1] = wrist_bend
    zeros = np.zeros((15, 3), dtype)
    hand_pose = np.asarray(hand_pose_offset, dtype)
    return SmplxParams(
        global_orient=np.zeros(3, dtype), body_pose=body_pose, jaw_pose=np.zeros(3, dtype),
        leye_pose=np.zeros(3, dtype), reye_pose=np.zeros(3, dtype),
        left_hand_pose=hand_pose if side == "left" else zeros,
        right_hand_pose=hand_pose if side == "right" else zeros,
        betas=np.asarray(betas, dtype), expression=np.zeros(model.num_expression, dtype))


@jax.jit
def pose_rig(model: SmplxModel, rig: HandRig, params: SmplxParams, origin_joint: jax.Array):
    """`smplx_forward` restricted to the rig's vertices (the same steps: shape, pose correctives,
    forward kinematics, skinning). Returns the skinned vertices (Nr, 3) and the 21 keypoints (21, 3),
    relative to the origin joint; model frame, metres."""
    rotmats = jax.vmap(axis_angle_to_matrix)(full_pose(model, params))
    coeffs = shape_coefficients(params)
    posed_joints, transforms = rigid_transform(rotmats, rest_joints(model, coeffs), model.parents)
    vertices = rig.v_template + blend_shapes(coeffs, rig.shapedirs)
    if rig.posedirs is not None:
        vertices = vertices + pose_correctives(pose_features(rotmats), rig.posedirs)
    vertices = skin(vertices, transforms, rig.skin_joints, rig.skin_weights)
    origin = posed_joints[origin_joint]
    keypoints = jnp.concatenate([posed_joints, vertices])[rig.keypoint_rows]
    return vertices - origin[None, :], keypoints - origin[None, :]


