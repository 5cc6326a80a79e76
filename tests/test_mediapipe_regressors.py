"""MediaPipe world landmarks -> body and hand predictions (`regressors/mediapipe.py`).

Round trips on the embedded model: random plausible poses (random global orientations, elbows and
knees bent the anatomical way, fingers curled toward the palm) are posed, their joints (camera
frame) turned into synthetic MediaPipe world landmarks (hip-centred; the keypoint table's nearest
model keypoint for each landmark), and the recovered poses' bone directions compared with the
input's. Then copy-and-paste with the recovered body and hands, the neutral pose of unseen limbs,
degenerate inputs, jit and vmap.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import SmplxParams, load_smplx, smplx_joints
from fmocap_jax.geometry.camera import UPRIGHT
from fmocap_jax.geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from fmocap_jax.integration.copy_paste import copy_and_paste
from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC
from fmocap_jax.regressors import mediapipe as mp
from fmocap_jax.regressors.outputs import BodyPrediction, HandPrediction, body_prediction_to_smplx

N = 8
J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
J.update({name: skeleton.NUM_JOINTS + i for i, name in enumerate(skeleton.VERTEX_JOINT_NAMES)})
# MediaPipe pose landmark -> model keypoint: the table's, the nearest one where it has none.
_NEAREST = {1: "leye", 3: "leye", 4: "reye", 6: "reye", 9: "nose", 10: "nose"}
POSE_IDS = np.array([J[_NEAREST[i]] if j is None else j
                     for i, j in enumerate(MEDIAPIPE_HOLISTIC.joint_ids[:33])])
HAND_IDS = {"left": np.array(skeleton.LEFT_HAND_OPENPOSE_JOINTS), "right": np.array(skeleton.RIGHT_HAND_OPENPOSE_JOINTS)}
SIDES = ("left", "right")

body_batch = jax.jit(jax.vmap(mp.body_prediction_from_world_landmarks, in_axes=(None, 0, 0)))
hand_batch = {s: jax.jit(jax.vmap(functools.partial(mp.hand_prediction_from_world_landmarks, side=s),
                                  in_axes=(None, 0))) for s in SIDES}
joints_batch = jax.jit(jax.vmap(smplx_joints, in_axes=(None, 0)))
aa_batch = jax.jit(jax.vmap(jax.vmap(matrix_to_axis_angle)))
rot_batch = jax.vmap(axis_angle_to_matrix)


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


def _rodrigues(v):
    """(..., 3) rotation vectors -> (..., 3, 3) matrices (numpy)."""
    angle = np.linalg.norm(v, axis=-1, keepdims=True)[..., None]
    x, y, z = np.moveaxis(v / np.maximum(angle[..., 0], 1e-12), -1, 0)
    zero = np.zeros_like(x)
    k = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _random_params(model, seed: int) -> SmplxParams:
    """N random plausible poses (float32), camera frame: upright-ish, any heading."""
    rng = np.random.default_rng(seed)
    body = rng.normal(0.0, 0.12, (N, 21, 3))
    for side, s in zip(SIDES, (-1.0, 1.0)):
        sh, el, hip, kn = (J[f"{side}_{n}"] - 1 for n in ("shoulder", "elbow", "hip", "knee"))
        body[:, sh] = rng.normal(0.0, 0.5, (N, 3)) + [0.0, 0.0, s * 0.8]  # arms mostly down
        body[:, el] = 0.0
        body[:, el, 1] = s * rng.uniform(0.3, 2.0, N)  # elbow flexion (forward)
        body[:, hip] = rng.normal(0.0, 0.3, (N, 3)) - [0.4, 0.0, 0.0]
        body[:, kn] = 0.0
        body[:, kn, 0] = rng.uniform(0.2, 1.6, N)  # knee flexion (backward)
        body[:, J[f"{side}_wrist"] - 1] = rng.normal(0.0, 0.4, (N, 3))
    heading = _rodrigues(np.outer(rng.uniform(-np.pi, np.pi, N), [0.0, 1.0, 0.0]))
    orient = np.asarray(aa_batch(jnp.asarray(UPRIGHT @ _rodrigues(rng.normal(0.0, 0.2, (N, 3))) @ heading)[None]))[0]

    hands = {}
    for side, s in zip(SIDES, (-1.0, 1.0)):
        full = np.zeros((N, 15, 3))
        full[:, :12, 2] = s * rng.uniform(0.0, 1.3, (N, 12))  # finger flexion toward the palm
        full[:, 0:12:3, 1] = rng.normal(0.0, 0.12, (N, 4))  # knuckle spread
        mean = np.asarray(model.left_hand_mean if side == "left" else model.right_hand_mean)
        full[:, 12:] = mean[12:] * rng.uniform(0.0, 2.0, (N, 1, 1)) + rng.normal(0.0, 0.1, (N, 3, 3))
        hands[side] = full - mean
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    zeros = SmplxParams.zeros(model)
    z = lambda *shape: jnp.zeros((N, *shape), jnp.float32)  # noqa: E731
    return SmplxParams(f32(orient), f32(body), z(3), z(3), z(3), f32(hands["left"]), f32(hands["right"]),
                       z(zeros.betas.shape[0]), z(zeros.expression.shape[0]))


def _landmarks(joints):
    """Synthetic MediaPipe world landmarks: pose (N, 33, 3) hip-centred, hands (N, 21, 3) centred."""
    pose = joints[:, POSE_IDS]
    pose = pose - 0.5 * (pose[:, 23:24] + pose[:, 24:25])
    hands = {s: joints[:, HAND_IDS[s]] - joints[:, HAND_IDS[s]].mean(axis=1, keepdims=True) for s in SIDES}
    return pose, hands


@pytest.fixture(scope="module")
def case(model):
    params = _random_params(model, 0)
    joints = np.asarray(joints_batch(model, params), np.float64)
    pose, hands = _landmarks(joints)
    visibility = np.ones((N, 33), np.float32)
    body = body_batch(model, jnp.asarray(pose, jnp.float32), jnp.asarray(visibility))
    predicted = {s: hand_batch[s](model, jnp.asarray(hands[s], jnp.float32)) for s in SIDES}
    return dict(params=params, joints=joints, pose=pose, hands=hands, visibility=visibility, body=body,
                predicted=predicted)


def _angles(joints_a, joints_b, bones):
    """(N, B) degrees between the bones `(from, to)` (127-joint indices) of two joint sets."""
    def direction(joints, bone):
        v = joints[:, bone[1]] - joints[:, bone[0]]
        return v / np.linalg.norm(v, axis=-1, keepdims=True)
    cos = np.stack([np.sum(direction(joints_a, b) * direction(joints_b, b), -1) for b in bones], -1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _wrist_global(params, side):
    """(N, 3, 3) the wrist's global rotation: the product of the local rotations down its chain."""
    pose = np.concatenate([np.asarray(params.global_orient)[:, None], np.asarray(params.body_pose)], axis=1)
    rotation = np.broadcast_to(np.eye(3), (pose.shape[0], 3, 3))
    for joint in skeleton.kinematic_chain(skeleton.WRIST_JOINTS[side]):
        rotation = rotation @ _rodrigues(pose[:, joint].astype(np.float64))
    return rotation


def _rotation_angles(a, b):
    """Degrees between rotation matrices (..., 3, 3)."""
    cos = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


LIMB_BONES = [(J[f"{s}_{a}"], J[f"{s}_{b}"]) for s in SIDES for a, b in
              (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"),
               ("wrist", "index1"), ("wrist", "pinky1"))]
FOOT_BONES = [(J["LHeel"], J["LBigToe"]), (J["RHeel"], J["RBigToe"]), (J["left_ankle"], J["LHeel"]),
              (J["right_ankle"], J["RHeel"])]
"""Vertex keypoints: skinned over several joints, with pose correctives, so not rigid with the ankle."""
TORSO_BONES = [(J["right_hip"], J["left_hip"]), (J["right_shoulder"], J["left_shoulder"]),
               (J["rear"], J["lear"]), (J["pelvis"], J["neck"]), (J["neck"], J["nose"])]


def _finger_bones(side):
    ids = HAND_IDS[side]
    return [(ids[b], ids[b + 1]) for f in range(5) for b in range(1 + 4 * f, 4 + 4 * f)]


def test_body_round_trip_bone_directions(model, case):
    recovered = jax.jit(jax.vmap(body_prediction_to_smplx, in_axes=(None, 0)))(model, case["body"])
    joints = np.asarray(joints_batch(model, recovered), np.float64)
    limbs = _angles(case["joints"], joints, LIMB_BONES)
    feet = _angles(case["joints"], joints, FOOT_BONES)
    torso = _angles(case["joints"], joints, TORSO_BONES)
    print(f"\nbody limbs: mean {limbs.mean():.3f} max {limbs.max():.3f} deg; feet: mean {feet.mean():.2f} "
          f"max {feet.max():.2f} deg; torso/head: mean {torso.mean():.2f} max {torso.max():.2f} deg")
    assert limbs.mean() < 1.0 and limbs.max() < 5.0
    assert feet.mean() < 5.0 and feet.max() < 15.0
    assert torso.mean() < 5.0 and torso.max() < 15.0
    # Left and right are not swapped: each recovered elbow, wrist, knee and ankle (hip-centred, the
    # body scaled alike) lies nearer its own side's input joint than the other side's.
    centre = lambda js: js - 0.5 * (js[:, J["left_hip"]] + js[:, J["right_hip"]])[:, None]  # noqa: E731
    truth, mine = centre(case["joints"]), centre(joints)
    for name in ("elbow", "wrist", "knee", "ankle"):
        left, right = J[f"left_{name}"], J[f"right_{name}"]
        own = np.linalg.norm(mine[:, left] - truth[:, left], axis=-1)
        other = np.linalg.norm(mine[:, left] - truth[:, right], axis=-1)
        assert np.all(own < other), name
    # The body prediction's fixed parts.
    assert case["body"].rotmats.shape == (N, 24, 3, 3)
    np.testing.assert_allclose(case["body"].rotmats[:, 22:], np.broadcast_to(np.eye(3), (N, 2, 3, 3)), atol=1e-6)
    np.testing.assert_array_equal(case["body"].camera, np.tile([0.9, 0.0, 0.0], (N, 1)).astype(np.float32))
    np.testing.assert_array_equal(case["body"].betas, 0.0)


def test_body_rest_pose_is_upright_facing_the_camera(model):
    rest = jax.tree.map(lambda a: jnp.broadcast_to(a, (N, *a.shape)), SmplxParams.zeros(model))
    params = rest._replace(global_orient=jnp.tile(jnp.asarray([np.pi, 0.0, 0.0], jnp.float32), (N, 1)))
    pose, _ = _landmarks(np.asarray(joints_batch(model, params)))
    rotmats = np.asarray(body_batch(model, jnp.asarray(pose, jnp.float32), jnp.ones((N, 33), jnp.float32)).rotmats)
    # (the rest legs' two bones are not exactly in line: a small cross product tilts the hinge)
    np.testing.assert_allclose(rotmats[:, 0], np.broadcast_to(UPRIGHT, (N, 3, 3)), atol=1e-5)
    np.testing.assert_allclose(rotmats[:, 1:], np.broadcast_to(np.eye(3), (N, 23, 3, 3)), atol=5e-3)


@pytest.mark.parametrize("side", SIDES)
def test_hand_round_trip(model, case, side):
    predicted = case["predicted"][side]
    assert isinstance(predicted, HandPrediction)
    # The wrist's global orientation is the input body's wrist, camera frame.
    truth = _wrist_global(case["params"], side)
    wrist = _rotation_angles(truth, np.asarray(rot_batch(predicted.params.global_orient)))
    # The fingers point where the input's did: the input body with this hand's prediction pasted
    # (the fingers, and the wrist turned to the predicted global orientation).
    params = case["params"]
    wrist_row = skeleton.WRIST_JOINTS[side] - 1
    elbow_global = truth @ np.swapaxes(_rodrigues(np.asarray(params.body_pose[:, wrist_row], np.float64)), -1, -2)
    local = np.swapaxes(elbow_global, -1, -2) @ _rodrigues(np.asarray(predicted.params.global_orient, np.float64))
    body_pose = params.body_pose.at[:, wrist_row].set(aa_batch(jnp.asarray(local, jnp.float32)[None])[0])
    pasted = params._replace(body_pose=body_pose, **{f"{side}_hand_pose": predicted.params.hand_pose})
    posed = np.asarray(joints_batch(model, pasted), np.float64)
    fingers = _angles(case["joints"], posed, _finger_bones(side))
    print(f"\n{side} hand: wrist {wrist.mean():.3f} deg; fingers mean {fingers.mean():.2f} max {fingers.max():.2f} deg")
    assert wrist.max() < 1.0
    assert fingers.mean() < 5.0 and fingers.max() < 15.0
    assert predicted.params.hand_pose.shape == (N, 15, 3)
    np.testing.assert_array_equal(predicted.camera, np.tile([5.0, 0.0, 0.0], (N, 1)).astype(np.float32))


def test_fingers_bend_only_toward_the_palm(model):
    """A finger bent backwards (and sideways) past its range is clamped, not followed."""
    rest = np.concatenate([model.J_template, model.keypoint_v_template[:21]])[HAND_IDS["left"]]  # the flat left hand
    bent = rest.copy()
    bent[6:9] = rest[5] + (rest[6:9] - rest[5]) @ np.asarray(axis_angle_to_matrix(jnp.asarray([0.0, 0.0, 1.2]))).T
    predicted = hand_batch["left"](model, jnp.asarray(np.stack([bent, rest] * (N // 2)), jnp.float32))
    full = np.asarray(predicted.params.hand_pose[0] + model.left_hand_mean)
    # index1-3 (rows 0-2): 1.2 rad backwards in all (+z for the left hand), clamped to 0.5 at the
    # knuckle, then 0.15 at each of the two others; every other finger flat.
    np.testing.assert_allclose(np.linalg.norm(full[:3], axis=-1), [0.5, 0.15, 0.15], atol=1e-2)
    assert np.all(full[:3, 2] > 0.9 * np.linalg.norm(full[:3], axis=-1))
    np.testing.assert_allclose(full[3:], 0.0, atol=1e-4)
    flat = predicted.params
    np.testing.assert_allclose(np.asarray(flat.hand_pose[1] + model.left_hand_mean), 0.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(flat.global_orient[1]), 0.0, atol=1e-4)


def test_copy_and_paste_places_both_hands(model, case):
    present = jnp.ones((N, 2), bool)
    left, right = case["predicted"]["left"], case["predicted"]["right"]
    whole = jax.vmap(copy_and_paste, in_axes=(None, 0, 0, 0, 0))(model, case["body"], left, right, present)
    joints = np.asarray(joints_batch(model, whole.params), np.float64)
    for side in SIDES:
        fingers = _angles(case["joints"], joints, _finger_bones(side))
        print(f"\npasted {side} fingers: mean {fingers.mean():.2f} max {fingers.max():.2f} deg")
        assert fingers.mean() < 5.0 and fingers.max() < 15.0
    wrists = np.stack([_rotation_angles(_wrist_global(case["params"], side), _wrist_global(whole.params, side))
                       for side in SIDES])
    assert wrists.max() < 1.0


def _nothing_seen(rotmats):
    """Upright, facing the camera, arms hanging down, every other joint at rest."""
    neutral = {"left_shoulder": -mp.NEUTRAL_ARM_ANGLE, "right_shoulder": mp.NEUTRAL_ARM_ANGLE}
    np.testing.assert_allclose(rotmats[0], UPRIGHT, atol=1e-5)
    for k in range(1, 24):
        name = skeleton.JOINT_NAMES[k] if k < 22 else "palm"
        expected = np.asarray(axis_angle_to_matrix(jnp.asarray([0.0, 0.0, neutral.get(name, 0.0)])))
        np.testing.assert_allclose(rotmats[k], expected, atol=1e-5, err_msg=name)


def test_unseen_limbs_are_held_neutral(model, case):
    half = N // 2
    pose, visibility = case["pose"][:half].copy(), case["visibility"][:half].copy()
    lm = mp.POSE_LANDMARKS
    hidden = [lm["left_elbow"], lm["left_wrist"], lm["right_knee"], lm["right_ankle"]]
    visibility[:, hidden] = 0.1
    garbage = pose.copy()
    garbage[0::2, hidden] = [[3.0, -7.0, 2.0]] * 4
    garbage[1::2, hidden] = np.nan
    both = np.concatenate([pose, garbage])
    out = np.asarray(body_batch(model, jnp.asarray(both, jnp.float32), jnp.asarray(np.tile(visibility, (2, 1))))
                     .rotmats)
    np.testing.assert_allclose(out[:half], out[half:], atol=1e-5)  # the garbage is ignored
    neutral = np.asarray(axis_angle_to_matrix(jnp.asarray([0.0, 0.0, -mp.NEUTRAL_ARM_ANGLE])))
    eye = np.broadcast_to(np.eye(3), (half, 3, 3))
    np.testing.assert_allclose(out[:half, J["left_shoulder"]], np.broadcast_to(neutral, (half, 3, 3)), atol=1e-5)
    for name in ("left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle"):
        np.testing.assert_allclose(out[:half, J[name]], eye, atol=1e-5, err_msg=name)
    # The seen limbs keep their observed rotations.
    full = np.asarray(case["body"].rotmats[:half])
    for name in ("right_shoulder", "right_elbow", "left_hip", "left_knee", "left_ankle", "pelvis", "head"):
        np.testing.assert_allclose(out[:half, J[name]], full[:, J[name]], atol=1e-4, err_msg=name)


def test_degenerate_inputs_stay_finite(model, case):
    rng = np.random.default_rng(1)
    pose = case["pose"][0]
    partly_nan = pose.copy()
    partly_nan[rng.choice(33, 10, replace=False)] = np.nan
    poses = np.stack([np.zeros((33, 3)), np.full((33, 3), np.nan), np.full((33, 3), 0.3), partly_nan,
                      np.full((33, 3), np.inf), pose, pose, pose])
    visibility = np.ones((N, 33))
    visibility[5] = np.nan
    visibility[6] = 0.0
    out = np.asarray(body_batch(model, jnp.asarray(poses, jnp.float32), jnp.asarray(visibility, jnp.float32)).rotmats)
    assert np.isfinite(out).all()
    # No usable direction (zero or coincident points, NaN / inf, NaN or zero visibility): a degenerate
    # bone counts as unseen, so these give the pose of nothing seen.
    for row in (0, 1, 2, 4, 5, 6):
        _nothing_seen(out[row])
    hands = case["hands"]["left"][0]
    hand_nan = hands.copy()
    hand_nan[[4, 8, 12]] = np.nan
    hand_inputs = np.stack([np.zeros((21, 3)), np.full((21, 3), np.nan), np.full((21, 3), -0.2), hand_nan,
                            *hands[None].repeat(4, 0)])
    for side in SIDES:
        predicted = hand_batch[side](model, jnp.asarray(hand_inputs, jnp.float32))
        leaves = jax.tree_util.tree_leaves(predicted)
        assert all(np.isfinite(np.asarray(x)).all() for x in leaves)
        full = np.asarray(predicted.params.hand_pose) + np.asarray(getattr(model, f"{side}_hand_mean"))
        np.testing.assert_allclose(full[:3], 0.0, atol=1e-5)  # nothing to see: the flat hand
        np.testing.assert_allclose(np.asarray(predicted.params.global_orient[:3]), 0.0, atol=1e-5)


def test_jit_single_matches_vmap_and_compiles_once(model, case):
    pose = jnp.asarray(case["pose"], jnp.float32)
    visibility = jnp.asarray(case["visibility"])
    single = mp.body_prediction_from_world_landmarks(model, pose[3], visibility[3])
    assert isinstance(single, BodyPrediction)
    np.testing.assert_allclose(np.asarray(single.rotmats), np.asarray(case["body"].rotmats[3]), atol=1e-5)
    hand = jnp.asarray(case["hands"]["left"], jnp.float32)
    one = mp.hand_params_from_world_landmarks(model, hand[3], side="left")
    np.testing.assert_allclose(np.asarray(one.hand_pose),
                               np.asarray(case["predicted"]["left"].params.hand_pose[3]), atol=1e-5)
    with pytest.raises(ValueError, match="side"):
        mp.hand_params_from_world_landmarks(model, hand[3], "middle")

    # one compiled program per function (and hand side) serves every person: later people compile
    # nothing (their per-call cost, single against batched: experiments/bench_mediapipe_regressors.py)
    body_programs = mp.body_prediction_from_world_landmarks._cache_size()
    hand_programs = mp.hand_params_from_world_landmarks._cache_size()
    for i in range(N):
        mp.body_prediction_from_world_landmarks(model, pose[i], visibility[i])
        mp.hand_params_from_world_landmarks(model, hand[i], side="left")
    assert mp.body_prediction_from_world_landmarks._cache_size() == body_programs
    assert mp.hand_params_from_world_landmarks._cache_size() == hand_programs
