"""Temporal smoothing of per-frame parameters over a video clip.

FrankMocap (section 4.1) applies "a naive temporal smoothing for each separate dimension of
parameters (shape, pose and camera)" with a 5-frame kernel of weights `[0.1, 0.2, 0.5, 0.2, 0.1]`
(`PAPER_SMOOTHING_KERNEL`). `smooth_sequence` is that filter, for any array whose axis 0 is
time:

    y_t = sum_i k_i w_{t+i} x_{t+i} / sum_i k_i w_{t+i},      i = -(K//2) .. K//2,

the sum running over the offsets whose frame `t + i` lies inside the clip, so the kernel is
renormalised at both ends of a clip (at t = 0 the paper kernel becomes
`(0.5 x_0 + 0.2 x_1 + 0.1 x_2) / 0.8`). The paper's weights sum to 1.1, not 1, so interior frames
are divided by 1.1 as well: a constant sequence is left unchanged rather than scaled. `w_t` are
optional per-frame weights (default 1): a frame with weight 0 has no data and contributes nothing
to its neighbours (its values are ignored, NaN included); a frame whose whole window has zero
weight keeps its own value. `k_i` multiplies frame `t + i` (correlation order; the same thing as
convolution for a symmetric kernel).

Per-component smoothing of rotation vectors (axis-angle, the pose parameters) is what the paper
does, but axis-angle components are not a vector space: two rotations of angle near pi about
nearly the same axis can have opposite rotation vectors (the canonical angle stays in [0, pi] and
the axis flips), and their component average is a rotation near the identity, far from both.
`smooth_rotations` instead takes, per frame, the weighted intrinsic (Karcher) mean on SO(3) over
the same window and weights, by Gauss-Newton steps `M <- M exp(sum_i a_i log(M^T R_{t+i}))`
(`a_i` the normalised window weights) from the frame's own rotation; it is independent of the
representation, and differs from the naive filter only by second-order terms for small rotations.
`smooth_axis_angles` offers both on rotation vectors.

Shapes: frames on axis 0 and any trailing shape, `values (T, ...)`, `rotmats (T, ..., 3, 3)`,
`axis_angles (T, ..., 3)`, `kernel (K,)` with K odd and `frame_weights (T,)`. Everything is pure
jnp, jittable (the kernel's length is static, its values may be traced), differentiable in the
values and the kernel, and batches with `jax.vmap`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from .copy_paste import WholeBody

__all__ = [
    "PAPER_SMOOTHING_KERNEL",
    "smooth_axis_angles",
    "smooth_rotations",
    "smooth_sequence",
    "smooth_whole_body",
]

PAPER_SMOOTHING_KERNEL = (0.1, 0.2, 0.5, 0.2, 0.1)
"""FrankMocap's 5-frame temporal kernel (section 4.1), centre weight 0.5."""


def _float_array(x: Array) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    return x


def _check_kernel(kernel: Float[Array, "K"] | tuple[float, ...], dtype) -> Float[Array, "K"]:
    kernel = jnp.asarray(kernel, dtype=dtype)
    if kernel.ndim != 1 or kernel.shape[0] % 2 != 1:
        raise ValueError(f"kernel must be 1-D with an odd length, got shape {kernel.shape}")
    return kernel


def _check_frame_weights(
    frame_weights: Float[Array, "T"] | None, num_frames: int, dtype
) -> Float[Array, "T"]:
    if frame_weights is None:
        return jnp.ones((num_frames,), dtype)
    frame_weights = jnp.asarray(frame_weights, dtype=dtype)
    if frame_weights.shape != (num_frames,):
        raise ValueError(f"frame_weights must have shape ({num_frames},), got {frame_weights.shape}")
    return frame_weights


def _shifted(x: Float[Array, "T ..."], size: int) -> list[Float[Array, "T ..."]]:
    """The `size` windows of x: entry j at frame t is x[t + j - size // 2], zero outside the clip."""
    half, num_frames = size // 2, x.shape[0]
    padded = jnp.pad(x, [(half, half)] + [(0, 0)] * (x.ndim - 1))
    return [jax.lax.slice_in_dim(padded, j, j + num_frames, axis=0) for j in range(size)]


def _window(
    kernel: Float[Array, "K"], weights: Float[Array, "T"]
) -> tuple[list[Float[Array, "T"]], list[Float[Array, "T"]], Float[Array, "T"]]:
    """Per offset j: the shifted frame weights w_{t+i} and contributions k_i w_{t+i}; and their sum."""
    shifted = _shifted(weights, kernel.shape[0])
    contributions = [kernel[j] * w for j, w in enumerate(shifted)]
    total = contributions[0]
    for c in contributions[1:]:
        total = total + c
    return shifted, contributions, total


def _per_frame(x: Float[Array, "T"], ndim: int) -> Float[Array, "T ..."]:
    """(T,) -> (T, 1, ..., 1) with `ndim` dimensions, to broadcast over a frame's values."""
    return x.reshape(x.shape + (1,) * (ndim - 1))


def smooth_sequence(
    values: Float[Array, "T ..."],
    kernel: Float[Array, "K"] | tuple[float, ...] = PAPER_SMOOTHING_KERNEL,
    frame_weights: Float[Array, "T"] | None = None,
) -> Float[Array, "T ..."]:
    """Per-dimension weighted moving average over frames, renormalised at the ends of the clip.

    `y_t = sum_i k_i w_{t+i} x_{t+i} / sum_i k_i w_{t+i}` over the offsets i = -(K//2)..K//2 inside
    the clip. A frame with weight 0 is ignored by its neighbours (non-finite values included);
    a frame whose whole window has zero total weight keeps its own value.

    Args:
      values: (T, ...) per-frame parameters, frames on axis 0 (e.g. shape, pose or camera).
      kernel: (K,) window weights, K odd, centre at K // 2 (default: the paper's kernel).
      frame_weights: (T,) per-frame weights, default all 1 (0: the frame has no data).
    Returns:
      (T, ...) smoothed values, same dtype as `values` (integer values become floats).
    """
    values = _float_array(values)
    if values.ndim < 1:
        raise ValueError(f"values must have a frame axis (T, ...), got shape {values.shape}")
    kernel = _check_kernel(kernel, values.dtype)
    weights = _check_frame_weights(frame_weights, values.shape[0], values.dtype)
    shifted_w, contributions, total = _window(kernel, weights)
    shifted_x = _shifted(values, kernel.shape[0])
    numerator = jnp.zeros_like(values)
    for w, c, x in zip(shifted_w, contributions, shifted_x):
        x = jnp.where(_per_frame(w == 0, x.ndim) & ~jnp.isfinite(x), 0.0, x)  # missing, garbage
        numerator = numerator + _per_frame(c, x.ndim) * x
    ok = total != 0
    mean = numerator / _per_frame(jnp.where(ok, total, 1.0), values.ndim)
    return jnp.where(_per_frame(ok, values.ndim), mean, values)


def smooth_rotations(
    rotmats: Float[Array, "T ... 3 3"],
    kernel: Float[Array, "K"] | tuple[float, ...] = PAPER_SMOOTHING_KERNEL,
    frame_weights: Float[Array, "T"] | None = None,
    iterations: int = 2,
) -> Float[Array, "T ... 3 3"]:
    """Rotation-aware smoothing: per frame, the weighted Karcher mean on SO(3) over its window.

    With `a_i = k_i w_{t+i} / sum_j k_j w_{t+j}` (the window of `smooth_sequence`), `iterations`
    Gauss-Newton steps `M <- M @ exp(sum_i a_i log(M^T R_{t+i}))` from the frame's own rotation
    (for a frame of weight 0, from its nearest frame in the window that contributes). Frames of
    weight 0 are ignored by their neighbours whatever they hold; a frame whose whole window has
    zero total weight keeps its own matrix. Each log must be of a rotation of angle below pi,
    i.e. rotations within a window must differ by less than pi (true of any real video).

    Args:
      rotmats: (T, ..., 3, 3) rotation matrices, frames on axis 0.
      kernel: (K,) window weights, K odd (default: the paper's kernel).
      frame_weights: (T,) per-frame weights, default all 1 (0: the frame has no data).
      iterations: number of Gauss-Newton steps (static). For windows spanning ~0.25 rad, 1 step
        is within ~1e-4 of the mean and 2 within ~1e-7; 1 is exact for rotations about one axis.
    Returns:
      (T, ..., 3, 3) smoothed rotation matrices.
    """
    rotmats = _float_array(rotmats)
    if rotmats.ndim < 3 or rotmats.shape[-2:] != (3, 3):
        raise ValueError(f"rotmats must have shape (T, ..., 3, 3), got {rotmats.shape}")
    if not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative int, got {iterations!r}")
    kernel = _check_kernel(kernel, rotmats.dtype)
    num_frames, size = rotmats.shape[0], kernel.shape[0]
    weights = _check_frame_weights(frame_weights, num_frames, rotmats.dtype)
    rots = rotmats.reshape(num_frames, -1, 3, 3)  # (T, N, 3, 3)
    shifted_w, contributions, total = _window(kernel, weights)
    ok = total != 0
    alphas = [jnp.where(ok, c / jnp.where(ok, total, 1.0), 0.0) for c in contributions]
    shifted_r = _shifted(rots, size)

    # Start at the own rotation, or failing that the nearest contributing frame; the identity
    # where the window is empty (the output is then the input), so every log below is finite.
    identity = jnp.broadcast_to(jnp.eye(3, dtype=rots.dtype), rots.shape)
    start = jnp.where(_per_frame(ok, 4), rots, identity)
    for j in sorted(range(size), key=lambda j: (abs(j - size // 2), j), reverse=True):
        start = jnp.where(_per_frame(ok & (contributions[j] != 0), 4), shifted_r[j], start)
    # Frames without data (or outside the clip) hold the start: finite, and weighted by 0.
    window = jnp.stack(  # (K, T, N, 3, 3), one conversion per step for all offsets (small graph)
        [jnp.where(_per_frame(ok & (w != 0), 4), r, start) for w, r in zip(shifted_w, shifted_r)])
    alpha = jnp.stack(alphas)[:, :, None, None]  # (K, T, 1, 1)

    log = jax.vmap(jax.vmap(jax.vmap(matrix_to_axis_angle)))
    exp = jax.vmap(jax.vmap(axis_angle_to_matrix))
    mean = start
    for _ in range(iterations):
        relative = jnp.swapaxes(mean, -1, -2)[None] @ window  # (K, T, N, 3, 3)
        step = jnp.sum(alpha * log(relative), axis=0)  # (T, N, 3)
        mean = mean @ exp(step)
    out = jnp.where(_per_frame(ok, 4), mean, rots)
    return out.reshape(rotmats.shape)


def smooth_axis_angles(
    axis_angles: Float[Array, "T ... 3"],
    kernel: Float[Array, "K"] | tuple[float, ...] = PAPER_SMOOTHING_KERNEL,
    frame_weights: Float[Array, "T"] | None = None,
    rotation_aware: bool = False,
    iterations: int = 2,
) -> Float[Array, "T ... 3"]:
    """Temporal smoothing of rotation vectors (e.g. the body and hand pose parameters).

    `rotation_aware=False` is the paper's naive filter, `smooth_sequence` on the three components.
    `rotation_aware=True` converts to matrices, applies `smooth_rotations` and converts back: the
    result is then the canonical rotation vector (angle in [0, pi]), except for frames whose whole
    window has zero weight, which keep their input vector unchanged.

    Args:
      axis_angles: (T, ..., 3) rotation vectors, radians, frames on axis 0.
      kernel: (K,) window weights, K odd (default: the paper's kernel).
      frame_weights: (T,) per-frame weights, default all 1 (0: the frame has no data).
      rotation_aware: smooth on SO(3) (Karcher mean) instead of per component.
      iterations: Gauss-Newton steps of the rotation-aware mean (static).
    Returns:
      (T, ..., 3) smoothed rotation vectors.
    """
    axis_angles = _float_array(axis_angles)
    if axis_angles.ndim < 2 or axis_angles.shape[-1] != 3:
        raise ValueError(f"axis_angles must have shape (T, ..., 3), got {axis_angles.shape}")
    if not rotation_aware:
        return smooth_sequence(axis_angles, kernel, frame_weights)
    kernel = _check_kernel(kernel, axis_angles.dtype)
    weights = _check_frame_weights(frame_weights, axis_angles.shape[0], axis_angles.dtype)
    ok = _window(kernel, weights)[2] != 0
    # Missing frames may hold garbage: zero them before the conversion so no NaN reaches a gradient.
    safe = jnp.where(_per_frame(weights != 0, axis_angles.ndim), axis_angles, 0.0)
    flat = safe.reshape(-1, 3)
    rotmats = jax.vmap(axis_angle_to_matrix)(flat).reshape(axis_angles.shape + (3,))
    smoothed = smooth_rotations(rotmats, kernel, weights, iterations)
    out = jax.vmap(matrix_to_axis_angle)(smoothed.reshape(-1, 3, 3)).reshape(axis_angles.shape)
    return jnp.where(_per_frame(ok, axis_angles.ndim), out, axis_angles)


def smooth_whole_body(
    clip: WholeBody,
    kernel=PAPER_SMOOTHING_KERNEL,
    frame_weights: Float[Array, "T"] | None = None,
    rotation_aware: bool = False,
) -> WholeBody:
    """The paper's smoothing of a track's whole-body estimates, every parameter over frames.

    Args:
      clip: a `WholeBody` with a leading frame axis (T) on every field.
      kernel: (K,) odd-length weights.
      frame_weights: (T,) optional, 0 for frames without an estimate.
      rotation_aware: False smooths each axis-angle component (the paper); True smooths the joint
        rotations on SO(3) (`smooth_rotations`). Shape, expression and camera are always smoothed
        per dimension; `hands_used` is kept.
    Returns:
      The smoothed `WholeBody` (T frames).
    """
    rotation_fields = ("global_orient", "body_pose", "jaw_pose", "leye_pose", "reye_pose",
                       "left_hand_pose", "right_hand_pose")
    params = clip.params
    smoothed = {}
    for name, value in params._asdict().items():
        if name in rotation_fields:
            smoothed[name] = smooth_axis_angles(value, kernel, frame_weights, rotation_aware=rotation_aware)
        else:
            smoothed[name] = smooth_sequence(value, kernel, frame_weights)
    return clip._replace(params=type(params)(**smoothed),
                         camera=smooth_sequence(clip.camera, kernel, frame_weights))
