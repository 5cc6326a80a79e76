"""Geometry of the whole-body integration: Γ (wrist conversion), copy-and-paste, keypoint sets and the
closed-form keypoint Jacobian (`fmocap_jax.integration.{wrist,copy_paste,keypoints,kinematics}`).

Everything runs in float64 (x64 is enabled in conftest), so the tolerances are near machine precision:

* Γ: 1e-9 for forward kinematics through axis-angle (matrix -> aa -> matrix round trips), 1e-12 for
  pure matrix identities (round trips, chain products).
* copy-and-paste: 1e-12 for copied parameters, 1e-9 for joints and global rotations from FK.
* kinematics: 1e-10 (metres, metres/radian) against `smplx_joints` and `jax.jacfwd`.
"""

from __future__ import annotations

import functools

import numpy as np
import jax
import jax.numpy as jnp
import pytest

import fmocap_jax
from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import SmplxParams, full_pose, shape_coefficients
from fmocap_jax.body.hand_model import HandParams, hand_joints, make_hand_model
from fmocap_jax.integration import FitConfig, copy_and_paste, synthetic_clip, wrist_global_to_local, wrist_local_to_global
from fmocap_jax.integration.keypoints import (
    KEYPOINT_PARTS, MEDIAPIPE_HOLISTIC, OPENPOSE_BODY25_HANDS, keypoint_set)
from fmocap_jax.integration.kinematics import fitting_keypoints, keypoints_3d, keypoints_jvp
from fmocap_jax.regressors.outputs import BodyPrediction, HandPrediction
from fmocap_jax.geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle, skew

from helpers import write_random_smplx

SIDES = ("left", "right")
WRIST = {"left": skeleton.LEFT_WRIST, "right": skeleton.RIGHT_WRIST}
HAND_POSE_FIELD = {"left": "left_hand_pose", "right": "right_hand_pose"}
FK_TOL = 1e-9
MATRIX_TOL = 1e-12
KIN_TOL = 1e-10

_aa_to_mat = jax.jit(jax.vmap(axis_angle_to_matrix))
_mat_to_aa = jax.jit(jax.vmap(matrix_to_axis_angle))


def _max_err(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def _random_rotmats(rng, n: int, max_angle: float = 1.0) -> jnp.ndarray:
    """(n, 3, 3) rotations of random vectors with components in [-max_angle, max_angle].

    The default keeps every angle below sqrt(3) < pi, away from the axis-angle branch cut at pi."""
    return _aa_to_mat(jnp.asarray(rng.uniform(-max_angle, max_angle, (n, 3))))


# ----------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def embedded(embedded_model_path):
    return fmocap_jax.load_smplx(embedded_model_path, dtype=jnp.float64)


@pytest.fixture(scope="module")
def random_full(tmp_path_factory):
    """A random full-size SMPL-X file (dense-ish skinning, non-zero pose correctives), float64."""
    path = tmp_path_factory.mktemp("geometry") / "random_full.npz"
    write_random_smplx(path, seed=11, num_shape=20)  # v1.0's 20 shape directions: a faster file
    model = fmocap_jax.load_smplx(path, dtype=jnp.float64)
    assert float(jnp.abs(model.keypoint_posedirs).max()) > 0.0  # the correctives are exercised
    return model


def _params_with_wrist(body_rotmats, side, wrist_local):
    """(global_orient, body_pose) axis-angles of 22 rotmats, the side's wrist row set to `wrist_local`."""
    aa = _mat_to_aa(body_rotmats)
    body_pose = aa[1:22].at[WRIST[side] - 1].set(matrix_to_axis_angle(wrist_local))
    return aa[0], body_pose


# ----------------------------------------------------------------------------------------------
# 1. Γ


@pytest.mark.parametrize("side", SIDES)
def test_gamma_forward_kinematics_gives_hand_orientation(embedded, side):
    rng = np.random.default_rng(100 + SIDES.index(side))
    zeros = SmplxParams.zeros(embedded, dtype=jnp.float64)
    worst = 0.0
    for _ in range(4):
        body = _random_rotmats(rng, 22)
        hand = _random_rotmats(rng, 1)[0]
        local = wrist_global_to_local(body, hand, side)
        global_orient, body_pose = _params_with_wrist(body, side, local)
        out = fmocap_jax.smplx_forward(embedded, zeros._replace(global_orient=global_orient, body_pose=body_pose))
        worst = max(worst, _max_err(out.joint_rotmats[WRIST[side]], hand))
        # Γ^-1 of the body's own wrist gives FK's wrist rotation too.
        own = _aa_to_mat(body_pose)[WRIST[side] - 1]
        np.testing.assert_allclose(wrist_local_to_global(body, own, side), out.joint_rotmats[WRIST[side]],
                                   atol=FK_TOL, rtol=0)
    assert worst < FK_TOL, worst


@pytest.mark.parametrize("side", SIDES)
def test_gamma_round_trips(side):
    rng = np.random.default_rng(200 + SIDES.index(side))
    for _ in range(5):
        body = _random_rotmats(rng, 22, max_angle=np.pi)
        rot = _random_rotmats(rng, 1, max_angle=np.pi)[0]
        back = wrist_global_to_local(body, wrist_local_to_global(body, rot, side), side)
        assert _max_err(back, rot) < MATRIX_TOL
        back = wrist_local_to_global(body, wrist_global_to_local(body, rot, side), side)
        assert _max_err(back, rot) < MATRIX_TOL


def test_gamma_matches_explicit_chain_products():
    rng = np.random.default_rng(300)
    for _ in range(3):
        R = np.asarray(_random_rotmats(rng, 22, max_angle=np.pi))
        hand = np.asarray(_random_rotmats(rng, 1, max_angle=np.pi)[0])
        right_parent = R[0] @ R[3] @ R[6] @ R[9] @ R[14] @ R[17] @ R[19]
        left_parent = R[0] @ R[3] @ R[6] @ R[9] @ R[13] @ R[16] @ R[18]
        for side, parent in (("right", right_parent), ("left", left_parent)):
            local = wrist_global_to_local(jnp.asarray(R), jnp.asarray(hand), side)
            assert _max_err(local, parent.T @ hand) < MATRIX_TOL
            glob = wrist_local_to_global(jnp.asarray(R), jnp.asarray(hand), side)
            assert _max_err(glob, parent @ hand) < MATRIX_TOL
        # Joints off the chain (and the wrists themselves) do not matter.
        spoiled = R.copy()
        spoiled[[1, 2, 12, 15, 20, 21]] = np.eye(3)
        for side in SIDES:
            np.testing.assert_array_equal(wrist_global_to_local(jnp.asarray(spoiled), jnp.asarray(hand), side),
                                          wrist_global_to_local(jnp.asarray(R), jnp.asarray(hand), side))


@pytest.mark.parametrize("side", SIDES)
def test_gamma_jit_vmap_and_gradient(side):
    rng = np.random.default_rng(400 + SIDES.index(side))
    frames = 6
    bodies = _random_rotmats(rng, frames * 22).reshape(frames, 22, 3, 3)
    hands = _random_rotmats(rng, frames)
    for fn in (wrist_global_to_local, wrist_local_to_global):
        batched = jax.jit(jax.vmap(lambda b, h: fn(b, h, side)))(bodies, hands)
        loop = jnp.stack([fn(bodies[i], hands[i], side) for i in range(frames)])
        assert batched.shape == (frames, 3, 3)
        assert _max_err(batched, loop) < MATRIX_TOL

    weight = jnp.asarray(rng.standard_normal((3, 3)))
    scalar = lambda b, h: jnp.sum(weight * wrist_global_to_local(b, h, side))  # noqa: E731
    g_body, g_hand = jax.grad(scalar, argnums=(0, 1))(bodies[0], hands[0])
    assert g_body.shape == (22, 3, 3) and g_hand.shape == (3, 3)
    assert bool(jnp.all(jnp.isfinite(g_body))) and bool(jnp.all(jnp.isfinite(g_hand)))
    # d/dH sum(W * P^T H) = P W, with P the parent's global rotation.
    parent = wrist_local_to_global(bodies[0], jnp.eye(3, dtype=jnp.float64), side)
    assert _max_err(g_hand, parent @ weight) < MATRIX_TOL
    chain = set(skeleton.kinematic_chain(WRIST[side])[:-1])
    off_chain = [j for j in range(22) if j not in chain]
    assert float(jnp.abs(g_body[np.asarray(off_chain)]).max()) == 0.0
    assert all(float(jnp.abs(g_body[j]).max()) > 0.0 for j in chain)


def test_gamma_rejects_bad_side_and_shapes():
    body = jnp.broadcast_to(jnp.eye(3), (22, 3, 3))
    rot = jnp.eye(3)
    for fn in (wrist_global_to_local, wrist_local_to_global):
        for side in ("both", "Left", ""):
            with pytest.raises(ValueError, match="side"):
                fn(body, rot, side)
        for bad_body, bad_rot in ((body[:21], rot), (body[None], rot), (body, rot[None]),
                                  (body, jnp.zeros(3)), (body.reshape(22, 9), rot)):
            with pytest.raises(ValueError):
                fn(bad_body, bad_rot, "right")


# ----------------------------------------------------------------------------------------------
# 2. copy-and-paste


def _random_body(rng, num_betas=10) -> BodyPrediction:
    return BodyPrediction(rotmats=_random_rotmats(rng, 24), betas=jnp.asarray(rng.normal(size=num_betas)),
                          camera=jnp.asarray([rng.uniform(0.5, 1.5), *rng.normal(scale=0.1, size=2)]))


def _random_hand(rng, betas) -> HandPrediction:
    params = HandParams(global_orient=jnp.asarray(rng.uniform(-1.5, 1.5, 3)),
                        hand_pose=jnp.asarray(rng.uniform(-0.6, 0.6, (15, 3))),
                        betas=jnp.asarray(betas))
    return HandPrediction(camera=jnp.asarray([rng.uniform(4, 6), *rng.normal(scale=0.1, size=2)]), params=params)


@pytest.fixture(scope="module")
def pasted(embedded):
    """One body, two hands (sharing the body's betas), pasted with both hands present."""
    rng = np.random.default_rng(500)
    body = _random_body(rng, embedded.num_betas)
    left, right = _random_hand(rng, body.betas), _random_hand(rng, body.betas)
    whole = copy_and_paste(embedded, body, left, right, jnp.asarray([True, True]))
    return body, left, right, whole, fmocap_jax.smplx_forward(embedded, whole.params)


def test_copy_and_paste_eq7(embedded, pasted):
    body, left, right, whole, out = pasted
    body_aa = _mat_to_aa(body.rotmats[:22])
    p = whole.params
    assert _max_err(p.global_orient, body_aa[0]) < MATRIX_TOL
    np.testing.assert_array_equal(p.betas, body.betas)
    np.testing.assert_array_equal(whole.camera, body.camera)
    np.testing.assert_array_equal(whole.hands_used, [True, True])
    keep = [r for r in range(21) if r not in (skeleton.LEFT_WRIST - 1, skeleton.RIGHT_WRIST - 1)]
    assert _max_err(p.body_pose[np.asarray(keep)], body_aa[1:][np.asarray(keep)]) < MATRIX_TOL
    np.testing.assert_array_equal(p.left_hand_pose, left.params.hand_pose)
    np.testing.assert_array_equal(p.right_hand_pose, right.params.hand_pose)
    for field in (p.jaw_pose, p.leye_pose, p.reye_pose, p.expression):
        np.testing.assert_array_equal(field, 0.0)
    # Wrists: forward kinematics gives each hand module's global orientation (eq. 8).
    for side, hand in (("left", left), ("right", right)):
        target = axis_angle_to_matrix(hand.params.global_orient)
        err = _max_err(out.joint_rotmats[WRIST[side]], target)
        assert err < FK_TOL, (side, err)
        # ... and the wrist differs from the body module's (the test is not vacuous).
        assert _max_err(p.body_pose[WRIST[side] - 1], body_aa[WRIST[side]]) > 1e-3
    # The body's other joints keep their global rotations (FK of the body module's own pose).
    for j in (0, 9, 16, 17, 18, 19):
        chain = skeleton.kinematic_chain(j)
        expected = body.rotmats[chain[0]]
        for k in chain[1:]:
            expected = expected @ body.rotmats[k]
        assert _max_err(out.joint_rotmats[j], expected) < FK_TOL


@pytest.mark.parametrize("side", SIDES)
def test_pasted_hand_joints_match_hand_module(embedded, pasted, side):
    """The whole body's 21 hand joints relative to index1 equal the hand module's hand joints.

    Both use the same betas (the hands carry the body's), so the scale is the same and only the
    translation (the hand module's index1 origin) separates them. The embedded model has no pose
    correctives and skins its fingertip vertices to the distal finger joints only, so the tips match
    exactly too (where the fingertips feel the body's pose correctives, or are skinned to the forearm,
    only the 16 skeleton joints would be expected to match).
    """
    body, left, right, whole, out = pasted
    hand = {"left": left, "right": right}[side]
    ids = skeleton.LEFT_HAND_OPENPOSE_JOINTS if side == "left" else skeleton.RIGHT_HAND_OPENPOSE_JOINTS
    whole_hand = out.joints[np.asarray(ids)] - out.joints[skeleton.HAND_ORIGIN_JOINT[side]][None, :]
    module = hand_joints(embedded, make_hand_model(embedded, side), hand.params)
    assert module.shape == (21, 3)
    err = _max_err(whole_hand, module)
    assert err < FK_TOL, err
    assert float(jnp.abs(module).max()) > 0.02  # a real hand, not all zeros


@pytest.mark.parametrize("present", [(False, True), (True, False), (False, False)])
def test_copy_and_paste_missing_hand(embedded, present):
    rng = np.random.default_rng(700)
    body = _random_body(rng, embedded.num_betas)
    left, right = _random_hand(rng, body.betas), _random_hand(rng, body.betas)
    whole = copy_and_paste(embedded, body, left, right, jnp.asarray(present))
    np.testing.assert_array_equal(whole.hands_used, present)
    body_aa = _mat_to_aa(body.rotmats[:22])
    out = fmocap_jax.smplx_forward(embedded, whole.params)
    for side, hand, used in (("left", left, present[0]), ("right", right, present[1])):
        wrist = whole.params.body_pose[WRIST[side] - 1]
        fingers = getattr(whole.params, HAND_POSE_FIELD[side])
        if used:
            assert _max_err(out.joint_rotmats[WRIST[side]], axis_angle_to_matrix(hand.params.global_orient)) < FK_TOL
            np.testing.assert_array_equal(fingers, hand.params.hand_pose)
        else:
            assert _max_err(wrist, body_aa[WRIST[side]]) < MATRIX_TOL
            np.testing.assert_array_equal(fingers, 0.0)


def test_copy_and_paste_without_wrist_conversion(embedded):
    rng = np.random.default_rng(800)
    body = _random_body(rng, embedded.num_betas)
    left, right = _random_hand(rng, body.betas), _random_hand(rng, body.betas)
    whole = copy_and_paste(embedded, body, left, right, jnp.asarray([True, True]), convert_wrists=False)
    body_aa = _mat_to_aa(body.rotmats[:22])
    assert _max_err(whole.params.body_pose, body_aa[1:]) < MATRIX_TOL  # both body wrists kept
    np.testing.assert_array_equal(whole.params.left_hand_pose, left.params.hand_pose)
    np.testing.assert_array_equal(whole.params.right_hand_pose, right.params.hand_pose)
    np.testing.assert_array_equal(whole.hands_used, [True, True])


def test_copy_and_paste_rejects_bad_hands_present(embedded, pasted):
    body, left, right, _, _ = pasted
    with pytest.raises(ValueError, match="hands_present"):
        copy_and_paste(embedded, body, left, right, jnp.asarray([True, True, False]))


def test_copy_and_paste_vmap_equals_loop(embedded):
    rng = np.random.default_rng(900)
    frames = 4
    bodies = [_random_body(rng, embedded.num_betas) for _ in range(frames)]
    lefts = [_random_hand(rng, b.betas) for b in bodies]
    rights = [_random_hand(rng, b.betas) for b in bodies]
    present = jnp.asarray([[True, True], [False, True], [True, False], [False, False]])
    stack = lambda items: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *items)  # noqa: E731
    batched = jax.vmap(copy_and_paste, in_axes=(None, 0, 0, 0, 0))(
        embedded, stack(bodies), stack(lefts), stack(rights), present)
    loop = stack([copy_and_paste(embedded, bodies[i], lefts[i], rights[i], present[i]) for i in range(frames)])
    for got, want in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(loop)):
        assert got.shape == want.shape
        if got.dtype == bool:
            np.testing.assert_array_equal(got, want)
        else:
            assert _max_err(got, want) < MATRIX_TOL


# ----------------------------------------------------------------------------------------------
# 3. Keypoint sets


@pytest.mark.parametrize("kps, size, body", [(OPENPOSE_BODY25_HANDS, 67, 25), (MEDIAPIPE_HOLISTIC, 75, 33)])
def test_keypoint_set_tables(kps, size, body):
    assert kps.num_keypoints == size == len(kps.keypoint_names) == len(set(kps.keypoint_names))
    assert keypoint_set(kps.name) is kps
    mapped = [j for j in kps.joint_ids if j is not None]
    assert all(0 <= j < skeleton.NUM_JOINTS + len(skeleton.VERTEX_JOINT_IDS) for j in mapped)
    assert max(mapped) < 76
    assert tuple(kps.joint_ids[body:body + 21]) == skeleton.LEFT_HAND_OPENPOSE_JOINTS
    assert tuple(kps.joint_ids[body + 21:body + 42]) == skeleton.RIGHT_HAND_OPENPOSE_JOINTS
    np.testing.assert_array_equal(kps.part_mask("body"), np.arange(size) < body)
    np.testing.assert_array_equal(kps.part_mask("left_hand"), (np.arange(size) >= body) & (np.arange(size) < body + 21))
    np.testing.assert_array_equal(kps.part_mask("right_hand"), np.arange(size) >= body + 21)
    assert sum(kps.part_mask(p).sum() for p in KEYPOINT_PARTS) == size
    weights = kps.weight_array
    unmapped = np.array([j is None for j in kps.joint_ids])
    np.testing.assert_array_equal(weights[unmapped], 0.0)
    assert np.all(weights[~unmapped] > 0.0) and np.all(weights <= 1.0)
    np.testing.assert_array_equal(kps.model_joint_ids[unmapped], 0)
    np.testing.assert_array_equal(kps.model_joint_ids[~unmapped], mapped)


def test_keypoint_spot_checks():
    assert OPENPOSE_BODY25_HANDS.keypoint_names[:25] == (
        "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
        "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
        "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")  # BODY_25's JSON order
    assert OPENPOSE_BODY25_HANDS.keypoint_names.index("RWrist") == 4
    assert MEDIAPIPE_HOLISTIC.keypoint_names.index("left_wrist") == 15  # MediaPipe pose landmark 15
    assert MEDIAPIPE_HOLISTIC.keypoint_names.index("right_foot_index") == 32
    op = dict(zip(OPENPOSE_BODY25_HANDS.keypoint_names, OPENPOSE_BODY25_HANDS.joint_ids))
    assert op["RWrist"] == 21 == skeleton.JOINT_NAMES.index("right_wrist")
    assert op["LWrist"] == 20
    assert op["LBigToe"] == 55 + 5 == 60
    assert op["Nose"] == 55 and op["Neck"] == 12 and op["MidHip"] == 0
    assert op["hand_right_wrist"] == 21 and op["hand_left_wrist"] == 20
    assert op["hand_right_thumb4"] == 71 and op["hand_left_pinky4"] == 70
    assert op["hand_right_index1"] == skeleton.HAND_ORIGIN_JOINT["right"]
    assert None not in OPENPOSE_BODY25_HANDS.joint_ids
    mp = dict(zip(MEDIAPIPE_HOLISTIC.keypoint_names, MEDIAPIPE_HOLISTIC.joint_ids))
    assert mp["left_wrist"] == 20 and mp["right_wrist"] == 21
    assert mp["left_heel"] == 55 + 7 and mp["right_foot_index"] == 55 + 8
    unmapped = [n for n, j in mp.items() if j is None]
    assert sorted(unmapped) == sorted(["left_eye_inner", "left_eye_outer", "right_eye_inner",
                                       "right_eye_outer", "mouth_left", "mouth_right"])
    mp_w = dict(zip(MEDIAPIPE_HOLISTIC.keypoint_names, MEDIAPIPE_HOLISTIC.weights))
    assert all(mp_w[n] == 0.0 for n in unmapped)


def test_keypoint_set_unknown_name():
    with pytest.raises(ValueError, match="nope"):
        keypoint_set("nope")


# ----------------------------------------------------------------------------------------------
# 4. Kinematics


# Every supported id (55 skeleton + 21 vertex joints) in a scrambled order, plus repeats.
IDS = tuple(int(j) for j in np.random.default_rng(0).permutation(76)) + (60, 0, 75, 21, 60)


@functools.partial(jax.jit, static_argnames="with_plain_autodiff")
def _kinematics(model, params, t_pose, t_coeffs, weight, with_plain_autodiff):
    """Everything the kinematics tests compare, in one compiled function per model (compiling is what
    these tests spend their time on, and one fused compile costs about half of the separate ones).

    `jax.jacfwd(keypoints_3d)` is `vmap` of keypoints_3d's `jax.jvp` over the basis tangents, so
    `J t` is its jvp along t and `w^T J` its vjp. `with_plain_autodiff` adds `jax.grad` of the plain
    `keypoints_3d` (reverse mode, a different code path; ~5 s more compile time).
    """
    pose, coeffs = full_pose(model, params), shape_coefficients(params)
    plain = lambda p, c: keypoints_3d(model, p, c, IDS)  # noqa: E731
    fit = lambda p, c: fitting_keypoints(model, p, c, IDS)  # noqa: E731
    scalar = lambda fn: lambda p, c: jnp.sum(weight * fn(p, c))  # noqa: E731
    out = {
        "reference": fmocap_jax.smplx_joints(model, params)[np.asarray(IDS)],
        "points": plain(pose, coeffs),
        "closed_form": _closed_form_jacobian(model, pose, coeffs),
        "jacfwd": jax.jacfwd(plain, argnums=(0, 1))(pose, coeffs),
        "wrists_jacfwd": jax.jacfwd(lambda p: _world_rotations(model, p, coeffs))(pose),
        "fit_jvp": jax.jvp(fit, (pose, coeffs), (t_pose, t_coeffs)),
        "fit_grad": jax.grad(scalar(fit), argnums=(0, 1))(pose, coeffs),
    }
    if with_plain_autodiff:
        out["plain_grad"] = jax.grad(scalar(plain), argnums=(0, 1))(pose, coeffs)
    return out


ROTATION_JOINTS = (20, 21, 0, 54)


def _world_rotations(model, pose, coeffs):
    return keypoints_jvp(model, pose, coeffs, (0,), jnp.zeros((55, 3, 0), pose.dtype),
                         jnp.zeros((coeffs.shape[0], 0), pose.dtype), ROTATION_JOINTS).rotations


def _closed_form_jacobian(model, pose, coeffs):
    """keypoints_jvp along the identity tangents: (points, d_pose (K, 3, 55, 3), d_coeffs (K, 3, S),
    the rotation joints' world rotations and d rotations / d pose (R, 3, 3, 55, 3))."""
    s = coeffs.shape[0]
    eye = jnp.eye(165 + s, dtype=pose.dtype)
    out = keypoints_jvp(model, pose, coeffs, IDS, eye[:165].reshape(55, 3, -1), eye[165:], ROTATION_JOINTS)
    d_pose = out.d_points[..., :165].reshape(len(IDS), 3, 55, 3)
    spin = jax.vmap(jax.vmap(skew, in_axes=-1, out_axes=-1))(out.angular_velocity[..., :165])  # (R, 3, 3, 165)
    d_rot = jnp.einsum("rxyn,ryz->rxzn", spin, out.rotations).reshape(len(ROTATION_JOINTS), 3, 3, 55, 3)
    return out.points, d_pose, out.d_points[..., 165:], out.rotations, d_rot


def _random_params(model, rng, scale=0.4) -> SmplxParams:
    z = SmplxParams.zeros(model, dtype=jnp.float64)
    r = lambda *shape: jnp.asarray(rng.normal(scale=scale, size=shape))  # noqa: E731
    return z._replace(global_orient=r(3), body_pose=r(21, 3), jaw_pose=r(3), leye_pose=r(3), reye_pose=r(3),
                      left_hand_pose=r(15, 3), right_hand_pose=r(15, 3),
                      betas=jnp.asarray(rng.normal(size=model.num_betas)),
                      expression=jnp.asarray(rng.normal(size=model.num_expression)))


@pytest.fixture(scope="module", params=["random_full", "embedded"])
def kinematics(request):
    """(model, random-pose results, zero-pose results) of `_kinematics`: one compile per model."""
    model = request.getfixturevalue(request.param)
    rng = np.random.default_rng(1000)
    num_coeffs = model.num_betas + model.num_expression
    tangents = (jnp.asarray(rng.normal(size=(55, 3))), jnp.asarray(rng.normal(size=num_coeffs)),
                jnp.asarray(rng.normal(size=(len(IDS), 3))))
    plain = request.param == "random_full"  # the model with pose correctives gets jax.grad too
    random_pose = _kinematics(model, _random_params(model, rng), *tangents, with_plain_autodiff=plain)
    # The zero pose with the mean hand subtracted: every one of the 55 rotation vectors is exactly 0.
    zero = SmplxParams.zeros(model, dtype=jnp.float64)
    zero = zero._replace(left_hand_pose=-model.left_hand_mean, right_hand_pose=-model.right_hand_mean)
    assert float(jnp.abs(full_pose(model, zero)).max()) == 0.0
    zero_pose = _kinematics(model, zero, *tangents, with_plain_autodiff=plain)
    return model, tangents, random_pose, zero_pose


def test_keypoints_3d_equals_smplx_joints(kinematics):
    _, _, out, zero = kinematics
    assert out["points"].shape == (len(IDS), 3)
    for o in (out, zero):
        assert _max_err(o["points"], o["reference"]) < KIN_TOL
        assert _max_err(o["closed_form"][0], o["reference"]) < KIN_TOL


def test_closed_form_jacobian_equals_jacfwd(kinematics):
    model, _, out, _ = kinematics
    _, d_pose, d_coeffs, _, d_rot = out["closed_form"]
    assert d_rot.shape == out["wrists_jacfwd"].shape == (len(ROTATION_JOINTS), 3, 3, 55, 3)
    assert _max_err(d_rot, out["wrists_jacfwd"]) < KIN_TOL
    assert float(jnp.abs(d_rot).max()) > 0.1
    auto_pose, auto_coeffs = out["jacfwd"]
    num_coeffs = model.num_betas + model.num_expression
    assert d_pose.shape == auto_pose.shape == (len(IDS), 3, 55, 3)
    assert d_coeffs.shape == auto_coeffs.shape == (len(IDS), 3, num_coeffs)
    err_pose, err_coeffs = _max_err(d_pose, auto_pose), _max_err(d_coeffs, auto_coeffs)
    assert err_pose < KIN_TOL and err_coeffs < KIN_TOL, (err_pose, err_coeffs)
    assert float(jnp.abs(auto_pose).max()) > 0.1 and float(jnp.abs(auto_coeffs).max()) > 1e-3


def test_jacobian_finite_and_exact_at_zero_pose(kinematics):
    _, _, _, zero = kinematics
    for a in jax.tree_util.tree_leaves(zero):
        assert bool(jnp.all(jnp.isfinite(a)))
    _, d_pose, d_coeffs, _, d_rot = zero["closed_form"]
    auto_pose, auto_coeffs = zero["jacfwd"]
    assert _max_err(d_pose, auto_pose) < KIN_TOL and _max_err(d_coeffs, auto_coeffs) < KIN_TOL
    assert _max_err(d_rot, zero["wrists_jacfwd"]) < KIN_TOL


def test_fitting_keypoints_jvp_and_grad_match_keypoints_3d(kinematics):
    """The custom_jvp's forward and reverse derivatives equal keypoints_3d's autodiff ones."""
    _, (t_pose, t_coeffs, weight), out, zero = kinematics
    for o in (out, zero):
        auto_pose, auto_coeffs = o["jacfwd"]
        p_fit, t_fit = o["fit_jvp"]
        assert _max_err(p_fit, o["points"]) < KIN_TOL
        # jacfwd is keypoints_3d's jvp on the basis tangents: J t and J^T w are its jvp and vjp.
        j_t = np.einsum("kxjc,jc->kx", auto_pose, t_pose) + np.einsum("kxs,s->kx", auto_coeffs, t_coeffs)
        w_j = (np.einsum("kx,kxjc->jc", weight, auto_pose), np.einsum("kx,kxs->s", weight, auto_coeffs))
        assert _max_err(t_fit, j_t) < KIN_TOL
        for g_fit, g_ref in zip(o["fit_grad"], w_j):
            assert _max_err(g_fit, g_ref) < KIN_TOL
        if "plain_grad" in o:  # reverse-mode jax.grad of keypoints_3d itself
            for g_fit, g_plain in zip(o["fit_grad"], o["plain_grad"]):
                assert _max_err(g_fit, g_plain) < KIN_TOL
    assert float(jnp.abs(out["fit_grad"][0]).max()) > 0.0 and float(jnp.abs(out["fit_jvp"][1]).max()) > 0.0


def _closed_form_jacobian_of(ids):
    return lambda model, pose, coeffs, _: keypoints_jvp(model, pose, coeffs, ids, pose[..., None], coeffs[:, None])


def test_kinematics_rejects_unsupported_ids(embedded):
    pose = jnp.zeros((55, 3), jnp.float64)
    coeffs = jnp.zeros(embedded.num_betas + embedded.num_expression, jnp.float64)
    for bad in ((76,), (0, 100), (126,), (-1,)):
        for fn in (keypoints_3d, fitting_keypoints, _closed_form_jacobian_of(bad)):
            with pytest.raises(ValueError, match="0..75"):
                fn(embedded, pose, coeffs, bad)


@pytest.mark.parametrize("config", [FitConfig(), FitConfig(hand_pose_dims=0, robust=False, joint_limits=False,
                                                            hand_orient=False, fit_shape=False)],
                         ids=["default", "every-term-off"])
def test_fit_residual_jacobian_equals_autodiff(embedded, config):
    """The LM's closed-form residual Jacobian (and the custom JVP built on it) equal plain autodiff.

    (The keypoints' own Jacobian, pose correctives included, is tested on `random_full` above.)"""
    from jax.flatten_util import ravel_pytree

    from fmocap_jax.integration import optimize

    model = embedded
    clip = synthetic_clip(model, jax.random.PRNGKey(5), 2, dtype=jnp.float64)
    frame = jax.tree.map(lambda x: x[1], clip)
    prior = copy_and_paste(model, frame.body, frame.left_hand, frame.right_hand, frame.hands_present)
    init = copy_and_paste(model, frame.body, frame.left_hand, frame.right_hand, frame.hands_present,
                          convert_wrists=False)
    dims = config.hand_pose_dims
    bases = jnp.stack([optimize._hand_basis(model, s, dims, jnp.float64) for s in ("left", "right")])
    problem = optimize._Problem(model, config.weights, init, prior, frame.observation, bases.reshape(2, dims, 45),
                                optimize.wrist_global_rotmats(prior.params))
    rng = np.random.default_rng(0)
    y = optimize.FitVariables(init.params.global_orient + 0.1, init.params.body_pose + 0.1,
                              jnp.asarray(rng.normal(size=dims)), jnp.asarray(rng.normal(size=dims)),
                              init.params.betas + 0.3, init.camera)
    z, unravel = ravel_pytree(y)
    plain = lambda z, p: optimize._stack_terms(optimize._residual_terms(unravel(z), p, config))  # noqa: E731
    fn = optimize._residual_function(config, unravel)

    @jax.jit
    def compare(z, problem):
        r, jac = optimize._residuals_and_jacobian(unravel(z), problem, config)
        t_w = jax.tree.map(jnp.ones_like, problem.weights)  # a tangent on every weight at once
        along = lambda f: jax.jvp(lambda w: f(z, problem._replace(weights=w)), (problem.weights,), (t_w,))[1]  # noqa: E731
        return (r, jac, plain(z, problem), jax.jacfwd(plain)(z, problem), jax.jacfwd(fn)(z, problem),
                along(fn), along(plain))

    r, jac, r_ref, jac_ref, jac_fn, dw_fn, dw_ref = compare(z, problem)
    scale = float(jnp.abs(jac_ref).max())
    assert jac.shape == jac_ref.shape == (r.shape[0], z.shape[0])
    assert _max_err(r, r_ref) < 1e-12 * max(1.0, float(jnp.abs(r_ref).max()))
    assert _max_err(jac, jac_ref) < 1e-12 * scale and _max_err(jac_fn, jac_ref) < 1e-12 * scale
    assert _max_err(dw_fn, dw_ref) < 1e-12 * max(1.0, float(jnp.abs(dw_ref).max()))
    assert scale > 1.0 and float(jnp.abs(dw_ref).max()) > 0.0
