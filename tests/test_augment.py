"""Training augmentations: kernel properties, identities, determinism, and annotations that stay on
their pixels through the warp and the blur."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmocap_jax.training.augment import (
    NO_AUGMENTATION,
    TABLE4_AUGMENTATIONS,
    Augmentation,
    apply_motion_blur,
    augment,
    center_trajectory,
    color_jitter,
    in_plane_rotation,
    motion_blur_kernel,
    random_similarity,
    random_trajectory,
    similarity_matrix,
    trajectory_to_kernel,
    warp_sample,
)

seeds = st.integers(0, 2**32 - 1)


def _random_image(seed, shape=(64, 80, 3)):
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


def _identity(size):
    kernel = np.zeros((size, size))
    kernel[size // 2, size // 2] = 1.0
    return kernel


def _blobs(keypoints, size, sigma=1.5):
    """A dark (size x size x 3) image with a bright Gaussian dot at each (corner-origin) keypoint."""
    ys, xs = np.mgrid[0:size, 0:size] + 0.5                # pixel centres
    image = np.zeros((size, size))
    for x, y in keypoints:
        image = np.maximum(image, np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma ** 2)))
    return np.repeat(np.rint(255 * image).astype(np.uint8)[:, :, None], 3, axis=2)


def _centroid(gray):
    gray = gray.astype(np.float64)
    ys, xs = np.mgrid[0:gray.shape[0], 0:gray.shape[1]]
    return np.array([(xs * gray).sum(), (ys * gray).sum()]) / gray.sum()


# ------------------------------------------------------------------------- kernels


@settings(max_examples=40, deadline=None)
@given(seed=seeds, size=st.integers(4, 64), length_fraction=st.floats(0.0, 1.0),
       anxiety=st.one_of(st.none(), st.floats(0.0, 0.1)), exposure=st.floats(1e-3, 1.0),
       num_samples=st.integers(2, 2000))
def test_kernel_non_negative_sums_to_one_within_size(seed, size, length_fraction, anxiety, exposure,
                                                     num_samples):
    max_length = length_fraction * (size - 2)
    kernel = motion_blur_kernel(np.random.default_rng(seed), size, exposure, anxiety=anxiety,
                                num_samples=num_samples, max_length=max_length)
    assert kernel.shape == (size, size)
    assert np.all(np.isfinite(kernel)) and kernel.min() >= 0.0
    np.testing.assert_allclose(kernel.sum(), 1.0, rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, anxiety=st.one_of(st.none(), st.floats(0.0, 0.1)), max_length=st.floats(0.0, 60.0))
def test_trajectory_constant_speed_and_centred(seed, anxiety, max_length):
    trajectory = random_trajectory(np.random.default_rng(seed), 64, anxiety=anxiety,
                                   max_length=max_length)
    assert trajectory.shape == (2000, 2)
    steps = np.linalg.norm(np.diff(trajectory, axis=0), axis=1)
    np.testing.assert_allclose(steps, max_length / 1999, atol=1e-9)   # path length = max_length
    assert trajectory.min() >= -1.0 and trajectory.max() <= 63.0       # inside the 64 px canvas
    np.testing.assert_allclose(trajectory[0] % 1.0, 0.0, atol=1e-9)   # the start sits on a pixel


def test_zero_anxiety_is_a_straight_line():
    trajectory = random_trajectory(np.random.default_rng(5), 64, anxiety=0.0, max_length=40.0)
    direction = trajectory[-1] - trajectory[0]
    np.testing.assert_allclose(np.linalg.norm(direction), 40.0, atol=1e-9)
    offsets = trajectory - trajectory[0]
    np.testing.assert_allclose(offsets[:, 0] * direction[1] - offsets[:, 1] * direction[0], 0.0, atol=1e-9)


@pytest.mark.parametrize("size", [2, 5, 31, 64])
def test_zero_length_trajectory_is_the_identity(size):
    rng = np.random.default_rng(3)
    kernel = motion_blur_kernel(rng, size, max_length=0.0)
    np.testing.assert_array_equal(kernel, _identity(size))
    constant = center_trajectory(np.full((50, 2), [3.7, -12.2]), size)
    np.testing.assert_array_equal(trajectory_to_kernel(constant, size), _identity(size))
    image = _random_image(size)
    np.testing.assert_array_equal(apply_motion_blur(image, kernel), image)
    np.testing.assert_array_equal(apply_motion_blur(image[:, :, 0], kernel), image[:, :, 0])


def test_exposure_keeps_the_first_part_of_the_trajectory():
    trajectory = random_trajectory(np.random.default_rng(11), 64)
    for exposure, samples in ((1 / 1000, 2), (1 / 10, 200), (1 / 2, 1000)):
        np.testing.assert_allclose(trajectory_to_kernel(trajectory, 64, exposure),
                                   trajectory_to_kernel(trajectory[:samples], 64), atol=1e-12)


def test_bilinear_splat_of_one_point():
    kernel = trajectory_to_kernel(np.array([[2.25, 1.5]]), 5)
    expected = np.zeros((5, 5))
    expected[1, 2], expected[1, 3], expected[2, 2], expected[2, 3] = 0.375, 0.125, 0.375, 0.125
    np.testing.assert_allclose(kernel, expected, atol=1e-15)


def test_same_seed_same_kernel_other_seed_differs():
    a = motion_blur_kernel(np.random.default_rng(7))
    np.testing.assert_array_equal(a, motion_blur_kernel(np.random.default_rng(7)))
    assert not np.array_equal(a, motion_blur_kernel(np.random.default_rng(8)))


# ------------------------------------------------------------------------- applying the blur


def test_blur_with_a_shifted_delta_translates_the_image():
    kernel = np.zeros((9, 9))
    kernel[4 + 2, 4 - 3] = 1.0                           # dy = +2, dx = -3
    image = _random_image(1, (40, 50, 3))
    blurred = apply_motion_blur(image, kernel)
    np.testing.assert_array_equal(blurred[2 + 5:-5, 5:-5 - 3], image[5:-5 - 2, 5 + 3:-5])


@settings(max_examples=10, deadline=None)
@given(seed=seeds)
def test_blurred_dot_moves_by_the_kernel_centroid_offset(seed):
    size = 31
    kernel = motion_blur_kernel(np.random.default_rng(seed), size, max_length=25.0)
    image = np.zeros((120, 120), np.uint8)
    image[50:61, 60:71] = 255                            # centroid (65, 55)
    blurred = apply_motion_blur(image, kernel)
    offset = _centroid(kernel) - size // 2
    np.testing.assert_allclose(_centroid(blurred), np.array([65.0, 55.0]) + offset, atol=0.1)


# ------------------------------------------------------------------------- geometry


def test_similarity_matrix_hand_computed():
    # 90 degrees (clockwise on screen): x -> y; about the centre (50, 50) of a 100 px crop
    affine = similarity_matrix(2.0, (1.0, -3.0), 90.0, 100)
    np.testing.assert_allclose(affine @ [60.0, 50.0, 1.0], [51.0, 67.0], atol=1e-12)
    np.testing.assert_allclose(affine @ [50.0, 50.0, 1.0], [51.0, 47.0], atol=1e-12)
    np.testing.assert_allclose(in_plane_rotation(affine), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    with pytest.raises(ValueError):
        in_plane_rotation(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))   # a reflection


@settings(max_examples=15, deadline=None)
@given(seed=seeds)
def test_keypoints_stay_on_their_pixels(seed):
    rng = np.random.default_rng(seed)
    size = 96
    angles = np.linspace(0, 2 * np.pi, 6, endpoint=False) + rng.uniform(0, 1)
    radii = rng.uniform(10, 25, size=6)
    keypoints = size / 2 + np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    keypoints = keypoints + rng.uniform(-0.5, 0.5, size=keypoints.shape)   # off the pixel centres
    image = _blobs(keypoints, size)
    affine = random_similarity(rng, (0.7, 1.3), 8.0, 180.0, size)
    warped, moved, _, _ = warp_sample(image, keypoints, affine)
    gray = warped[:, :, 0]
    for x, y in moved:
        c0, r0 = int(x), int(y)
        window = gray[r0 - 4:r0 + 5, c0 - 4:c0 + 5]
        r, c = np.unravel_index(np.argmax(window), window.shape)
        brightest = np.array([c0 - 4 + c + 0.5, r0 - 4 + r + 0.5])
        assert window.max() > 150
        assert np.linalg.norm(brightest - [x, y]) <= 1.0
        centroid = _centroid(window) + [c0 - 4 + 0.5, r0 - 4 + 0.5]
        assert np.linalg.norm(centroid - [x, y]) <= 0.25
    centres = np.stack(np.mgrid[0:size, 0:size][::-1], axis=-1) + 0.5      # (x, y) of each pixel
    far = np.linalg.norm(centres[:, :, None] - moved, axis=-1).min(axis=-1) > 8
    assert gray[far].max() < 10                          # no dot anywhere else


@settings(max_examples=20, deadline=None)
@given(seed=seeds, angle=st.floats(-180.0, 180.0))
def test_rotation_of_image_and_3d_points_agrees(seed, angle):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(21, 3)) * [0.05, 0.05, 0.03] + [0.0, 0.0, 0.5]
    focal, centre = 300.0, np.array([112.0, 112.0])
    keypoints = centre + focal * points[:, :2]            # orthographic projection into the crop
    orient = rng.normal(size=3)
    affine = similarity_matrix(1.0, (0.0, 0.0), angle, 224)
    image = np.zeros((224, 224, 3), np.uint8)
    _, moved, rotated, new_orient = warp_sample(image, keypoints, affine, keypoints_3d=points,
                                                global_orient=orient)
    np.testing.assert_allclose(centre + focal * rotated[:, :2], moved, atol=1e-9)
    np.testing.assert_allclose(rotated[:, 2], points[:, 2], atol=1e-12)   # about the camera axis
    rz = in_plane_rotation(affine)
    np.testing.assert_allclose(cv2.Rodrigues(new_orient)[0], rz @ cv2.Rodrigues(orient)[0], atol=1e-9)


def test_positive_angle_turns_clockwise_on_screen():
    size = 64
    image = _blobs([(48.0, 32.0)], size)                  # right of the centre
    warped, moved, _, _ = warp_sample(image, [[48.0, 32.0]], similarity_matrix(1.0, (0, 0), 90.0, size))
    np.testing.assert_allclose(moved, [[32.0, 48.0]], atol=1e-12)   # now below the centre
    r, c = np.unravel_index(np.argmax(warped[:, :, 0]), (size, size))
    assert (r, c) in {(47, 31), (47, 32), (48, 31), (48, 32)}


# ------------------------------------------------------------------------- colour


@settings(max_examples=30, deadline=None)
@given(seed=seeds, lo=st.floats(0.0, 2.0), width=st.floats(0.0, 2.0), hue=st.floats(0.0, 0.5),
       bgr=st.booleans())
def test_color_jitter_keeps_uint8(seed, lo, width, hue, bgr):
    image = _random_image(seed, (16, 20, 3))
    out = color_jitter(np.random.default_rng(seed), image, (lo, lo + width), (lo, lo + width),
                       (lo, lo + width), hue, bgr=bgr)
    assert out.dtype == np.uint8 and out.shape == image.shape


def test_color_jitter_identity_and_hand_computed():
    image = _random_image(4, (16, 20, 3))
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(color_jitter(rng, image, (1, 1), (1, 1), (1, 1), 0.0), image)
    flat = np.full((4, 4, 3), 100, np.uint8)
    np.testing.assert_array_equal(color_jitter(rng, flat, (2, 2), (1, 1), (1, 1)), 200)
    np.testing.assert_array_equal(color_jitter(rng, flat, (3, 3), (1, 1), (1, 1)), 255)  # saturates
    gray = color_jitter(rng, np.array([[[10, 100, 200]]], np.uint8), (1, 1), (1, 1), (0, 0))
    np.testing.assert_array_equal(gray, np.rint(0.114 * 10 + 0.587 * 100 + 0.299 * 200))  # BGR luma


# ------------------------------------------------------------------------- the whole augmentation


def _sample(seed=0, size=64):
    rng = np.random.default_rng(seed)
    return (_random_image(seed, (size, size, 3)), rng.uniform(10, 54, size=(21, 2)),
            rng.normal(size=(21, 3)), rng.normal(size=3))


def test_everything_off_is_the_identity():
    image, kp2d, kp3d, orient = _sample()
    out = augment(np.random.default_rng(0), image, kp2d, kp3d, NO_AUGMENTATION, global_orient=orient)
    np.testing.assert_array_equal(out.image, image)
    np.testing.assert_array_equal(out.keypoints_2d, kp2d)
    np.testing.assert_array_equal(out.keypoints_3d, kp3d)
    np.testing.assert_array_equal(out.global_orient, orient)
    np.testing.assert_array_equal(out.affine, [[1, 0, 0], [0, 1, 0]])
    assert out.blur_kernel is None


@pytest.mark.parametrize("step", ["scale", "translate", "rotate", "color", "motion_blur"])
def test_each_switch_is_only_its_step(step):
    image, kp2d, kp3d, orient = _sample()
    full = Augmentation(blur_prob=1.0)
    without = dataclasses.replace(full, **{step: False})
    only = dataclasses.replace(NO_AUGMENTATION, blur_prob=1.0, **{step: True})
    a = augment(np.random.default_rng(1), image, kp2d, kp3d, full, global_orient=orient)
    b = augment(np.random.default_rng(1), image, kp2d, kp3d, without, global_orient=orient)
    c = augment(np.random.default_rng(1), image, kp2d, kp3d, only, global_orient=orient)
    linear_a, linear_b = a.affine[:, :2], b.affine[:, :2]
    scale_a, scale_b = np.sqrt(np.linalg.det(linear_a)), np.sqrt(np.linalg.det(linear_b))
    centre_b = b.affine @ [32.0, 32.0, 1.0]
    if step == "scale":
        np.testing.assert_allclose(scale_b, 1.0, atol=1e-12)
        np.testing.assert_allclose(linear_b, linear_a / scale_a, atol=1e-12)   # same rotation
        np.testing.assert_allclose(centre_b, a.affine @ [32.0, 32.0, 1.0], atol=1e-12)   # same shift
    elif step == "rotate":
        np.testing.assert_allclose(linear_b, scale_a * np.eye(2), atol=1e-12)
        np.testing.assert_allclose(b.keypoints_3d, kp3d, atol=1e-12)
    elif step == "translate":
        np.testing.assert_allclose(centre_b, [32.0, 32.0], atol=1e-12)
        np.testing.assert_allclose(linear_b, linear_a, atol=1e-12)
    else:                                                 # colour / blur: the geometry is the same
        np.testing.assert_array_equal(b.affine, a.affine)
        np.testing.assert_array_equal(b.keypoints_2d, a.keypoints_2d)
        assert not np.array_equal(b.image, a.image)
        assert (b.blur_kernel is None) == (step == "motion_blur")
    # the step alone changes the sample; colour and blur leave the annotations alone
    assert not np.array_equal(c.image, image)
    if step in ("color", "motion_blur"):
        np.testing.assert_array_equal(c.keypoints_2d, kp2d)
        np.testing.assert_array_equal(c.affine, [[1, 0, 0], [0, 1, 0]])


def test_blur_probability_zero_never_blurs():
    image, kp2d, _, _ = _sample()
    config = dataclasses.replace(NO_AUGMENTATION, motion_blur=True, blur_prob=0.0)
    out = augment(np.random.default_rng(2), image, kp2d, config=config)
    np.testing.assert_array_equal(out.image, image)
    assert out.blur_kernel is None


def test_augment_deterministic_from_the_seed():
    image, kp2d, kp3d, orient = _sample()
    config = Augmentation(blur_prob=1.0)
    a = augment(np.random.default_rng(42), image, kp2d, kp3d, config, global_orient=orient)
    b = augment(np.random.default_rng(42), image, kp2d, kp3d, config, global_orient=orient)
    c = augment(np.random.default_rng(43), image, kp2d, kp3d, config, global_orient=orient)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.image, c.image)
    assert not np.array_equal(a.keypoints_2d, c.keypoints_2d)


def test_augment_output_size_and_keypoints_follow_the_affine():
    image, kp2d, _, _ = _sample(size=64)
    out = augment(np.random.default_rng(3), image, kp2d, config=Augmentation(motion_blur=False),
                  out_size=(48, 40))
    assert out.image.shape == (40, 48, 3) and out.image.dtype == np.uint8
    np.testing.assert_allclose(out.keypoints_2d, kp2d @ out.affine[:, :2].T + out.affine[:, 2])


def test_table4_rows_and_validation():
    assert list(TABLE4_AUGMENTATIONS) == ["none", "position+rescale", "position+rescale+color",
                                          "position+rescale+color+rotation", "full"]
    assert not TABLE4_AUGMENTATIONS["position+rescale"].rotate
    assert TABLE4_AUGMENTATIONS["full"].motion_blur
    for bad in ({"scale_range": (1.2, 0.8)}, {"blur_prob": 1.5}, {"hue": 0.7}, {"blur_exposure": 0.0}):
        with pytest.raises(ValueError):
            Augmentation(**bad)
