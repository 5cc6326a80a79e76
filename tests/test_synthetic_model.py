"""The embedded synthetic SMPL-X model (`fmocap_jax.body.synthetic`): file layout, surface, rigging,
keypoints, blend shapes, hand pose space, and that the reference `smplx` package loads and poses it."""

from __future__ import annotations

import numpy as np
import pytest

from fmocap_jax.body import synthetic as sm
from fmocap_jax.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, VERTEX_JOINT_IDS, VERTEX_JOINT_NAMES

J = {name: i for i, name in enumerate(JOINT_NAMES)}
VID = dict(zip(VERTEX_JOINT_NAMES, VERTEX_JOINT_IDS))
MIRROR_JOINT = [J[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")] for n in JOINT_NAMES]
HAND_MIRROR = np.tile([1.0, -1.0, -1.0], 15)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return sm.write_synthetic_smplx(tmp_path_factory.mktemp("synthetic") / "model.npz", seed=0)


@pytest.fixture(scope="module")
def model(model_path) -> dict:
    with np.load(model_path) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def mesh(model):
    import trimesh

    return trimesh.Trimesh(model["v_template"].astype(np.float64), model["f"], process=False)


def _winding_numbers(v: np.ndarray, f: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (~1 inside a closed outward mesh, ~0 outside) of each point."""
    out = []
    for p in points:
        a, b, c = (v[f[:, k]] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + (a * b).sum(1) * lc + (a * c).sum(1) * lb + (b * c).sum(1) * la
        out.append(2 * np.arctan2(det, den).sum() / (4 * np.pi))
    return np.array(out)


def _joints(model) -> np.ndarray:
    return model["J_regressor"].astype(np.float64) @ model["v_template"].astype(np.float64)


# ----------------------------------------------------------------------------------------------
# File layout and determinism


def test_keys_shapes_and_dtypes(model):
    v = len(model["v_template"])
    assert 9929 < v and 10_000 <= v <= 12_500
    expected = {
        "v_template": (v, 3), "f": (len(model["f"]), 3), "kintree_table": (2, 55), "J_regressor": (55, v),
        "weights": (v, 55), "shapedirs": (v, 3, 400), "posedirs": (v, 3, 486),
        "hands_componentsl": (45, 45), "hands_componentsr": (45, 45), "hands_meanl": (45,), "hands_meanr": (45,),
        "lmk_faces_idx": (51,), "lmk_bary_coords": (51, 3), "dynamic_lmk_faces_idx": (79, 17),
        "dynamic_lmk_bary_coords": (79, 17, 3),
    }
    assert set(model) == set(expected)
    for key, shape in expected.items():
        assert model[key].shape == shape, key
        kind = "i" if key in ("f", "kintree_table", "lmk_faces_idx", "dynamic_lmk_faces_idx") else "f"
        assert model[key].dtype.kind == kind, key
    assert model["f"].min() == 0 and model["f"].max() == v - 1
    np.testing.assert_array_equal(model["kintree_table"][0], PARENTS)
    np.testing.assert_array_equal(model["kintree_table"][1], np.arange(NUM_JOINTS))
    assert np.all(model["posedirs"] == 0)


def test_same_seed_same_arrays_other_seed_differs(model, tmp_path):
    again = sm.write_synthetic_smplx(tmp_path / "again.npz", seed=0)
    with np.load(again) as data:
        for key in model:
            np.testing.assert_array_equal(data[key], model[key], err_msg=key)
    other = sm.write_synthetic_smplx(tmp_path / "seed1.npz", seed=1)
    with np.load(other) as data:
        assert data["v_template"].shape[1] == 3 and set(data.files) == set(model)
        joints = data["J_regressor"].astype(np.float64) @ data["v_template"].astype(np.float64)
        assert 0.001 < np.abs(joints - _joints(model)).max() < 0.1  # a few percent of jitter
        height = np.ptp(data["v_template"][:, 1])
        assert 1.6 < height < 1.8


# ----------------------------------------------------------------------------------------------
# Surface


def test_surface_is_closed_outward_and_genus_zero(mesh):
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0.04  # m^3: an adult body, outward-wound
    assert mesh.euler_number == 2
    assert mesh.area_faces.min() > 1e-8


def test_proportions_and_axes(model):
    v = model["v_template"].astype(np.float64)
    joints = _joints(model)
    assert 1.6 < np.ptp(v[:, 1]) < 1.8  # height, y up
    for side, tip in (("left", "lmiddle"), ("right", "rmiddle")):
        hand = np.linalg.norm(v[VID[tip]] - joints[J[f"{side}_wrist"]])
        assert 0.17 < hand < 0.21
    assert joints[J["left_hip"], 0] > 0 and joints[J["left_wrist"], 0] > 0.6  # left is +x, T-pose
    assert v[VID["nose"], 2] > joints[J["head"], 2] + 0.08  # facing +z
    assert abs(joints[J["left_wrist"], 1] - joints[J["left_shoulder"], 1]) < 0.02  # arms horizontal


def test_mirror_symmetric(model):
    from scipy.spatial import cKDTree

    v = model["v_template"].astype(np.float64)
    assert cKDTree(v).query(v * [-1.0, 1.0, 1.0])[0].max() < 1e-6
    joints = _joints(model)
    np.testing.assert_allclose(joints[MIRROR_JOINT] * [-1.0, 1.0, 1.0], joints, atol=1e-6)


def test_every_joint_inside_and_fingers_separate(model):
    v, f = model["v_template"].astype(np.float64), model["f"]
    joints = _joints(model)
    assert np.all(_winding_numbers(v, f, joints) > 0.99)
    gaps = []
    for side in ("left", "right"):
        for a, b in (("index", "middle"), ("middle", "ring"), ("ring", "pinky")):
            for k in (2, 3):  # between neighbouring PIP joints and DIP joints
                gaps.append((joints[J[f"{side}_{a}{k}"]] + joints[J[f"{side}_{b}{k}"]]) / 2)
    assert np.all(np.abs(_winding_numbers(v, f, np.array(gaps))) < 0.01)


# ----------------------------------------------------------------------------------------------
# Rigging


def test_joint_regressor(model):
    reg = model["J_regressor"].astype(np.float64)
    assert reg.min() >= 0
    np.testing.assert_allclose(reg.sum(1), 1.0, atol=1e-5)
    nonzero = (reg > 0).sum(1)
    assert nonzero.min() >= 4 and nonzero.max() <= 300
    np.testing.assert_allclose(_joints(model), sm.designed_joints(0), atol=1e-4)


def test_skinning_weights(model):
    w = model["weights"].astype(np.float64)
    assert w.min() >= 0
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    assert (w > 0).sum(1).max() <= 4
    assert np.all(w.max(0) > 0.5)  # every joint drives some part of the surface
    # Weights change smoothly: no edge jumps from one joint to an unrelated one.
    f = model["f"]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    jump = np.abs(w[edges[:, 0]] - w[edges[:, 1]]).sum(1)
    assert jump.max() < 1.9 and np.percentile(jump, 99) < 1.2
    v = model["v_template"]
    mouth_below = (v[:, 1] < v[VID["nose"], 1] - 0.03) & (v[:, 2] > v[VID["nose"], 2] - 0.05)
    assert w[mouth_below, J["jaw"]].max() > 0.9
    for side, eye in (("left", "leye"), ("right", "reye")):
        assert w[VID[eye], J[f"{side}_eye_smplhf"]] > 0.5


def test_vertex_keypoints_are_the_intended_points(model):
    v = model["v_template"].astype(np.float64)
    joints = _joints(model)
    head = v[:, 1] > joints[J["neck"], 1] + 0.05
    assert v[VID["nose"], 2] == v[head, 2].max()
    assert v[VID["lear"], 0] == v[head, 0].max() and v[VID["rear"], 0] == v[head, 0].min()
    for side, eye in (("left", "leye"), ("right", "reye")):
        e = joints[J[f"{side}_eye_smplhf"]]
        assert np.linalg.norm(v[VID[eye], :2] - e[:2]) < 0.006 and v[VID[eye], 2] > e[2] + 0.015
    for side, s in (("left", "L"), ("right", "R")):
        a = joints[J[f"{side}_ankle"]]
        foot = (v[:, 1] < a[1] - 0.02) & (np.sign(v[:, 0]) == np.sign(a[0]))
        assert v[VID[s + "BigToe"], 2] == v[foot, 2].max()
        assert abs(v[VID[s + "BigToe"], 0]) < abs(v[VID[s + "SmallToe"], 0])  # big toe medial
        assert v[VID[s + "SmallToe"], 2] > v[foot, 2].max() - 0.04
        assert v[VID[s + "Heel"], 2] < v[foot, 2].min() + 0.015  # at the back of the heel, low down
        assert v[VID[s + "Heel"], 1] < v[:, 1].min() + 0.035
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            dip, pip = joints[J[f"{side}_{finger}3"]], joints[J[f"{side}_{finger}2"]]
            d = (dip - pip) / np.linalg.norm(dip - pip)
            along = (v - dip) @ d
            near = np.linalg.norm(v - dip - np.clip(along, 0, None)[:, None] * d, axis=1) < 0.011
            near &= np.linalg.norm(v - dip, axis=1) < 0.04
            tip = VID[side[0] + finger]
            assert near[tip] and along[tip] == along[near].max()
            assert 0.012 < along[tip] < 0.03


def test_shape_directions(model):
    v = model["v_template"].astype(np.float64)
    dirs = model["shapedirs"].astype(np.float64)
    reg = model["J_regressor"].astype(np.float64)
    assert np.all(dirs[:, :, 10:300] == 0) and np.all(dirs[:, :, 310:] == 0)
    size = np.linalg.norm(dirs[:, :, :10], axis=1).max(0)
    assert np.all(size > 0.004) and np.all(size < 0.1)  # each about a 1-sigma change
    shaped = v + dirs[:, :, 0]
    assert 0.04 < np.ptp(shaped[:, 1]) - np.ptp(v[:, 1]) < 0.1  # beta 0: height
    joints, moved = reg @ v, reg @ (v + dirs[:, :, 2])
    assert moved[J["left_ankle"], 1] < joints[J["left_ankle"], 1] - 0.02  # beta 2: leg length
    moved = reg @ (v + dirs[:, :, 3])
    assert moved[J["left_wrist"], 0] > joints[J["left_wrist"], 0] + 0.02  # beta 3: arm length
    expression = np.linalg.norm(dirs[:, :, 300:310], axis=1)
    assert np.all(expression.max(0) > 0.002) and expression.max() < 0.02
    face = (v[:, 1] > joints[J["neck"], 1] + 0.04) & (v[:, 2] > joints[J["head"], 2])
    assert np.all(expression[~face] < 1e-4)  # expressions move only the face


def test_face_landmarks(model):
    v, f = model["v_template"].astype(np.float64), model["f"]
    for faces, bary in ((model["lmk_faces_idx"], model["lmk_bary_coords"]),
                        (model["dynamic_lmk_faces_idx"], model["dynamic_lmk_bary_coords"])):
        assert faces.min() >= 0 and faces.max() < len(f)
        assert bary.min() >= -1e-6
        np.testing.assert_allclose(bary.sum(-1), 1.0, atol=1e-5)
    lmk = np.einsum("nk,nkd->nd", model["lmk_bary_coords"], v[f[model["lmk_faces_idx"]]])
    brows, nose, eyes, mouth = lmk[:10], lmk[10:19], lmk[19:31], lmk[31:]
    joints = _joints(model)
    assert np.all(lmk[:, 2] > joints[J["head"], 2] + 0.05)  # on the face
    assert np.all(np.diff(brows[:, 0]) > 0)  # iBUG order: image left (subject's right) to right
    assert brows[:, 1].min() > eyes[:, 1].max() > eyes[:, 1].min() > nose[4:, 1].max() > mouth[:, 1].max()
    assert np.all(eyes[:6, 0] < 0) and np.all(eyes[6:, 0] > 0)
    assert mouth[0, 0] < 0 < mouth[6, 0]
    np.testing.assert_allclose(nose[3], v[VID["nose"]], atol=0.02)


# ----------------------------------------------------------------------------------------------
# Hand pose space


def test_hand_pose_space(model):
    for side in ("l", "r"):
        c = model[f"hands_components{side}"].astype(np.float64)
        np.testing.assert_allclose(c @ c.T, np.eye(45), atol=1e-5)
    np.testing.assert_array_equal(model["hands_meanl"], model["hands_meanr"] * HAND_MIRROR.astype(np.float32))
    np.testing.assert_array_equal(model["hands_componentsl"],
                                  model["hands_componentsr"] * HAND_MIRROR.astype(np.float32))
    mean = model["hands_meanr"].reshape(15, 3)
    assert np.all(mean[:12, 2] > 0.05) and np.abs(mean).max() < 0.6  # relaxed: fingers slightly curled


# ----------------------------------------------------------------------------------------------
# The reference smplx package


@pytest.fixture(scope="module")
def smplx_model(model_path):
    smplx = pytest.importorskip("smplx")
    return smplx.SMPLX(model_path=str(model_path), ext="npz", use_pca=False, num_betas=10,
                       num_expression_coeffs=10, flat_hand_mean=True)


def _posed(smplx_model, **pose):
    import torch

    out = smplx_model(return_verts=True, **{k: torch.tensor(x, dtype=torch.float32)[None] for k, x in pose.items()})
    return out.vertices[0].detach().numpy().astype(np.float64), out.joints[0].detach().numpy().astype(np.float64)


def test_smplx_loads_it(smplx_model, model):
    vertices, joints = _posed(smplx_model)
    assert joints.shape == (127, 3)
    np.testing.assert_allclose(joints[:55], _joints(model), atol=1e-5)
    np.testing.assert_allclose(joints[55:76], model["v_template"][list(VERTEX_JOINT_IDS)], atol=1e-5)
    np.testing.assert_allclose(vertices, model["v_template"], atol=1e-5)


def test_posing_keeps_volume(smplx_model, model, mesh):
    import trimesh

    def volume(vertices):
        return trimesh.Trimesh(vertices, model["f"], process=False).volume

    rest = mesh.volume
    for joint, axis in (("left_elbow", (0, -1, 0)), ("right_knee", (1, 0, 0)), ("left_shoulder", (0, 0, -1))):
        body = np.zeros((21, 3))
        body[J[joint] - 1] = np.array(axis) * np.pi / 2  # 90 degrees
        vertices, joints = _posed(smplx_model, body_pose=body.ravel())
        assert abs(volume(vertices) / rest - 1) < 0.05, joint
    # Curl every left finger joint by 60 degrees: the digits fold under the palm without collapsing.
    curl = np.zeros((15, 3))
    curl[:12, 2] = -np.pi / 3  # left-hand finger flexion is about -z (palm down)
    vertices, joints = _posed(smplx_model, left_hand_pose=curl.ravel())
    assert abs(volume(vertices) / rest - 1) < 0.01
    tips = [VID[n] for n in ("lindex", "lmiddle", "lring", "lpinky")]
    assert np.all(vertices[tips, 1] < model["v_template"][tips, 1] - 0.03)


# ----------------------------------------------------------------------------------------------
# The cache


def test_default_model_path_builds_once(tmp_path, monkeypatch, capsys):
    calls = []

    def fake_write(path, seed=0):
        calls.append(seed)
        path.write_bytes(b"model")
        return path

    monkeypatch.setenv("FMOCAP_CACHE", str(tmp_path))
    monkeypatch.setattr(sm, "write_synthetic_smplx", fake_write)
    path = sm.default_model_path()
    assert path.parent == tmp_path and sm.GENERATOR_VERSION in path.name and path.exists()
    assert "building the embedded synthetic SMPL-X model" in capsys.readouterr().err
    assert sm.default_model_path() == path and calls == [0]
    assert capsys.readouterr().err == ""
