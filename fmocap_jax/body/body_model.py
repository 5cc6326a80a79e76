"""SMPL-X as pure functions: paper equations 1-2, `V_w = W(phi_w, theta_w, beta_w)`, `J_w = R_w(V_w)`.

The model constants (`SmplxModel`, loaded arrays plus arrays derived from them once at load time)
are kept apart from the parameters (`SmplxParams`). Static structure (the kinematic tree, sizes,
the skinning layout) lives in static fields, so `jax.jit(smplx_forward)(model, params)` and
`jax.vmap(smplx_forward, in_axes=(None, 0))(model, batch)` both work.

Linear blend skinning follows `smplx/lbs.py::lbs` step for step (names kept so the two can be read
side by side):

    v_shaped = v_template + blend_shapes([betas, expression], shapedirs)
    J        = J_regressor @ v_shaped
    v_posed  = v_shaped + pose_correctives((R[1:] - I), posedirs)
    J_posed, A = rigid_transform(R, J, parents)
    vertices = skin(v_posed, lbs_weights, A)

Two deliberate differences, neither visible in the outputs beyond float rounding:
- `J_regressor @ v_shaped` is evaluated as `J_template + J_shapedirs @ coeffs`, both precomputed at
  load (in float64) from the same matrices; this is what lets `smplx_joints` skip the mesh.
- Skinning gathers each vertex's few non-zero weights (`skin_joints`, `skin_weights`) when the file's
  weights are sparse (the official files have at most a handful of joints per vertex), and uses the
  dense `lbs_weights` product otherwise. The sum is the same; only zeros are skipped.

Float32 parity with `smplx` (float32, CPU) on full-size files: vertices and joints agree to about
1e-6 m (see tests/test_body_model.py for the asserted tolerances).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Mapping, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from . import skeleton
from ..errors import ModelFileError
from ..geometry.rotation import axis_angle_to_matrix
from .smplx_io import read_smplx_file, split_shapedirs
from .synthetic import default_model_path

_HIGHEST = jax.lax.Precision.HIGHEST
_MAX_SPARSE_SKIN_JOINTS = 8  # use the gathered (sparse) skinning when no vertex has more non-zeros


class SmplxModel(eqx.Module):
    """SMPL-X model constants (arrays) and static structure. Build with `load_smplx`.

    V vertices, F faces, S = num_betas + num_expression shape components, K skinning joints per
    vertex (K = 55 when the file's weights are dense), P = 174 keypoint vertices (21 vertex
    joints + 51 landmarks x 3 triangle corners). Units: metres; frame: the model's (y up, +z front).
    """

    v_template: Float[Array, "V 3"]
    shapedirs: Float[Array, "S V 3"]
    """Shape directions for `betas` followed by expression directions (component axis first, which
    is the fast layout for the product; the files store it last)."""
    posedirs: Float[Array, "486 V 3"]
    """Pose correctives, indexed by the flattened (R[1:] - I) features."""
    J_regressor: Float[Array, "55 V"]
    lbs_weights: Float[Array, "V 55"]
    faces: Int[Array, "F 3"]
    left_hand_mean: Float[Array, "15 3"]
    """Added to `left_hand_pose` (zeros when `flat_hand_mean`)."""
    right_hand_mean: Float[Array, "15 3"]
    left_hand_components: Float[Array, "45 45"]
    """Hand PCA basis, one component per row."""
    right_hand_components: Float[Array, "45 45"]
    lmk_vertex_ids: Int[Array, "51 3"]
    """Vertices of the triangles holding the 51 static face landmarks."""
    lmk_bary_coords: Float[Array, "51 3"]
    # Derived at load time.
    J_template: Float[Array, "55 3"]
    """J_regressor @ v_template."""
    J_shapedirs: Float[Array, "S 55 3"]
    """J_regressor applied to each shape direction."""
    skin_joints: Int[Array, "V K"]
    """Each vertex's skinning joints (all 55 in order when the weights are dense)."""
    skin_weights: Float[Array, "V K"]
    keypoint_vertex_ids: Int[Array, "P"]
    """Vertex joints (21) then the landmark triangles' corners (51 x 3)."""
    keypoint_v_template: Float[Array, "P 3"]
    """`v_template`, `shapedirs`, `posedirs` and skinning restricted to the keypoint vertices."""
    keypoint_shapedirs: Float[Array, "S P 3"]
    keypoint_posedirs: Float[Array, "486 P 3"]
    keypoint_skin_joints: Int[Array, "P K"]
    keypoint_skin_weights: Float[Array, "P K"]
    # Static structure.
    parents: tuple[int, ...] = eqx.field(static=True)
    num_betas: int = eqx.field(static=True)
    num_expression: int = eqx.field(static=True)
    flat_hand_mean: bool = eqx.field(static=True)
    sparse_skinning: bool = eqx.field(static=True)

    @property
    def num_vertices(self) -> int:
        return self.v_template.shape[0]


class SmplxParams(NamedTuple):
    """SMPL-X parameters of one body. Rotations are axis-angle in radians, relative to the parent."""

    global_orient: Float[Array, "3"]
    body_pose: Float[Array, "21 3"]
    jaw_pose: Float[Array, "3"]
    leye_pose: Float[Array, "3"]
    reye_pose: Float[Array, "3"]
    left_hand_pose: Float[Array, "15 3"]
    """Offsets from the mean hand unless the model has `flat_hand_mean`."""
    right_hand_pose: Float[Array, "15 3"]
    betas: Float[Array, "num_betas"]
    expression: Float[Array, "num_expression"]

    @classmethod
    def zeros(cls, model: SmplxModel, dtype=jnp.float32) -> "SmplxParams":
        """All-zero parameters sized for `model` (the mean hand pose unless `flat_hand_mean`)."""
        z = lambda *shape: jnp.asarray(np.zeros(shape, dtype), dtype)  # noqa: E731 (no XLA program, unlike jnp.zeros)
        return cls(z(3), z(21, 3), z(3), z(3), z(3), z(15, 3), z(15, 3),
                   z(model.num_betas), z(model.num_expression))


class SmplxOutput(NamedTuple):
    """What the forward pass computes, for probing in notebooks and losses. (The shaped rest mesh
    is left out on purpose: returning it stops XLA fusing it away and costs ~10% at batch 1;
    `model.v_template + blend_shapes(shape_coefficients(params), model.shapedirs)` gives it.)"""

    vertices: Float[Array, "V 3"]
    joints: Float[Array, "127 3"]
    """55 skeleton joints, 21 vertex joints, 51 face landmarks (the `smplx` package's order)."""
    joint_rotmats: Float[Array, "55 3 3"]
    """Global (world) rotation of each joint's frame."""
    rest_joints: Float[Array, "55 3"]
    """Joints of the shaped body in the rest pose."""


# ----------------------------------------------------------------------------------------------
# Construction


def _skinning_layout(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """(joint ids (V, K), their weights (V, K), sparse?) for a (V, J) weight matrix.

    Sparse: each vertex's K = max non-zeros joints, padded with zero weights. Dense, when some
    vertex has more than `_MAX_SPARSE_SKIN_JOINTS` non-zeros: all J joints in order.
    """
    nnz = int((weights != 0).sum(axis=1).max())
    if nnz > _MAX_SPARSE_SKIN_JOINTS:
        return np.broadcast_to(np.arange(weights.shape[1]), weights.shape), weights, False
    order = np.argsort(weights == 0, axis=1, kind="stable")[:, :nnz]  # non-zeros first
    return order, np.take_along_axis(weights, order, axis=1), True


def build_smplx_model(
    arrays: Mapping[str, np.ndarray],
    *,
    num_betas: int = 10,
    num_expression: int = 10,
    flat_hand_mean: bool = False,
    dtype=jnp.float32,
) -> SmplxModel:
    """A `SmplxModel` from validated file arrays (see `smplx_io.read_smplx_file`).

    Args:
      arrays: the file's arrays, with `shapedirs` still holding all its columns.
      num_betas, num_expression: shape and expression components to use (capped as `smplx` caps
        them for files with fewer columns; see `smplx_io.split_shapedirs`).
      flat_hand_mean: if False (the default, as in `smplx` and FrankMocap) hand poses are offsets
        from the file's mean hand.
      dtype: floating dtype of the model arrays.
    """
    f64 = lambda k: np.asarray(arrays[k], np.float64)  # noqa: E731
    v_template = f64("v_template")
    num_verts = v_template.shape[0]
    betas_dirs, expr_dirs = split_shapedirs(f64("shapedirs"), num_betas, num_expression)
    shapedirs = np.moveaxis(np.concatenate([betas_dirs, expr_dirs], axis=-1), -1, 0)
    posedirs = np.moveaxis(f64("posedirs"), -1, 0)
    J_regressor = f64("J_regressor")
    weights = f64("weights")
    faces = np.asarray(arrays["f"], np.int64)
    hand_mean = lambda k: (np.zeros(45) if flat_hand_mean else f64(k)).reshape(15, 3)  # noqa: E731
    lmk_vertex_ids = faces[np.asarray(arrays["lmk_faces_idx"], np.int64)]
    keypoint_ids = np.concatenate([np.asarray(skeleton.VERTEX_JOINT_IDS), lmk_vertex_ids.reshape(-1)])
    if keypoint_ids.max() >= num_verts:
        raise ModelFileError(
            f"the model has {num_verts} vertices, but the SMPL-X vertex joints need ids up to "
            f"{max(skeleton.VERTEX_JOINT_IDS)}")
    skin_joints, skin_weights, sparse = _skinning_layout(weights)

    # Cast in numpy, then copy to the device: `jnp.asarray(a, dtype)` of a float64 array would
    # build and run one XLA conversion program per array shape (same round-to-nearest result).
    cast = lambda a: jax.device_put(np.asarray(a, dtype))  # noqa: E731
    ints = lambda a: jax.device_put(np.asarray(a, np.int32))  # noqa: E731
    return SmplxModel(
        v_template=cast(v_template),
        shapedirs=cast(shapedirs),
        posedirs=cast(posedirs),
        J_regressor=cast(J_regressor),
        lbs_weights=cast(weights),
        faces=ints(faces),
        left_hand_mean=cast(hand_mean("hands_meanl")),
        right_hand_mean=cast(hand_mean("hands_meanr")),
        left_hand_components=cast(f64("hands_componentsl")),
        right_hand_components=cast(f64("hands_componentsr")),
        lmk_vertex_ids=ints(lmk_vertex_ids),
        lmk_bary_coords=cast(f64("lmk_bary_coords")),
        J_template=cast(J_regressor @ v_template),
        J_shapedirs=cast(np.einsum("jv,svd->sjd", J_regressor, shapedirs)),
        skin_joints=ints(skin_joints),
        skin_weights=cast(skin_weights),
        keypoint_vertex_ids=ints(keypoint_ids),
        keypoint_v_template=cast(v_template[keypoint_ids]),
        keypoint_shapedirs=cast(shapedirs[:, keypoint_ids]),
        keypoint_posedirs=cast(posedirs[:, keypoint_ids]),
        keypoint_skin_joints=ints(skin_joints[keypoint_ids]),
        keypoint_skin_weights=cast(skin_weights[keypoint_ids]),
        parents=skeleton.PARENTS,
        num_betas=betas_dirs.shape[-1],
        num_expression=expr_dirs.shape[-1],
        flat_hand_mean=flat_hand_mean,
        sparse_skinning=sparse,
    )


def load_smplx(
    path: str | Path | None = None,
    *,
    num_betas: int = 10,
    num_expression: int = 10,
    flat_hand_mean: bool = False,
    dtype=jnp.float32,
) -> SmplxModel:
    """Load an SMPL-X model file (`.npz` or `.pkl`, official v1.0 / v1.1 layouts).

    With `path=None` the embedded synthetic model is used (built once and cached; a line on stderr
    says so). Raises `ModelFileError` (one line, naming the file and key) for a bad file and
    `UnsafePickleError` for a pickle that names anything but array types.
    """
    if path is None:
        path = default_model_path()
        print(f"fmocap_jax: no SMPL-X model given, using the embedded synthetic model ({path})",
              file=sys.stderr)
    return build_smplx_model(read_smplx_file(path), num_betas=num_betas,
                             num_expression=num_expression, flat_hand_mean=flat_hand_mean, dtype=dtype)


# ----------------------------------------------------------------------------------------------
# The steps of linear blend skinning, one function each


def full_pose(model: SmplxModel, params: SmplxParams) -> Float[Array, "55 3"]:
    """The 55 joint rotation vectors in model order, with the mean hand pose added."""
    return jnp.concatenate([
        params.global_orient[None],
        params.body_pose,
        params.jaw_pose[None],
        params.leye_pose[None],
        params.reye_pose[None],
        params.left_hand_pose + model.left_hand_mean,
        params.right_hand_pose + model.right_hand_mean,
    ])


def shape_coefficients(params: SmplxParams) -> Float[Array, "S"]:
    """Betas followed by expression, the coefficients of `SmplxModel.shapedirs`."""
    return jnp.concatenate([params.betas, params.expression])


def blend_shapes(coeffs: Float[Array, "S"], shapedirs: Float[Array, "S N 3"]) -> Float[Array, "N 3"]:
    """Per-vertex displacement sum_s coeffs[s] * shapedirs[s]."""
    return jnp.tensordot(coeffs, shapedirs, axes=1, precision=_HIGHEST)


def pose_features(rotmats: Float[Array, "55 3 3"]) -> Float[Array, "486"]:
    """(R_j - I) for the 54 non-root joints, flattened: the input of the pose correctives."""
    return (rotmats[1:] - jnp.eye(3, dtype=rotmats.dtype)[None]).reshape(-1)


def pose_correctives(features: Float[Array, "486"], posedirs: Float[Array, "486 N 3"]) -> Float[Array, "N 3"]:
    """Pose-dependent vertex offsets, sum_p features[p] * posedirs[p]."""
    return jnp.tensordot(features, posedirs, axes=1, precision=_HIGHEST)


def rest_joints(model: SmplxModel, coeffs: Float[Array, "S"]) -> Float[Array, "55 3"]:
    """Joints of the shaped body in the rest pose, J_regressor @ v_shaped (precomputed form)."""
    return model.J_template + blend_shapes(coeffs, model.J_shapedirs)


def rigid_transform(
    rotmats: Float[Array, "J 3 3"], joints: Float[Array, "J 3"], parents: tuple[int, ...]
) -> tuple[Float[Array, "J 3"], Float[Array, "J 3 4"]]:
    """Forward kinematics along the tree, one depth level at a time.

    Args:
      rotmats: (J, 3, 3) local rotation of each joint relative to its parent.
      joints: (J, 3) rest-pose joint positions.
      parents: static parent index of each joint (-1 for the root), topologically ordered.
    Returns:
      posed_joints: (J, 3) world positions of the joints.
      transforms: (J, 3, 4) world transform of each joint *relative to its rest pose*, the
        matrices that skinning blends (`rel_transforms` in smplx).
    Reference: smplx/lbs.py::batch_rigid_transform.
    """
    levels = skeleton.depth_levels(parents)
    order = np.concatenate([np.asarray(level) for level in levels])
    position = np.argsort(order)  # joint -> row in the level-ordered arrays
    parent_idx = np.asarray(parents)
    rel_joints = joints - jnp.where((parent_idx >= 0)[:, None], joints[np.maximum(parent_idx, 0)], 0.0)

    world_rot = rotmats[levels[0], :, :]
    world_pos = joints[levels[0], :]
    for level in levels[1:]:
        level = np.asarray(level)
        rows = position[parent_idx[level]]
        parent_rot, parent_pos = world_rot[rows], world_pos[rows]
        world_rot = jnp.concatenate([world_rot, _matmul3(parent_rot, rotmats[level])])
        world_pos = jnp.concatenate([world_pos, parent_pos + _matvec(parent_rot, rel_joints[level])])
    world_rot, world_pos = world_rot[position], world_pos[position]
    translation = world_pos - _matvec(world_rot, joints)
    return world_pos, jnp.concatenate([world_rot, translation[:, :, None]], axis=-1)


def skin(
    vertices: Float[Array, "N 3"],
    transforms: Float[Array, "J 3 4"],
    joint_ids: Int[Array, "N K"],
    weights: Float[Array, "N K"],
) -> Float[Array, "N 3"]:
    """Linear blend skinning with K weights per vertex: v' = sum_k w_k (R_jk v + t_jk).

    Each of the K slots gathers its joint's transform from the small (J, 3, 4) table and moves the
    vertex; XLA fuses this into one elementwise loop (faster on CPU than blending the matrices).
    """
    return sum(weights[:, k, None] * _apply_affine(transforms[joint_ids[:, k]], vertices)
               for k in range(joint_ids.shape[1]))


def skin_dense(
    vertices: Float[Array, "N 3"], transforms: Float[Array, "J 3 4"], weights: Float[Array, "N J"]
) -> Float[Array, "N 3"]:
    """Linear blend skinning with a dense (N, J) weight matrix (smplx's `W @ A`)."""
    blended = jnp.dot(weights, transforms.reshape(-1, 12), precision=_HIGHEST)
    return _apply_affine(blended.reshape(-1, 3, 4), vertices)


def _apply_affine(affine: Float[Array, "N 3 4"], points: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """affine[:, :, :3] @ p + affine[:, :, 3], written elementwise so that it fuses."""
    return _matvec(affine[:, :, :3], points) + affine[:, :, 3]


def _matvec(m: Float[Array, "N 3 3"], v: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    return m[:, :, 0] * v[:, None, 0] + m[:, :, 1] * v[:, None, 1] + m[:, :, 2] * v[:, None, 2]


def _matmul3(a: Float[Array, "N 3 3"], b: Float[Array, "N 3 3"]) -> Float[Array, "N 3 3"]:
    return a[:, :, 0, None] * b[:, None, 0] + a[:, :, 1, None] * b[:, None, 1] + a[:, :, 2, None] * b[:, None, 2]


def _skin_mesh(model: SmplxModel, vertices, transforms):
    """Skin all vertices in the model's skinning layout (gathered when sparse, else dense)."""
    if model.sparse_skinning:
        return skin(vertices, transforms, model.skin_joints, model.skin_weights)
    return skin_dense(vertices, transforms, model.lbs_weights)


def face_landmarks(model: SmplxModel, corners: Float[Array, "51 3 3"]) -> Float[Array, "51 3"]:
    """Landmarks as barycentric combinations of their triangles' corners."""
    return jnp.einsum("lk,lkd->ld", model.lmk_bary_coords, corners, precision=_HIGHEST)


def _posed_skeleton(model: SmplxModel, params: SmplxParams):
    rotmats = jax.vmap(axis_angle_to_matrix)(full_pose(model, params))
    coeffs = shape_coefficients(params)
    joints = rest_joints(model, coeffs)
    posed_joints, transforms = rigid_transform(rotmats, joints, model.parents)
    return rotmats, coeffs, joints, posed_joints, transforms


def _check_params(model: SmplxModel, params: SmplxParams) -> None:
    if params.body_pose.shape != (21, 3) or params.betas.shape != (model.num_betas,) \
            or params.expression.shape != (model.num_expression,):
        raise ValueError(
            f"SmplxParams of one body expected (body_pose (21, 3), betas ({model.num_betas},), "
            f"expression ({model.num_expression},)); got {params.body_pose.shape}, "
            f"{params.betas.shape}, {params.expression.shape}. Batch with jax.vmap(fn, in_axes=(None, 0))")


@jax.jit
def smplx_forward(model: SmplxModel, params: SmplxParams) -> SmplxOutput:
    """The full SMPL-X forward pass (paper eq. 1-2): posed vertices and the 127 joints.

    Args:
      model: model constants.
      params: parameters of one body (batch with `jax.vmap(smplx_forward, in_axes=(None, 0))`).
    Returns:
      `SmplxOutput`; vertices (V, 3) and joints (127, 3) in metres, model frame, no translation.
    Reference: smplx/body_models.py::SMPLX.forward with use_pca=False, use_face_contour=False.
    """
    _check_params(model, params)
    rotmats, coeffs, joints, posed_joints, transforms = _posed_skeleton(model, params)
    v_shaped = model.v_template + blend_shapes(coeffs, model.shapedirs)
    v_posed = v_shaped + pose_correctives(pose_features(rotmats), model.posedirs)
    vertices = _skin_mesh(model, v_posed, transforms)
    all_joints = jnp.concatenate([
        posed_joints,
        vertices[np.asarray(skeleton.VERTEX_JOINT_IDS)],
        face_landmarks(model, vertices[model.lmk_vertex_ids]),
    ])
    return SmplxOutput(vertices, all_joints, transforms[:, :, :3], joints)


@jax.jit
def smplx_joints(model: SmplxModel, params: SmplxParams) -> Float[Array, "127 3"]:
    """The 127 joints of `smplx_forward` without skinning the mesh (the path fitting uses).

    The 55 skeleton joints need no vertices at all; the 21 vertex joints and 51 landmarks are
    computed from their own 174 vertices only (shape, expression and pose correctives included).
    """
    _check_params(model, params)
    rotmats, coeffs, _, posed_joints, transforms = _posed_skeleton(model, params)
    v_shaped = model.keypoint_v_template + blend_shapes(coeffs, model.keypoint_shapedirs)
    v_posed = v_shaped + pose_correctives(pose_features(rotmats), model.keypoint_posedirs)
    keypoints = skin(v_posed, transforms, model.keypoint_skin_joints, model.keypoint_skin_weights)
    num_vj = len(skeleton.VERTEX_JOINT_IDS)
    return jnp.concatenate([
        posed_joints,
        keypoints[:num_vj],
        face_landmarks(model, keypoints[num_vj:].reshape(-1, 3, 3)),
    ])


def hand_pose_from_pca(model: SmplxModel, coeffs: Float[Array, "n"], side: str) -> Float[Array, "15 3"]:
    """Hand pose from the first n PCA coefficients (what `smplx` does with `use_pca=True`).

    The result goes into `SmplxParams.left_hand_pose` / `right_hand_pose` (the mean is added there).
    """
    components = {"left": model.left_hand_components, "right": model.right_hand_components}[side]
    return jnp.dot(coeffs, components[: coeffs.shape[0]], precision=_HIGHEST).reshape(15, 3)
