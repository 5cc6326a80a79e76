"""Γ, the wrist conversion of the copy-and-paste integration (paper eq. 8).

The hand module predicts the hand's *global* orientation `phi_h`; SMPL-X wants the wrist's rotation
*relative to its parent*. With `G_p` the global rotation of the wrist's parent, obtained by forward
kinematics of the body chain,

    right:  G_p = R0 R3 R6 R9 R14 R17 R19        (pelvis, spine1-3, right collar, shoulder, elbow)
    left:   G_p = R0 R3 R6 R9 R13 R16 R18
    Γ:      R_wrist_local = G_p^T R_hand_global   (`wrist_global_to_local`)
    Γ^-1:   R_hand_global = G_p R_wrist_local     (`wrist_local_to_global`)

(`docs/frankmocap-conventions.md` §4, FrankMocap's `integration/copy_and_paste.py`). Forward kinematics
of the body with the converted wrist then gives back exactly the hand's orientation.

Frames. The body module's global orientation `R0` is in the body crop's camera frame, the hand
module's `phi_h` in the hand crop's. Both crops are weak-perspective (orthographic) views cut
from the same image by the same camera: cropping and scaling translate and scale the image but
never rotate it, so the two camera frames share their rotation and the product above needs no
extra camera rotation. This is the assumption the copy-and-paste integration relies on; it fails
only for a perspective camera with a wide field of view, where a crop far from the image centre
looks along a different ray.

The side is static (it selects the chain); the functions are jit-compiled, batch with `jax.vmap`
and are differentiable.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..body import skeleton
from ..body.body_model import SmplxParams
from ..geometry.rotation import axis_angle_to_matrix

__all__ = ["body_rotmats", "wrist_global_rotmats", "wrist_global_to_local", "wrist_local_to_global",
           "wrist_parent_global"]

_NUM_BODY_ROTMATS = 1 + skeleton.NUM_BODY_JOINTS  # global orientation + 21 body joints


def _check(body_rotmats: Array, rotmat: Array, side: str) -> None:
    if side not in skeleton.WRIST_JOINTS:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    if body_rotmats.shape != (_NUM_BODY_ROTMATS, 3, 3) or rotmat.shape != (3, 3):
        raise ValueError(
            f"expected body_rotmats (22, 3, 3) and one (3, 3) rotation, got {body_rotmats.shape} and "
            f"{rotmat.shape}; batch with jax.vmap")


def wrist_parent_global(body_rotmats: Float[Array, "22 3 3"], side: str) -> Float[Array, "3 3"]:
    """Global rotation of the wrist's parent (the elbow): the ordered product along the chain.

    Args:
      body_rotmats: (22, 3, 3) the global orientation followed by the 21 body joints' local rotations.
      side: "left" or "right" (static).
    Returns:
      (3, 3) `R0 R3 R6 R9 R13|14 R16|17 R18|19`.
    """
    chain = skeleton.kinematic_chain(skeleton.WRIST_JOINTS[side])[:-1]
    parent = body_rotmats[chain[0]]
    for joint in chain[1:]:
        parent = jnp.matmul(parent, body_rotmats[joint], precision=jax.lax.Precision.HIGHEST)
    return parent


@functools.partial(jax.jit, static_argnames="side")
def wrist_global_to_local(
    body_rotmats: Float[Array, "22 3 3"], hand_global_rotmat: Float[Array, "3 3"], side: str
) -> Float[Array, "3 3"]:
    """Γ (paper eq. 8): the local wrist rotation that gives the hand its predicted global orientation.

    Args:
      body_rotmats: (22, 3, 3) global orientation then the 21 body joints' local rotations (the body
        module's, camera frame). The wrist's own entry is not used.
      hand_global_rotmat: (3, 3) the hand module's global wrist orientation `R(phi_h)` (for the left
        hand, of the un-flipped prediction), in the same camera frame (see the module docstring).
      side: "left" or "right" (static).
    Returns:
      (3, 3) `G_p^T R_hand`, the wrist rotation relative to the elbow.
    """
    _check(body_rotmats, hand_global_rotmat, side)
    parent = wrist_parent_global(body_rotmats, side)
    return jnp.matmul(parent.T, hand_global_rotmat, precision=jax.lax.Precision.HIGHEST)


@functools.partial(jax.jit, static_argnames="side")
def wrist_local_to_global(
    body_rotmats: Float[Array, "22 3 3"], wrist_local_rotmat: Float[Array, "3 3"], side: str
) -> Float[Array, "3 3"]:
    """Γ^-1: the global orientation of a wrist with the given local rotation on the given body.

    Args:
      body_rotmats: (22, 3, 3) as for `wrist_global_to_local` (the wrist's own entry is not used).
      wrist_local_rotmat: (3, 3) the wrist's rotation relative to its parent.
      side: "left" or "right" (static).
    Returns:
      (3, 3) `G_p R_local`, the wrist's global rotation.
    """
    _check(body_rotmats, wrist_local_rotmat, side)
    parent = wrist_parent_global(body_rotmats, side)
    return jnp.matmul(parent, wrist_local_rotmat, precision=jax.lax.Precision.HIGHEST)


def body_rotmats(params: SmplxParams) -> Float[Array, "22 3 3"]:
    """The global orientation and the 21 body joints' local rotations of one body, as matrices."""
    return jax.vmap(axis_angle_to_matrix)(jnp.concatenate([params.global_orient[None], params.body_pose]))


def wrist_global_rotmats(params: SmplxParams) -> Float[Array, "2 3 3"]:
    """Global rotations of the left and right wrists of one body (forward kinematics of the chain)."""
    rotmats = body_rotmats(params)
    return jnp.stack([wrist_local_to_global(rotmats, rotmats[skeleton.WRIST_JOINTS[s]], s) for s in skeleton.HAND_ORDER])
