"""Network input crops, with FrankMocap's integer arithmetic (numpy / OpenCV, load-time work).

`docs/frankmocap-conventions.md` §1 (hand) and §3 (body). Both return the crop and a
`camera.CropInfo(scale_ratio, top_left)` that maps crop pixels back to the image
(`camera.crop_to_image`): `image = crop / scale_ratio + top_left`.

**Hand** (`hand_crop`, FrankMocap's `__pad_and_resize` + `__process_hand_bbox`):

1. the box `(x0, y0, w, h)` is cast to int32 (truncation); `x1 = x0 + w`, `y1 = y0 + h`;
2. squared: the short axis grows by `(long - short) // 2` on each side, clipped to the image;
3. margin (`add_margin`, always on in the demos): `m = int(0.3 * (y1 - y0))` on all four sides,
   clipped to the image;
4. `image[y0:y1, x0:x1]` pasted at the top-left of a zero square of side `S = max(x1-x0, y1-y0)`,
   `cv2.resize` to 224 (bilinear, uint8), `scale_ratio = 224 / S`, `top_left = (x0, y0)`;
5. left hands: mirrored `crop[:, ::-1]` after the resize (the network only knows right hands);
6. BGR kept, `(x/255 - 0.5)/0.5`.

With `add_margin=False` the long axis is clipped too (the release would index with negative
numbers there; the demos never take that path).

**Body** (`body_crop`, SPIN's `crop` as in FrankMocap's `process_image_bbox` / `crop_bboxInfo`):

1. BGR -> RGB;
2. `center = (x0 + 0.5 w, y0 + 0.5 h)`, `scale = (max(w, h) / 200) * 1.2` (floats, in this order;
   `h_box = 200 * scale`);
3. the crop transform maps image to crop points, `t = [[224/h_box, 0, 224 (-cx/h_box + 0.5)],
   [0, 224/h_box, 224 (-cy/h_box + 0.5)]]`; SPIN's `transform(pt, inverse)` evaluates
   `inv(t) @ (pt - 1, 1)`, truncates toward zero (`astype(int)`) and adds 1, and
   `ul = transform((1, 1)) - 1`, `br = transform((225, 225)) - 1`;
4. a zero uint8 canvas of `(br_y - ul_y, br_x - ul_x)` receives the part of the image inside
   `[ul, br)`; rejected (None) when the canvas is empty, when `ul` lies right of / below the image
   (`W - ul_x < 0` or `H - ul_y < 0`, as released), when `br` is negative (wholly left of / above
   the image; the release fails there), and when the canvas is smaller than 20 px on a side;
5. `cv2.resize` to 224 x 224 (bilinear, uint8);
6. `scale_ratio = 224 / canvas_height`, `top_left = ul`;
7. `x/255`, then ImageNet mean (0.485, 0.456, 0.406) / std (0.229, 0.224, 0.225).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from ..geometry.camera import CROP_SIZE, MIRROR_CAMERA_SIGNS, CropInfo
from ..body.skeleton import HAND_ORDER
from ..body.hand_model import HAND_VECTOR_SIZE, MIRROR_AXIS_ANGLE_SIGNS, NUM_HAND_BETAS

__all__ = [
    "BODY_MIN_CROP",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "body_crop",
    "body_crop_box",
    "body_network_input",
    "hand_crop",
    "hand_crop_box",
    "hand_network_input",
    "hand_square_crop",
    "unflip_left_hand_output",
]

HAND_MARGIN = 0.3
BODY_RESCALE = 1.2
BODY_MIN_CROP = 20
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected a (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    return image


def _check_bbox(bbox: Sequence[float]) -> np.ndarray:
    bbox = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if bbox.shape != (4,) or not np.all(np.isfinite(bbox)):
        raise ValueError(f"bbox must be 4 finite numbers (x0, y0, w, h), got {bbox}")
    return bbox


# --------------------------------------------------------------------------------------------------
# Hand
# --------------------------------------------------------------------------------------------------


def hand_crop_box(
    image_shape: Sequence[int], bbox: Sequence[float], add_margin: bool = True
) -> tuple[int, int, int, int]:
    """The image region FrankMocap's hand crop takes (steps 1-3), `(x0, y0, x1, y1)`, x1/y1 exclusive.

    Args:
        image_shape: `(H, W, ...)`.
        bbox: `(x0, y0, w, h)` hand box, image pixels.
        add_margin: FrankMocap's 30% margin (always on in the release's demos).
    """
    height, width = int(image_shape[0]), int(image_shape[1])
    x0, y0, w, h = (int(v) for v in _check_bbox(bbox).astype(np.int32))
    x1, y1 = x0 + w, y0 + h
    if w > h:
        m = (w - h) // 2
        y0, y1 = max(y0 - m, 0), min(y1 + m, height)
    else:
        m = (h - w) // 2
        x0, x1 = max(x0 - m, 0), min(x1 + m, width)
    m = int(HAND_MARGIN * (y1 - y0)) if add_margin else 0
    x0, y0 = max(x0 - m, 0), max(y0 - m, 0)
    x1, y1 = min(x1 + m, width), min(y1 + m, height)
    return x0, y0, x1, y1


def hand_network_input(crop_bgr: np.ndarray) -> np.ndarray:
    """The hand network's input from a uint8 BGR crop: float32 `(x/255 - 0.5)/0.5`."""
    return (crop_bgr.astype(np.float32) / 255.0 - 0.5) / 0.5


def body_network_input(crop_rgb: np.ndarray) -> np.ndarray:
    """The body network's input from a uint8 RGB crop: float32 `(x/255 - mean)/std` (ImageNet)."""
    return (crop_rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD


def hand_square_crop(
    image: np.ndarray, bbox: Sequence[float], size: int = CROP_SIZE, *, add_margin: bool = True,
    interpolation: int | None = cv2.INTER_LINEAR,
) -> tuple[np.ndarray, int, int, int] | None:
    """The square of `hand_crop_box`, zero-padded at its bottom/right where the image ends, resized.

    Args:
        image: (H, W, 3) uint8.
        bbox: `(x0, y0, w, h)` hand box, image pixels.
        size: the output side S.
        add_margin: FrankMocap's 30% margin.
        interpolation: the OpenCV resize (bilinear, as the release); None: area-averaged when the
            square is larger than `size`, bilinear otherwise.

    Returns:
        `(crop (S, S, 3) uint8, x0, y0, side)`: crop pixel `u` is image pixel `x0 + u * side / S`;
        None when the clipped box is empty.
    """
    x0, y0, x1, y1 = hand_crop_box(image.shape, bbox, add_margin)
    if x1 <= x0 or y1 <= y0:
        return None
    side = max(x1 - x0, y1 - y0)
    square = np.zeros((side, side, 3), dtype=np.uint8)
    square[: y1 - y0, : x1 - x0] = image[y0:y1, x0:x1]
    if interpolation is None:
        interpolation = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(square, (size, size), interpolation=interpolation), x0, y0, side


def hand_crop(
    image_bgr: np.ndarray, bbox: Sequence[float], side: str, add_margin: bool = True
) -> tuple[np.ndarray, CropInfo] | None:
    """FrankMocap's hand network input.

    Args:
        image_bgr: (H, W, 3) uint8 BGR image (OpenCV's order).
        bbox: `(x0, y0, w, h)` hand box in image pixels.
        side: "right" or "left"; left crops are mirrored horizontally.
        add_margin: the 30% margin (on in the release).

    Returns:
        `(crop, info)` or None when the clipped box is empty. crop: (224, 224, 3) float32, BGR,
        `(x/255 - 0.5)/0.5`; info: `CropInfo(scale_ratio = 224/S, top_left = (x0', y0'))` (float64
        arrays) of the *unmirrored* square (un-flip the network's outputs before using it:
        `unflip_left_hand_output`).
    """
    if side not in HAND_ORDER:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    cropped = hand_square_crop(_check_image(image_bgr), bbox, CROP_SIZE, add_margin=add_margin)
    if cropped is None:
        return None
    crop, x0, y0, size = cropped
    if side == "left":
        crop = crop[:, ::-1]
    info = CropInfo(scale_ratio=np.asarray(CROP_SIZE / size, dtype=np.float64),
                    top_left=np.asarray([x0, y0], dtype=np.float64))
    return np.ascontiguousarray(hand_network_input(crop)), info


# The mirror of the 61-vector: `camera.mirror_camera` on the camera and `hand_model.mirror_hand_params`
# on the 16 rotation vectors (wrist included), betas unchanged.
_HAND_SIGN = np.concatenate([MIRROR_CAMERA_SIGNS, np.tile(MIRROR_AXIS_ANGLE_SIGNS, 16), np.ones(NUM_HAND_BETAS)])
assert _HAND_SIGN.shape == (HAND_VECTOR_SIZE,)


def unflip_left_hand_output(vector):
    """Un-mirror the 61-vector regressed from a mirrored left-hand crop.

    `cam tx *= -1` and the y and z axis-angle components of all 16 joints (wrist included) `*= -1`;
    `s`, `ty` and the betas unchanged. An involution (applying it twice is the identity), so it also
    mirrors a right-hand vector into the left-hand convention.

    Args:
        vector: (..., 61) numpy or JAX array.

    Returns:
        The same shape and array type.
    """
    if vector.shape[-1] != HAND_VECTOR_SIZE:
        raise ValueError(f"expected (..., {HAND_VECTOR_SIZE}) hand vectors, got {vector.shape}")
    sign = _HAND_SIGN.astype(vector.dtype).reshape((1,) * (vector.ndim - 1) + (HAND_VECTOR_SIZE,))
    return vector * sign


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


def _crop_matrix(center: np.ndarray, box_size: float, res: int = CROP_SIZE) -> np.ndarray:
    """SPIN's image -> crop transform (3, 3) for a square box of side `box_size` around `center`."""
    t = np.zeros((3, 3))
    t[0, 0] = res / box_size
    t[1, 1] = res / box_size
    t[0, 2] = res * (-float(center[0]) / box_size + 0.5)
    t[1, 2] = res * (-float(center[1]) / box_size + 0.5)
    t[2, 2] = 1.0
    return t


def _crop_to_image_point(pt: Sequence[int], t_inv: np.ndarray) -> np.ndarray:
    """SPIN's `transform(pt, invert=1)`: 1-based pixel in, truncated 1-based pixel out."""
    p = t_inv @ np.array([pt[0] - 1, pt[1] - 1, 1.0])
    return p[:2].astype(int) + 1


def body_crop_box(bbox: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """SPIN's integer crop corners `(ul, br)` (each (2,) int, `x, y`) for a body box `(x0, y0, w, h)`.

    The crop covers image pixels `[ul, br)`; see the module docstring, steps 2-3.
    """
    x0, y0, w, h = _check_bbox(bbox)
    center = np.array([x0 + 0.5 * w, y0 + 0.5 * h])
    scale = max(w, h) / 200.0
    scale *= BODY_RESCALE  # this order of float operations, as released (ulps decide truncations)
    t_inv = np.linalg.inv(_crop_matrix(center, 200.0 * scale))
    ul = _crop_to_image_point([1, 1], t_inv) - 1
    br = _crop_to_image_point([CROP_SIZE + 1, CROP_SIZE + 1], t_inv) - 1
    return ul, br


def body_crop(image_bgr: np.ndarray, bbox: Sequence[float]) -> tuple[np.ndarray, CropInfo] | None:
    """FrankMocap's body (SPIN HMR) network input.

    Args:
        image_bgr: (H, W, 3) uint8 BGR image.
        bbox: `(x0, y0, w, h)` body box in image pixels (floats allowed).

    Returns:
        `(crop, info)` or None (rejected: empty canvas, crop wholly outside the image, or a canvas
        under 20 px). crop: (224, 224, 3) float32 **RGB**, `(x/255 - mean)/std` (ImageNet);
        info: `CropInfo(scale_ratio = 224 / canvas_height, top_left = ul)` (float64 arrays).
    """
    image = _check_image(image_bgr)[:, :, ::-1]  # BGR -> RGB
    height, width = image.shape[:2]
    ul, br = body_crop_box(bbox)
    ch, cw = int(br[1] - ul[1]), int(br[0] - ul[0])
    if ch < 1 or cw < 1:
        return None
    new_x = max(0, -ul[0]), min(br[0], width) - ul[0]
    new_y = max(0, -ul[1]), min(br[1], height) - ul[1]
    old_x = max(0, ul[0]), min(width, br[0])
    old_y = max(0, ul[1]), min(height, br[1])
    if min(new_x + new_y) < 0 or min(br) < 0:  # (the release crashes on the second case)
        return None
    if ch < BODY_MIN_CROP or cw < BODY_MIN_CROP:
        return None
    canvas = np.zeros((ch, cw, 3), dtype=np.uint8)
    if new_x[1] > new_x[0] and new_y[1] > new_y[0]:
        canvas[new_y[0]:new_y[1], new_x[0]:new_x[1]] = image[old_y[0]:old_y[1], old_x[0]:old_x[1]]
    crop = body_network_input(cv2.resize(canvas, (CROP_SIZE, CROP_SIZE), interpolation=cv2.INTER_LINEAR))
    info = CropInfo(scale_ratio=np.asarray(CROP_SIZE / ch, dtype=np.float64),
                    top_left=ul.astype(np.float64))
    return np.ascontiguousarray(crop, dtype=np.float32), info
