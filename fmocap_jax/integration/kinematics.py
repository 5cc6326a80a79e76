"""Model keypoints for fitting, with their Jacobian in closed form.

The integration's optimisation (`optimize.py`) needs the Jacobian of the model's keypoints at
every Levenberg-Marquardt step. Differentiating `smplx_joints` by forward-mode autodiff pushes every
tangent through the whole forward pass (the sequential kinematic chain and the 486-feature pose
correctives): for the ~100 fitted parameters of a frame that is ~300x the forward pass. The
derivative has a closed form that costs a few forward passes for all tangents together:

* A rotation of joint j turns everything below j about the joint's world position `p_j` with a
  world angular velocity `w_j` (`G_parent(j) vee(dR_j R_j^T)` per axis-angle component): a skeleton
  joint k below j moves by `w_j x (p_k - p_j)`; summed over k's ancestors that is
  `S_k x p_k - C_k` with `S_k = sum_j w_j`, `C_k = sum_j w_j x p_j` (sums over the ancestors).
* A vertex keypoint (fingertips, toes, face points: the 21 vertex joints) is a blend of its skinning
  joints' frames, `x = sum_s w_s (p_s + G_s (v_posed - J_s))`: each frame turns and moves with its
  joint, and the pose correctives add `sum_s w_s G_s (posedirs_v^T d vec(R_j))`.
* A shape coefficient moves the rest joints (`J_shapedirs`) and the vertex (`shapedirs`); the joints'
  world positions follow by forward kinematics with the rotations held (a sum over ancestors).

`keypoints_jvp` evaluates this along any number of tangent directions at once (the identity gives
the Jacobian; the fit passes `d full_pose / d variables`, so it gets the Jacobian with respect to
its own variables directly) and also returns joints' world rotations with their angular
velocities. `fitting_keypoints` wraps the points in a `jax.custom_jvp` whose tangent is this closed
form, so every JAX transformation (vmap, reverse mode for the exemplar prior) sees it.
Tested against `jax.jacfwd` of the plain forward pass (`tests/test_integration_geometry.py`).
Only skeleton and vertex joints (ids < 76) are supported; face landmarks are not fitted. The model's
arrays are constants here: tangents with respect to the model are ignored.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..body import skeleton
from ..body.body_model import SmplxModel, blend_shapes, pose_correctives, pose_features, rest_joints, rigid_transform, skin
from ..geometry.rotation import axis_angle_to_matrix

__all__ = ["KeypointTangents", "fitting_keypoints", "keypoints_3d", "keypoints_jvp"]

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


class KeypointTangents(NamedTuple):
    """Keypoints of one body and their derivatives along n tangent directions (`keypoints_jvp`)."""

    points: Float[Array, "K 3"]
    """Positions, metres, model frame (= `keypoints_3d`)."""
    d_points: Float[Array, "K 3 n"]
    """d points / d t for each tangent direction t."""
    rotations: Float[Array, "R 3 3"]
    """World rotations of the `rotation_joints` (their frames' orientation; rest pose = identity)."""
    angular_velocity: Float[Array, "R 3 n"]
    """World-frame angular velocity of each of those frames per tangent direction:
    `d rotations[r] / d t = skew(angular_velocity[r, :, t]) @ rotations[r]`."""


@functools.lru_cache(maxsize=None)
def _strict_ancestor_table(parents: tuple[int, ...], joints: tuple[int, ...]) -> np.ndarray:
    """(len(joints), A) strict ancestors of each joint, padded with `len(parents)` (a dummy joint)."""
    strict = _ancestors(parents) - np.eye(len(parents))
    lists = [np.nonzero(strict[:, k])[0] for k in joints]
    width = max([len(a) for a in lists] + [1])
    return np.array([list(a) + [len(parents)] * (width - len(a)) for a in lists], np.int32).reshape(len(joints), width)


def _with_dummy_joint(x: Array) -> Array:
    """x with a row of zeros appended: the padding entry of `_strict_ancestor_table`."""
    return jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)])


def _cross_columns(omega: Array, lever: Array) -> Array:
    """`omega[..., c, :] x lever[..., :]` laid out as (..., xyz, c), written out so that it fuses.

    omega (..., c, 3), lever (..., 3) (broadcast against omega's leading axes).
    """
    o = [omega[..., i] for i in range(3)]  # (..., c)
    r = [lever[..., None, i] for i in range(3)]  # (..., 1)
    return jnp.stack([o[1] * r[2] - o[2] * r[1], o[2] * r[0] - o[0] * r[2], o[0] * r[1] - o[1] * r[0]], axis=-2)


def keypoints_jvp(
    model: SmplxModel,
    full_pose: Float[Array, "55 3"],
    coeffs: Float[Array, "S"],
    joint_ids: tuple[int, ...],
    pose_tangents: Float[Array, "55 3 n"],
    coeff_tangents: Float[Array, "S n"],
    rotation_joints: tuple[int, ...] = (),
) -> KeypointTangents:
    """`keypoints_3d` and its derivatives along n tangent directions at once, in closed form.

    Column t of `pose_tangents` / `coeff_tangents` is one direction in (full pose, shape
    coefficients) space; `d_points[..., t]` is the keypoints' derivative along it. The identity
    gives the Jacobian; the fit passes `d full_pose / d variables` and gets the Jacobian with
    respect to its own variables. `rotation_joints` (static) also returns those joints' world
    rotations and angular velocities (the fit's hand-orientation prior uses the wrists').

    Cost: the per-joint derivatives are formed once (a skeleton keypoint only over its static list of
    ancestors, a vertex keypoint over all joints, since its skinning joints are model data), then
    contracted with the tangents.
    """
    _check_ids(joint_ids)
    parents = model.parents
    num = len(parents)
    rows = _vertex_rows(joint_ids)
    anc = _ancestors(parents)  # anc[j, k]: j is k or an ancestor of k
    parent_idx = np.maximum(np.asarray(parents), 0)
    is_root = (np.asarray(parents) < 0)[:, None, None]
    skeleton_ids = tuple(sorted({j for j in joint_ids if j < skeleton.NUM_JOINTS}))
    table = _strict_ancestor_table(parents, skeleton_ids)  # (k, A)
    dtype = full_pose.dtype

    rotmats, _, posed, transforms, v_posed, vertices = _forward(model, full_pose, coeffs, rows)
    world_rot = transforms[:, :, :3]
    parent_rot = jnp.where(is_root, jnp.eye(3, dtype=dtype)[None], world_rot[parent_idx])  # (55, 3, 3)

    # World angular velocity of joint j's rotation per axis-angle component c: (55, c, 3).
    d_rot = jax.vmap(jax.jacfwd(axis_angle_to_matrix))(full_pose)  # (55, 3, 3, c)
    spin = jnp.einsum("jabc,jdb->jcad", d_rot, rotmats, precision=_HI)  # dR R^T, skew per c
    vee = jnp.stack([spin[..., 2, 1], spin[..., 0, 2], spin[..., 1, 0]], axis=-1)  # (55, c, 3)
    omega = jnp.einsum("jxy,jcy->jcx", parent_rot, vee, precision=_HI)

    # Skeleton keypoints k: omega_jc x (p_k - p_j) over k's strict ancestors j.
    lever = posed[np.asarray(skeleton_ids, np.int32)][:, None, :] - _with_dummy_joint(posed)[table]  # (k, A, 3)
    d_skel = _cross_columns(_with_dummy_joint(omega)[table], lever)  # (k, A, 3, c)
    d_skel = jnp.einsum("kaxc,kacn->kxn", d_skel, _with_dummy_joint(pose_tangents)[table], precision=_HI)

    # Vertex keypoints: each skinning slot's frame turns about each of its ancestors; the pose
    # correctives' offset turns with the blended frame.
    skin_joints, skin_weights = model.keypoint_skin_joints[rows], model.keypoint_skin_weights[rows]
    slot_rot = world_rot[skin_joints]  # (v, slots, 3, 3)
    slot_points = jnp.einsum("vkxy,vy->vkx", slot_rot, v_posed, precision=_HI) + transforms[skin_joints][:, :, :, 3]
    w_anc = skin_weights[:, :, None] * jnp.asarray(anc.T, dtype)[skin_joints]  # (v, slots, j)
    lever_v = (jnp.einsum("vkj,vkx->vjx", w_anc, slot_points, precision=_HI)
               - jnp.sum(w_anc, axis=1)[:, :, None] * posed[None])  # (v, j, 3)
    blend_rot = jnp.einsum("vk,vkxy->vxy", skin_weights, slot_rot, precision=_HI)
    posedirs = model.keypoint_posedirs[:, rows].reshape(num - 1, 9, len(rows), 3).transpose(2, 3, 0, 1)  # (v, d, j, f)
    d_feat = d_rot[1:].reshape(num - 1, 9, 3)  # d vec(R_j - I) / d w_jc
    d_offset = jnp.sum(posedirs[..., None] * d_feat[None, None], axis=3)  # (v, d, j, c), one fused reduction
    corr = sum(blend_rot[:, :, d, None, None] * d_offset[:, None, d] for d in range(3))  # (v, x, j, c)
    d_vert = (jnp.einsum("vjxc,jcn->vxn", _cross_columns(omega[None], lever_v), pose_tangents, precision=_HI)
              + jnp.einsum("vxjc,jcn->vxn", corr, pose_tangents[1:], precision=_HI))

    # Shape: rest joints move by J_shapedirs, world joints by FK with the rotations held.
    js = model.J_shapedirs  # (S, 55, 3)
    local = jnp.where(is_root[None, :, :, 0], js, js - js[:, parent_idx])
    step = jnp.einsum("jxy,sjy->sjx", parent_rot, local, precision=_HI)
    d_posed_c = jnp.einsum("ak,sax->kxs", jnp.asarray(anc, dtype), step, precision=_HI)  # (55, 3, S)
    offset = model.keypoint_shapedirs[:, rows][:, :, None, :] - js[:, skin_joints]  # (S, v, slots, 3)
    d_vert_c = (jnp.einsum("vk,vkxs->vxs", skin_weights, d_posed_c[skin_joints], precision=_HI)
                + jnp.einsum("vk,vkxy,svky->vxs", skin_weights, slot_rot, offset, precision=_HI))
    d_coeffs = jnp.concatenate([d_posed_c[np.asarray(skeleton_ids, np.int32)], d_vert_c])
    d_points = (jnp.concatenate([d_skel, d_vert])
                + jnp.einsum("kxs,sn->kxn", d_coeffs, coeff_tangents, precision=_HI))

    # Requested order: rows of `d_points` are the sorted skeleton ids, then the vertex rows.
    position = {j: i for i, j in enumerate(skeleton_ids)}
    pick = np.array([position[j] if j < skeleton.NUM_JOINTS else len(skeleton_ids) + list(rows).index(j - skeleton.NUM_JOINTS)
                     for j in joint_ids], np.int32)
    rj = np.asarray(rotation_joints, np.int32)
    frame_omega = jnp.einsum("jr,jcx->rjcx", jnp.asarray(anc[:, rj], dtype), omega)  # (R, 55, c, 3)
    return KeypointTangents(
        points=jnp.concatenate([posed, vertices])[_layout(joint_ids)],
        d_points=d_points[pick],
        rotations=world_rot[rj],
        angular_velocity=jnp.einsum("rjcx,jcn->rxn", frame_omega, pose_tangents, precision=_HI),
    )


@functools.lru_cache(maxsize=None)
def _fitting_keypoints_fn(joint_ids: tuple[int, ...]):
    @jax.custom_jvp
    def fn(model, full_pose, coeffs):
        return keypoints_3d(model, full_pose, coeffs, joint_ids)

    @fn.defjvp
    def fn_jvp(primals, tangents):
        model, full_pose, coeffs = primals
        _, d_full_pose, d_coeffs = tangents
        out = keypoints_jvp(model, full_pose, coeffs, joint_ids, d_full_pose[..., None], d_coeffs[:, None])
        return out.points, out.d_points[..., 0]

    return fn


def fitting_keypoints(
    model: SmplxModel, full_pose: Float[Array, "55 3"], coeffs: Float[Array, "S"], joint_ids: tuple[int, ...]
) -> Float[Array, "K 3"]:
    """`keypoints_3d` with the closed-form Jacobian as its derivative (`jax.custom_jvp`)."""
    _check_ids(joint_ids)
    return _fitting_keypoints_fn(tuple(int(j) for j in joint_ids))(model, full_pose, coeffs)
