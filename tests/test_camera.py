"""Weak-perspective cameras and crop <-> image conversions: hand-computed values, inverses, equivariances."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmocap_jax.geometry.camera import (
    CROP_SIZE,
    CropInfo,
    body_camera_to_image,
    crop_to_image,
    hand_camera_to_image,
    image_to_crop,
    mirror_camera,
    project_body_weak_perspective,
    project_body_weak_perspective_3d,
    project_hand_weak_perspective,
    project_hand_weak_perspective_3d,
    weak_perspective_to_translation,
)

POINT = jnp.asarray([[0.1, -0.2, 0.3]])
CAMERA = jnp.asarray([2.0, 0.5, -0.25])
CROP = CropInfo(scale_ratio=jnp.asarray(0.5), top_left=jnp.asarray([100.0, 50.0]))  # a 448 px square

coordinate = st.floats(-2.0, 2.0, allow_nan=False, width=64)
points_strategy = st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=4, max_size=4).map(np.array)
camera_strategy = st.tuples(st.floats(0.2, 10.0, width=64), coordinate, coordinate).map(np.array)
crop_strategy = st.tuples(st.floats(0.05, 4.0, width=64), st.floats(-500, 2000, width=64),
                          st.floats(-500, 2000, width=64)).map(
    lambda c: CropInfo(jnp.asarray(c[0]), jnp.asarray(c[1:])))


def test_body_camera_hand_computed():
    # u = 112 (2 * 0.1 + 0.5) + 112, v = 112 (2 * -0.2 - 0.25) + 112, w = 112 * 2 * 0.3
    np.testing.assert_allclose(project_body_weak_perspective_3d(POINT, CAMERA), [[190.4, 39.2, 67.2]], rtol=1e-12)
    np.testing.assert_allclose(project_body_weak_perspective(POINT, CAMERA), [[190.4, 39.2]], rtol=1e-12)


def test_hand_camera_hand_computed():
    # u = 112 * 2 (0.1 + 0.5) + 112, v = 112 * 2 (-0.2 - 0.25) + 112, w = 112 * 2 * 0.3
    np.testing.assert_allclose(project_hand_weak_perspective_3d(POINT, CAMERA), [[246.4, 11.2, 67.2]], rtol=1e-12)
    np.testing.assert_allclose(project_hand_weak_perspective(POINT, CAMERA), [[246.4, 11.2]], rtol=1e-12)


def test_crop_size_argument():
    # A 448 px crop doubles every coordinate of the 224 px one.
    np.testing.assert_allclose(project_hand_weak_perspective_3d(POINT, CAMERA, crop_size=448),
                               2 * project_hand_weak_perspective_3d(POINT, CAMERA), rtol=1e-12)


def test_camera_to_image_hand_computed():
    # x = u / r + x0 = 190.4 / 0.5 + 100, y = 39.2 / 0.5 + 50, z = 67.2 / 0.5.
    np.testing.assert_allclose(body_camera_to_image(POINT, CAMERA, CROP), [[480.8, 128.4, 134.4]], rtol=1e-12)
    np.testing.assert_allclose(hand_camera_to_image(POINT, CAMERA, CROP), [[592.8, 72.4, 134.4]], rtol=1e-12)
    # The reference's other forms: x = u'/r + x0 + 112/r with u' = 112 (s X + tx), and
    # x = x0 + (S / 2)(s X + tx + 1) with S = 224 / r = 448.
    assert 78.4 / 0.5 + 100 + 112 / 0.5 == pytest.approx(480.8)
    assert 100 + 224 * (2 * 0.1 + 0.5 + 1) == pytest.approx(480.8)


@settings(max_examples=40, deadline=None)
@given(points_strategy, crop_strategy, st.sampled_from([2, 3]))
def test_crop_image_round_trip(points, crop, dim):
    points = jnp.asarray(points[:, :dim] * 300.0)
    np.testing.assert_allclose(image_to_crop(crop_to_image(points, crop), crop), points, atol=1e-9, rtol=1e-9)
    np.testing.assert_allclose(crop_to_image(image_to_crop(points, crop), crop), points, atol=1e-9, rtol=1e-9)


def test_crop_corners_map_to_the_crop_square():
    corners = jnp.asarray([[0.0, 0.0], [CROP_SIZE, CROP_SIZE]])
    np.testing.assert_allclose(crop_to_image(corners, CROP), [[100.0, 50.0], [548.0, 498.0]])


@settings(max_examples=30, deadline=None)
@given(points_strategy, camera_strategy, st.floats(0.25, 4.0, width=64))
def test_scale_equivariance(points, camera, k):
    points, camera = jnp.asarray(points), jnp.asarray(camera)
    scaled = camera.at[0].multiply(k)
    centre = CROP_SIZE / 2
    # Hand: offsets from the crop centre scale by k.
    np.testing.assert_allclose(project_hand_weak_perspective(points, scaled) - centre,
                               k * (project_hand_weak_perspective(points, camera) - centre), rtol=1e-9, atol=1e-9)
    # Body: offsets from the projected model origin (at h tx + h) scale by k.
    origin = project_body_weak_perspective(jnp.zeros((1, 3)), camera)
    np.testing.assert_allclose(project_body_weak_perspective(points, scaled) - origin,
                               k * (project_body_weak_perspective(points, camera) - origin), rtol=1e-9, atol=1e-9)
    # Depth is h s Z for both cameras, so it scales by k.
    for project in (project_hand_weak_perspective_3d, project_body_weak_perspective_3d):
        np.testing.assert_allclose(project(points, scaled)[:, 2], k * 112 * camera[0] * points[:, 2],
                                   rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(points_strategy, camera_strategy, coordinate, coordinate)
def test_translation_shifts(points, camera, dx, dy):
    points, camera = jnp.asarray(points), jnp.asarray(camera)
    shifted = camera + jnp.asarray([0.0, dx, dy])
    shift = jnp.asarray([[dx, dy]])
    np.testing.assert_allclose(project_body_weak_perspective(points, shifted),
                               project_body_weak_perspective(points, camera) + 112 * shift, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(project_hand_weak_perspective(points, shifted),
                               project_hand_weak_perspective(points, camera) + 112 * camera[0] * shift,
                               rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(points_strategy, camera_strategy)
def test_mirrored_points_and_camera_image_the_flipped_crop(points, camera):
    """FrankMocap's left-hand un-flip: x -> -x and tx -> -tx is the crop flipped about its centre."""
    points, camera = jnp.asarray(points), jnp.asarray(camera)
    mirrored = points * jnp.asarray([[-1.0, 1.0, 1.0]])
    for project in (project_hand_weak_perspective_3d, project_body_weak_perspective_3d):
        flipped = project(points, camera) * jnp.asarray([[-1.0, 1.0, 1.0]]) + jnp.asarray([[CROP_SIZE, 0.0, 0.0]])
        np.testing.assert_allclose(project(mirrored, mirror_camera(camera)), flipped, rtol=1e-9, atol=1e-9)


def test_translation_is_spin_perspective_equivalent():
    np.testing.assert_allclose(weak_perspective_to_translation(CAMERA), [0.5, -0.25, 2 * 5000 / (224 * 2.0)])
    np.testing.assert_allclose(weak_perspective_to_translation(CAMERA, focal=1000.0, img_size=448),
                               [0.5, -0.25, 2 * 1000 / (448 * 2.0)])
    # A pinhole camera (focal 5000, centre 112) looking at points of depth 0 moved by t images
    # them exactly as the translate-then-scale (hand) formula does.
    points = jnp.asarray([[0.1, -0.2, 0.0], [-0.3, 0.25, 0.0]])
    t = weak_perspective_to_translation(CAMERA)
    moved = points + t[None, :]
    pinhole = 5000.0 * moved[:, :2] / moved[:, 2:] + 112.0
    np.testing.assert_allclose(pinhole, project_hand_weak_perspective(points, CAMERA), rtol=1e-12)


def test_vmap_and_jit():
    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.normal(size=(4, 7, 3)))
    cameras = jnp.asarray(np.column_stack([rng.uniform(1, 5, 4), rng.normal(size=(4, 2))]))
    crops = CropInfo(jnp.asarray(rng.uniform(0.2, 2, 4)), jnp.asarray(rng.uniform(0, 500, (4, 2))))
    for fn in (body_camera_to_image, hand_camera_to_image):
        batched = jax.jit(jax.vmap(fn))(points, cameras, crops)
        assert batched.shape == (4, 7, 3)
        for i in range(4):
            np.testing.assert_allclose(batched[i], fn(points[i], cameras[i], CropInfo(crops[0][i], crops[1][i])),
                                       rtol=1e-12)
    for fn in (project_body_weak_perspective, project_hand_weak_perspective):
        assert jax.jit(jax.vmap(fn))(points, cameras).shape == (4, 7, 2)
    uv = jax.vmap(project_hand_weak_perspective)(points, cameras)
    np.testing.assert_allclose(jax.jit(jax.vmap(image_to_crop))(jax.vmap(crop_to_image)(uv, crops), crops), uv,
                               rtol=1e-9)
    assert jax.jit(jax.vmap(weak_perspective_to_translation))(cameras).shape == (4, 3)
    assert jax.jit(jax.vmap(mirror_camera))(cameras).shape == (4, 3)


def test_unbatched_shapes_are_checked():
    with pytest.raises(ValueError, match="jax.vmap"):
        project_body_weak_perspective(jnp.zeros((2, 5, 3)), CAMERA)
    with pytest.raises(ValueError, match="jax.vmap"):
        project_hand_weak_perspective(POINT, jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="columns"):
        crop_to_image(jnp.zeros((3, 4)), CROP)
