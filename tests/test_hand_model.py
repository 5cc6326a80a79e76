"""The hand submodel H (paper eq. 3-4): agreement with the whole body, mirroring, the 61-vector, subsets.

Two models are used:
- a random full-size model built here (random skeleton, vertices clustered around the joints,
  weights on each vertex's joint and its parent, random shape and pose correctives): it checks the
  hand against the whole body and the nearest-joint rule;
- the embedded synthetic model (built left-right symmetric, zero pose correctives): it checks the
  mirror relation FrankMocap's left-hand un-flip relies on.
"""

from __future__ import annotations

import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import SmplxParams, build_smplx_model, smplx_forward
from fmocap_jax.geometry.camera import mirror_camera
from fmocap_jax.errors import ModelFileError, UnsafePickleError
from fmocap_jax.body.hand_model import (
    HAND_VECTOR_SIZE,
    HandParams,
    hand_forward,
    hand_joints,
    hand_params_from_vector,
    hand_params_to_vector,
    hand_skeleton_joints,
    hand_to_smplx_params,
    hand_vertex_ids_by_nearest_joint,
    load_hand_info,
    make_hand_model,
    mean_hand_mirror_error,
    mirror_hand_params,
    mirror_points,
)

NUM_VERTICES = 10475
MIRROR_ATOL = 1e-5
"""Metres. The embedded model is built left-right symmetric vertex for vertex (mesh, skinning, shape
directions, mean hands), so at most float32 rounding could separate the two hands; the measured error
is printed by `test_left_hand_mirrors_right_hand` (run with -s)."""

FINGERTIP_VERTICES = skeleton.VERTEX_JOINT_IDS[11:]
"""Left thumb, index, middle, ring, pinky tips, then the right ones (`skeleton.VERTEX_JOINT_NAMES`)."""
FINGERTIP_OWNERS = [skeleton.JOINT_NAMES.index(f"{side}_{finger}3")
                    for side in ("left", "right") for finger in ("thumb", "index", "middle", "ring", "pinky")]


def _random_smplx_arrays(seed: int, pose_correctives: bool) -> dict[str, np.ndarray]:
    """A random full-size SMPL-X file's arrays with enough structure for the hand tests.

    Rest joints follow the real tree with random bones (normal, 10 cm per axis; 2 cm in the hands);
    each vertex belongs to one joint and lies within ~1 cm of it; the joint regressor averages a joint's
    own vertices; skinning weights are 0.7 on the vertex's joint and 0.3 on its parent (so vertices
    of the wrist also move with the elbow); faces join vertices of the same joint. The fingertip
    vertex joints belong to the distal finger joints.
    """
    rng = np.random.default_rng(seed)
    parents = np.asarray(skeleton.PARENTS)
    joints = np.zeros((skeleton.NUM_JOINTS, 3))
    for j in range(1, skeleton.NUM_JOINTS):
        bone = 0.02 if j >= 25 else 0.1
        joints[j] = joints[parents[j]] + rng.normal(scale=bone, size=3)
    owner = rng.permutation(np.arange(NUM_VERTICES) % skeleton.NUM_JOINTS)
    owner[list(FINGERTIP_VERTICES)] = FINGERTIP_OWNERS  # the tips belong to the distal finger joints
    vertices = joints[owner] + rng.normal(scale=0.004, size=(NUM_VERTICES, 3))
    regressor = (owner[None, :] == np.arange(skeleton.NUM_JOINTS)[:, None]).astype(np.float64)
    regressor /= regressor.sum(axis=1, keepdims=True)
    weights = np.zeros((NUM_VERTICES, skeleton.NUM_JOINTS))
    weights[np.arange(NUM_VERTICES), owner] = 0.7
    weights[np.arange(NUM_VERTICES), np.maximum(parents[owner], 0)] += 0.3
    faces = np.concatenate([
        rng.choice(np.flatnonzero(owner == j), size=(60, 3), replace=False)
        for j in range(skeleton.NUM_JOINTS) for _ in range(6)
    ])
    posedirs = rng.normal(scale=1e-3 if pose_correctives else 0.0, size=(NUM_VERTICES, 3, skeleton.NUM_POSE_BASIS))
    bary = rng.uniform(size=(51, 3))
    return {
        "v_template": vertices,
        "f": faces,
        "shapedirs": rng.normal(scale=0.003, size=(NUM_VERTICES, 3, 20)),
        "posedirs": posedirs,
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": np.stack([parents, np.arange(skeleton.NUM_JOINTS)]),
        "hands_componentsl": np.linalg.qr(rng.normal(size=(45, 45)))[0],
        "hands_componentsr": np.linalg.qr(rng.normal(size=(45, 45)))[0],
        "hands_meanl": rng.normal(scale=0.2, size=45),
        "hands_meanr": rng.normal(scale=0.2, size=45),
        "lmk_faces_idx": rng.integers(0, len(faces), size=51),
        "lmk_bary_coords": bary / bary.sum(axis=1, keepdims=True),
    }


@pytest.fixture(scope="module")
def random_model():
    """Random model without pose correctives: hand vertices equal the body's up to translation."""
    return build_smplx_model(_random_smplx_arrays(0, pose_correctives=False), dtype=jnp.float64)


@pytest.fixture(scope="module")
def random_model_with_correctives():
    return build_smplx_model(_random_smplx_arrays(1, pose_correctives=True), dtype=jnp.float64)


@pytest.fixture(scope="module")
def embedded_model():
    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.body.synthetic import default_model_path

    return load_smplx(default_model_path())


def _random_hand_params(rng, num_betas: int, max_angle: float = 1.0) -> HandParams:
    return HandParams(
        global_orient=jnp.asarray(rng.uniform(-max_angle, max_angle, 3)),
        hand_pose=jnp.asarray(rng.uniform(-max_angle, max_angle, (15, 3))),
        betas=jnp.asarray(rng.normal(size=num_betas)),
    )


def _whole_body_with_hand(model, side: str, hand: HandParams, rng) -> SmplxParams:
    """A randomly posed body whose `side` wrist has global rotation phi_h and fingers theta_h.

    The wrist's local rotation is (R_chain)^T R_hand, R_chain the product of its ancestors' local
    rotations from the root (`skeleton.kinematic_chain`), as copy-and-paste integration computes it.
    """
    wrist = skeleton.RIGHT_WRIST if side == "right" else skeleton.LEFT_WRIST
    params = SmplxParams.zeros(model, dtype=jnp.float64)._replace(
        global_orient=jnp.asarray(rng.uniform(-1, 1, 3)),
        body_pose=jnp.asarray(rng.uniform(-0.8, 0.8, (21, 3))),
        left_hand_pose=jnp.asarray(rng.uniform(-0.8, 0.8, (15, 3))),
        right_hand_pose=jnp.asarray(rng.uniform(-0.8, 0.8, (15, 3))),
        betas=hand.betas,
    )
    full = np.concatenate([np.array(params.global_orient)[None], np.array(params.body_pose)])
    chain = np.eye(3)
    for joint in skeleton.kinematic_chain(wrist)[:-1]:
        chain = chain @ Rotation.from_rotvec(full[joint]).as_matrix()
    local = chain.T @ Rotation.from_rotvec(np.array(hand.global_orient)).as_matrix()
    body_pose = params.body_pose.at[wrist - 1].set(Rotation.from_matrix(local).as_rotvec())
    pose_field = "right_hand_pose" if side == "right" else "left_hand_pose"
    return params._replace(body_pose=body_pose, **{pose_field: hand.hand_pose})


def _hand_weighted_vertices(model, hand_model) -> np.ndarray:
    """Positions (in the hand subset) of the vertices skinned by the hand's own 16 joints only."""
    weights = np.asarray(model.lbs_weights)[np.asarray(hand_model.vertex_ids)]
    others = np.setdiff1d(np.arange(skeleton.NUM_JOINTS), hand_skeleton_joints(hand_model.side))
    return np.flatnonzero(np.abs(weights[:, others]).sum(axis=1) == 0)


# ----------------------------------------------------------------------------------------------
# Agreement with the whole body


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [0, 1])
def test_hand_equals_whole_body_hand_up_to_translation(random_model, side, seed):
    model = random_model
    rng = np.random.default_rng(seed)
    hand_model = make_hand_model(model, side)
    hand = _random_hand_params(rng, model.num_betas)
    body = smplx_forward(model, _whole_body_with_hand(model, side, hand, rng))
    out = hand_forward(model, hand_model, hand)

    body_joints = np.asarray(body.joints)[list(hand_model.openpose_joint_ids)]
    offset = body_joints - np.asarray(out.joints)
    np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), atol=1e-9)
    # The translation is the body's index1 joint (FrankMocap's origin).
    np.testing.assert_allclose(offset[0], np.asarray(body.joints)[hand_model.origin_joint], atol=1e-9)
    # The bones must be long enough for the comparison to mean something.
    assert np.linalg.norm(np.asarray(out.joints) - np.asarray(out.joints)[0], axis=1).max() > 0.02

    # Vertices skinned only by the hand's joints move rigidly with it; the wrist's vertices that
    # also follow the elbow (still at rest in the hand model) do not.
    rigid = _hand_weighted_vertices(model, hand_model)
    assert 100 < len(rigid) < len(hand_model.vertex_ids)
    body_vertices = np.asarray(body.vertices)[np.asarray(hand_model.vertex_ids)]
    np.testing.assert_allclose(body_vertices[rigid] - offset[0], np.asarray(out.vertices)[rigid], atol=1e-9)
    follows_elbow = np.setdiff1d(np.arange(len(hand_model.vertex_ids)), rigid)
    assert np.abs(body_vertices[follows_elbow] - offset[0] - np.asarray(out.vertices)[follows_elbow]).max() > 1e-3


@pytest.mark.parametrize("side", ["right", "left"])
def test_with_pose_correctives_skeleton_joints_still_agree(random_model_with_correctives, side):
    """Correctives move vertices (hence the 5 fingertips) but never the 16 skeleton joints."""
    model = random_model_with_correctives
    rng = np.random.default_rng(2)
    hand_model = make_hand_model(model, side)
    hand = _random_hand_params(rng, model.num_betas)
    body = np.asarray(smplx_forward(model, _whole_body_with_hand(model, side, hand, rng)).joints)
    body = body[list(hand_model.openpose_joint_ids)]
    joints = np.asarray(hand_joints(model, hand_model, hand))
    is_tip = np.isin(np.arange(21), [4, 8, 12, 16, 20])
    offset = body - joints
    np.testing.assert_allclose(offset[~is_tip], np.broadcast_to(offset[0], (16, 3)), atol=1e-9)
    tip_difference = np.abs(offset[is_tip] - offset[0]).max()
    assert 1e-5 < tip_difference < 0.05  # the other joints' correctives move the tips a little


def test_hand_is_posed_as_frankmocap_poses_it(random_model):
    """Right hand: joint 21 gets phi_h, fingers go to right_hand_pose; left: joint 20, left_hand_pose."""
    model = random_model
    hand = _random_hand_params(np.random.default_rng(3), model.num_betas)
    right = hand_to_smplx_params(model, make_hand_model(model, "right"), hand)
    left = hand_to_smplx_params(model, make_hand_model(model, "left"), hand)
    expected_body = np.zeros((21, 3))
    expected_body[20] = hand.global_orient
    np.testing.assert_array_equal(right.body_pose, expected_body)
    np.testing.assert_array_equal(right.right_hand_pose, hand.hand_pose)
    np.testing.assert_array_equal(right.left_hand_pose, np.zeros((15, 3)))
    expected_body = np.zeros((21, 3))
    expected_body[19] = hand.global_orient
    np.testing.assert_array_equal(left.body_pose, expected_body)
    np.testing.assert_array_equal(left.left_hand_pose, hand.hand_pose)
    for params in (right, left):
        np.testing.assert_array_equal(params.global_orient, np.zeros(3))
        np.testing.assert_array_equal(params.betas, hand.betas)


def test_hand_joints_equal_hand_forward_joints_and_origin_is_index1(random_model):
    model = random_model
    hand_model = make_hand_model(model, "right")
    hand = _random_hand_params(np.random.default_rng(4), model.num_betas)
    joints = hand_joints(model, hand_model, hand)
    np.testing.assert_allclose(joints, hand_forward(model, hand_model, hand).joints, atol=1e-6)
    # OpenPose order: wrist, thumb1-3, thumb tip, index1 (= the origin) at row 5.
    np.testing.assert_allclose(joints[5], np.zeros(3), atol=1e-12)


def test_jit_and_vmap(random_model):
    model = random_model
    hand_model = make_hand_model(model, "right")
    rng = np.random.default_rng(5)
    singles = [_random_hand_params(rng, model.num_betas) for _ in range(3)]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *singles)
    out = jax.vmap(hand_forward, in_axes=(None, None, 0))(model, hand_model, batch)
    joints = jax.jit(jax.vmap(hand_joints, in_axes=(None, None, 0)))(model, hand_model, batch)
    assert out.vertices.shape == (3, len(hand_model.vertex_ids), 3) and out.joints.shape == (3, 21, 3)
    np.testing.assert_allclose(out.vertices[1], hand_forward(model, hand_model, singles[1]).vertices, atol=1e-9)
    np.testing.assert_allclose(joints, out.joints, atol=1e-9)
    camera, params = jax.jit(jax.vmap(hand_params_from_vector))(jnp.ones((3, HAND_VECTOR_SIZE)))
    assert camera.shape == (3, 3) and params.hand_pose.shape == (3, 15, 3)
    assert jax.jit(jax.vmap(hand_params_to_vector))(camera, params).shape == (3, HAND_VECTOR_SIZE)
    assert jax.jit(jax.vmap(mirror_hand_params))(batch).hand_pose.shape == (3, 15, 3)


def test_wrong_shapes_are_refused(random_model):
    hand_model = make_hand_model(random_model, "right")
    params = _random_hand_params(np.random.default_rng(6), random_model.num_betas)
    with pytest.raises(ValueError, match="jax.vmap"):
        hand_forward(random_model, hand_model, params._replace(betas=jnp.zeros(7)))
    with pytest.raises(ValueError, match="61"):
        hand_params_from_vector(jnp.zeros(60))
    with pytest.raises(ValueError, match="side"):
        make_hand_model(random_model, "middle")


# ----------------------------------------------------------------------------------------------
# The vertex subset


@pytest.mark.parametrize("side", ["right", "left"])
def test_subset_is_the_nearest_joint_rule(random_model, side):
    model = random_model
    ids = hand_vertex_ids_by_nearest_joint(model, side)
    vertices = np.asarray(model.v_template, np.float64)
    rest_joints = np.asarray(model.J_regressor, np.float64) @ vertices
    hand_joint_ids = set(hand_skeleton_joints(side))
    rng = np.random.default_rng(7)
    for v in rng.choice(NUM_VERTICES, size=200, replace=False):
        nearest = int(np.argmin(np.linalg.norm(rest_joints - vertices[v], axis=1)))
        assert (nearest in hand_joint_ids) == (v in ids), v
    # About 16/55 of the vertices belong to one hand's joints here.
    assert abs(len(ids) - 16 / 55 * NUM_VERTICES) < 0.05 * NUM_VERTICES


@pytest.mark.parametrize("side", ["right", "left"])
def test_faces_are_the_body_faces_inside_the_subset(random_model, side):
    model = random_model
    hand_model = make_hand_model(model, side)
    ids = np.asarray(hand_model.vertex_ids)
    faces = np.asarray(hand_model.faces)
    assert faces.min() >= 0 and faces.max() < len(ids)
    body_faces = np.asarray(model.faces)
    inside = np.isin(body_faces, ids).all(axis=1)
    np.testing.assert_array_equal(ids[faces], body_faces[inside])
    assert len(faces) > 0


def _write_hand_info(path, right, left):
    with open(path, "wb") as f:
        pickle.dump({"right_hand_verts_idx": right, "left_hand_verts_idx": left,
                     "right_hand_faces_local": np.zeros((4, 3), np.int64)}, f)


def test_hand_info_file_gives_the_subset(random_model, tmp_path):
    model = random_model
    rng = np.random.default_rng(8)
    right, left = (rng.choice(NUM_VERTICES, size=778, replace=False) for _ in range(2))
    _write_hand_info(tmp_path / "SMPLX_HAND_INFO.pkl", right, left)
    info = load_hand_info(tmp_path / "SMPLX_HAND_INFO.pkl")
    for side, ids in (("right", right), ("left", left)):
        hand_model = make_hand_model(model, side, info)
        np.testing.assert_array_equal(hand_model.vertex_ids, ids)
        body_faces = np.asarray(model.faces)
        np.testing.assert_array_equal(ids[np.asarray(hand_model.faces)], body_faces[np.isin(body_faces, ids).all(1)])


def test_hand_info_errors_are_one_line(random_model, tmp_path):
    missing = tmp_path / "missing.pkl"
    with pytest.raises(ModelFileError, match="missing.pkl"):
        load_hand_info(missing)
    no_left = tmp_path / "no_left.pkl"
    with open(no_left, "wb") as f:
        pickle.dump({"right_hand_verts_idx": np.arange(778)}, f)
    with pytest.raises(ModelFileError, match="left_hand_verts_idx"):
        load_hand_info(no_left)
    floats = tmp_path / "floats.pkl"
    _write_hand_info(floats, np.arange(778) * 1.0, np.arange(778))
    with pytest.raises(ModelFileError, match="right_hand_verts_idx"):
        load_hand_info(floats)
    truncated = tmp_path / "truncated.pkl"
    _write_hand_info(truncated, np.arange(778), np.arange(778))
    truncated.write_bytes(truncated.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="truncated.pkl"):
        load_hand_info(truncated)
    too_large = tmp_path / "too_large.pkl"
    _write_hand_info(too_large, np.arange(778) + NUM_VERTICES, np.arange(778))
    with pytest.raises(ModelFileError, match="vertices"):
        make_hand_model(random_model, "right", load_hand_info(too_large))


class _Hostile:
    def __reduce__(self):
        import os

        return os.system, ("echo pwned",)


def test_hostile_hand_info_is_refused(tmp_path):
    path = tmp_path / "hostile.pkl"
    with open(path, "wb") as f:
        pickle.dump({"right_hand_verts_idx": _Hostile()}, f)
    with pytest.raises(UnsafePickleError):
        load_hand_info(path)


# ----------------------------------------------------------------------------------------------
# The 61-vector


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False, width=32), min_size=HAND_VECTOR_SIZE,
                max_size=HAND_VECTOR_SIZE))
def test_hand_vector_round_trip(values):
    vector = jnp.asarray(values, jnp.float32)
    camera, params = hand_params_from_vector(vector)
    np.testing.assert_array_equal(camera, vector[:3])
    np.testing.assert_array_equal(params.global_orient, vector[3:6])
    np.testing.assert_array_equal(params.hand_pose[1], vector[9:12])  # index2, the 2nd finger joint
    np.testing.assert_array_equal(params.betas, vector[51:])
    np.testing.assert_array_equal(hand_params_to_vector(camera, params), vector)


# ----------------------------------------------------------------------------------------------
# Mirroring (the embedded, symmetric model)


def _other_side(name: str) -> str:
    for prefix, other in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(prefix):
            return other + name[len(prefix):]
    return name


MIRRORED_JOINT = [skeleton.JOINT_NAMES.index(_other_side(name)) for name in skeleton.JOINT_NAMES]
"""For each of the 55 joints, its mirror image across the sagittal plane (itself on the midline)."""


def _mirror_vertex_map(model) -> tuple[np.ndarray, float]:
    """For each vertex, the vertex nearest its mirror image (x -> -x) at rest, and the largest distance."""
    from scipy.spatial import cKDTree

    vertices = np.asarray(model.v_template, np.float64)
    distance, index = cKDTree(vertices).query(vertices * np.array([-1.0, 1.0, 1.0]))
    return index, float(distance.max())


def _canonical_triangles(faces: np.ndarray) -> set[tuple[int, int, int]]:
    """Faces as a set, each rotated (winding kept) to start at its smallest index."""
    return {tuple(np.roll(f, -int(np.argmin(f)))) for f in np.asarray(faces).tolist()}


def test_embedded_model_is_symmetric(embedded_model):
    """The premises of the mirror relation: mirrored mean hands, skeleton, mesh and skinning."""
    model = embedded_model
    assert mean_hand_mirror_error(model) < 1e-7
    assert np.abs(np.asarray(model.posedirs)).max() == 0.0
    joints = np.asarray(model.J_template, np.float64)
    np.testing.assert_allclose(joints[MIRRORED_JOINT] * [[-1.0, 1.0, 1.0]], joints, atol=1e-6)
    mirror_of, distance = _mirror_vertex_map(model)
    assert distance < 1e-6
    np.testing.assert_array_equal(mirror_of[mirror_of], np.arange(model.num_vertices))  # a true pairing
    np.testing.assert_allclose(np.asarray(model.lbs_weights)[mirror_of][:, MIRRORED_JOINT], model.lbs_weights,
                               atol=1e-7)


@pytest.mark.parametrize("side", ["right", "left"])
def test_embedded_hand_subset_is_a_disc(embedded_model, side):
    """The nearest-joint rule cuts the embedded body's hand off at the wrist: one open disc."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    hand_model = make_hand_model(embedded_model, side)
    num_vertices, faces = len(hand_model.vertex_ids), np.asarray(hand_model.faces)
    assert 500 < num_vertices < 2500  # 1295 on the embedded model (FrankMocap's file: 778)
    assert faces.min() == 0 and faces.max() == num_vertices - 1
    np.testing.assert_array_equal(np.unique(faces), np.arange(num_vertices))  # no stray vertex
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique_edges, uses = np.unique(edges, axis=0, return_counts=True)
    graph = coo_matrix((np.ones(len(unique_edges)), tuple(unique_edges.T)), shape=(num_vertices, num_vertices))
    assert connected_components(graph, directed=False)[0] == 1
    assert num_vertices - len(unique_edges) + len(faces) == 1  # Euler characteristic of a disc
    assert uses.max() == 2 and (uses == 1).sum() > 0  # manifold, with a boundary (the wrist cut)


def test_left_hand_mirrors_right_hand(embedded_model):
    """mirror(right hand posed by p) == left hand posed by mirror(p), vertex for vertex.

    This is what FrankMocap's left-hand un-flip relies on: a flipped left-hand crop is regressed as
    a right hand (pose p, camera c, geometry G); the outputs are un-flipped with `cam[1] *= -1`,
    `verts[:, 0] *= -1`, `faces[:, ::-1]` and `pose[1::3] *= -1; pose[2::3] *= -1` (48-d pose, wrist
    included), and the un-flipped pose is fed to SMPL-X's left hand.
    """
    model = embedded_model
    right_model, left_model = make_hand_model(model, "right"), make_hand_model(model, "left")
    mirror_of, _ = _mirror_vertex_map(model)
    np.testing.assert_array_equal(np.sort(mirror_of[np.asarray(right_model.vertex_ids)]), left_model.vertex_ids)
    # Left-hand position of the mirror image of each right-hand vertex.
    left_position = np.searchsorted(np.asarray(left_model.vertex_ids), mirror_of[np.asarray(right_model.vertex_ids)])
    # Mirrored faces are the other hand's faces with the winding reversed (FrankMocap's faces[:, ::-1]).
    assert _canonical_triangles(left_position[np.asarray(right_model.faces)][:, ::-1]) == \
        _canonical_triangles(left_model.faces)

    rng = np.random.default_rng(9)
    joint_errors, vertex_errors = [], []
    for _ in range(4):
        p = _random_hand_params(rng, model.num_betas, max_angle=1.2)
        right = hand_forward(model, right_model, p)
        left = hand_forward(model, left_model, mirror_hand_params(p))
        joint_errors.append(np.abs(mirror_points(right.joints) - left.joints).max())
        vertex_errors.append(np.abs(mirror_points(right.vertices) - left.vertices[left_position]).max())
    print(f"\nleft/right mirror error on the embedded model: joints {max(joint_errors):.1e} m, "
          f"vertices {max(vertex_errors):.1e} m")
    assert max(joint_errors) < MIRROR_ATOL and max(vertex_errors) < MIRROR_ATOL
    # Without mirroring the pose the left hand is far off: the check has teeth.
    unmirrored = hand_forward(model, left_model, p)
    assert np.abs(mirror_points(right.joints) - unmirrored.joints).max() > 1000 * MIRROR_ATOL

    # FrankMocap's un-flip written on the 61-vector is mirror_camera + mirror_hand_params.
    camera = jnp.asarray([5.0, 0.1, -0.2])
    vector = np.array(hand_params_to_vector(camera, p))
    vector[1] *= -1
    vector[3:51][1::3] *= -1
    vector[3:51][2::3] *= -1
    np.testing.assert_array_equal(hand_params_to_vector(mirror_camera(camera), mirror_hand_params(p)), vector)


def test_mean_hand_mirror_error_measures_the_means(random_model):
    # The random model's two means are independent draws: far from mirror images.
    expected = np.abs(np.asarray(random_model.left_hand_mean)
                      - np.asarray(random_model.right_hand_mean) * [[1.0, -1.0, -1.0]]).max()
    assert mean_hand_mirror_error(random_model) == pytest.approx(expected) and expected > 0.1


def test_mirror_hand_params_conjugates_rotations_by_the_reflection():
    rng = np.random.default_rng(10)
    p = _random_hand_params(rng, 10)
    reflection = np.diag([-1.0, 1.0, 1.0])
    mirrored = mirror_hand_params(p)
    originals = Rotation.from_rotvec(np.concatenate([p.global_orient[None], p.hand_pose])).as_matrix()
    images = Rotation.from_rotvec(np.concatenate([mirrored.global_orient[None], mirrored.hand_pose])).as_matrix()
    np.testing.assert_allclose(reflection @ originals @ reflection, images, atol=1e-12)
    np.testing.assert_array_equal(mirrored.betas, p.betas)
    np.testing.assert_array_equal(mirror_hand_params(mirrored).hand_pose, p.hand_pose)
