"""Training-time data augmentation (paper sections 3.2 and 4.1, table 4): numpy / OpenCV, load-time work.

The paper augments hand crops with random scale, translation and rotation, colour jitter and motion
blur, and table 4 ablates them one by one. Each is a switch of `Augmentation`; `augment` applies the
enabled ones to one sample in this order:

1. **geometry** (`random_similarity` + `warp_sample`): one similarity about the crop centre (scale,
   rotation, then translation), one `cv2.warpAffine` (bilinear, zero border: the hand crops are
   zero-padded already); the 2D keypoints get the same matrix, the 3D keypoints and the global hand
   orientation the same in-plane rotation about the camera axis;
2. **colour** (`color_jitter`): brightness, contrast, saturation, hue, in this fixed order;
3. **motion blur** (`motion_blur_kernel` + `apply_motion_blur`), with probability `blur_prob`: a
   kernel rasterised from a random camera-shake trajectory (Boracchi & Foi 2012), applied last, so
   that its size is in output pixels as a camera's shake would be. Blur leaves the annotations
   where they are (the sharp image's positions); it moves a point's centroid by the kernel's
   centroid offset from its centre, which is at most about half the blur length.

Randomness: `augment` draws one child seed per step from the caller's `numpy.random.Generator`, so
a sample is deterministic from `np.random.default_rng(seed)`, and switching one step off does not
change what the others draw.

**Coordinates.** Image points are continuous pixel coordinates with the origin at the top-left
*corner* of the top-left pixel, x right, y down (pixel `(row, col)` covers `[col, col+1) x
[row, row+1)`; its centre is `(col + 0.5, row + 0.5)`), as `camera.py` uses: the crop centre is
`(W/2, H/2)`, 112 for the 224 crops. OpenCV works with pixel centres at integers; `warp_sample`
converts. 3D points are in the camera frame of the crop: x right, y down, z forward (into the
scene). An angle `a` is a right-handed rotation about +z, so on screen (y down) a positive angle
turns the image *clockwise*; the image rotated by `a` and the 3D points rotated about z by the
same `a` project (orthographically, or by the weak-perspective camera) to the same pixels.
Scale and translation leave 3D points unchanged (the weak-perspective camera absorbs them).

Reference: `docs/frankmocap-conventions.md` §8 (the trajectory and PSF algorithm; IHMR's
augmentation ranges, which are the defaults here as the closest public evidence of FrankMocap's
practice).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np

__all__ = [
    "NO_AUGMENTATION",
    "TABLE4_AUGMENTATIONS",
    "AugmentedSample",
    "Augmentation",
    "apply_motion_blur",
    "augment",
    "center_trajectory",
    "color_jitter",
    "in_plane_rotation",
    "motion_blur_kernel",
    "random_similarity",
    "random_trajectory",
    "similarity_matrix",
    "trajectory_to_kernel",
    "warp_sample",
]

# Reference defaults of `createTrajectory` / `createPSFs` (conventions doc section 6).
TRAJECTORY_SIZE = 64
"""`TrajSize`: the side of the canvas the trajectory is centred in, pixels."""
NUM_SAMPLES = 2000
"""`numT`: trajectory samples."""
MAX_TOTAL_LENGTH = 60.0
"""`MaxTotalLength`: the trajectory's length, pixels (constant speed, so the length is this)."""
MAX_ANXIETY = 0.1
"""`anxiety = 0.1 U` when not given: the amount of shake (0 gives a straight, rectilinear blur)."""
MAX_CENTRIPETAL = 0.7
MAX_GAUSSIAN_TERM = 10.0
MAX_FREQ_BIG_SHAKES = 0.2

# BT.601 luma weights, in B, G, R order.
_LUMA_BGR = np.array([0.114, 0.587, 0.299])

_Size = int | Sequence[int]


# ---------------------------------------------------------------------------------------------
# Motion blur (Boracchi & Foi 2012)
# ---------------------------------------------------------------------------------------------


def center_trajectory(points: np.ndarray, size: int = TRAJECTORY_SIZE) -> np.ndarray:
    """Place a trajectory in a `size x size` canvas as `createTrajectory` does (its step 4).

    In the reference's 1-based pixel coordinates: shift so that the smallest x and y are 0;
    subtract the fractional part of the first sample and add 1 (so the first sample sits on a
    pixel); add `ceil((size - max) / 2)` on each axis (so the bounding box is centred). The
    result is returned in 0-based pixel indices (a value `k` is the centre of pixel `k`), which is
    what `trajectory_to_kernel` takes. A zero-length trajectory lands on pixel
    `(size // 2, size // 2)`, the kernel centre `apply_motion_blur` uses.

    Args:
      points: (N, 2) the trajectory's (x, y), any origin and units of pixels.
      size: the canvas side, pixels.

    Returns:
      (N, 2) float64 (x, y) 0-based pixel indices.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise ValueError(f"expected (N, 2) trajectory points, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("trajectory points must be finite")
    x = points - points.min(axis=0)
    x = x - np.fmod(x[0], 1.0) + 1.0                    # MATLAB rem(x(1), 1); x(1) >= 0 here
    x = x + np.ceil((size - x.max(axis=0)) / 2.0)
    return x - 1.0                                       # 1-based -> 0-based


def random_trajectory(
    rng: np.random.Generator,
    size: int = TRAJECTORY_SIZE,
    anxiety: float | None = None,
    num_samples: int = NUM_SAMPLES,
    max_length: float = MAX_TOTAL_LENGTH,
) -> np.ndarray:
    """A random camera-shake trajectory, Boracchi & Foi's `createTrajectory`.

    A particle moves at the constant speed `max_length / (num_samples - 1)` per sample (so the
    path length is `max_length`), starting in a uniformly random direction. At each step its
    velocity gets a Gaussian random component and a pull back towards the start, both scaled by
    `anxiety`, and with probability `freq_big_shakes * anxiety` an abrupt turn
    `2 v exp(i (pi + U - 0.5))` (roughly reversing it). Per trajectory it draws
    `centripetal = 0.7 U`, `gaussian_term = 10 U`, `freq_big_shakes = 0.2 U` and the initial
    angle `360 U` degrees (U uniform in [0, 1)). With `anxiety = 0` the path is a straight line.
    The result is centred in the `size` canvas by `center_trajectory`.

    Args:
      rng: the random generator (consumed).
      size: `TrajSize`, the canvas side, pixels (reference 64).
      anxiety: the amount of shake; None draws `0.1 U` as the reference does.
      num_samples: `numT`, the number of samples (reference 2000), at least 2.
      max_length: `MaxTotalLength`, the path length, pixels (reference 60); 0 gives a single point.

    Returns:
      (num_samples, 2) float64 (x, y) 0-based pixel indices in the `size` canvas, in time order.
    """
    if num_samples < 2:
        raise ValueError(f"num_samples must be at least 2, got {num_samples}")
    if size < 2:
        raise ValueError(f"size must be at least 2, got {size}")
    if not max_length >= 0.0:
        raise ValueError(f"max_length must be >= 0, got {max_length}")
    if anxiety is None:
        anxiety = MAX_ANXIETY * rng.random()
    if not anxiety >= 0.0:
        raise ValueError(f"anxiety must be >= 0, got {anxiety}")
    centripetal = MAX_CENTRIPETAL * rng.random()
    gaussian_term = MAX_GAUSSIAN_TERM * rng.random()
    freq_big_shakes = MAX_FREQ_BIG_SHAKES * rng.random()
    init_angle = 360.0 * rng.random()
    # The per-step draws, all at once (the reference interleaves them; the distribution is the same).
    shake_u = rng.random(num_samples - 1).tolist()
    turn_u = rng.random(num_samples - 1).tolist()
    normal = rng.standard_normal((num_samples - 1, 2)).tolist()

    step = max_length / (num_samples - 1)
    v0 = complex(math.cos(math.radians(init_angle)), math.sin(math.radians(init_angle)))
    v = v0 * step
    if anxiety > 0:
        v = v0 * anxiety
    x = [0j] * num_samples
    if step > 0:
        big_shake_probability = freq_big_shakes * anxiety
        for t in range(num_samples - 1):
            if shake_u[t] < big_shake_probability:
                next_direction = 2.0 * v * complex(math.cos(math.pi + turn_u[t] - 0.5),
                                                   math.sin(math.pi + turn_u[t] - 0.5))
            else:
                next_direction = 0j
            gaussian = complex(normal[t][0], normal[t][1])
            dv = next_direction + anxiety * (gaussian_term * gaussian - centripetal * x[t]) * step
            new_v = v + dv
            speed = abs(new_v)
            if speed > 0:                       # probability 0 otherwise; keep the old direction
                v = new_v / speed * step
            else:
                v = v / abs(v) * step
            x[t + 1] = x[t] + v
    trajectory = np.array([[p.real, p.imag] for p in x])
    return center_trajectory(trajectory, size)


def trajectory_to_kernel(
    trajectory: np.ndarray, size: int = TRAJECTORY_SIZE, exposure: float = 1.0
) -> np.ndarray:
    """Rasterise a trajectory into a blur kernel (PSF), Boracchi & Foi's `createPSFs`, summing to 1.

    Sample `t` (1-based, of `n`) stands for the time interval `[t - 1, t]`; its weight is the part
    of that interval inside the exposure `[0, exposure * n]`, so `exposure` is the reference's `T_j`
    (its cumulative PSF_j is the exposure from 0 to T_j; reference list `[1/1000, 1/10, 1/2, 1]`,
    call once per value). Each sample is splatted bilinearly (the triangle kernel
    `max(0, 1 - |d|)` on each axis) into the 4 pixels `floor(p)` and `floor(p) + 1`, the lower
    index clamped to `[0, size - 2]` (0-based; the weights use the clamped index, so a sample off
    the canvas loses its weight, as in the reference). The reference stores `PSF / n`, whose sum is
    about `exposure`; this function renormalises to sum 1.

    Args:
      trajectory: (N, 2) (x, y) 0-based pixel indices, e.g. from `random_trajectory` with the same
        `size`.
      size: the kernel side, pixels (at least 2).
      exposure: the exposure fraction, in (0, 1].

    Returns:
      (size, size) float64 kernel, non-negative, summing to 1 (row = y, column = x).
    """
    points = np.asarray(trajectory, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise ValueError(f"expected an (N, 2) trajectory, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("trajectory points must be finite")
    if size < 2:
        raise ValueError(f"size must be at least 2, got {size}")
    if not 0.0 < exposure <= 1.0:
        raise ValueError(f"exposure must be in (0, 1], got {exposure}")
    n = len(points)
    t = np.arange(1, n + 1, dtype=np.float64)
    weight = np.clip(exposure * n - (t - 1.0), 0.0, 1.0)
    x, y = points[:, 0], points[:, 1]
    x0 = np.clip(np.floor(x), 0, size - 2).astype(np.int64)
    y0 = np.clip(np.floor(y), 0, size - 2).astype(np.int64)
    psf = np.zeros((size, size), dtype=np.float64)
    for dy in (0, 1):
        for dx in (0, 1):
            wx = np.maximum(0.0, 1.0 - np.abs(x - (x0 + dx)))
            wy = np.maximum(0.0, 1.0 - np.abs(y - (y0 + dy)))
            np.add.at(psf, (y0 + dy, x0 + dx), weight * wx * wy)
    psf /= n                                            # the reference's stored PSF (sum ~ exposure)
    total = psf.sum()
    if not total > 0.0:
        raise ValueError(f"the exposed trajectory lies outside the {size} x {size} kernel")
    return psf / total


def motion_blur_kernel(
    rng: np.random.Generator,
    size: int = TRAJECTORY_SIZE,
    exposure: float = 1.0,
    anxiety: float | None = None,
    num_samples: int = NUM_SAMPLES,
    max_length: float = MAX_TOTAL_LENGTH,
) -> np.ndarray:
    """A random motion-blur kernel: `trajectory_to_kernel(random_trajectory(rng, size, ...), size, exposure)`.

    Returns:
      (size, size) float64, non-negative, summing to 1.
    """
    trajectory = random_trajectory(rng, size, anxiety=anxiety, num_samples=num_samples,
                                   max_length=max_length)
    return trajectory_to_kernel(trajectory, size, exposure)


def apply_motion_blur(
    image: np.ndarray, kernel: np.ndarray, border: int = cv2.BORDER_REFLECT_101
) -> np.ndarray:
    """Blur an image with a kernel (a PSF): a true convolution, with `cv2.filter2D`.

    `cv2.filter2D` correlates; this flips the kernel and moves its anchor so that the result is the
    convolution with the kernel centred at pixel `(size_y // 2, size_x // 2)`: a point at `p`
    becomes a copy of the kernel around `p`, so a kernel whose only non-zero is at
    `centre + (dy, dx)` shifts the image by `(dx, dy)`, and the identity kernel (a single 1 at the
    centre) returns the image unchanged. (IHMR passes its kernels to `filter2D` unflipped, a
    correlation; the trajectory distribution is symmetric, so the two differ only per kernel.)

    Args:
      image: (H, W) or (H, W, C) uint8.
      kernel: (kh, kw) non-negative, normally summing to 1.
      border: the OpenCV border mode for pixels beyond the image: `cv2.BORDER_REFLECT_101`
        (default, `gfedcb|abcdefgh|gfedcba`), `cv2.BORDER_REFLECT`, `cv2.BORDER_REPLICATE`, or
        `cv2.BORDER_CONSTANT` (zeros: darkens the edges).

    Returns:
      The blurred image, the same shape, uint8 (rounded and saturated).
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"expected an (H, W) or (H, W, C) uint8 image, got {image.shape} {image.dtype}")
    kernel = np.asarray(kernel, dtype=np.float64)
    if kernel.ndim != 2 or not np.all(np.isfinite(kernel)):
        raise ValueError(f"expected a finite 2D kernel, got shape {kernel.shape}")
    kh, kw = kernel.shape
    flipped = np.ascontiguousarray(kernel[::-1, ::-1])
    anchor = (kw - 1 - kw // 2, kh - 1 - kh // 2)       # (x, y) of the centre in the flipped kernel
    return cv2.filter2D(image, -1, flipped, anchor=anchor, borderType=border)


# ---------------------------------------------------------------------------------------------
# Geometry: scale, translation, rotation
# ---------------------------------------------------------------------------------------------


def _size_wh(size: _Size) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        w = h = int(size)
    else:
        w, h = (int(s) for s in size)
    if w < 1 or h < 1:
        raise ValueError(f"a size must be positive (width, height), got {size}")
    return w, h


def similarity_matrix(
    scale: float,
    shift: Sequence[float],
    angle_deg: float,
    in_size: _Size,
    out_size: _Size | None = None,
) -> np.ndarray:
    """The similarity that scales and rotates an input crop about its centre, then shifts it.

    `p_out = scale * R(angle) (p_in - c_in) + c_out + shift`, with `c = (W/2, H/2)` and
    `R(a) = [[cos a, -sin a], [sin a, cos a]]` in (x right, y down) pixel coordinates, a
    right-handed rotation about the camera's +z (clockwise on screen). Coordinates are
    corner-origin pixels (module docstring).

    Args:
      scale: output pixels per input pixel (> 1 enlarges the content).
      shift: (2,) (dx, dy) output pixels.
      angle_deg: the rotation, degrees.
      in_size: the input crop, an int (square) or (width, height).
      out_size: the output crop, as `in_size`; None: the same as `in_size`.

    Returns:
      (2, 3) float64 affine mapping input points to output points.
    """
    if not scale > 0.0:
        raise ValueError(f"scale must be positive, got {scale}")
    in_w, in_h = _size_wh(in_size)
    out_w, out_h = _size_wh(in_size if out_size is None else out_size)
    a = math.radians(angle_deg)
    linear = scale * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    c_in = np.array([in_w / 2.0, in_h / 2.0])
    c_out = np.array([out_w / 2.0, out_h / 2.0])
    translation = c_out + np.asarray(shift, dtype=np.float64).reshape(2) - linear @ c_in
    return np.concatenate([linear, translation[:, None]], axis=1)


def random_similarity(
    rng: np.random.Generator,
    scale_range: tuple[float, float],
    max_shift: float,
    max_rotation_deg: float,
    in_size: _Size,
    out_size: _Size | None = None,
) -> np.ndarray:
    """A random `similarity_matrix`: scale ~ U(scale_range), shift ~ U(-max_shift, max_shift) per
    axis, angle ~ U(-max_rotation_deg, max_rotation_deg).

    Always draws four uniforms, in the order scale, dx, dy, angle; a degenerate range
    (`(1, 1)`, 0, 0) gives exactly the identity part of that step.

    Args:
      rng: the random generator (consumed).
      scale_range: (lo, hi), 0 < lo <= hi.
      max_shift: output pixels, >= 0.
      max_rotation_deg: degrees, >= 0.
      in_size, out_size: as `similarity_matrix`.

    Returns:
      (2, 3) float64 affine mapping input points to output points.
    """
    lo, hi = (float(s) for s in scale_range)
    if not 0.0 < lo <= hi:
        raise ValueError(f"scale_range must satisfy 0 < lo <= hi, got {scale_range}")
    if not max_shift >= 0.0 or not max_rotation_deg >= 0.0:
        raise ValueError(f"max_shift and max_rotation_deg must be >= 0, got {max_shift}, {max_rotation_deg}")
    scale = rng.uniform(lo, hi)
    shift = rng.uniform(-max_shift, max_shift, size=2)
    angle = rng.uniform(-max_rotation_deg, max_rotation_deg)
    return similarity_matrix(scale, shift, angle, in_size, out_size)


def in_plane_rotation(affine: np.ndarray) -> np.ndarray:
    """The rotation about the camera's z axis that a similarity applies to the image.

    `R_z(a) = [[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]]`, with `a` the similarity's
    angle: a point `X` rotated to `R_z X` projects (orthographically) to where the warp takes its
    projection. Raises ValueError if `affine` is not a similarity (with no reflection).

    Args:
      affine: (2, 3) similarity.

    Returns:
      (3, 3) float64 rotation matrix.
    """
    linear = np.asarray(affine, dtype=np.float64)[:, :2]
    scale = math.sqrt(abs(np.linalg.det(linear)))
    if (scale == 0.0 or np.linalg.det(linear) < 0
            or abs(linear[0, 0] - linear[1, 1]) > 1e-9 * scale
            or abs(linear[0, 1] + linear[1, 0]) > 1e-9 * scale):
        raise ValueError("the affine is not a similarity; it has no in-plane rotation for 3D points")
    c, s = linear[0, 0] / scale, linear[1, 0] / scale
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def warp_sample(
    image: np.ndarray,
    keypoints_2d: np.ndarray,
    affine: np.ndarray,
    out_size: _Size | None = None,
    keypoints_3d: np.ndarray | None = None,
    global_orient: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Warp an image crop and its annotations with one affine.

    The image: `cv2.warpAffine`, bilinear, zero (`BORDER_CONSTANT` 0) outside the input; the
    matrix is converted from corner-origin to OpenCV's centre-origin pixels,
    `M_cv = A (q + 0.5) - 0.5`. The 2D keypoints: `A [p; 1]`, in corner-origin pixels (they may land
    outside the output; visibility is the caller's). The 3D keypoints and the global orientation
    (only with a similarity, `in_plane_rotation`): `X -> R_z X` about the frame's origin (for
    root-relative points, the root) and `R -> R_z R`.

    Args:
      image: (H, W) or (H, W, C) uint8.
      keypoints_2d: (N, 2) (x, y) pixels of the input.
      affine: (2, 3) mapping input points to output points.
      out_size: the output crop, an int or (width, height); None: the input's.
      keypoints_3d: optional (M, 3) camera-frame points (x right, y down, z forward).
      global_orient: optional (3,) axis-angle, the hand's (or body's) rotation in the camera frame.

    Returns:
      (image (H', W'[, C]) uint8, keypoints_2d (N, 2) float64, keypoints_3d (M, 3) float64 or None,
      global_orient (3,) float64 or None).
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"expected an (H, W) or (H, W, C) uint8 image, got {image.shape} {image.dtype}")
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (2, 3) or not np.all(np.isfinite(affine)):
        raise ValueError(f"expected a finite (2, 3) affine, got {affine.shape}")
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    if keypoints_2d.ndim != 2 or keypoints_2d.shape[1] != 2:
        raise ValueError(f"expected (N, 2) 2D keypoints, got {keypoints_2d.shape}")
    h, w = image.shape[:2]
    out_w, out_h = _size_wh((w, h) if out_size is None else out_size)

    linear = affine[:, :2]
    cv_affine = affine.copy()
    cv_affine[:, 2] = affine[:, 2] + linear @ np.array([0.5, 0.5]) - 0.5
    warped = cv2.warpAffine(image, cv_affine, (out_w, out_h), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if image.ndim == 3 and warped.ndim == 2:             # OpenCV drops a single channel axis
        warped = warped[:, :, None]
    new_2d = keypoints_2d @ linear.T + affine[:, 2]

    new_3d = new_orient = None
    if keypoints_3d is not None or global_orient is not None:
        rz = in_plane_rotation(affine)
        if keypoints_3d is not None:
            keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
            if keypoints_3d.ndim != 2 or keypoints_3d.shape[1] != 3:
                raise ValueError(f"expected (M, 3) 3D keypoints, got {keypoints_3d.shape}")
            new_3d = keypoints_3d @ rz.T
        if global_orient is not None:
            global_orient = np.asarray(global_orient, dtype=np.float64)
            if global_orient.shape != (3,):
                raise ValueError(f"expected a (3,) axis-angle orientation, got {global_orient.shape}")
            rotation, _ = cv2.Rodrigues(global_orient.reshape(3, 1))
            new_orient, _ = cv2.Rodrigues(rz @ rotation)
            new_orient = new_orient.reshape(3)
    return warped, new_2d, new_3d, new_orient


# ---------------------------------------------------------------------------------------------
# Colour
# ---------------------------------------------------------------------------------------------


def color_jitter(
    rng: np.random.Generator,
    image: np.ndarray,
    brightness: tuple[float, float] = (0.9, 1.3),
    contrast: tuple[float, float] = (0.8, 1.3),
    saturation: tuple[float, float] = (0.4, 1.6),
    hue: float = 0.0,
    bgr: bool = True,
) -> np.ndarray:
    """Random brightness, contrast, saturation and hue, in that fixed order (torchvision's
    `ColorJitter` formulas; torchvision shuffles the order).

    Factors `b ~ U(brightness)`, `c ~ U(contrast)`, `s ~ U(saturation)`, `h ~ U(-hue, hue)` (four
    draws, always). With `x` in [0, 255] float and `gray` the BT.601 luma:

    * brightness: `x <- b x`;
    * contrast: `x <- c x + (1 - c) mean(gray(x))`;
    * saturation: `x <- s x + (1 - s) gray(x)` per pixel;
    * hue: the HSV hue turned by `h` of a full turn (OpenCV's 8-bit HSV, so in steps of 1/180).

    Each result is clipped to [0, 255]; the image is rounded back to uint8 at the end (before the
    hue step, which works in 8-bit HSV). A factor of exactly 1 (or `h = 0`) skips its step.

    Args:
      rng: the random generator (consumed).
      image: (H, W, 3) uint8.
      brightness, contrast, saturation: (lo, hi) factor ranges, 0 <= lo <= hi (IHMR's defaults).
      hue: the largest hue turn, a fraction of the circle in [0, 0.5].
      bgr: the channel order, True for OpenCV's B, G, R (the hand network's input), False for RGB.

    Returns:
      (H, W, 3) uint8.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    for name, (lo, hi) in (("brightness", brightness), ("contrast", contrast),
                           ("saturation", saturation)):
        if not 0.0 <= lo <= hi:
            raise ValueError(f"{name} must be a range 0 <= lo <= hi, got {(lo, hi)}")
    if not 0.0 <= hue <= 0.5:
        raise ValueError(f"hue must be in [0, 0.5], got {hue}")
    b = rng.uniform(*brightness)
    c = rng.uniform(*contrast)
    s = rng.uniform(*saturation)
    h = rng.uniform(-hue, hue)
    luma = _LUMA_BGR if bgr else _LUMA_BGR[::-1]

    x = image.astype(np.float64)
    if b != 1.0:
        x = np.clip(b * x, 0.0, 255.0)
    if c != 1.0:
        x = np.clip(c * x + (1.0 - c) * float(np.mean(x @ luma)), 0.0, 255.0)
    if s != 1.0:
        x = np.clip(s * x + (1.0 - s) * (x @ luma)[:, :, None], 0.0, 255.0)
    out = np.rint(x).astype(np.uint8) if (b, c, s) != (1.0, 1.0, 1.0) else image.copy()
    if h != 0.0:
        hsv = cv2.cvtColor(out, cv2.COLOR_BGR2HSV if bgr else cv2.COLOR_RGB2HSV)
        turn = int(round(h * 180.0))
        hsv[:, :, 0] = ((hsv[:, :, 0].astype(np.int64) + turn) % 180).astype(np.uint8)
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR if bgr else cv2.COLOR_HSV2RGB)
    return out


# ---------------------------------------------------------------------------------------------
# The configuration and the whole augmentation
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Augmentation:
    """Which augmentations `augment` applies, and their ranges (table 4's switches).

    Defaults: IHMR's ranges (rescale [0.6, 1.0], rotation +-90 degrees, its ColorJitter, motion
    blur with probability 0.5; conventions doc section 6) and the reference trajectory defaults
    (64 px canvas, 2000 samples, length 60 px, anxiety 0.1 U, full exposure). The translation range
    is ours (IHMR gives none).
    """

    scale: bool = True
    """Random rescale ("Rescale" in table 4)."""
    scale_range: tuple[float, float] = (0.6, 1.0)
    """Content scale factor range (< 1 shrinks the hand in the crop)."""
    translate: bool = True
    """Random translation ("Position" in table 4)."""
    max_shift: float = 0.1
    """Largest shift per axis, as a fraction of the output crop's (shorter) side."""
    rotate: bool = True
    """Random in-plane rotation ("Rotation" in table 4)."""
    max_rotation_deg: float = 90.0
    """Largest rotation, degrees (uniform in +-this)."""
    color: bool = True
    """Colour jitter ("Color Jittering" in table 4)."""
    brightness: tuple[float, float] = (0.9, 1.3)
    contrast: tuple[float, float] = (0.8, 1.3)
    saturation: tuple[float, float] = (0.4, 1.6)
    hue: float = 0.1
    """Largest hue turn, fraction of the circle."""
    motion_blur: bool = True
    """Motion blur ("Motion Blur" in table 4)."""
    blur_prob: float = 0.5
    """Probability of blurring a sample when `motion_blur` is on."""
    blur_size: int = TRAJECTORY_SIZE
    """Kernel (and trajectory canvas) side, output pixels."""
    blur_max_length: float = MAX_TOTAL_LENGTH
    """Trajectory length, output pixels."""
    blur_anxiety: float | None = None
    """Shake amount; None draws 0.1 U per kernel as the reference does."""
    blur_num_samples: int = NUM_SAMPLES
    blur_exposure: float = 1.0
    """Exposure fraction of the trajectory rasterised (the reference's T_j)."""

    def __post_init__(self):
        lo, hi = self.scale_range
        if not 0.0 < lo <= hi:
            raise ValueError(f"scale_range must satisfy 0 < lo <= hi, got {self.scale_range}")
        if not self.max_shift >= 0.0 or not self.max_rotation_deg >= 0.0:
            raise ValueError("max_shift and max_rotation_deg must be >= 0")
        for name in ("brightness", "contrast", "saturation"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"{name} must be a range 0 <= lo <= hi, got {(lo, hi)}")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"hue must be in [0, 0.5], got {self.hue}")
        if not 0.0 <= self.blur_prob <= 1.0:
            raise ValueError(f"blur_prob must be in [0, 1], got {self.blur_prob}")
        if self.blur_size < 2 or self.blur_num_samples < 2:
            raise ValueError("blur_size and blur_num_samples must be at least 2")
        if not self.blur_max_length >= 0.0 or not 0.0 < self.blur_exposure <= 1.0:
            raise ValueError("blur_max_length must be >= 0 and blur_exposure in (0, 1]")

    @property
    def geometric(self) -> bool:
        """Whether any of scale, translation, rotation is on."""
        return self.scale or self.translate or self.rotate


NO_AUGMENTATION = Augmentation(scale=False, translate=False, rotate=False, color=False,
                               motion_blur=False)
"""Every step off: `augment` returns the sample unchanged."""

TABLE4_AUGMENTATIONS: dict[str, Augmentation] = {
    "none": NO_AUGMENTATION,
    "position+rescale": Augmentation(rotate=False, color=False, motion_blur=False),
    "position+rescale+color": Augmentation(rotate=False, motion_blur=False),
    "position+rescale+color+rotation": Augmentation(motion_blur=False),
    "full": Augmentation(),
}
"""The rows of the paper's table 4, in its order."""


class AugmentedSample(NamedTuple):
    """One augmented sample, with what was drawn."""

    image: np.ndarray
    """(H', W'[, C]) uint8."""
    keypoints_2d: np.ndarray
    """(N, 2) float64 output pixels (corner origin; may lie outside the crop)."""
    keypoints_3d: np.ndarray | None
    """(M, 3) float64, rotated about the camera axis; None if none were given."""
    global_orient: np.ndarray | None
    """(3,) float64 axis-angle, rotated likewise; None if none was given."""
    affine: np.ndarray
    """(2, 3) the similarity applied (input -> output pixels); the identity when geometry is off."""
    blur_kernel: np.ndarray | None
    """The motion-blur kernel applied, or None."""


def augment(
    rng: np.random.Generator,
    sample_image: np.ndarray,
    keypoints_2d: np.ndarray,
    keypoints_3d: np.ndarray | None = None,
    config: Augmentation = Augmentation(),
    *,
    global_orient: np.ndarray | None = None,
    out_size: _Size | None = None,
) -> AugmentedSample:
    """Augment one training sample: geometry, then colour, then motion blur (module docstring).

    Three child seeds are drawn from `rng` first (geometry, colour, blur), so the result is a
    function of `rng`'s state and `config`, and a switch changes only its own step. A step that
    is off is the identity: with every switch off (`NO_AUGMENTATION`) and `out_size` None, the
    image and annotations come back unchanged.

    Args:
      rng: the random generator (three draws).
      sample_image: (H, W, 3) uint8 crop (BGR for the hand network; colour jitter assumes BGR).
      keypoints_2d: (N, 2) pixels of the crop.
      keypoints_3d: optional (M, 3) camera-frame points.
      config: the switches and ranges.
      global_orient: optional (3,) axis-angle in the camera frame.
      out_size: the output crop, an int or (width, height); None: the input's.

    Returns:
      `AugmentedSample`.
    """
    image = np.asarray(sample_image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    geometry_rng, color_rng, blur_rng = (np.random.default_rng(int(s))
                                         for s in rng.integers(0, 2**63, size=3))
    h, w = image.shape[:2]
    out_wh = (w, h) if out_size is None else _size_wh(out_size)

    affine = random_similarity(
        geometry_rng,
        config.scale_range if config.scale else (1.0, 1.0),
        config.max_shift * min(out_wh) if config.translate else 0.0,
        config.max_rotation_deg if config.rotate else 0.0,
        in_size=(w, h), out_size=out_wh)
    if config.geometric or out_wh != (w, h):
        image, keypoints_2d, keypoints_3d, global_orient = warp_sample(
            image, keypoints_2d, affine, out_wh, keypoints_3d, global_orient)
    else:
        image = image.copy()
        keypoints_2d = np.array(keypoints_2d, dtype=np.float64)
        keypoints_3d = None if keypoints_3d is None else np.array(keypoints_3d, dtype=np.float64)
        global_orient = None if global_orient is None else np.array(global_orient, dtype=np.float64)

    if config.color:
        image = color_jitter(color_rng, image, config.brightness, config.contrast,
                             config.saturation, config.hue)

    kernel = None
    if config.motion_blur and blur_rng.random() < config.blur_prob:
        kernel = motion_blur_kernel(blur_rng, config.blur_size, config.blur_exposure,
                                    anxiety=config.blur_anxiety,
                                    num_samples=config.blur_num_samples,
                                    max_length=config.blur_max_length)
        image = apply_motion_blur(image, kernel)
    return AugmentedSample(image, keypoints_2d, keypoints_3d, global_orient, affine, kernel)
