"""fmocap_jax.regressors.preprocess: crops, ratios and top-left corners (boxes at the image borders included),
compared with straightforward re-implementations written here, plus the left-hand mirror round trip.
"""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.regressors.preprocess import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    body_crop,
    body_crop_box,
    hand_crop,
    hand_crop_box,
    unflip_left_hand_output,
)
from fmocap_jax.geometry.rotation import axis_angle_to_matrix

H, W = 100, 120


@pytest.fixture(scope="module")
def image():
    return np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)


def _resize(a):
    return cv2.resize(a, (224, 224), interpolation=cv2.INTER_LINEAR)


# --------------------------------------------------------------------------------------------------
# Hand
# --------------------------------------------------------------------------------------------------

# (bbox, expected (x0, y0, x1, y1)) worked out by hand from steps 1-3 of conventions 2.2
HAND_CASES = [
    # interior, tall: int -> (30, 20, 20, 30); x grows by 5 each side -> 25..55; margin int(0.3*30)=9
    ((30.7, 20.2, 20.9, 30.5), (16, 11, 64, 59)),
    # top-left corner, wide: (-5, 2, 30, 20); y: 2-5 -> 0 (clipped), 22+5=27; margin int(0.3*27)=8
    ((-5.0, 2.0, 30.0, 20.0), (0, 0, 33, 35)),
    # bottom-right corner, square: x1 clipped to 120 (y1 = 110 is not clipped before the margin,
    # so the margin is int(0.3*20) = 6), then everything clipped
    ((110.0, 90.0, 20.0, 20.0), (104, 84, 120, 100)),
    # taller than the image, at the right border: x 100-60=40 .. min(170, 120); y -10..120 is not
    # clipped before the margin int(0.3*130)=39; then x0 = 40-39 = 1 and all clipped
    ((100.0, -10.0, 10.0, 130.0), (1, 0, 120, 100)),
]


@pytest.mark.parametrize("bbox, expected", HAND_CASES)
def test_hand_crop_box_by_hand(image, bbox, expected):
    assert hand_crop_box(image.shape, bbox) == expected


def _hand_reference(image, box):
    """Paste the box at the top-left of a zero square via explicit index arrays, resize, normalise."""
    x0, y0, x1, y1 = box
    size = max(x1 - x0, y1 - y0)
    rows, cols = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    inside = (rows < y1 - y0) & (cols < x1 - x0)
    square = np.zeros((size, size, 3), np.uint8)
    square[inside] = image[(y0 + rows)[inside], (x0 + cols)[inside]]
    return (_resize(square).astype(np.float32) / 255 - 0.5) / 0.5, 224 / size


@pytest.mark.parametrize("bbox, expected", HAND_CASES)
def test_hand_crop_matches_reference(image, bbox, expected):
    crop, info = hand_crop(image, bbox, "right")
    ref, ratio = _hand_reference(image, expected)
    assert crop.shape == (224, 224, 3) and crop.dtype == np.float32
    np.testing.assert_array_equal(crop, ref)
    assert float(info.scale_ratio) == ratio
    np.testing.assert_array_equal(info.top_left, expected[:2])
    left, left_info = hand_crop(image, bbox, "left")
    np.testing.assert_array_equal(left, crop[:, ::-1])  # mirrored after the resize
    np.testing.assert_array_equal(left_info.top_left, info.top_left)
    assert crop.min() >= -1 and crop.max() <= 1


def test_hand_crop_bgr_kept(image):
    crop, _ = hand_crop(image, (0, 0, 120, 100), "right")  # the whole image (margin clipped)
    ref = (_resize(np.pad(image, ((0, 20), (0, 0), (0, 0)))).astype(np.float32) / 255 - 0.5) / 0.5
    np.testing.assert_array_equal(crop, ref)


def test_hand_crop_rejects(image):
    assert hand_crop(image, (500, 500, 10, 10), "right") is None
    with pytest.raises(ValueError):
        hand_crop(image, (0, 0, 10, 10), "middle")
    with pytest.raises(ValueError):
        hand_crop(image.astype(np.float32), (0, 0, 10, 10), "right")


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


def test_body_crop_box_truncation():
    # c - h/2 = 35 - 60 = -25 in exact arithmetic; SPIN's inv(t) and truncation toward zero give -24
    ul, br = body_crop_box((10, 20, 50, 100))
    np.testing.assert_array_equal(ul, [-24, 10])
    np.testing.assert_array_equal(br, [95, 130])
    ul, br = body_crop_box((0, 0, 100, 100))  # a 119-px canvas for a 120-px box, as released
    np.testing.assert_array_equal(ul, [-9, -9])
    np.testing.assert_array_equal(br, [110, 110])
    # negative coordinates truncate toward zero (-67.x -> -67), not down
    ul, _ = body_crop_box((-30.25, 5, 10, 70))
    assert ul[0] == -67


def _closed_form_box(bbox):
    """ul / br from `x = c + h (u/224 - 1/2)` with truncation toward zero (u = 0 and u = 224)."""
    x0, y0, w, h = bbox
    c = np.array([x0 + w / 2, y0 + h / 2])
    size = 1.2 * max(w, h)
    return np.trunc(c - size / 2).astype(int), np.trunc(c + size / 2).astype(int)


def _body_reference(image_bgr, ul, br):
    """Pad the image generously with zeros and slice [ul, br), resize, normalise (RGB)."""
    pad = 1000
    big = np.pad(image_bgr[:, :, ::-1], ((pad, pad), (pad, pad), (0, 0)))
    canvas = big[pad + ul[1]:pad + br[1], pad + ul[0]:pad + br[0]]
    crop = (_resize(np.ascontiguousarray(canvas)).astype(np.float32) / 255 - IMAGENET_MEAN) / IMAGENET_STD
    return crop, 224 / canvas.shape[0]


BODY_BOXES = [
    (20.3, 10.6, 60.2, 70.9),  # interior-ish, the 1.2 enlargement crosses the border
    (-30.25, 5.5, 10.1, 70.3),  # left border
    (90.4, 60.2, 50.7, 55.1),  # bottom-right corner
    (-40.7, -50.3, 250.2, 230.9),  # larger than the image
    (10, 20, 50, 100),  # integer box on an exact boundary
]


@pytest.mark.parametrize("bbox", BODY_BOXES)
def test_body_crop_matches_reference(image, bbox):
    ul, br = body_crop_box(bbox)
    cul, cbr = _closed_form_box(bbox)
    assert np.all(np.abs(ul - cul) <= 1) and np.all(np.abs(br - cbr) <= 1)
    if bbox != (10, 20, 50, 100):  # off exact boundaries the closed form agrees exactly
        np.testing.assert_array_equal(ul, cul)
        np.testing.assert_array_equal(br, cbr)
    crop, info = body_crop(image, bbox)
    ref, ratio = _body_reference(image, ul, br)
    assert crop.shape == (224, 224, 3) and crop.dtype == np.float32
    np.testing.assert_array_equal(crop, ref)
    assert float(info.scale_ratio) == ratio
    np.testing.assert_array_equal(info.top_left, ul)


def test_body_crop_rgb(image):
    bbox = (30.0, 20.0, 50.0, 50.0)
    crop, _ = body_crop(image, bbox)
    ul, br = body_crop_box(bbox)
    bgr_as_rgb, _ = _body_reference(image[:, :, ::-1], ul, br)  # would be the un-swapped image
    assert not np.array_equal(crop, bgr_as_rgb)


def test_body_crop_rejects(image):
    assert body_crop(image, (50, 50, 10, 10)) is None  # 12 px canvas < 20
    assert body_crop(image, (50, 50, 17, 10)) is not None  # 20 px canvas: kept
    assert body_crop(image, (W + 60, 10, 30, 30)) is None  # wholly right of the image
    assert body_crop(image, (10, H + 60, 30, 30)) is None  # wholly below
    assert body_crop(image, (-200, 10, 30, 30)) is None  # wholly left


# --------------------------------------------------------------------------------------------------
# Left-hand mirror
# --------------------------------------------------------------------------------------------------


def _vector(seed):
    rng = np.random.default_rng(seed)
    v = 0.5 * rng.standard_normal(61)
    v[0] = 5.0 + v[0]
    return v


def test_unflip_is_an_involution():
    v = _vector(1)
    np.testing.assert_array_equal(unflip_left_hand_output(unflip_left_hand_output(v)), v)
    batch = np.stack([_vector(2), _vector(3)]).astype(np.float32)
    out = unflip_left_hand_output(jnp.asarray(batch))
    assert isinstance(out, jnp.ndarray) and out.shape == (2, 61) and out.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(unflip_left_hand_output(out)), batch)
    u = unflip_left_hand_output(v)
    np.testing.assert_array_equal(u[[0, 2]], v[[0, 2]])  # s, ty
    assert u[1] == -v[1]  # tx
    np.testing.assert_array_equal(u[51:], v[51:])  # betas
    pose, upose = v[3:51].reshape(16, 3), u[3:51].reshape(16, 3)
    np.testing.assert_array_equal(upose, pose * [1, -1, -1])


def test_unflip_is_the_geometric_mirror():
    """Negating y, z of an axis-angle is conjugation by the x-mirror M; tx flips with the crop."""
    v = _vector(4)
    u = unflip_left_hand_output(v)
    m = np.diag([-1.0, 1.0, 1.0])
    for j in range(16):
        r = np.asarray(axis_angle_to_matrix(jnp.asarray(v[3 + 3 * j:6 + 3 * j])))
        r_mirror = np.asarray(axis_angle_to_matrix(jnp.asarray(u[3 + 3 * j:6 + 3 * j])))
        np.testing.assert_allclose(r_mirror, m @ r @ m, atol=1e-12)
    # hand camera u = 112 s (X + tx) + 112; mirroring the crop maps u -> 224 - u and X -> -X
    s, tx = v[0], v[1]
    x = 0.03
    u_right = 112 * s * (x + tx) + 112
    u_left = 112 * u[0] * (-x + u[1]) + 112
    np.testing.assert_allclose(u_left, 224 - u_right, atol=1e-12)


def test_unflip_rejects_wrong_size():
    with pytest.raises(ValueError):
        unflip_left_hand_output(np.zeros(48))
