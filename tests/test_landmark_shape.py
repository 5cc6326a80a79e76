"""Body shape from metric 3D landmarks (`integration.landmark_shape`): bodies of known betas, posed,
their joints as pseudo MediaPipe world landmarks; the recovered betas give the bodies' lengths."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import fmocap_jax as fj
from fmocap_jax.body import skeleton
from fmocap_jax.errors import FmocapError
from fmocap_jax.geometry.camera import UPRIGHT
from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC
from fmocap_jax.integration.landmark_shape import (BODY_LENGTHS, _lengths_and_jacobian, _rest_points,
                                                   landmark_lengths, model_lengths)

EXACT_NOISE_M = 0.005
"""The length noise the exact pseudo landmarks are fitted with (MediaPipe's default, 3 cm, pulls
unit-size betas back toward the mean by a third)."""
LENGTH_TOLERANCE_M = 0.005
"""With `EXACT_NOISE_M`: recovered lengths within half a centimetre of the truth's (measured at
most 0.26 cm: the prior's pull on betas of unit size)."""
IDENTIFIABLE_TOLERANCE = 0.35
"""With `EXACT_NOISE_M`: the betas' error along the directions the lengths see (the length
Jacobian's singular vectors above 1 mm per unit: 5 of the 10), in units of beta (measured at most
0.12)."""
DEFAULT_LENGTH_TOLERANCE_M = 0.03
"""With the default noise (`LENGTH_NOISE_M`, MediaPipe's): within 3 cm (measured at most 2.0 cm,
6.3%), and closer to the truth than the mean shape."""


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return fj.load_smplx(embedded_model_path)


def _pseudo_landmarks(model, betas, seed) -> np.ndarray:
    """(33, 4) world landmarks of the body of `betas`, its elbows, knees, shoulders and root turned
    (the spine, collars and neck at rest: every length is then the rest pose's), visibility 1 where
    the landmark has a model joint."""
    rng = np.random.default_rng(seed)
    pose = np.zeros((21, 3), np.float32)
    for name, axis, lo, hi in (("left_elbow", 1, -1.4, 0.0), ("right_elbow", 1, 0.0, 1.4), ("left_knee", 0, 0.0, 1.2),
                               ("right_knee", 0, 0.0, 1.2), ("left_shoulder", 2, -1.0, 0.3),
                               ("right_shoulder", 2, -0.3, 1.0), ("left_hip", 0, -0.8, 0.3)):
        pose[skeleton.JOINT_NAMES.index(name) - 1, axis] = rng.uniform(lo, hi)
    orient = np.array([np.pi, 0.0, 0.0]) + rng.normal(size=3) * 0.3
    params = fj.SmplxParams.zeros(model)._replace(betas=jnp.asarray(betas, jnp.float32), body_pose=jnp.asarray(pose),
                                                  global_orient=jnp.asarray(orient, jnp.float32))
    joints = np.asarray(fj.smplx_joints(model, params), np.float64)[MEDIAPIPE_HOLISTIC.model_joint_ids[:33]] @ UPRIGHT.T
    world = joints - 0.5 * (joints[23] + joints[24])  # origin at the hips' centre, camera axes
    visibility = np.array([0.0 if j is None else 1.0 for j in MEDIAPIPE_HOLISTIC.joint_ids[:33]])
    return np.concatenate([world, visibility[:, None]], axis=1)


def test_recovered_betas_give_the_bodys_lengths(model):
    rest = _rest_points(model, 10)
    _, jacobian = _lengths_and_jacobian(rest, np.zeros(10))
    _, sv, vt = np.linalg.svd(jacobian)
    seen = vt[sv > 1e-3]  # directions along which a unit of beta moves some length by over 1 mm
    assert 4 <= len(seen) < 10  # the arms' two bones move together, and so do the legs'
    rng = np.random.default_rng(0)
    for trial in range(5):
        betas = rng.normal(size=10)
        world = _pseudo_landmarks(model, betas, trial)
        np.testing.assert_allclose(landmark_lengths(world).lengths, model_lengths(model, betas), atol=1e-5)
        truth = model_lengths(model, betas)
        found = fj.betas_from_world_landmarks(model, world[:, :3], world[:, 3], noise_m=EXACT_NOISE_M)
        assert found.shape == (10,) and found.dtype == np.float32
        assert np.abs(model_lengths(model, found) - truth).max() < LENGTH_TOLERANCE_M
        assert np.abs(seen @ (found - betas)).max() < IDENTIFIABLE_TOLERANCE
        default = np.abs(model_lengths(model, fj.betas_from_world_landmarks(model, world)) - truth)
        assert default.max() < DEFAULT_LENGTH_TOLERANCE_M
        assert default.mean() < np.abs(model_lengths(model, np.zeros(10)) - truth).mean()


def test_unseen_landmarks_measure_nothing(model):
    betas = np.zeros(10)
    betas[2] = 2.0  # longer legs (the thigh and shin direction of the embedded model)
    world = _pseudo_landmarks(model, betas, 7)
    names = MEDIAPIPE_HOLISTIC.keypoint_names[:33]
    legs_unseen = world.copy()
    legs_unseen[[names.index(n) for n in ("left_knee", "right_knee", "left_ankle", "right_ankle")], 3] = 0.0
    measured = landmark_lengths(legs_unseen)
    unseen = {n for n, _ in BODY_LENGTHS if "thigh" in n or "shin" in n or n == "height"}
    assert all((w == 0) == (n in unseen) for (n, _), w in zip(BODY_LENGTHS, measured.weights))
    with_legs = fj.betas_from_world_landmarks(model, world, noise_m=EXACT_NOISE_M)
    without = fj.betas_from_world_landmarks(model, legs_unseen, noise_m=EXACT_NOISE_M)
    assert abs(with_legs[2] - 2.0) < 0.5 and abs(without[2]) < 0.2  # unseen legs: their beta stays at the mean
    assert np.all(fj.betas_from_world_landmarks(model, np.c_[world[:, :3], np.zeros(33)]) == 0.0)
    nan = world.copy()
    nan[11] = np.nan  # a non-finite landmark is unseen
    assert np.isfinite(fj.betas_from_world_landmarks(model, nan)).all()
    # a foreshortened bone (pointing at the camera) reads short: both sides take the longer one
    short = world.copy()
    elbow, wrist = names.index("left_elbow"), names.index("left_wrist")
    short[wrist, :3] = 0.5 * (short[elbow, :3] + short[wrist, :3])
    forearms = [[n for n, _ in BODY_LENGTHS].index(f"{side}_forearm") for side in ("left", "right")]
    np.testing.assert_allclose(landmark_lengths(short).lengths[forearms], landmark_lengths(world).lengths[forearms])
    with pytest.raises(FmocapError, match="33"):
        fj.betas_from_world_landmarks(model, np.zeros((21, 3)))
