"""The hand module's losses (paper eq. 10-12) against hand computations, and their masks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body.body_model import load_smplx
from fmocap_jax.geometry.camera import project_hand_weak_perspective
from fmocap_jax.body.hand_model import hand_joints, hand_params_from_vector, make_hand_model
from fmocap_jax.training.hand_losses import HandExample, HandLossWeights, combine_hand_terms, hand_loss_terms

S = 64


@pytest.fixture(scope="module")
def setup(embedded_model_path):
    model = load_smplx(embedded_model_path)
    hand = make_hand_model(model, "right")
    rng = np.random.default_rng(0)
    vector = np.concatenate([[5.0, 0.02, -0.01], rng.normal(0, 0.5, 3), rng.normal(0, 0.2, 45),
                             rng.normal(0, 0.5, 10)])
    _, params = hand_params_from_vector(jnp.asarray(vector))
    params = params._replace(betas=params.betas[: model.num_betas])
    joints = np.asarray(hand_joints(model, hand, params))
    uv = np.asarray(project_hand_weak_perspective(jnp.asarray(joints), jnp.asarray(vector[:3]), crop_size=S))
    example = HandExample(
        image=np.zeros((S, S, 3)), keypoints_2d=(uv - S / 2) / (S / 2), visible=np.ones(21),
        keypoints_3d=joints + np.array([0.1, -0.2, 0.5]),  # any translation: the term is wrist-relative
        has_3d=np.float64(1.0), hand_pose=vector[6:51].reshape(15, 3), has_pose=np.float64(1.0))
    return model, hand, jnp.asarray(vector), example


def _terms(setup, example, **kw):
    model, hand, vector, _ = setup
    return {k: float(v) for k, v in hand_loss_terms(model, hand, vector, example, **kw).items()}


def test_exact_annotations_give_zero_terms(setup):
    model, _, vector, example = setup
    terms = _terms(setup, example)
    assert terms["pose"] == pytest.approx(0.0, abs=1e-20)
    assert terms["joints_3d"] == pytest.approx(0.0, abs=1e-20)
    assert terms["keypoints_2d"] == pytest.approx(0.0, abs=1e-9)
    betas = np.asarray(vector[51:])
    assert terms["shape_reg"] == pytest.approx(float(np.sum(betas**2)), rel=1e-12)  # all 10 betas


def test_known_offsets_give_known_values(setup):
    _, _, _, example = setup
    kp3d = np.array(example.keypoints_3d)
    kp3d[7] += [0.003, 0.0, 0.004]  # 5 mm on one joint (not the wrist)
    kp2d = np.array(example.keypoints_2d)
    kp2d[4] += [0.3, 0.4]  # 0.5 on a visible keypoint
    kp2d[5] += [10.0, 10.0]  # a large error on an invisible one: ignored
    visible = np.zeros(21)
    visible[[2, 4, 9]] = 1.0
    pose = np.array(example.hand_pose)
    pose[3] += [0.1, 0.2, 0.2]  # |d|^2 = 0.09
    terms = _terms(setup, example._replace(keypoints_3d=kp3d, keypoints_2d=kp2d, visible=visible, hand_pose=pose))
    assert terms["joints_3d"] == pytest.approx(0.005**2 / 21, rel=1e-9)
    assert terms["keypoints_2d"] == pytest.approx(0.5 / 3, abs=1e-6)  # the norm is sqrt(d^2 + eps^2) - eps
    assert terms["pose"] == pytest.approx(0.09 / 15, rel=1e-9)
    assert terms["has_2d"] == 1.0


def test_moving_the_wrist_gt_moves_every_relative_joint(setup):
    _, _, _, example = setup
    kp3d = np.array(example.keypoints_3d)
    kp3d[0] += [0.0, 0.01, 0.0]  # the root: all 20 other joints are now 1 cm off, the wrist 0
    terms = _terms(setup, example._replace(keypoints_3d=kp3d))
    assert terms["joints_3d"] == pytest.approx(20 * 0.01**2 / 21, rel=1e-9)


def test_no_shape_params_zeroes_betas(setup):
    model, hand, vector, example = setup
    terms = _terms(setup, example, use_shape=False)
    assert terms["shape_reg"] == 0.0
    _, params = hand_params_from_vector(vector)
    flat = np.asarray(hand_joints(model, hand, params._replace(betas=jnp.zeros(model.num_betas))))
    gt = np.asarray(example.keypoints_3d)
    want = np.mean(np.sum(((flat - flat[:1]) - (gt - gt[:1])) ** 2, axis=1))
    assert terms["joints_3d"] == pytest.approx(want, rel=1e-9)
    assert want > 0


def test_masks_exclude_missing_annotations_and_weights_combine(setup):
    model, hand, vector, example = setup
    garbage = example._replace(keypoints_3d=np.full((21, 3), 5.0), has_3d=np.float64(0.0),
                               hand_pose=np.full((15, 3), 3.0), has_pose=np.float64(0.0),
                               visible=np.zeros(21))
    batch = jax.tree.map(lambda a, b: jnp.stack([jnp.asarray(a), jnp.asarray(b)]), example, garbage)
    terms = jax.vmap(lambda v, e: hand_loss_terms(model, hand, v, e))(jnp.stack([vector, vector]), batch)
    weights = HandLossWeights(pose=1.5, joints_3d=2.0, keypoints_2d=3.0, shape_reg=0.5)
    loss, means = combine_hand_terms(terms, weights)
    one = _terms(setup, example)
    for name in ("pose", "joints_3d", "keypoints_2d"):  # the second example carries none of these
        assert float(means[name]) == pytest.approx(one[name], abs=1e-12)
    assert float(means["shape_reg"]) == pytest.approx(one["shape_reg"], rel=1e-12)
    want = 1.5 * one["pose"] + 2.0 * one["joints_3d"] + 3.0 * one["keypoints_2d"] + 0.5 * one["shape_reg"]
    assert float(loss) == pytest.approx(want, rel=1e-9)
    # no example with an annotation: the term is 0, not NaN
    _, none = combine_hand_terms(jax.tree.map(lambda t: t[1:], terms), weights)
    assert float(none["joints_3d"]) == 0.0 and float(none["pose"]) == 0.0
    assert HandLossWeights() == HandLossWeights(10.0, 100.0, 10.0, 0.1)  # the paper's lambdas


def test_gradients_finite_at_zero_error_and_zero_pose(setup):
    model, hand, vector, example = setup
    vector = vector.at[3:51].set(0.0)  # zero wrist and finger rotations
    _, params = hand_params_from_vector(vector)
    joints = hand_joints(model, hand, params._replace(betas=params.betas[: model.num_betas]))
    uv = project_hand_weak_perspective(joints, vector[:3], crop_size=S)
    ex = example._replace(keypoints_2d=(uv - S / 2) / (S / 2), keypoints_3d=joints, hand_pose=jnp.zeros((15, 3)))

    def total(v):
        t = hand_loss_terms(model, hand, v, ex)
        return t["pose"] + t["joints_3d"] + t["keypoints_2d"] + t["shape_reg"]

    grad = np.asarray(jax.grad(total)(vector))
    assert np.all(np.isfinite(grad))
