"""Weak-perspective cameras of the body and hand crops, and the crop <-> image conversions.

FrankMocap's regressors predict a weak-perspective camera `[s, tx, ty]` for their square input crop
(224 x 224 pixels). The body camera (SPIN's) scales then translates, the hand camera translates
then scales (`docs/frankmocap-conventions.md` §5):

    body:  u = h * (s * X + tx) + h        hand:  u = h * s * (X + tx) + h        (h = crop / 2)
           v = h * (s * Y + ty) + h               v = h * s * (Y + ty) + h
           w = h * s * Z                          w = h * s * Z

`(u, v)` are crop pixels (x right, y down, origin at the crop's top-left corner) and `w` the depth
along the points' +Z in the same pixel units (no offset). Both cameras look along +Z of
the points' frame with image axes x right, y down; there is no rotation (the body regressor's
global orientation already turns the model into the camera frame). Hand points are relative to the
hand's `*_index1` joint; left hands use the un-flipped points (x negated) and camera
(`mirror_camera`), for which the same formula holds in the un-flipped crop (`tests/test_camera.py`).

A crop is placed in the original image by `CropInfo`: `scale_ratio = crop_size / S` for a square of
`S` image pixels whose top-left corner is `top_left`. All functions here are pure, written for one
example (`points (N, 3)`, `camera (3,)`, one `CropInfo`) and batched with `jax.vmap`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

CROP_SIZE = 224
"""Side of the square network input crop, pixels (body and hand modules alike)."""

SPIN_FOCAL_LENGTH = 5000.0
"""The focal length (pixels, for a CROP_SIZE image) SPIN uses to turn its camera into a translation."""

DEFAULT_BODY_CAMERA = (0.9, 0.0, 0.0)
"""The body camera `[s, tx, ty]` a body prediction starts from when nothing better is known: the mean
camera of SPIN's `smpl_mean_params.npz` (the body regressor's initial estimate, `init_cam`): a 1.8 m tall
person spans 0.81 of the crop's side."""

DEFAULT_HAND_CAMERA = (5.0, 0.0, 0.0)
"""The hand camera `[s, tx, ty]` a hand prediction starts from: the first three entries of FrankMocap's
hand `mean_params` (the hand regressor's initial estimate): a 0.2 m long hand spans half the crop's side."""

UPRIGHT = np.diag([1.0, -1.0, -1.0])
"""The half turn about x between the model frame (y up, facing +z) and the image frame (x right, y down,
looking along +z): `UPRIGHT @ R` turns a model-frame rotation `R` into the image frame, and back (it is
its own inverse). The mean pose faces the camera with `global_orient` = this rotation (angle pi about
x). The same matrix turns an OpenGL camera frame (y up, looking along -z) into ours. float64, read-only."""
UPRIGHT.setflags(write=False)


class CropInfo(NamedTuple):
    """Where a square network crop lies in the original image.

    Both fields are arrays so that batches of crops vmap (`CropInfo(ratios (B,), top_lefts (B, 2))`).
    """

    scale_ratio: Float[Array, ""]
    """r = crop_size / S: crop pixels per original-image pixel, for a crop square of side S."""
    top_left: Float[Array, "2"]
    """(x0, y0): the crop square's top-left corner in original-image pixels."""


def _check_points(points: Array, camera: Array) -> None:
    if points.ndim != 2 or points.shape[-1] != 3 or camera.shape != (3,):
        raise ValueError(
            f"expected points (N, 3) and camera (3,) of one example, got {points.shape} and "
            f"{camera.shape}; batch with jax.vmap")


def project_body_weak_perspective_3d(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop_size: int = CROP_SIZE
) -> Float[Array, "N 3"]:
    """The body (SPIN) camera, scale then translate: crop pixels and depth.

    Args:
      points: (N, 3) points in the camera-aligned model frame, metres.
      camera: (3,) `[s, tx, ty]`, as the body regressor predicts it.
      crop_size: side of the square crop, pixels.
    Returns:
      (N, 3) `(u, v, w)`: `u = h (s X + tx) + h`, `v = h (s Y + ty) + h`, `w = h s Z` with
      `h = crop_size / 2`; u, v in crop pixels (origin at the top-left corner), w in pixels.
    """
    _check_points(points, camera)
    half = crop_size / 2.0
    s, t = camera[0], camera[1:]
    uv = half * (s * points[:, :2] + t[None, :]) + half
    return jnp.concatenate([uv, half * s * points[:, 2:]], axis=1)


def project_body_weak_perspective(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop_size: int = CROP_SIZE
) -> Float[Array, "N 2"]:
    """(N, 2) crop pixels of the body camera; see `project_body_weak_perspective_3d`."""
    return project_body_weak_perspective_3d(points, camera, crop_size)[:, :2]


def project_hand_weak_perspective_3d(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop_size: int = CROP_SIZE
) -> Float[Array, "N 3"]:
    """The hand camera, translate then scale: crop pixels and depth.

    Args:
      points: (N, 3) hand points relative to the hand's `*_index1` joint, metres (mirrored in x,
        with the un-flipped camera, for a left hand).
      camera: (3,) `[s, tx, ty]` of the hand vector (its first three entries).
      crop_size: side of the square crop, pixels.
    Returns:
      (N, 3) `(u, v, w)`: `u = h s (X + tx) + h`, `v = h s (Y + ty) + h`, `w = h s Z` with
      `h = crop_size / 2`; u, v in crop pixels (origin at the top-left corner), w in pixels.
    """
    _check_points(points, camera)
    half = crop_size / 2.0
    s, t = camera[0], camera[1:]
    uv = half * s * (points[:, :2] + t[None, :]) + half
    return jnp.concatenate([uv, half * s * points[:, 2:]], axis=1)


def project_hand_weak_perspective(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop_size: int = CROP_SIZE
) -> Float[Array, "N 2"]:
    """(N, 2) crop pixels of the hand camera; see `project_hand_weak_perspective_3d`."""
    return project_hand_weak_perspective_3d(points, camera, crop_size)[:, :2]


MIRROR_CAMERA_SIGNS = (1.0, -1.0, 1.0)
"""Flipping a crop horizontally acts on `[s, tx, ty]` as `[s, -tx, ty]`."""


def mirror_camera(camera: Float[Array, "3"]) -> Float[Array, "3"]:
    """The camera of the horizontally flipped crop: `[s, -tx, ty]` (body and hand cameras alike).

    With points mirrored in x, either camera then images them at `crop_size - u`: the picture
    mirrored about the crop's vertical centre line. This is FrankMocap's left-hand un-flip of the
    camera (`cam[1] *= -1`), to go with the un-flipped (x-negated) points.
    """
    if camera.shape != (3,):
        raise ValueError(f"camera must have shape (3,), got {camera.shape}; batch with jax.vmap")
    return camera * jnp.asarray(MIRROR_CAMERA_SIGNS, camera.dtype)


def crop_to_image(points_crop: Float[Array, "N D"], crop: CropInfo) -> Float[Array, "N D"]:
    """Crop pixels to original-image pixels: `x = u / r + x0`, `y = v / r + y0`, `z = w / r`.

    Args:
      points_crop: (N, 2) `(u, v)` or (N, 3) `(u, v, w)` in crop pixels.
      crop: where the crop lies in the image (`r = crop.scale_ratio`, `(x0, y0) = crop.top_left`).
    Returns:
      Points of the same shape in original-image pixels (depth scaled like x and y, no offset).
    """
    scaled = points_crop / crop.scale_ratio
    return scaled + _image_offset(crop, points_crop.shape[-1])[None, :]


def image_to_crop(points_image: Float[Array, "N D"], crop: CropInfo) -> Float[Array, "N D"]:
    """Original-image pixels to crop pixels, the inverse of `crop_to_image`.

    Args:
      points_image: (N, 2) or (N, 3) points in original-image pixels.
      crop: where the crop lies in the image.
    Returns:
      Points of the same shape in crop pixels: `u = r (x - x0)`, `v = r (y - y0)`, `w = r z`.
    """
    return crop.scale_ratio * (points_image - _image_offset(crop, points_image.shape[-1])[None, :])


def _image_offset(crop: CropInfo, dim: int) -> Float[Array, "D"]:
    """The crop's top-left corner, padded with zeros for the depth column when dim == 3."""
    if dim not in (2, 3):
        raise ValueError(f"points must have 2 or 3 columns, got {dim}")
    top_left = jnp.asarray(crop.top_left)
    return jnp.concatenate([top_left, jnp.zeros(dim - 2, top_left.dtype)])


def body_camera_to_image(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop: CropInfo, crop_size: int = CROP_SIZE
) -> Float[Array, "N 3"]:
    """Body points to original-image pixels and depth: the body camera, then `crop_to_image`.

    Equivalently `x = x0 + (S / 2) (s X + tx + 1)` with `S = crop_size / r`.

    Args:
      points: (N, 3) body points in the camera-aligned model frame, metres.
      camera: (3,) body camera `[s, tx, ty]` of this crop.
      crop: where the body crop lies in the image.
      crop_size: side of the square crop, pixels.
    Returns:
      (N, 3) `(x, y, z)` in original-image pixels (z: depth in image pixels, no offset).
    """
    return crop_to_image(project_body_weak_perspective_3d(points, camera, crop_size), crop)


def image_pixels_per_metre(camera: Float[Array, "3"], crop: CropInfo, crop_size: int = CROP_SIZE) -> Float[Array, ""]:
    """How many original-image pixels one metre of the body spans under the body camera
    `[s, tx, ty]` of this crop: `(crop_size / 2) s / r` (`body_camera_to_image`'s scale)."""
    return (crop_size / 2.0) * camera[0] / crop.scale_ratio


def hand_camera_to_image(
    points: Float[Array, "N 3"], camera: Float[Array, "3"], crop: CropInfo, crop_size: int = CROP_SIZE
) -> Float[Array, "N 3"]:
    """Hand points to original-image pixels and depth: the hand camera, then `crop_to_image`.

    Args:
      points: (N, 3) hand points relative to `*_index1`, metres; for a left hand the un-flipped
        points (x mirrored) and camera (tx negated).
      camera: (3,) hand camera `[s, tx, ty]` of this crop.
      crop: where the (un-flipped) hand crop lies in the image.
      crop_size: side of the square crop, pixels.
    Returns:
      (N, 3) `(x, y, z)` in original-image pixels (z: depth in image pixels, no offset).
    """
    return crop_to_image(project_hand_weak_perspective_3d(points, camera, crop_size), crop)


def body_camera_for_crop(
    camera: Float[Array, "3"], crop: CropInfo, new_crop: CropInfo, crop_size: int = CROP_SIZE
) -> Float[Array, "3"]:
    """The body camera that images points as `camera` does in `crop`, expressed for `new_crop`.

    From `x = x0 + (S / 2) (s X + tx + 1)` (S = crop_size / r, the crop's side in image pixels):
    `s' = s S / S'` and `tx' = (2 (x0 - x0') + S (tx + 1)) / S' - 1`, the same for y.

    Args:
      camera: (3,) `[s, tx, ty]` of `crop`.
      crop: the crop `camera` belongs to.
      new_crop: the crop to express it in.
      crop_size: side of the square crop, pixels.
    Returns:
      (3,) `[s', tx', ty']` of `new_crop`.
    """
    side = crop_size / jnp.asarray(crop.scale_ratio)
    new_side = crop_size / jnp.asarray(new_crop.scale_ratio)
    offset = 2.0 * (jnp.asarray(crop.top_left) - jnp.asarray(new_crop.top_left))
    translation = (offset + side * (camera[1:] + 1.0)) / new_side - 1.0
    return jnp.concatenate([(camera[0] * side / new_side)[None], translation]).astype(camera.dtype)


def weak_perspective_to_translation(
    camera: Float[Array, "3"], focal: float = SPIN_FOCAL_LENGTH, img_size: int = CROP_SIZE
) -> Float[Array, "3"]:
    """SPIN's perspective equivalent of a weak-perspective camera: `[tx, ty, 2 f / (img_size s)]`.

    A pinhole camera with focal length `focal` (pixels) and principal point at the crop centre,
    looking at points translated by this vector (metres), maps a point of small depth extent to
    `u = f (X + tx) / t_z + h = h s (X + tx) + h` (`h = img_size / 2`): the *translate-then-scale*
    form, i.e. the hand camera's formula. Read with the body camera's scale-then-translate formula
    `h (s X + tx) + h`, the same image needs the translation `[tx / s, ty / s, t_z]` instead; this
    function returns SPIN's vector unchanged.

    Args:
      camera: (3,) weak-perspective camera `[s, tx, ty]`.
      focal: focal length in pixels of an `img_size` image.
      img_size: side of the square crop, pixels.
    Returns:
      (3,) camera translation, metres.
    """
    if camera.shape != (3,):
        raise ValueError(f"camera must have shape (3,), got {camera.shape}; batch with jax.vmap")
    depth = 2.0 * focal / (img_size * camera[0])
    return jnp.stack([camera[1], camera[2], depth])
