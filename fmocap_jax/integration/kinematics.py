"""Model keypoints for fitting, with their Jacobian in closed form.

The integration's optimisation (`optimize.py`) linearises the model's keypoints once per
Levenberg-Marquardt step. Differentiating `smplx_joints` by forward-mode autodiff pushes every
tangent through the whole forward pass (the sequential kinematic chain and the 486-feature pose
correctives): for the ~100 fitted parameters of a frame that is ~300x the forward pass. The
Jacobian has a closed form that costs about as much as one forward pass:

* A rotation of joint j by its axis-angle component c turns everything below j about the joint's
  world position `p_j` with angular velocity `a_jc = G_parent(j) vee(dR_j/dw_jc R_j^T)` (world frame):
  a skeleton joint k strictly below j moves by `a_jc x (p_k - p_j)`.
* A vertex keypoint (fingertips, toes, face points: the 21 vertex joints) is a blend of its skinning
  joints' frames, `x = sum_k w_k (p_k + G_k (v_posed - J_k))`: each frame below or at j turns the same
  way, and the pose correctives add `sum_k w_k G_k (posedirs_v^T dvec(R_j)/dw_jc)`.
* A shape coefficient moves the rest joints (`J_shapedirs`) and the vertex (`shapedirs`); the joints'
  world positions follow by forward kinematics with the rotations held (a sum over ancestors).

`keypoints_jacobian` returns the points and both Jacobian blocks; `fitting_keypoints` wraps the
points in a `jax.custom_jvp` whose tangent is the Jacobian product, so every JAX transformation
(LM's linearisation, vmap, reverse mode for implicit or unrolled gradients) sees the closed form.
Tested against `jax.jacfwd` of the plain forward pass (`tests/test_integration_geometry.py`).
Only skeleton and vertex joints (ids < 76) are supported; face landmarks are not fitted. The model's
arrays are constants here: tangents with respect to the model are ignored.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import skeleton
from ..body_model import SmplxModel, blend_shapes, pose_correctives, pose_features, rest_joints, rigid_transform, skin
from ..rotation import axis_angle_to_matrix

__all__ = ["fitting_keypoints", "keypoints_jacobian", "keypoints_3d"]

_NUM_VERTEX_JOINTS = len(skeleton.VERTEX_JOINT_IDS)
_HI = jax.lax.Precision.HIGHEST


def _check_ids(joint_ids: tuple[int, ...]) -> None:
    bad = [j for j in joint_ids if not 0 <= j < skeleton.NUM_JOINTS + _NUM_VERTEX_JOINTS]
    if bad:
        raise ValueError(f"fitting supports skeleton and vertex joints (0..75) only, got {bad}")


@functools.lru_cache(maxsize=None)
def _ancestors(parents: tuple[int, ...]) -> np.ndarray:
    """anc[j, k] = 1 if j is k or an ancestor of k."""
    n = len(parents)
    anc = np.eye(n)
    for k in range(n):
        j = parents[k]
        while j != -1:
            anc[j, k] = 1.0
            j = parents[j]
    return anc


def _vertex_rows(joint_ids: tuple[int, ...]) -> np.ndarray:
    """Rows of the model's keypoint arrays (its first 21 are the vertex joints) that the ids use."""
    return np.array(sorted({j - skeleton.NUM_JOINTS for j in joint_ids if j >= skeleton.NUM_JOINTS}), np.int32)


def _layout(joint_ids: tuple[int, ...]) -> np.ndarray:
    """Index of each requested id in `concat(55 skeleton joints, used vertex joints)`."""
    rows = list(_vertex_rows(joint_ids))
    return np.array([j if j < skeleton.NUM_JOINTS else skeleton.NUM_JOINTS + rows.index(j - skeleton.NUM_JOINTS)
                     for j in joint_ids], np.int32)


def _forward(model: SmplxModel, full_pose, coeffs, rows):
    rotmats = jax.vmap(axis_angle_to_matrix)(full_pose)
    joints = rest_joints(model, coeffs)
    posed, transforms = rigid_transform(rotmats, joints, model.parents)
    v_shaped = model.keypoint_v_template[rows] + blend_shapes(coeffs, model.keypoint_shapedirs[:, rows])
    v_posed = v_shaped + pose_correctives(pose_features(rotmats), model.keypoint_posedirs[:, rows])
    skin_joints, skin_weights = model.keypoint_skin_joints[rows], model.keypoint_skin_weights[rows]
    vertices = skin(v_posed, transforms, skin_joints, skin_weights)
    return rotmats, joints, posed, transforms, v_posed, vertices


def keypoints_3d(
    model: SmplxModel, full_pose: Float[Array, "55 3"], coeffs: Float[Array, "S"], joint_ids: tuple[int, ...]
) -> Float[Array, "K 3"]:
    """The model joints `joint_ids` (static; indices into the 127 joints, < 76) of one body.

    Args:
      model: the body model.
      full_pose: (55, 3) axis-angle of every joint, mean hand included (`body_model.full_pose`).
      coeffs: (S,) betas then expression (`body_model.shape_coefficients`).
      joint_ids: static tuple of joint ids.
    Returns:
      (K, 3) positions, metres, model frame; equal to `smplx_joints(...)[joint_ids]`.
    """
    _check_ids(joint_ids)
    rows = _vertex_rows(joint_ids)
    *_, posed, _, _, vertices = _forward(model, full_pose, coeffs, rows)
    return jnp.concatenate([posed, vertices])[_layout(joint_ids)]


def keypoints_jacobian(
    model: SmplxModel, full_pose: Float[Array, "55 3"], coeffs: Float[Array, "S"], joint_ids: tuple[int, ...]
) -> tuple[Float[Array, "K 3"], Float[Array, "K 3 55 3"], Float[Array, "K 3 S"]]:
    """`keypoints_3d` and its Jacobian in closed form (see the module docstring).

    Returns:
      points (K, 3); d_pose (K, 3, 55, 3): d point[k, x] / d full_pose[j, c]; d_coeffs (K, 3, S).
    """
    _check_ids(joint_ids)
    parents = model.parents
    rows = _vertex_rows(joint_ids)
    anc = _ancestors(parents)
    strict = anc - np.eye(len(parents))
    parent_idx = np.maximum(np.asarray(parents), 0)
    is_root = (np.asarray(parents) < 0)[:, None, None]

    rotmats, _, posed, transforms, v_posed, vertices = _forward(model, full_pose, coeffs, rows)
    world_rot = transforms[:, :, :3]
    eye = jnp.eye(3, dtype=world_rot.dtype)
    parent_rot = jnp.where(is_root, eye[None], world_rot[parent_idx])  # (55, 3, 3)

    # World angular velocity of joint j's rotation per axis-angle component c: (55, c, 3).
    d_rot = jax.vmap(jax.jacfwd(axis_angle_to_matrix))(full_pose)  # (55, 3, 3, c)
    spin = jnp.einsum("jabc,jdb->jcad", d_rot, rotmats, precision=_HI)  # dR R^T, skew per c
    vee = jnp.stack([spin[..., 2, 1], spin[..., 0, 2], spin[..., 1, 0]], axis=-1)  # (55, c, 3)
    omega = jnp.einsum("jxy,jcy->jcx", parent_rot, vee, precision=_HI)

    # Skeleton joints: a_jc x (p_k - p_j) for j strictly above k.
    rel = posed[:, None, :] - posed[None, :, :]  # (k, j, 3)
    d_skel = jnp.cross(omega[None], rel[:, :, None, :]) * jnp.asarray(strict.T)[:, :, None, None]  # (k, j, c, 3)

    # Vertex joints.
    skin_joints, skin_weights = model.keypoint_skin_joints[rows], model.keypoint_skin_weights[rows]
    slot_points = (jnp.einsum("vkxy,vy->vkx", world_rot[skin_joints], v_posed, precision=_HI)
                   + transforms[skin_joints][:, :, :, 3])  # (v, slots, 3), each slot's transform of v
    w_anc = skin_weights[:, :, None] * jnp.asarray(anc.T)[skin_joints]  # (v, slots, j)
    lever = (jnp.einsum("vkj,vkx->vjx", w_anc, slot_points, precision=_HI)
             - jnp.sum(w_anc, axis=1)[:, :, None] * posed[None])  # (v, j, 3)
    d_vert = jnp.cross(omega[None], lever[:, :, None, :])  # (v, j, c, 3)
    blend_rot = jnp.einsum("vk,vkxy->vxy", skin_weights, world_rot[skin_joints], precision=_HI)
    num_nonroot = len(parents) - 1
    posedirs = model.keypoint_posedirs[:, rows].reshape(num_nonroot, 9, len(rows), 3)
    d_feat = d_rot[1:].reshape(num_nonroot, 9, 3)  # d vec(R_j - I) / d w_jc
    corr = jnp.einsum("jfvd,jfc->vjcd", posedirs, d_feat, precision=_HI)
    d_vert = d_vert.at[:, 1:].add(jnp.einsum("vxd,vjcd->vjcx", blend_rot, corr, precision=_HI))

    d_pose = jnp.concatenate([d_skel, d_vert]).transpose(0, 3, 1, 2)  # (n, 3, j, c)

    # Shape: rest joints move by J_shapedirs, world joints by FK with the rotations held.
    js = model.J_shapedirs  # (S, 55, 3)
    local = jnp.where(is_root[None, :, :, 0], js, js - js[:, parent_idx])
    step = jnp.einsum("jxy,sjy->sjx", parent_rot, local, precision=_HI)
    d_posed_c = jnp.einsum("ak,sax->kxs", jnp.asarray(anc), step, precision=_HI)  # (55, 3, S)
    ks = model.keypoint_shapedirs[:, rows]  # (S, v, 3)
    offset = ks[:, :, None, :] - js[:, skin_joints]  # (S, v, slots, 3)
    d_vert_c = (jnp.einsum("vk,vkxs->vxs", skin_weights, d_posed_c[skin_joints], precision=_HI)
                + jnp.einsum("vk,vkxy,svky->vxs", skin_weights, world_rot[skin_joints], offset, precision=_HI))
    d_coeffs = jnp.concatenate([d_posed_c, d_vert_c])

    layout = _layout(joint_ids)
    points = jnp.concatenate([posed, vertices])
    return points[layout], d_pose[layout], d_coeffs[layout]


@functools.lru_cache(maxsize=None)
def _fitting_keypoints_fn(joint_ids: tuple[int, ...]):
    @jax.custom_jvp
    def fn(model, full_pose, coeffs):
        return keypoints_3d(model, full_pose, coeffs, joint_ids)

    @fn.defjvp
    def fn_jvp(primals, tangents):
        model, full_pose, coeffs = primals
        _, d_full_pose, d_coeffs = tangents
        points, jac_pose, jac_coeffs = keypoints_jacobian(model, full_pose, coeffs, joint_ids)
        tangent = (jnp.einsum("kxjc,jc->kx", jac_pose, d_full_pose, precision=_HI)
                   + jnp.einsum("kxs,s->kx", jac_coeffs, d_coeffs, precision=_HI))
        return points, tangent

    return fn


def fitting_keypoints(
    model: SmplxModel, full_pose: Float[Array, "55 3"], coeffs: Float[Array, "S"], joint_ids: tuple[int, ...]
) -> Float[Array, "K 3"]:
    """`keypoints_3d` with the closed-form Jacobian as its derivative (`jax.custom_jvp`)."""
    _check_ids(joint_ids)
    return _fitting_keypoints_fn(tuple(int(j) for j in joint_ids))(model, full_pose, coeffs)
