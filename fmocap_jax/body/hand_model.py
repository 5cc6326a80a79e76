"""The hand model H taken from SMPL-X (paper eq. 3-4): `V_h = H(phi_h, theta_h, beta_h)`, `J_h = R_h(V_h)`.

A `HandModel` is the hand part of a `SmplxModel` for one side: a subset of the body mesh's vertices
(the paper's rule: the vertices whose nearest joint is that side's wrist or one of its 15 finger
joints, or FrankMocap's 778-vertex subset from `SMPLX_HAND_INFO.pkl`) and the body faces among them.
The hand is posed the way FrankMocap's hand module poses it (`docs/frankmocap-conventions.md` §1):
the whole SMPL-X body with `global_orient = 0` and every body joint at zero except the wrist, which
gets the hand's global orientation `phi_h`; the fingers get `theta_h` (offsets from the model's mean
hand unless `flat_hand_mean`) and the shape `beta_h` is the body's. Outputs are relative to the
side's `*_index1` joint (index MCP), FrankMocap's origin, in the model frame (metres, y up, +z front).

FrankMocap predicts only right hands: a left-hand crop is flipped horizontally, regressed as a right
hand, and its outputs un-flipped (x negated, the y and z axis-angle components negated). On a
left-right symmetric model with `hands_meanl = mirror(hands_meanr)` this un-flipped pose, fed to the
physically correct left hand (`side="left"`), reproduces the un-flipped geometry exactly:

    mirror_points(hand_forward(right, p)) == hand_forward(left, mirror_hand_params(p))

`tests/test_hand_model.py` checks this on the embedded model (built symmetric vertex for vertex),
where the two sides agree bitwise. Whether an official file's `hands_meanl` mirrors its
`hands_meanr` (an open point of the reference) is measured by `mean_hand_mirror_error`.

The functions of one hand take the `SmplxModel` (and the `HandModel`) first and the parameters last:
`jax.jit(hand_forward)(model, hand, params)` and
`jax.vmap(hand_forward, in_axes=(None, None, 0))(model, hand, batch)` both work. Building a
`HandModel` (`make_hand_model`, `hand_vertex_ids_by_nearest_joint`, `load_hand_info`) is load-time
work, in numpy, done once.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from . import skeleton
from .body_model import SmplxModel, SmplxParams, smplx_forward, smplx_joints
from ..errors import ModelFileError
from ..files.safe_pickle import MALFORMED_PICKLE_ERRORS, safe_load_pickle

NUM_HAND_BETAS = 10
"""Shape coefficients in FrankMocap's hand vector (the body's first 10 betas)."""

HAND_VECTOR_SIZE = 3 + 3 + 3 * skeleton.NUM_HAND_JOINTS + NUM_HAND_BETAS  # 61
"""FrankMocap's hand regressor output: camera (3), wrist (3), fingers (45), betas (10)."""

_FINGER_JOINTS = {"right": skeleton.RIGHT_HAND_JOINTS, "left": skeleton.LEFT_HAND_JOINTS}
_OPENPOSE_JOINTS = {"right": skeleton.RIGHT_HAND_OPENPOSE_JOINTS, "left": skeleton.LEFT_HAND_OPENPOSE_JOINTS}
MIRROR_AXIS_ANGLE_SIGNS = np.array([1.0, -1.0, -1.0])
"""Reflection x -> -x acts on a rotation vector as (x, y, z) -> (x, -y, -z)."""


def _check_side(side: str) -> str:
    if side not in skeleton.HAND_ORDER:
        raise ValueError(f"side must be one of {skeleton.HAND_ORDER}, got {side!r}")
    return side


def hand_skeleton_joints(side: str) -> tuple[int, ...]:
    """The 16 skeleton joints of one hand: the wrist, then the 15 finger joints in model order."""
    return (skeleton.WRIST_JOINTS[_check_side(side)], *_FINGER_JOINTS[side])


class HandModel(eqx.Module):
    """The hand part of a `SmplxModel` for one side. Build with `make_hand_model`.

    Nh hand vertices (a subset of the body mesh's), Fh faces among them.
    """

    vertex_ids: Int[Array, "Nh"]
    """Body-mesh ids of the hand's vertices, in the order the hand outputs them."""
    faces: Int[Array, "Fh 3"]
    """The body faces whose three vertices are all hand vertices, indexing `vertex_ids` (same winding)."""
    side: str = eqx.field(static=True)
    """Which hand: "right" or "left"."""

    @property
    def wrist_joint(self) -> int:
        """SMPL-X joint of this side's wrist (21 right, 20 left)."""
        return skeleton.WRIST_JOINTS[self.side]

    @property
    def origin_joint(self) -> int:
        """SMPL-X joint the outputs are relative to: `*_index1` (40 right, 25 left)."""
        return skeleton.HAND_ORIGIN_JOINT[self.side]

    @property
    def openpose_joint_ids(self) -> tuple[int, ...]:
        """The 21 hand joints in OpenPose hand order, as indices into the 127 SMPL-X joints."""
        return _OPENPOSE_JOINTS[self.side]


# ----------------------------------------------------------------------------------------------
# The vertex subset


def hand_vertex_ids_by_nearest_joint(model: SmplxModel, side: str) -> np.ndarray:
    """The paper's hand vertices: those whose nearest joint is this side's wrist or a finger joint.

    Computed once, in numpy, on the rest (template) mesh: each vertex of `v_template` is assigned
    the nearest (Euclidean) of the 55 rest joints `J_regressor @ v_template` (ties go to the lower
    joint index). The rule is not re-evaluated per pose or shape: the subset is fixed topology.
    FrankMocap's own subset (778 vertices) comes from a file instead (`load_hand_info`).

    Args:
      model: the body model.
      side: "right" or "left".
    Returns:
      (Nh,) int64 body-mesh vertex ids, ascending.
    """
    vertices = np.asarray(model.v_template, np.float64)
    joints = np.asarray(model.J_template, np.float64)
    # |v - j|^2 = |v|^2 - 2 v.j + |j|^2; the |v|^2 term does not change the argmin.
    distance2 = (joints * joints).sum(axis=1)[None, :] - 2.0 * vertices @ joints.T
    nearest = np.argmin(distance2, axis=1)
    return np.flatnonzero(np.isin(nearest, hand_skeleton_joints(side)))


def local_faces(faces: np.ndarray, vertex_ids: np.ndarray) -> np.ndarray:
    """The faces whose three vertices are all in `vertex_ids`, re-indexed into that subset.

    Args:
      faces: (F, 3) faces of the body mesh.
      vertex_ids: (Nh,) distinct body-mesh vertex ids.
    Returns:
      (Fh, 3) int64 faces indexing `vertex_ids`, in body-face order, winding kept.
    """
    faces = np.asarray(faces, np.int64)
    local_index = np.full(max(faces.max(), np.max(vertex_ids, initial=-1)) + 1, -1, np.int64)
    local_index[vertex_ids] = np.arange(len(vertex_ids))
    reindexed = local_index[faces]
    return reindexed[(reindexed >= 0).all(axis=1)]


class HandInfo(NamedTuple):
    """FrankMocap's hand vertex subsets of SMPL-X (from `SMPLX_HAND_INFO.pkl`)."""

    right_vertex_ids: np.ndarray
    """(778,) int64 body-mesh ids of the right hand's vertices (`right_hand_verts_idx`)."""
    left_vertex_ids: np.ndarray
    """(778,) int64 body-mesh ids of the left hand's vertices (`left_hand_verts_idx`)."""

    def vertex_ids(self, side: str) -> np.ndarray:
        """The subset of one side."""
        return {"right": self.right_vertex_ids, "left": self.left_vertex_ids}[_check_side(side)]


_HAND_INFO_KEYS = {"right": "right_hand_verts_idx", "left": "left_hand_verts_idx"}


def load_hand_info(path: str | Path) -> HandInfo:
    """Read FrankMocap's `SMPLX_HAND_INFO.pkl` with the restricted unpickler.

    Only the vertex subsets are read (`right_hand_verts_idx`, `left_hand_verts_idx`); the hand faces
    are always derived from the body model's own faces (`local_faces`).

    Raises:
      UnsafePickleError: the file names a global other than numpy array types.
      ModelFileError: the file is missing, unreadable or corrupt, or a key is missing or is not a
        1-d array of distinct non-negative integers (one line naming the file and the key).
    """
    try:
        contents = safe_load_pickle(path)
    except (OSError, *MALFORMED_PICKLE_ERRORS) as error:
        raise ModelFileError(f"{path}: cannot read the hand info file ({type(error).__name__}: {error})") from None
    if not isinstance(contents, dict):
        raise ModelFileError(f"{path}: the hand info file holds a {type(contents).__name__}, expected a dict")
    ids = {}
    for side, key in _HAND_INFO_KEYS.items():
        if key not in contents:
            raise ModelFileError(f"{path}: the hand info file has no key '{key}'")
        value = np.asarray(contents[key])
        if value.ndim != 1 or value.dtype.kind not in "iu" or len(value) == 0 or value.min() < 0 \
                or len(np.unique(value)) != len(value):
            raise ModelFileError(
                f"{path}: key '{key}' must be a 1-d array of distinct non-negative vertex ids, "
                f"got shape {value.shape} of {value.dtype}")
        ids[side] = value.astype(np.int64)
    return HandInfo(right_vertex_ids=ids["right"], left_vertex_ids=ids["left"])


def make_hand_model(model: SmplxModel, side: str, hand_info: HandInfo | None = None) -> HandModel:
    """The hand submodel of one side: its vertex subset and the body faces among them.

    Args:
      model: the body model.
      side: "right" or "left".
      hand_info: FrankMocap's subsets (`load_hand_info`); when None, the paper's nearest-joint rule
        (`hand_vertex_ids_by_nearest_joint`) on this model.
    Raises:
      ModelFileError: the hand info names vertices the model does not have.
    """
    _check_side(side)
    if hand_info is None:
        vertex_ids = hand_vertex_ids_by_nearest_joint(model, side)
    else:
        vertex_ids = hand_info.vertex_ids(side)
        if vertex_ids.max() >= model.num_vertices:
            raise ModelFileError(
                f"the {side} hand info names vertex {vertex_ids.max()}, but the body model has "
                f"{model.num_vertices} vertices (hand info and model file do not match)")
    faces = local_faces(np.asarray(model.faces), vertex_ids)
    return HandModel(vertex_ids=jnp.asarray(vertex_ids, jnp.int32), faces=jnp.asarray(faces, jnp.int32),
                     side=side)


# ----------------------------------------------------------------------------------------------
# Parameters and FrankMocap's 61-vector


class HandParams(NamedTuple):
    """Parameters of one hand (paper eq. 3). Rotations are axis-angle, radians."""

    global_orient: Float[Array, "3"]
    """phi_h: the wrist's global rotation (model frame), applied as SMPL-X's wrist joint rotation."""
    hand_pose: Float[Array, "15 3"]
    """theta_h: finger rotations relative to their parents, in SMPL-X `*_hand_pose` order (index1-3,
    middle1-3, pinky1-3, ring1-3, thumb1-3); offsets from the model's mean hand unless `flat_hand_mean`."""
    betas: Float[Array, "num_betas"]
    """beta_h: the body's shape coefficients (the hand has no shape space of its own)."""


class HandOutput(NamedTuple):
    """A posed hand, relative to the side's `*_index1` joint; model frame, metres."""

    vertices: Float[Array, "Nh 3"]
    """The hand's vertices, in `HandModel.vertex_ids` order."""
    joints: Float[Array, "21 3"]
    """Wrist, thumb1-3, thumb tip, index1-3, index tip, middle..., ring..., pinky... (OpenPose hand order)."""


def hand_params_from_vector(vector: Float[Array, "61"]) -> tuple[Float[Array, "3"], HandParams]:
    """Split FrankMocap's hand vector `[s, tx, ty | phi (3) | theta (45) | beta (10)]`.

    Args:
      vector: (61,) hand regressor output.
    Returns:
      camera: (3,) hand weak-perspective camera `[s, tx, ty]` (see `camera.project_hand_weak_perspective`).
      params: `HandParams` with 10 betas.
    """
    if vector.shape != (HAND_VECTOR_SIZE,):
        raise ValueError(f"hand vector must have shape ({HAND_VECTOR_SIZE},), got {vector.shape}; "
                         "batch with jax.vmap")
    fingers_end = 6 + 3 * skeleton.NUM_HAND_JOINTS
    params = HandParams(global_orient=vector[3:6],
                        hand_pose=vector[6:fingers_end].reshape(skeleton.NUM_HAND_JOINTS, 3),
                        betas=vector[fingers_end:])
    return vector[:3], params


def hand_params_to_vector(camera: Float[Array, "3"], params: HandParams) -> Float[Array, "61"]:
    """The inverse of `hand_params_from_vector`; `params.betas` must have 10 entries."""
    if camera.shape != (3,) or params.global_orient.shape != (3,) \
            or params.hand_pose.shape != (skeleton.NUM_HAND_JOINTS, 3) or params.betas.shape != (NUM_HAND_BETAS,):
        raise ValueError(
            f"expected camera (3,), global_orient (3,), hand_pose (15, 3), betas ({NUM_HAND_BETAS},) of one "
            f"hand; got {camera.shape}, {params.global_orient.shape}, {params.hand_pose.shape}, "
            f"{params.betas.shape}; batch with jax.vmap")
    return jnp.concatenate([camera, params.global_orient, params.hand_pose.reshape(-1), params.betas])


# ----------------------------------------------------------------------------------------------
# Posing the hand (paper eq. 3-4)


def hand_to_smplx_params(model: SmplxModel, hand: HandModel, params: HandParams) -> SmplxParams:
    """The whole-body parameters FrankMocap poses a hand with.

    `global_orient = 0`, every body joint 0 except the wrist (`body_pose[20]`, joint 21, for the
    right hand; `body_pose[19]`, joint 20, for the left), which gets `phi_h`; the side's hand pose is
    `theta_h`, the other hand's 0 (its mean); jaw, eyes and expression 0; betas `beta_h`.
    With all its ancestors at identity, the wrist's global rotation is `phi_h`.
    """
    if params.global_orient.shape != (3,) or params.hand_pose.shape != (skeleton.NUM_HAND_JOINTS, 3) \
            or params.betas.shape != (model.num_betas,):
        raise ValueError(
            f"HandParams of one hand expected (global_orient (3,), hand_pose (15, 3), betas "
            f"({model.num_betas},)); got {params.global_orient.shape}, {params.hand_pose.shape}, "
            f"{params.betas.shape}. Batch with jax.vmap(fn, in_axes=(None, None, 0))")
    rest = SmplxParams.zeros(model, dtype=params.global_orient.dtype)
    body_pose = rest.body_pose.at[hand.wrist_joint - 1].set(params.global_orient)
    pose_field = "right_hand_pose" if hand.side == "right" else "left_hand_pose"
    return rest._replace(body_pose=body_pose, betas=params.betas, **{pose_field: params.hand_pose})


def _relative_to_origin(points: Float[Array, "N 3"], all_joints: Float[Array, "127 3"], hand: HandModel):
    return points - all_joints[hand.origin_joint][None, :]


@jax.jit
def hand_forward(model: SmplxModel, hand: HandModel, params: HandParams) -> HandOutput:
    """The hand model H (paper eq. 3) and its joints (eq. 4): vertices and 21 joints of one hand.

    Poses the whole body as `hand_to_smplx_params` says (pose correctives of the wrist and fingers
    included) and keeps the hand's vertices and joints. The paper writes the joints as a regression
    from the posed hand vertices, `R_h(V_h)`; SMPL-X (hence FrankMocap) regresses the wrist and
    finger joints from the shaped rest mesh (their rows of `J_regressor`) and moves them by forward
    kinematics, and takes the five tips as fingertip vertices. This function does the same.

    Args:
      model: the body model.
      hand: the hand submodel (fixes the side).
      params: parameters of one hand (batch with `jax.vmap(hand_forward, in_axes=(None, None, 0))`).
    Returns:
      `HandOutput`: vertices (Nh, 3) and joints (21, 3), relative to `*_index1`; model frame, metres.
    """
    body = smplx_forward(model, hand_to_smplx_params(model, hand, params))
    joints = body.joints[np.asarray(hand.openpose_joint_ids)]
    return HandOutput(vertices=_relative_to_origin(body.vertices[hand.vertex_ids], body.joints, hand),
                      joints=_relative_to_origin(joints, body.joints, hand))


@jax.jit
def hand_joints(model: SmplxModel, hand: HandModel, params: HandParams) -> Float[Array, "21 3"]:
    """`hand_forward(...).joints` without skinning the mesh (only the fingertip vertices are posed).

    Returns:
      (21, 3) joints in OpenPose hand order, relative to `*_index1`; model frame, metres.
    """
    all_joints = smplx_joints(model, hand_to_smplx_params(model, hand, params))
    return _relative_to_origin(all_joints[np.asarray(hand.openpose_joint_ids)], all_joints, hand)


# ----------------------------------------------------------------------------------------------
# Left-right mirroring


def mirror_points(points: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """Reflect points in the model's x = 0 plane (x -> -x), e.g. to un-flip a left-hand prediction."""
    return points * jnp.asarray([-1.0, 1.0, 1.0], points.dtype)[None, :]


def mirror_axis_angles(axis_angles: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """The rotations `M R M` (M = diag(-1, 1, 1)) as rotation vectors: (x, y, z) -> (x, -y, -z)."""
    return axis_angles * jnp.asarray(MIRROR_AXIS_ANGLE_SIGNS, axis_angles.dtype)[None, :]


def mirror_hand_params(params: HandParams) -> HandParams:
    """The mirror image of a hand's pose: the y and z axis-angle components negated, wrist included.

    This is FrankMocap's left-hand un-flip of the 48-d pose. Betas are unchanged. Feeding the result
    to the other side's hand gives the mirrored geometry when the model is left-right symmetric and
    its two mean hands mirror each other (the offsets and the means mirror alike, as mirroring is
    linear in the rotation vector).
    """
    return HandParams(global_orient=mirror_axis_angles(params.global_orient[None, :])[0],
                      hand_pose=mirror_axis_angles(params.hand_pose),
                      betas=params.betas)


def mean_hand_mirror_error(model: SmplxModel) -> float:
    """How far the model's left mean hand is from the mirror of its right one (radians, max abs).

    Zero means a right-hand pose mirrored with `mirror_hand_params` and fed as the left hand's offset
    gives the mirrored full pose (mean included), FrankMocap's assumption for its left hands. It is
    trivially zero for a model loaded with `flat_hand_mean=True` (both means are zero).
    """
    mirrored = np.asarray(model.right_hand_mean, np.float64) * MIRROR_AXIS_ANGLE_SIGNS[None, :]
    return float(np.abs(np.asarray(model.left_hand_mean, np.float64) - mirrored).max())
