"""FreiHAND and HO-3D loaders, the MANO -> hand pose mapping, and the paper's splits.

Each loader runs on a tiny fixture written here in the official layout; keypoints are all distinct, so a
reordering mistake shows, and every expected number is computed by hand in the test.
"""

from __future__ import annotations

import json
import os
import pickle

import cv2
import numpy as np
import pytest

from fmocap_jax.errors import DatasetError, UnsafePickleError
from fmocap_jax.body.skeleton import JOINT_NAMES, RIGHT_HAND_JOINTS
from fmocap_jax.training.datasets.freihand import FreiHand, project_to_pixels
from fmocap_jax.training.datasets.ho3d import Ho3d, opengl_to_opencv_rotation
from fmocap_jax.training.datasets.mano import (
    MANO_FINGER_JOINT_NAMES,
    hand_pose_to_model_offsets,
    mano_global_orient,
    mano_pose_to_hand_pose,
)
from fmocap_jax.training.datasets.splits import Subset, split_by_group, split_by_sample
from fmocap_jax.training.samples import check_hand_sample

# --------------------------------------------------------------------------------------------------
# MANO mapping


def test_mano_finger_order_is_smplx_right_hand_order():
    smplx_names = tuple(JOINT_NAMES[j].removeprefix("right_") for j in RIGHT_HAND_JOINTS)
    assert MANO_FINGER_JOINT_NAMES == smplx_names


def test_mano_pose_flat_and_relative_by_hand():
    pose = np.arange(48, dtype=np.float64) / 100.0
    absolute = mano_pose_to_hand_pose(pose, flat_hand_mean=True)
    assert absolute.shape == (15, 3)
    # MANO joint 13 (thumb1) occupies entries 39..41 of the 48-vector; it is SMPL-X hand joint 12.
    np.testing.assert_array_equal(absolute[12], [0.39, 0.40, 0.41])
    np.testing.assert_array_equal(absolute[0], [0.03, 0.04, 0.05])  # index1 = MANO joint 1
    np.testing.assert_array_equal(mano_pose_to_hand_pose(pose[3:], flat_hand_mean=True), absolute)
    np.testing.assert_array_equal(mano_global_orient(pose), [0.0, 0.01, 0.02])

    mean = np.full(45, 0.5)
    relative = mano_pose_to_hand_pose(pose, flat_hand_mean=False, mano_hands_mean=mean)
    np.testing.assert_allclose(relative[12], [0.89, 0.90, 0.91])
    np.testing.assert_allclose(
        mano_pose_to_hand_pose(pose, flat_hand_mean=False, mano_hands_mean=mean.reshape(15, 3)), relative)
    batch = mano_pose_to_hand_pose(np.stack([pose, 2 * pose]), flat_hand_mean=True)
    np.testing.assert_array_equal(batch[1], 2 * absolute)


def test_mano_pose_errors():
    with pytest.raises(ValueError, match="mano_hands_mean"):
        mano_pose_to_hand_pose(np.zeros(48), flat_hand_mean=False)
    with pytest.raises(ValueError, match="shape"):
        mano_pose_to_hand_pose(np.zeros(47), flat_hand_mean=True)
    with pytest.raises(ValueError, match="non-finite"):
        mano_pose_to_hand_pose(np.full(48, np.nan), flat_hand_mean=True)
    with pytest.raises(ValueError, match="mano_hands_mean"):
        mano_pose_to_hand_pose(np.zeros(48), flat_hand_mean=False, mano_hands_mean=np.zeros(44))


def test_hand_pose_to_model_offsets_round_trip():
    absolute = np.linspace(-1.0, 1.0, 45).reshape(15, 3)
    model_mean = np.linspace(0.2, 0.4, 45).reshape(15, 3)
    offsets = hand_pose_to_model_offsets(absolute, model_mean)
    np.testing.assert_allclose(offsets[3], absolute[3] - model_mean[3])
    np.testing.assert_allclose(offsets + model_mean, absolute)
    # A flat-hand model (zero mean): the offsets are the absolute pose.
    np.testing.assert_array_equal(hand_pose_to_model_offsets(absolute.reshape(45), np.zeros(45)), absolute)
    # FreiHAND-style relative pose against a model whose mean is MANO's: offsets == the relative pose.
    relative = np.linspace(0.0, 0.3, 45)
    absolute_fh = mano_pose_to_hand_pose(relative, flat_hand_mean=False, mano_hands_mean=model_mean)
    np.testing.assert_allclose(hand_pose_to_model_offsets(absolute_fh, model_mean), relative.reshape(15, 3))
    with pytest.raises(ValueError, match="shape"):
        hand_pose_to_model_offsets(np.zeros((16, 3)), np.zeros((15, 3)))


# --------------------------------------------------------------------------------------------------
# FreiHAND


FH_K = [np.array([[100.0, 0.0, 7.0], [0.0, 120.0, 5.0], [0.0, 0.0, 1.0]]),
        np.array([[90.0, 0.0, 8.0], [0.0, 90.0, 6.0], [0.0, 0.0, 1.0]])]
FH_SIZE = (12, 16)  # (H, W)


def _fh_xyz(annotation: int) -> np.ndarray:
    """(21, 3) metres, distinct per joint and annotation; joint 20 lands outside the 16x12 image."""
    j = np.arange(21, dtype=np.float64)
    xyz = np.stack([0.0004 * j - 0.004, 0.0003 * j - 0.003, 0.5 + 0.01 * j + 0.1 * annotation], axis=1)
    xyz[20] = [0.2, 0.0, 0.5]
    return xyz


def _fh_mano(annotation: int) -> np.ndarray:
    return np.arange(61, dtype=np.float64) / 100.0 + annotation


def _image_value(image_id: int) -> int:
    return 20 + 25 * image_id


def _write_images(folder, names_and_values, size):
    os.makedirs(folder, exist_ok=True)
    for name, value in names_and_values:
        cv2.imwrite(str(folder / name), np.full((*size, 3), value, np.uint8))


def write_freihand(root, num_annotations=2, with_eval=True):
    n = num_annotations
    _write_images(root / "training" / "rgb", [(f"{i:08d}.jpg", _image_value(i)) for i in range(4 * n)], FH_SIZE)
    (root / "training_K.json").write_text(json.dumps([FH_K[a].tolist() for a in range(n)]))
    (root / "training_xyz.json").write_text(json.dumps([_fh_xyz(a).tolist() for a in range(n)]))
    (root / "training_mano.json").write_text(json.dumps([[_fh_mano(a).tolist()] for a in range(n)]))
    if with_eval:
        _write_images(root / "evaluation" / "rgb", [(f"{i:08d}.jpg", _image_value(i)) for i in range(n)], FH_SIZE)
        (root / "evaluation_K.json").write_text(json.dumps([FH_K[a].tolist() for a in range(n)]))
        (root / "evaluation_xyz.json").write_text(json.dumps([_fh_xyz(a).tolist() for a in range(n)]))
    return root


@pytest.fixture
def freihand_root(tmp_path):
    return write_freihand(tmp_path / "FreiHAND")


def test_project_to_pixels_by_hand():
    k = FH_K[0]
    pixels = project_to_pixels(np.array([[0.01, -0.02, 0.5], [0.0, 0.0, -1.0]]), k)
    np.testing.assert_allclose(pixels[0], [100 * 0.02 + 7 + 0.5, 120 * -0.04 + 5 + 0.5])
    assert np.isnan(pixels[1]).all()  # behind the camera


def test_freihand_training_sample(freihand_root):
    mean = np.linspace(-0.1, 0.1, 45)
    ds = FreiHand(freihand_root, mano_hands_mean=mean)
    assert ds.name == "freihand" and len(ds) == 8 and ds.num_annotations == 2
    sample = check_hand_sample(ds[3])  # version 1 of annotation 1 = image 3
    assert sample.sample_id == "training/00000003" and sample.side == "right" and sample.dataset == "freihand"
    assert sample.image.shape == (*FH_SIZE, 3) and sample.image.dtype == np.uint8
    assert abs(float(sample.image.mean()) - _image_value(3)) < 3  # the right file was read (JPEG)
    xyz = _fh_xyz(1)
    np.testing.assert_allclose(sample.keypoints_3d, xyz, atol=1e-7)  # FreiHAND is already in our order
    fx, fy, cx, cy = 90.0, 90.0, 8.0, 6.0
    for j in (0, 4, 9):
        expected = [fx * xyz[j, 0] / xyz[j, 2] + cx + 0.5, fy * xyz[j, 1] / xyz[j, 2] + cy + 0.5]
        np.testing.assert_allclose(sample.keypoints_2d[j], expected, rtol=1e-6)
    assert sample.keypoints_2d[20, 0] > FH_SIZE[1]  # 90 * 0.2 / 0.5 + 8.5 = 44.5
    np.testing.assert_array_equal(sample.visible, np.arange(21) != 20)
    np.testing.assert_allclose(sample.camera_matrix, FH_K[1])
    mano = _fh_mano(1)
    np.testing.assert_allclose(sample.global_orient, mano[:3], rtol=1e-6)
    np.testing.assert_allclose(sample.hand_pose, (mano[3:48] + mean).reshape(15, 3), rtol=1e-6)


def test_freihand_versions_and_annotation_mapping(freihand_root):
    ds = FreiHand(freihand_root, versions=(1, 3))
    assert len(ds) == 4
    np.testing.assert_array_equal(ds.annotation_ids, [0, 1, 0, 1])
    np.testing.assert_array_equal(ds.image_ids, [2, 3, 6, 7])  # annotation + N * version, N = 2
    for i, image_id in enumerate(ds.image_ids):
        sample = ds[i]
        assert sample.sample_id == f"training/{image_id:08d}"
        assert abs(float(sample.image.mean()) - _image_value(int(image_id))) < 3
        np.testing.assert_allclose(sample.keypoints_3d, _fh_xyz(int(ds.annotation_ids[i])), atol=1e-7)
    assert ds[-1].sample_id == "training/00000007"
    assert ds[2].hand_pose is None  # relative MANO poses without MANO's mean
    np.testing.assert_allclose(ds[2].global_orient, _fh_mano(0)[:3], rtol=1e-6)
    with pytest.raises(IndexError):
        ds[4]
    with pytest.raises(ValueError, match="versions"):
        FreiHand(freihand_root, versions=(4,))
    flat = FreiHand(freihand_root, versions=(0,), flat_hand_mean=True)
    np.testing.assert_allclose(flat[1].hand_pose, _fh_mano(1)[3:48].reshape(15, 3), rtol=1e-6)


def test_freihand_evaluation(freihand_root):
    ds = FreiHand(freihand_root, "evaluation")
    assert len(ds) == 2
    sample = check_hand_sample(ds[1])
    assert sample.sample_id == "evaluation/00000001"
    assert sample.hand_pose is None and sample.global_orient is None
    np.testing.assert_allclose(sample.keypoints_3d, _fh_xyz(1), atol=1e-7)
    with pytest.raises(ValueError, match="versions"):
        FreiHand(freihand_root, "evaluation", versions=(1,))


def _assert_one_line(error: Exception, name: str):
    message = str(error)
    assert "\n" not in message and name in message, message


@pytest.mark.parametrize("case", ["no_rgb", "corrupt_json", "length", "nan", "shape", "no_mano"])
def test_freihand_bad_inputs(freihand_root, case):
    target = {"no_rgb": "rgb", "corrupt_json": "training_xyz.json", "length": "training_K.json",
              "nan": "training_xyz.json", "shape": "training_xyz.json", "no_mano": "training_mano.json"}[case]
    if case == "no_rgb":
        for f in (freihand_root / "training" / "rgb").iterdir():
            f.unlink()
        (freihand_root / "training" / "rgb").rmdir()
    elif case == "corrupt_json":
        (freihand_root / "training_xyz.json").write_text("[[[0.1, 0.2")
    elif case == "length":
        (freihand_root / "training_K.json").write_text(json.dumps([FH_K[0].tolist()]))
    elif case == "nan":
        xyz = np.stack([_fh_xyz(0), _fh_xyz(1)])
        xyz[1, 3, 2] = np.nan
        (freihand_root / "training_xyz.json").write_text(json.dumps(xyz.tolist()))
    elif case == "shape":
        (freihand_root / "training_xyz.json").write_text(json.dumps([_fh_xyz(a)[:20].tolist() for a in range(2)]))
    elif case == "no_mano":
        (freihand_root / "training_mano.json").unlink()
    with pytest.raises(DatasetError) as info:
        FreiHand(freihand_root)
    _assert_one_line(info.value, target)
    if case == "nan":
        assert "entry 1" in str(info.value)


def test_freihand_missing_image_is_dataset_error(freihand_root):
    (freihand_root / "training" / "rgb" / "00000005.jpg").unlink()
    ds = FreiHand(freihand_root)
    with pytest.raises(DatasetError) as info:
        ds[5]
    _assert_one_line(info.value, "00000005.jpg")


# --------------------------------------------------------------------------------------------------
# HO-3D

HO_K = np.array([[50.0, 0.0, 20.0], [0.0, 50.0, 15.0], [0.0, 0.0, 1.0]])
HO_SIZE = (30, 40)


def _ho3d_joints_gl(frame: int) -> np.ndarray:
    """(21, 3) in HO-3D's order and OpenGL frame (z < 0 in front of the camera), distinct per joint."""
    j = np.arange(21, dtype=np.float64)
    joints = np.stack([0.001 * j + 0.01 * frame, 0.0005 * j, -(0.5 + 0.002 * j)], axis=1)
    joints[0] = [0.02, 0.01, -0.5]  # the wrist: our frame (0.02, -0.01, 0.5)
    return joints


def _ho3d_pose(frame: int) -> np.ndarray:
    pose = np.arange(48, dtype=np.float64) / 200.0 + 0.01 * frame
    pose[:3] = 0.0 if frame == 0 else [0.0, 0.3, 0.0]
    return pose


def _ho3d_meta(frame: int, **changes) -> dict:
    meta = {"handPose": _ho3d_pose(frame), "handBeta": np.zeros(10), "handTrans": np.array([0.0, 0.0, -0.5]),
            "handJoints3D": _ho3d_joints_gl(frame), "camMat": HO_K.copy(), "objName": "003_cracker_box",
            "objRot": np.zeros((3, 1)), "objLabel": 1}
    meta.update(changes)
    return meta


def _write_frame(root, sequence, frame, meta, extension=".png", value=90):
    for sub in ("rgb", "meta"):
        os.makedirs(root / "train" / sequence / sub, exist_ok=True)
    cv2.imwrite(str(root / "train" / sequence / "rgb" / f"{frame}{extension}"),
                np.full((*HO_SIZE, 3), value, np.uint8))
    with open(root / "train" / sequence / "meta" / f"{frame}.pkl", "wb") as fh:
        pickle.dump(meta, fh, protocol=2)


@pytest.fixture
def ho3d_root(tmp_path):
    root = tmp_path / "HO3D_v3"
    _write_frame(root, "ABF10", "0000", _ho3d_meta(0), ".png", value=40)  # v2 images are png
    _write_frame(root, "ABF10", "0001", _ho3d_meta(1, handJoints3D=None, handPose=None), ".png")
    _write_frame(root, "MC1", "0000", _ho3d_meta(1), ".jpg", value=160)  # v3 images are jpg
    _write_frame(root, "MC1", "0007", _ho3d_meta(2, camMat=np.full((3, 3), np.nan)), ".jpg")
    _write_frame(root, "SM2", "0003", _ho3d_meta(3, handPose=None), ".jpg")
    return root


def test_ho3d_samples_frames_and_order(ho3d_root):
    ds = Ho3d(ho3d_root)
    assert ds.name == "ho3d" and len(ds) == 3
    assert ds.sequences == ["ABF10", "MC1", "SM2"]
    assert [s.sample_id for s in ds.skipped] == ["ABF10/0001", "MC1/0007"]
    assert "handJoints3D" in ds.skipped[0].reason and "camMat" in ds.skipped[1].reason

    sample = check_hand_sample(ds[0])
    assert sample.sample_id == "ABF10/0000" and sample.side == "right"
    assert sample.image.shape == (*HO_SIZE, 3) and abs(float(sample.image.mean()) - 40) < 1
    # The wrist, GL (0.02, 0.01, -0.5) -> ours (0.02, -0.01, 0.5), projected by hand.
    np.testing.assert_allclose(sample.keypoints_3d[0], [0.02, -0.01, 0.5], rtol=1e-6)
    np.testing.assert_allclose(sample.keypoints_2d[0], [50 * 0.04 + 20 + 0.5, 50 * -0.02 + 15 + 0.5], rtol=1e-6)
    np.testing.assert_allclose(sample.keypoints_2d, project_to_pixels(sample.keypoints_3d, HO_K), rtol=1e-6)
    assert sample.visible.all()
    # Joint order, by name: HO-3D is MANO's 16 joints then the tips thumb, index, middle, ring, pinky.
    gl = _ho3d_joints_gl(0)
    ours_from_ho3d = {1: 13, 2: 14, 3: 15, 4: 16,  # thumb1-3, thumb tip
                      5: 1, 8: 17,  # index1, index tip
                      9: 4, 12: 18,  # middle1, middle tip
                      13: 10, 15: 12, 16: 19,  # ring1, ring3, ring tip
                      17: 7, 20: 20}  # pinky1, pinky tip
    for ours, theirs in ours_from_ho3d.items():
        np.testing.assert_allclose(sample.keypoints_3d[ours], gl[theirs] * [1, -1, -1], rtol=1e-6)
    # Pose: absolute (flat_hand_mean=True); the zero GL rotation is a half turn about x in our frame.
    np.testing.assert_allclose(sample.hand_pose, _ho3d_pose(0)[3:].reshape(15, 3), rtol=1e-6)
    rotation = cv2.Rodrigues(sample.global_orient.astype(np.float64))[0]
    np.testing.assert_allclose(rotation, np.diag([1.0, -1.0, -1.0]), atol=1e-6)

    mc1 = check_hand_sample(ds[1])
    assert mc1.sample_id == "MC1/0000" and abs(float(mc1.image.mean()) - 160) < 3  # the jpg
    r_gl = cv2.Rodrigues(np.array([0.0, 0.3, 0.0]))[0]
    np.testing.assert_allclose(cv2.Rodrigues(mc1.global_orient.astype(np.float64))[0],
                               np.diag([1.0, -1.0, -1.0]) @ r_gl, atol=1e-6)
    no_pose = check_hand_sample(ds[2])
    assert no_pose.hand_pose is None and no_pose.global_orient is None and no_pose.keypoints_3d is not None


def test_ho3d_relative_pose_option_and_rotation_helper(ho3d_root):
    mean = np.full(45, 0.25)
    ds = Ho3d(ho3d_root, flat_hand_mean=False, mano_hands_mean=mean)
    np.testing.assert_allclose(ds[0].hand_pose, (_ho3d_pose(0)[3:] + mean).reshape(15, 3), rtol=1e-6)
    assert Ho3d(ho3d_root, flat_hand_mean=False)[0].hand_pose is None
    # A rotated rest point, then converted, equals the point converted by the converted rotation.
    v = np.array([0.3, -0.2, 0.9])
    aa_gl = np.array([0.4, -1.1, 0.7])
    r_ours = cv2.Rodrigues(opengl_to_opencv_rotation(aa_gl))[0]
    np.testing.assert_allclose(r_ours @ v, (cv2.Rodrigues(aa_gl)[0] @ v) * [1, -1, -1], atol=1e-12)


def test_ho3d_split_file(ho3d_root):
    (ho3d_root / "train.txt").write_text("MC1/0000\nABF10/0000\n\n")
    ds = Ho3d(ho3d_root)
    assert [s.sample_id for s in (ds[0], ds[1])] == ["MC1/0000", "ABF10/0000"]
    assert len(Ho3d(ho3d_root, use_split_file=False)) == 3
    (ho3d_root / "train.txt").write_text("MC1/0000\nMC1/0099\n")
    with pytest.raises(DatasetError) as info:
        Ho3d(ho3d_root)
    _assert_one_line(info.value, "0099.pkl")
    (ho3d_root / "train.txt").write_text("MC1-0000\n")
    with pytest.raises(DatasetError) as info:
        Ho3d(ho3d_root)
    _assert_one_line(info.value, "train.txt:1")


class _Hostile:
    def __reduce__(self):
        return (os.system, ("echo hostile",))


@pytest.mark.parametrize("case", ["no_train", "no_meta_dir", "corrupt_pickle", "not_dict", "shape", "no_image"])
def test_ho3d_bad_inputs(ho3d_root, case):
    meta_path = ho3d_root / "train" / "MC1" / "meta" / "0000.pkl"
    target = str(meta_path.name)
    if case == "no_train":
        (ho3d_root / "train").rename(ho3d_root / "training")
        target = "train"
    elif case == "no_meta_dir":
        os.makedirs(ho3d_root / "train" / "ZZ9" / "rgb")
        target = "ZZ9"
    elif case == "corrupt_pickle":
        meta_path.write_bytes(pickle.dumps(_ho3d_meta(1), protocol=2)[:40])
    elif case == "not_dict":
        meta_path.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    elif case == "shape":
        meta_path.write_bytes(pickle.dumps(_ho3d_meta(1, handJoints3D=np.zeros((16, 3))), protocol=2))
    elif case == "no_image":
        (ho3d_root / "train" / "MC1" / "rgb" / "0000.jpg").unlink()
        with pytest.raises(DatasetError) as info:
            Ho3d(ho3d_root)[1]
        _assert_one_line(info.value, "0000.jpg")
        return
    with pytest.raises(DatasetError) as info:
        Ho3d(ho3d_root)
    _assert_one_line(info.value, target)


def test_ho3d_hostile_pickle_refused(ho3d_root, tmp_path):
    marker = tmp_path / "ran"
    (ho3d_root / "train" / "MC1" / "meta" / "0000.pkl").write_bytes(
        pickle.dumps({"handJoints3D": _Hostile(), "marker": str(marker)}, protocol=2))
    with pytest.raises(UnsafePickleError) as info:
        Ho3d(ho3d_root)
    _assert_one_line(info.value, "0000.pkl")


# --------------------------------------------------------------------------------------------------
# Splits


def _check_partition(train, val, n):
    assert train.dtype == np.int64 and val.dtype == np.int64
    assert np.all(np.diff(train) > 0) and np.all(np.diff(val) > 0)
    assert not set(train.tolist()) & set(val.tolist())
    np.testing.assert_array_equal(np.sort(np.concatenate([train, val])), np.arange(n))


def test_split_by_sample_properties():
    train, val = split_by_sample(100, 0.2, seed=3)
    _check_partition(train, val, 100)
    assert len(val) == 20
    again = split_by_sample(100, 0.2, seed=3)
    np.testing.assert_array_equal(again[1], val)
    assert not np.array_equal(split_by_sample(100, 0.2, seed=4)[1], val)
    assert len(split_by_sample(10, 0.25)[1]) == 3  # 2.5 rounds up
    assert len(split_by_sample(7, 0.25)[1]) == 2  # 1.75
    assert len(split_by_sample(5, 0.0)[1]) == 0 and len(split_by_sample(5, 1.0)[0]) == 0
    _check_partition(*split_by_sample(0), 0)
    with pytest.raises(ValueError):
        split_by_sample(10, 1.5)
    with pytest.raises(ValueError):
        split_by_sample(-1)


def test_split_by_group_keeps_groups_whole():
    sizes = {f"seq{g:02d}": 1 + (7 * g) % 5 for g in range(10)}
    groups = [name for name, size in sizes.items() for _ in range(size)]
    train, val = split_by_group(groups, 0.2, seed=0)
    _check_partition(train, val, len(groups))
    val_groups = {groups[i] for i in val}
    assert len(val_groups) == 2  # round(0.2 * 10)
    assert not val_groups & {groups[i] for i in train}
    assert len(val) == sum(sizes[g] for g in val_groups)
    # The split does not depend on the samples' order: reversed, the same groups go to validation.
    reversed_groups = groups[::-1]
    _, val_reversed = split_by_group(reversed_groups, 0.2, seed=0)
    assert {reversed_groups[i] for i in val_reversed} == val_groups
    np.testing.assert_array_equal(split_by_group(groups, 0.2, seed=0)[1], val)
    # Integer labels (FreiHAND's annotation ids over 4 versions): versions of a sample stay together.
    annotation_ids = np.tile(np.arange(10), 4)
    train_fh, val_fh = split_by_group(annotation_ids, 0.2, seed=1)
    _check_partition(train_fh, val_fh, 40)
    assert len(val_fh) == 8 and not set(annotation_ids[val_fh]) & set(annotation_ids[train_fh])


class _ListDataset:
    name = "toy"

    def __init__(self, n):
        self.items = [f"item{i}" for i in range(n)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, index):
        return self.items[index]


def test_subset():
    base = _ListDataset(6)
    subset = Subset(base, np.array([4, 1, 5]))
    assert subset.name == "toy" and len(subset) == 3
    assert [subset[i] for i in range(3)] == ["item4", "item1", "item5"]
    assert subset[-1] == "item5"
    with pytest.raises(IndexError):
        subset[3]
    with pytest.raises(ValueError):
        Subset(base, [0, 6])
    with pytest.raises(ValueError):
        Subset(base, np.zeros((2, 2), np.int64))
    assert len(Subset(base, [])) == 0


def test_subset_of_ho3d_split(ho3d_root):
    ds = Ho3d(ho3d_root)
    train, val = split_by_group(ds.sequences, val_fraction=1 / 3, seed=0)
    val_set = Subset(ds, val)
    assert len(val_set) == 1 and val_set[0].sample_id.split("/")[0] == ds.sequences[int(val[0])]
