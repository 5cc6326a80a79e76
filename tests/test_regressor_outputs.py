"""fmocap_jax.regressors.outputs: regressor vectors -> parameters -> geometry in the crop and the image.

On the embedded synthetic model (left-right symmetric vertex for vertex, mirrored mean hands), so the
left-hand un-flip can be checked exactly: a left hand regressed from the mirrored crop, un-flipped and
posed on the left hand, must image as the mirror (u -> 224 - u) of the raw prediction posed on the
right hand. Tolerances are in crop pixels: 1e-5 m of float32 mirror error (`test_hand_model.py`)
times `112 s` (s ~ 5) is under 0.01 px.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax import load_smplx
from fmocap_jax.geometry.camera import CropInfo
from fmocap_jax.body.hand_model import hand_forward, make_hand_model
from fmocap_jax.regressors.preprocess import unflip_left_hand_output
from fmocap_jax.regressors.outputs import (
    BodyPrediction,
    HandPrediction,
    body_prediction_joints_image,
    body_prediction_to_smplx,
    hand_prediction_from_vector,
    hand_prediction_geometry,
)
from fmocap_jax.geometry.rotation import axis_angle_to_matrix

PIXEL_ATOL = 1e-2
CROP = CropInfo(scale_ratio=np.asarray(224 / 150.0), top_left=np.asarray([30.0, 40.0]))


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


@pytest.fixture(scope="module")
def hands(model):
    return make_hand_model(model, "right"), make_hand_model(model, "left")


def _hand_vectors(n: int, seed: int = 0) -> np.ndarray:
    """Plausible raw hand-regressor outputs: s ~ 5, small translations, poses up to ~1 rad."""
    rng = np.random.default_rng(seed)
    v = np.concatenate([np.stack([rng.uniform(4, 6, n), rng.uniform(-0.05, 0.05, n),
                                  rng.uniform(-0.05, 0.05, n)], 1),
                        0.4 * rng.standard_normal((n, 48)), 0.5 * rng.standard_normal((n, 10))], 1)
    return v.astype(np.float32)


def _body_prediction(seed: int = 0, num_betas: int = 10) -> tuple[BodyPrediction, np.ndarray]:
    rng = np.random.default_rng(seed)
    axis_angles = 0.5 * rng.standard_normal((24, 3)).astype(np.float32)
    rotmats = jax.vmap(axis_angle_to_matrix)(jnp.asarray(axis_angles))
    prediction = BodyPrediction(rotmats=rotmats, betas=jnp.asarray(rng.standard_normal(num_betas), jnp.float32),
                                camera=jnp.asarray([0.9, 0.05, -0.1], jnp.float32))
    return prediction, axis_angles


def _mirror_positions(model, right, left) -> np.ndarray:
    """For each right-hand vertex, the left-hand position of its mirror image (rest mesh, x -> -x)."""
    from scipy.spatial import cKDTree

    rest = np.asarray(model.v_template, np.float64)
    distance, mirror_of = cKDTree(rest).query(rest * [-1.0, 1.0, 1.0])
    assert distance.max() < 1e-6
    return np.searchsorted(np.asarray(left.vertex_ids), mirror_of[np.asarray(right.vertex_ids)])


# --------------------------------------------------------------------------------------------------
# Hand
# --------------------------------------------------------------------------------------------------


def test_hand_prediction_from_vector():
    v = jnp.asarray(_hand_vectors(1)[0])
    p = hand_prediction_from_vector(v)
    assert isinstance(p, HandPrediction)
    np.testing.assert_array_equal(p.camera, v[:3])
    np.testing.assert_array_equal(p.params.global_orient, v[3:6])
    np.testing.assert_array_equal(p.params.hand_pose, v[6:51].reshape(15, 3))
    np.testing.assert_array_equal(p.params.betas, v[51:])


def test_left_hand_unflip_images_the_mirror_of_the_raw_prediction(model, hands):
    """Un-flipped prediction on the left hand, in the un-flipped crop == the flipped crop's right-hand
    projection mirrored about the crop's vertical centre line (u -> 224 - u)."""
    right, left = hands
    positions = _mirror_positions(model, right, left)
    for raw in _hand_vectors(2, seed=1):
        flipped = hand_prediction_geometry(model, right, hand_prediction_from_vector(jnp.asarray(raw)), CROP)
        unflipped = hand_prediction_geometry(
            model, left, hand_prediction_from_vector(unflip_left_hand_output(jnp.asarray(raw))), CROP)
        expected_joints = np.asarray(flipped.joints_crop) * [-1.0, 1.0] + [224.0, 0.0]
        np.testing.assert_allclose(unflipped.joints_crop, expected_joints, atol=PIXEL_ATOL)
        expected_vertices = np.asarray(flipped.vertices_crop) * [-1.0, 1.0, 1.0] + [224.0, 0.0, 0.0]
        np.testing.assert_allclose(np.asarray(unflipped.vertices_crop)[positions], expected_vertices,
                                   atol=PIXEL_ATOL)
        np.testing.assert_allclose(unflipped.joints_image, expected_joints / 224 * 150 + [30.0, 40.0],
                                   atol=PIXEL_ATOL)
    # The raw (still flipped) vector on the left hand does not image there: the check has teeth.
    wrong = hand_prediction_geometry(model, left, hand_prediction_from_vector(jnp.asarray(raw)), CROP)
    assert np.abs(np.asarray(wrong.joints_crop) - expected_joints).max() > 5.0


def test_hand_geometry_formulas(model, hands):
    right, _ = hands
    prediction = hand_prediction_from_vector(jnp.asarray(_hand_vectors(1, seed=2)[0]))
    g = hand_prediction_geometry(model, right, prediction, CROP)
    posed = hand_forward(model, right, prediction.params)
    np.testing.assert_allclose(g.vertices, posed.vertices, atol=1e-6)
    np.testing.assert_allclose(g.joints, posed.joints, atol=1e-6)
    assert g.vertices.shape == g.vertices_crop.shape == g.vertices_image.shape == (len(right.vertex_ids), 3)
    assert g.joints.shape == (21, 3) and g.joints_crop.shape == g.joints_image.shape == (21, 2)
    np.testing.assert_allclose(g.joints[5], 0.0, atol=1e-6)  # OpenPose joint 5 = index1, the origin
    s, tx, ty = np.asarray(prediction.camera, np.float64)
    r, (x0, y0) = 224 / 150.0, (30.0, 40.0)
    for k in (0, 8, 20):  # wrist, middle... a few joints, by hand: translate, then scale
        X, Y, _ = np.asarray(g.joints[k], np.float64)
        u, v = 112 * s * (X + tx) + 112, 112 * s * (Y + ty) + 112
        np.testing.assert_allclose(g.joints_crop[k], [u, v], atol=1e-3)
        np.testing.assert_allclose(g.joints_image[k], [u / r + x0, v / r + y0], atol=1e-3)
    X, Y, Z = np.asarray(g.vertices[17], np.float64)
    np.testing.assert_allclose(g.vertices_image[17], [(112 * s * (X + tx) + 112) / r + x0,
                                                      (112 * s * (Y + ty) + 112) / r + y0, 112 * s * Z / r],
                               atol=1e-3)


def test_hand_jit_and_vmap(model, hands):
    right, _ = hands
    vectors = jnp.asarray(_hand_vectors(3, seed=3))
    crops = CropInfo(scale_ratio=jnp.asarray([1.0, 2.0, 0.5]), top_left=jnp.asarray([[0.0, 0.0], [10, 20], [-5, 3]]))
    predictions = jax.vmap(hand_prediction_from_vector)(vectors)
    batched = jax.jit(jax.vmap(hand_prediction_geometry, in_axes=(None, None, 0, 0)))(model, right, predictions, crops)
    assert batched.joints_image.shape == (3, 21, 2)
    for i in (0, 2):
        one = hand_prediction_geometry(model, right, hand_prediction_from_vector(vectors[i]),
                                       CropInfo(crops.scale_ratio[i], crops.top_left[i]))
        np.testing.assert_allclose(batched.joints_image[i], one.joints_image, atol=1e-3)
        np.testing.assert_allclose(batched.vertices_crop[i], one.vertices_crop, atol=1e-3)


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


def test_body_prediction_to_smplx_round_trips_rotations(model):
    prediction, axis_angles = _body_prediction()
    params = body_prediction_to_smplx(model, prediction)
    np.testing.assert_allclose(params.global_orient, axis_angles[0], atol=1e-5)
    np.testing.assert_allclose(params.body_pose, axis_angles[1:22], atol=1e-5)  # SMPL 22/23 dropped
    np.testing.assert_array_equal(params.betas, prediction.betas)
    for name in ("left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose", "reye_pose", "expression"):
        assert not np.any(np.asarray(getattr(params, name))), name
    assert params.body_pose.shape == (21, 3) and params.expression.shape == (model.num_expression,)
    short = body_prediction_to_smplx(model, _body_prediction(num_betas=4)[0])
    np.testing.assert_array_equal(short.betas[4:], 0.0)
    long, _ = _body_prediction(num_betas=16)
    np.testing.assert_array_equal(body_prediction_to_smplx(model, long).betas, long.betas[:model.num_betas])
    with pytest.raises(ValueError, match="vmap"):
        body_prediction_to_smplx(model, prediction._replace(rotmats=prediction.rotmats[None]))


def test_body_joints_image_formula(model):
    from fmocap_jax import smplx_joints

    prediction, _ = _body_prediction(seed=1)
    image = body_prediction_joints_image(model, prediction, CROP)
    assert image.shape == (127, 2)
    joints = np.asarray(smplx_joints(model, body_prediction_to_smplx(model, prediction)), np.float64)
    s, tx, ty = np.asarray(prediction.camera, np.float64)
    side = 150.0  # S = 224 / r
    for k in (0, 15, 40, 100):  # scale, then translate: x = x0 + (S/2)(s X + tx + 1)
        expected = [30 + side / 2 * (s * joints[k, 0] + tx + 1), 40 + side / 2 * (s * joints[k, 1] + ty + 1)]
        np.testing.assert_allclose(image[k], expected, atol=1e-3)


def test_body_jit_and_vmap(model):
    predictions = [_body_prediction(seed=i)[0] for i in range(3)]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *predictions)
    crops = CropInfo(scale_ratio=jnp.asarray([1.0, 2.0, 0.5]), top_left=jnp.asarray([[0.0, 0.0], [10, 20], [-5, 3]]))
    batched = jax.jit(jax.vmap(body_prediction_joints_image, in_axes=(None, 0, 0)))(model, batch, crops)
    params = jax.jit(jax.vmap(body_prediction_to_smplx, in_axes=(None, 0)))(model, batch)
    assert batched.shape == (3, 127, 2) and params.body_pose.shape == (3, 21, 3)
    for i in (0, 2):
        one = body_prediction_joints_image(model, predictions[i], CropInfo(crops.scale_ratio[i], crops.top_left[i]))
        np.testing.assert_allclose(batched[i], one, atol=1e-3)
