"""The optimisation integration (paper eq. 9): recovery on synthetic truth, robustness, gradients.

One static configuration and one clip shape are compiled once for the module (the LM program takes
~1 minute to compile here); every test reuses it (new data, new weights) unless it tests a switch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fmocap_jax as fj
from fmocap_jax.integration import (
    FitConfig,
    FitWeights,
    KeypointObservation,
    copy_and_paste,
    fit_whole_body,
    fit_whole_body_frames,
    optimize_integration,
    synthetic_clip,
    wrist_global_error_deg,
)

FRAMES = 6


pytestmark = pytest.mark.usefixtures("float32")  # the module in float32, as the pipeline runs it


@pytest.fixture(scope="module")
def model(embedded_model_path, float32):
    return fj.load_smplx(embedded_model_path)


def _paste(model, clip, hands_present=None):
    hands = clip.hands_present if hands_present is None else hands_present
    prior = jax.vmap(lambda b, l, r, h: copy_and_paste(model, b, l, r, h))(clip.body, clip.left_hand,
                                                                            clip.right_hand, hands)
    init = jax.vmap(lambda b, l, r, h: copy_and_paste(model, b, l, r, h, convert_wrists=False))(
        clip.body, clip.left_hand, clip.right_hand, hands)
    return prior, init


@pytest.fixture(scope="module")
def clip(model):
    return synthetic_clip(model, jax.random.PRNGKey(3), FRAMES)


@pytest.fixture(scope="module")
def fitted(model, clip):
    prior, init = _paste(model, clip)
    return prior, init, fit_whole_body_frames(model, FitConfig(), prior, init, clip.observation)


def test_recovery_halves_reprojection_and_wrist_errors(clip, fitted):
    prior, init, result = fitted
    assert np.all(np.asarray(result.num_steps) == 20)
    reproj_init, reproj_final = np.asarray(result.reproj_px_init), np.asarray(result.reproj_px_final)
    wrist_init = np.asarray(jax.vmap(wrist_global_error_deg)(init.params, clip.truth.params))
    wrist_final = np.asarray(jax.vmap(wrist_global_error_deg)(result.whole_body.params, clip.truth.params))
    # Regressor-like start: ~15 degrees per joint, wrists 30 degrees off; 2 px keypoint noise.
    assert reproj_init.mean() > 10.0 and wrist_init.mean() > 20.0
    assert reproj_final.mean() <= 0.5 * reproj_init.mean(), (reproj_init, reproj_final)
    assert wrist_final.mean() <= 0.5 * wrist_init.mean(), (wrist_init, wrist_final)
    assert np.all(reproj_final < reproj_init)
    assert np.all(np.asarray(result.cost_final) < np.asarray(result.cost_init))
    # The fit lands near the keypoints' noise level (2 px), not just below the start.
    assert reproj_final.mean() < 5.0


def test_fit_keeps_hands_used_and_is_finite(fitted):
    prior, _, result = fitted
    for leaf in jax.tree.leaves(result):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    np.testing.assert_array_equal(np.asarray(result.whole_body.hands_used), np.asarray(prior.hands_used))


def test_new_clip_and_new_weights_do_not_recompile(model, clip, fitted):
    fit_whole_body_frames(model, FitConfig(), *fitted[:2], clip.observation)  # warm (already compiled)
    before = fit_whole_body_frames._cache_size()
    other = synthetic_clip(model, jax.random.PRNGKey(11), FRAMES)
    prior, init = _paste(model, other)
    weights = FitWeights(body_pose=30.0, hand_orient=5.0, robust_scale=20.0, joint_limits=1e3)
    result = fit_whole_body_frames(model, FitConfig(weights=weights), prior, init, other.observation)
    assert fit_whole_body_frames._cache_size() == before
    assert np.all(np.isfinite(np.asarray(result.reproj_px_final)))
    # ...and a weight change changes the answer (the weights are really traced, not baked in).
    default = fit_whole_body_frames(model, FitConfig(), prior, init, other.observation)
    assert not np.allclose(np.asarray(result.whole_body.params.body_pose),
                           np.asarray(default.whole_body.params.body_pose))


def test_missing_keypoints_missing_hands_and_empty_frames_stay_finite(model, clip):
    obs = clip.observation
    conf = np.asarray(obs.confidence).copy()
    points = np.asarray(obs.points).copy()
    conf[0] = 0.0  # frame 0: no keypoints at all
    points[1, :10] = np.nan  # frame 1: detector NaNs (with confidence 1)
    conf[2, 25:] = 0.0  # frame 2: no hand keypoints
    conf[3, ::3] = 0.0  # frame 3: a third of the keypoints missing
    points[4] = 1e7  # frame 4: absurd outliers everywhere
    observation = obs._replace(points=jnp.asarray(points), confidence=jnp.asarray(conf))
    hands = np.ones((FRAMES, 2), bool)
    hands[2] = False  # frame 2: neither hand found
    hands[5, 0] = False  # frame 5: no left hand
    prior, init = _paste(model, clip, jnp.asarray(hands))
    result = fit_whole_body_frames(model, FitConfig(), prior, init, observation)
    for leaf in jax.tree.leaves(result):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    assert float(result.reproj_px_init[0]) == 0.0 == float(result.reproj_px_final[0])
    # With nothing observed the prior alone holds the pose: the body stays at the body module's.
    np.testing.assert_allclose(np.asarray(result.whole_body.params.body_pose[0])[:19],
                               np.asarray(prior.params.body_pose[0])[:19], atol=1e-3)
    np.testing.assert_array_equal(np.asarray(result.whole_body.hands_used), hands)
    # Missing hands keep the mean fingers.
    np.testing.assert_allclose(np.asarray(result.whole_body.params.left_hand_pose[2]), 0.0, atol=1e-6)
    # Frame 3 (a third missing) still recovers.
    assert float(result.reproj_px_final[3]) < 0.5 * float(result.reproj_px_init[3])


def test_optimize_integration_equals_the_two_step_form(model, clip, fitted):
    frame = jax.tree.map(lambda x: x[0], clip)
    prior, init, batched = fitted
    one = optimize_integration(model, FitConfig(), frame.body, frame.left_hand, frame.right_hand,
                               frame.hands_present, frame.observation)
    # float32: the vmapped and the single-frame programs round differently, and 20 LM steps carry
    # that into the solution (seen up to 7e-4 rad, 0.04 degrees).
    np.testing.assert_allclose(np.asarray(one.whole_body.params.body_pose),
                               np.asarray(batched.whole_body.params.body_pose[0]), atol=2e-3)


def test_config_validation():
    with pytest.raises(ValueError, match="hand_pose_dims"):
        FitConfig(hand_pose_dims=46)
    with pytest.raises(ValueError, match="adjoint"):
        FitConfig(adjoint="magic")


def test_wrong_keypoint_count_is_a_clear_error(model, clip):
    frame = jax.tree.map(lambda x: x[0], clip)
    prior, init = _paste(model, jax.tree.map(lambda x: x[:1], clip))
    prior, init = jax.tree.map(lambda x: x[0], (prior, init))
    bad = KeypointObservation(points=jnp.zeros((10, 2)), confidence=jnp.ones(10), crop=frame.observation.crop)
    with pytest.raises(ValueError, match="67 keypoints"):
        fit_whole_body(model, FitConfig(), prior, init, bad)


def test_gradient_with_respect_to_a_weight(embedded_model_path):
    """d(solution)/d(weight) by both adjoints equals the central finite difference.

    float64, one frame, started from a converged fit (two fits of 20 steps), so that the returned
    point is a minimum: there the implicit-function derivative is exact, and the unrolled one (the
    derivative of the 20 steps themselves) agrees with it. Measured: -3.53414e-4 (implicit),
    -3.533384e-4 (unrolled), -3.533386e-4 (finite difference, h = 0.1; -3.5315e-4 at h = 0.5, whose
    truncation error, 5e-4 relative, would use up half the tolerance).
    """
    with jax.enable_x64(True):
        model = fj.load_smplx(embedded_model_path, dtype=jnp.float64)
        # frame 0 of 2: the clip program test_integration_geometry compiles (one per frame count and dtype)
        frame = jax.tree.map(lambda x: x[0], synthetic_clip(model, jax.random.PRNGKey(3), 2, dtype=jnp.float64))
        prior = copy_and_paste(model, frame.body, frame.left_hand, frame.right_hand, frame.hands_present)
        start = copy_and_paste(model, frame.body, frame.left_hand, frame.right_hand, frame.hands_present,
                               convert_wrists=False)
        for _ in range(2):
            start = fit_whole_body(model, FitConfig(), prior, start, frame.observation).whole_body

        def wrist_after_fit(hand_orient_weight, adjoint="implicit"):
            config = FitConfig(weights=FitWeights(hand_orient=hand_orient_weight), adjoint=adjoint)
            result = fit_whole_body(model, config, prior, start, frame.observation)
            return jnp.sum(result.whole_body.params.body_pose[20])

        w, h = 100.0, 0.1
        fd = (float(wrist_after_fit(w + h)) - float(wrist_after_fit(w - h))) / (2 * h)
        grads = {a: float(jax.grad(wrist_after_fit)(w, a)) for a in ("implicit", "unrolled")}
    assert abs(fd) > 1e-5
    for adjoint, grad in grads.items():
        assert abs(grad - fd) <= 1e-3 * abs(fd), (adjoint, grad, fd)


def test_prior_terms_are_the_objectives_formulas(model):
    """Each F_pri function of `objective` against its formula, written out here."""
    from fmocap_jax.body import skeleton
    from fmocap_jax.integration import objective

    rng = np.random.default_rng(0)
    w = FitWeights(body_pose=4.0, hand_pose=9.0, hand_orient=16.0, shape=3.0, shape_regularizer=1.0,
                   joint_limits=25.0)
    # body pose: 2 (theta - theta_b) over the global orientation and the body joints but the wrists
    prior = fj.SmplxParams(*(jnp.asarray(rng.normal(size=np.shape(a)), jnp.float32) for a in fj.SmplxParams.zeros(model)))
    orient, pose = prior.global_orient + 0.5, prior.body_pose.at[np.array(objective.WRIST_POSE_ROWS)].add(1.0)
    pose = pose.at[skeleton.JOINT_NAMES.index("left_elbow") - 1].add(0.25)
    body = np.asarray(objective.body_pose_prior(w, orient, pose, prior))
    assert body.shape == (20, 3)
    np.testing.assert_allclose(np.sort(np.abs(body).ravel()), [0.0] * 54 + [0.5] * 3 + [1.0] * 3, atol=1e-6)
    # hand pose: 3 (z + (theta_init - theta_h) B^T)
    bases = jnp.asarray(np.linalg.qr(rng.normal(size=(45, 6)))[0].T[None].repeat(2, 0), jnp.float32)
    z, init, hand = (jnp.asarray(rng.normal(size=s), jnp.float32) for s in ((2, 6), (2, 15, 3), (2, 15, 3)))
    want = 3.0 * (np.asarray(z) + np.einsum("hp,hkp->hk", np.asarray(init - hand).reshape(2, 45), np.asarray(bases)))
    np.testing.assert_allclose(np.asarray(objective.hand_pose_prior(w, z, init, hand, bases)), want, atol=1e-5)
    # hand orientation: 4 (G - R) for a hand that was found, 0 for the other
    g, r = (jnp.asarray(rng.normal(size=(2, 3, 3)), jnp.float32) for _ in range(2))
    orient_r = np.asarray(objective.hand_orient_prior(w, g, r, jnp.array([True, False])))
    np.testing.assert_allclose(orient_r, [4.0 * np.asarray(g - r)[0], np.zeros((3, 3))], atol=1e-6)
    # shape: |r|^2 = w_s |beta - beta_b|^2 + w_sr |beta|^2 up to a constant
    beta_b, b1, b2 = (rng.normal(size=10) for _ in range(3))
    cost = lambda b: float(jnp.sum(objective.shape_prior(w, jnp.asarray(b, jnp.float32), jnp.asarray(beta_b, jnp.float32)) ** 2))  # noqa: E731
    direct = lambda b: 3.0 * np.sum((b - beta_b) ** 2) + np.sum(b ** 2)  # noqa: E731
    assert np.isclose(cost(b1) - cost(b2), direct(b1) - direct(b2), rtol=1e-4)
    # joint limits: 5 times the overshoot, here a knee bent 0.1 rad past its limit
    knee, axis, _, upper = objective.JOINT_LIMITS[0]
    full = jnp.zeros((55, 3), jnp.float32).at[knee, axis].set(upper + 0.1)
    limits = np.asarray(objective.joint_limit_prior(w, full))
    np.testing.assert_allclose(limits, np.eye(len(objective.JOINT_LIMITS))[0] * 0.5, atol=1e-5)


def test_upright_prior_is_a_hinge_at_45_degrees_switched_by_unseen_legs():
    """`upright_prior`: zero within 45 degrees of upright, `sqrt(w) (cos 45 - cos tilt)` beyond,
    zero where a leg is seen; `legs_unseen` reads the knees and ankles."""
    from fmocap_jax.body import skeleton
    from fmocap_jax.geometry.camera import UPRIGHT
    from fmocap_jax.geometry.rotation import matrix_to_axis_angle
    from fmocap_jax.integration import objective
    from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS as kset

    w = FitWeights(upright=4.0)
    for tilt, want in ((0.0, 0.0), (40.0, 0.0), (60.0, 2.0 * (np.cos(np.pi / 4) - 0.5)),
                       (120.0, 2.0 * (np.cos(np.pi / 4) + 0.5))):
        turn = np.array([[1, 0, 0], [0, np.cos(np.deg2rad(tilt)), -np.sin(np.deg2rad(tilt))],
                         [0, np.sin(np.deg2rad(tilt)), np.cos(np.deg2rad(tilt))]])
        orient = matrix_to_axis_angle(jnp.asarray(turn @ UPRIGHT, jnp.float32))
        got = np.asarray(objective.upright_prior(w, orient, jnp.float32(1.0)))
        np.testing.assert_allclose(got, [want], atol=1e-5)
        assert float(objective.upright_prior(w, orient, jnp.float32(0.0))[0]) == 0.0
    legs = np.array([j in {skeleton.JOINT_NAMES.index(n) for n in objective.LEG_JOINTS}
                     for j in kset.joint_ids])
    assert legs.sum() == 4
    conf = np.where(legs, 0.0, 1.0).astype(np.float32)
    obs = lambda c: KeypointObservation(jnp.zeros((kset.num_keypoints, 2)), jnp.asarray(c), None)  # noqa: E731
    assert float(objective.legs_unseen(kset, obs(conf))) == 1.0
    conf[np.flatnonzero(legs)[0]] = 0.4  # one knee seen (the hips were seen all along)
    assert float(objective.legs_unseen(kset, obs(conf))) == 0.0


def _tilt_deg(global_orient) -> np.ndarray:
    """(T,) degrees between each body's up axis and the camera's up."""
    from fmocap_jax.geometry.camera import UPRIGHT

    rotations = np.asarray(jax.vmap(fj.axis_angle_to_matrix)(jnp.asarray(global_orient)), np.float64)
    return np.rad2deg(np.arccos(np.clip(rotations[:, :, 1] @ UPRIGHT[:, 1], -1.0, 1.0)))


def _tipped(whole_body, degrees: float):
    """`whole_body` (a batch) with each root turned `degrees` about the camera's x axis (toward it)."""
    turn = fj.axis_angle_to_matrix(jnp.array([np.deg2rad(degrees), 0.0, 0.0], jnp.float32))
    orient = jax.vmap(lambda a: fj.matrix_to_axis_angle(turn @ fj.axis_angle_to_matrix(a)))(
        whole_body.params.global_orient)
    return whole_body._replace(params=whole_body.params._replace(global_orient=orient))


def test_unseen_legs_stay_at_the_prior_a_tipped_body_is_held_upright_and_the_head_fits_the_face(model, clip,
                                                                                                fitted):
    """Upper-body keypoints only (hips, knees, ankles and feet at confidence 0: legs behind a
    table), the prior and the start tipped 70 degrees toward the camera (a root the keypoints left
    barely constrain). Without the upright term the fit stays tipped (measured 57-67 degrees);
    with it the body comes back to the hinge (measured 47-49 degrees) at no worse reprojection.
    The unseen legs stay at the prior's pose (they move no keypoint: measured 0.0 degrees), and
    the fitted head's size in the image is within 25% of the true head's (measured 0.93-1.04 of it,
    width and height)."""
    from fmocap_jax.body import skeleton
    from fmocap_jax.geometry.camera import body_camera_to_image
    from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS as kset

    lower = {"pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"}
    feet = {"LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"}
    unseen = np.array([(j is not None and j < skeleton.NUM_JOINTS and skeleton.JOINT_NAMES[j] in lower)
                       or name in feet for name, j in zip(kset.keypoint_names, kset.joint_ids)])
    conf = np.asarray(clip.observation.confidence).copy()
    conf[:, unseen] = 0.0
    observation = clip.observation._replace(confidence=jnp.asarray(conf))
    prior, init = _paste(model, clip)
    prior, init = _tipped(prior, 70.0), _tipped(init, 70.0)
    held = fit_whole_body_frames(model, FitConfig(), prior, init, observation)
    free = fit_whole_body_frames(model, FitConfig(weights=FitWeights(upright=0.0)), prior, init, observation)
    assert np.all(_tilt_deg(free.whole_body.params.global_orient) > 55.0)
    assert np.all(_tilt_deg(held.whole_body.params.global_orient) < 50.0)
    assert np.all(np.asarray(held.reproj_px_final) <= np.asarray(free.reproj_px_final) + 0.5)
    legs = [skeleton.JOINT_NAMES.index(n) - 1 for n in sorted(lower - {"pelvis"})]
    np.testing.assert_allclose(np.asarray(held.whole_body.params.body_pose)[:, legs],
                               np.asarray(prior.params.body_pose)[:, legs], atol=np.deg2rad(0.5))
    head = np.asarray(model.lbs_weights)[:, [skeleton.JOINT_NAMES.index(n) for n in ("head", "jaw")]].sum(1) > 0.5

    def head_extent(whole_body):
        def one(params, camera, crop):
            return body_camera_to_image(fj.smplx_forward(model, params).vertices, camera, crop)[:, :2]

        points = np.asarray(jax.vmap(one)(whole_body.params, whole_body.camera, observation.crop))[:, head]
        return points.max(axis=1) - points.min(axis=1)  # (T, 2) pixels

    ratio = head_extent(held.whole_body) / head_extent(clip.truth)
    assert np.all(np.abs(ratio - 1.0) < 0.25), ratio
