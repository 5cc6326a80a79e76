"""STB, RHD, MTC and MPII+NZSL loaders on tiny fixtures written here in each official layout, and the
paper's hand preprocessing (knuckle rescale, left -> right mirroring, STB's wrist)."""

import json
import os
import pickle

import cv2
import numpy as np
import pytest
import scipy.io

from fmocap_jax.errors import DatasetError, UnsafePickleError
from fmocap_jax.training.datasets.mpii_nzsl import MpiiNzsl
from fmocap_jax.training.datasets.mtc import Mtc
from fmocap_jax.training.datasets.rhd import Rhd
from fmocap_jax.training.datasets.stb import Stb
from fmocap_jax.training.hand_preprocess import (
    middle_knuckle_length,
    mirror_sample,
    mirror_sample_to_right,
    reference_knuckle_length,
    rescale_to_knuckle,
    wrist_from_palm,
)
from fmocap_jax.training.samples import HandSample, check_hand_sample

# Joint names written out independently of the loaders' index tables, so a reorder mistake shows.
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
OPENPOSE_NAMES = ["wrist"] + [f"{f}_{j}" for f in FINGERS for j in ("mcp", "pip", "dip", "tip")]
RHD_NAMES = ["wrist"] + [f"{f}_{j}" for f in FINGERS for j in ("tip", "dip", "pip", "mcp")]
STB_NAMES = ["palm"] + [f"{f}_{j}" for f in ("pinky", "ring", "middle", "index", "thumb")
                        for j in ("mcp", "pip", "dip", "tip")]


def reorder(points, from_names, to_names):
    """Points given in `from_names` order, rearranged into `to_names` order (by joint name)."""
    return np.stack([points[from_names.index(name)] for name in to_names])


def random_hand(rng, centre, spread=0.05):
    """(21, 3) distinct points around `centre` (metres, camera frame), OpenPose order."""
    return np.asarray(centre)[None, :] + rng.uniform(-spread, spread, (21, 3))


def project(points, camera_matrix):
    homogeneous = points @ np.asarray(camera_matrix, np.float64).T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


def write_image(path, height, width, value=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((height, width, 3), value, np.uint8))


class Hostile:
    """Unpickling this would run a shell command (it must be refused first)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def assert_hostile_refused(path, marker, make_loader):
    path.write_bytes(pickle.dumps({"payload": Hostile(marker)}))
    with pytest.raises(UnsafePickleError, match="refused"):
        make_loader()
    assert not marker.exists()


# --------------------------------------------------------------------------------------------------
# RHD

RHD_K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 160.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def rhd_root(tmp_path):
    """3 images. Visible keypoints: image 0 left 21 / right 5; image 1 21 / 21; image 2 left 12 / right 15.
    Mask pixels: image 0 left > right; image 1 right > left; image 2 a tie."""
    rng = np.random.default_rng(0)
    split = tmp_path / "RHD_published_v2" / "training"
    visible_counts = [(21, 5), (21, 21), (12, 15)]
    mask_pixels = [(40, 10), (10, 40), (20, 20)]
    annotations, truth = {}, {}
    for image_id in range(3):
        hands_op = {"left": random_hand(rng, (-0.08, 0.0, 0.6)), "right": random_hand(rng, (0.08, 0.0, 0.6))}
        xyz = np.concatenate([reorder(hands_op[s], OPENPOSE_NAMES, RHD_NAMES) for s in ("left", "right")])
        uv = project(xyz, RHD_K)
        flags = np.zeros(42)
        flags[:visible_counts[image_id][0]] = 1
        flags[21:21 + visible_counts[image_id][1]] = 1
        annotations[image_id] = {"xyz": xyz.astype(np.float32), "K": RHD_K.astype(np.float32),
                                 "uv_vis": np.concatenate([uv, flags[:, None]], axis=1).astype(np.float32)}
        truth[image_id] = hands_op
        write_image(split / "color" / f"{image_id:05d}.png", 320, 320, 30 + image_id)
        mask = np.ones((320, 320), np.uint8)
        left, right = mask_pixels[image_id]
        mask.reshape(-1)[:left] = 7  # a left-hand label (2-17)
        mask.reshape(-1)[1000:1000 + right] = 25  # a right-hand label (18-33)
        (split / "mask").mkdir(exist_ok=True)
        assert cv2.imwrite(str(split / "mask" / f"{image_id:05d}.png"), mask)
    # Written in reverse key order: the loader sorts by index.
    with open(split / "anno_training.pickle", "wb") as f:
        pickle.dump(dict(reversed(annotations.items())), f, protocol=2)
    return tmp_path / "RHD_published_v2", annotations, truth


def test_rhd_all_hands_order_units_and_pixels(rhd_root):
    root, annotations, truth = rhd_root
    data = Rhd(root, "training", hands="all")
    # min_visible = 11: image 0 keeps only its left hand, images 1 and 2 both hands.
    assert [(int(data.image_ids[row]), side) for row, side in data.entries] == \
        [(0, "left"), (1, "left"), (1, "right"), (2, "left"), (2, "right")]
    for index, (row, side) in enumerate(data.entries):
        sample = data[index]
        image_id = int(data.image_ids[row])
        assert sample.side == side and sample.dataset == "rhd" and sample.sample_id == f"training/{image_id:05d}_{side}"
        assert sample.image.shape == (320, 320, 3) and sample.image[0, 0, 0] == 30 + image_id
        np.testing.assert_allclose(sample.keypoints_3d, truth[image_id][side], atol=1e-6)  # metres, our order
        np.testing.assert_allclose(sample.keypoints_2d, project(truth[image_id][side], RHD_K), atol=1e-3)
        np.testing.assert_allclose(project(sample.keypoints_3d, sample.camera_matrix), sample.keypoints_2d, atol=1e-3)
        check_hand_sample(sample)
    # Visibility follows the file's flags, carried through the reorder: image 2's left hand has RHD joints
    # 0-11 visible, i.e. the wrist, the thumb, the index and the middle finger's tip -> PIP.
    left2 = data[3]
    expected = [RHD_NAMES.index(name) < 12 for name in OPENPOSE_NAMES]
    np.testing.assert_array_equal(left2.visible, expected)


def test_rhd_one_hand_per_image_modes(rhd_root):
    root, _, truth = rhd_root
    dominant = Rhd(root, "training", hands="dominant")
    assert len(dominant) == 3
    assert [dominant[i].side for i in range(3)] == ["left", "right", "right"]  # mask pixels; a tie goes right
    np.testing.assert_allclose(dominant[0].keypoints_3d, truth[0]["left"], atol=1e-6)
    most_visible = Rhd(root, "training", hands="most_visible")
    assert [most_visible[i].side for i in range(3)] == ["left", "right", "right"]  # 21>5, tie, 12<15
    assert Rhd(root, "training", hands="all", min_visible=13).entries[-1][1] == "right"
    assert len(Rhd(root, "training", hands="all", min_visible=13)) == 4


def test_rhd_bad_files(rhd_root, tmp_path):
    root, annotations, _ = rhd_root
    path = root / "training" / "anno_training.pickle"
    with pytest.raises(DatasetError, match="RHD evaluation split: no such folder"):
        Rhd(root, "evaluation")
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(DatasetError, match=f"{path}: corrupt pickle"):
        Rhd(root)
    bad = {k: dict(v) for k, v in annotations.items()}
    bad[1]["xyz"] = bad[1]["xyz"][:41]
    path.write_bytes(pickle.dumps(bad))
    with pytest.raises(DatasetError, match=r"sample 1 key 'xyz' must have shape \(42, 3\), got \(41, 3\)"):
        Rhd(root)
    bad[1] = dict(annotations[1], K=np.full((3, 3), np.nan))
    path.write_bytes(pickle.dumps(bad))
    with pytest.raises(DatasetError, match="sample 1 key 'K' has non-finite values"):
        Rhd(root)
    assert_hostile_refused(path, tmp_path / "pwned", lambda: Rhd(root))
    path.unlink()
    with pytest.raises(DatasetError, match="annotation: no such file"):
        Rhd(root)
    path.write_bytes(good)
    (root / "training" / "color" / "00001.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="00001.png: not a readable image"):
        Rhd(root)[1]


# --------------------------------------------------------------------------------------------------
# STB

SK_K = np.array([[607.92271, 0.0, 314.78337], [0.0, 607.88192, 236.42484], [0.0, 0.0, 1.0]])


def rodrigues(rotation_vector):
    theta = np.linalg.norm(rotation_vector)
    k = np.asarray(rotation_vector) / theta
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * cross + (1.0 - np.cos(theta)) * cross @ cross


@pytest.fixture
def stb_root(tmp_path):
    """B1Counting (3 frames) and B1Random (2 frames), SK camera; the truth in the colour frame, STB order, mm."""
    rng = np.random.default_rng(1)
    rotation = rodrigues([0.00531, -0.01196, 0.00301])
    translation = np.array([-24.0381, -0.4563, -1.2326])
    truth = {}
    (tmp_path / "labels").mkdir()
    for sequence, frames in (("B1Counting", 3), ("B1Random", 2)):
        # Joint 0 of these OpenPose-order hands plays STB's palm centre.
        colour_mm = np.stack([random_hand(rng, (0.0, 0.0, 0.45), spread=0.03) for _ in range(frames)]) * 1000.0
        stb_order = np.stack([reorder(hand, ["palm"] + OPENPOSE_NAMES[1:], STB_NAMES) for hand in colour_mm])
        depth_mm = stb_order @ rotation.T + translation  # readme: depth = R colour + T
        scipy.io.savemat(tmp_path / "labels" / f"{sequence}_SK.mat", {"handPara": np.transpose(depth_mm, (2, 1, 0))})
        truth[sequence] = stb_order  # joint 0 is STB's palm centre
        for frame in range(frames):
            write_image(tmp_path / "images" / sequence / f"SK_color_{frame}.png", 480, 640, 10 * frame)
    return tmp_path, truth


def test_stb_reorder_units_sk_extrinsics_and_wrist(stb_root):
    root, truth = stb_root
    data = Stb(root, split="test")
    assert data.sequences == ("B1Counting", "B1Random") and len(data) == 5
    sample = data[4]  # B1Random frame 1
    assert sample.side == "left" and sample.sample_id == "B1Random/SK_color_1" and sample.image[0, 0, 0] == 10
    stb_metres = truth["B1Random"][1] / 1000.0
    expected = reorder(stb_metres, STB_NAMES, ["palm"] + OPENPOSE_NAMES[1:])
    np.testing.assert_allclose(sample.keypoints_3d[1:], expected[1:], atol=1e-6)
    palm, ring_mcp = stb_metres[0], stb_metres[STB_NAMES.index("ring_mcp")]
    np.testing.assert_allclose(sample.keypoints_3d[0], ring_mcp + 2.0 * (palm - ring_mcp), atol=1e-6)
    np.testing.assert_allclose(data.palm_centres_3d[4], palm, atol=1e-6)
    np.testing.assert_allclose(sample.keypoints_2d, project(sample.keypoints_3d.astype(np.float64), SK_K) + 0.5,
                               atol=2e-3)
    np.testing.assert_allclose(project(sample.keypoints_3d, sample.camera_matrix), sample.keypoints_2d, atol=2e-3)
    assert sample.visible.all()
    palm_root = Stb(root, split="test", root_joint="palm")[4]
    np.testing.assert_allclose(palm_root.keypoints_3d[0], palm, atol=1e-6)
    np.testing.assert_allclose(palm_root.keypoints_3d[1:], sample.keypoints_3d[1:])


def test_stb_bumblebee_right_camera_and_default_train_split(stb_root):
    root, truth = stb_root
    hand_mm = truth["B1Counting"][0]
    scipy.io.savemat(root / "labels" / "B1Counting_BB.mat", {"handPara": hand_mm.T[:, :, None]})
    write_image(root / "images" / "B1Counting" / "BB_right_0.png", 480, 640)
    sample = Stb(root, sequences=["B1Counting"], camera="BB_right")[0]
    # The right camera sees the left camera's points shifted by the 120.054 mm baseline.
    shifted = (hand_mm - np.array([120.054, 0.0, 0.0])) / 1000.0
    np.testing.assert_allclose(sample.keypoints_3d[5], shifted[STB_NAMES.index("index_mcp")], atol=1e-6)
    assert sample.sample_id == "B1Counting/BB_right_0"
    with pytest.raises(DatasetError, match="B2Counting: no image folder"):
        Stb(root, split="train")


def test_stb_bad_label_files(stb_root):
    root, _ = stb_root
    label = root / "labels" / "B1Counting_SK.mat"
    label.write_bytes(b"MATLAB 5.0 garbage" * 3)
    with pytest.raises(DatasetError, match=f"{label}: not a readable MATLAB file"):
        Stb(root, split="test")
    scipy.io.savemat(label, {"other": np.zeros(3)})
    with pytest.raises(DatasetError, match="has no variable 'handPara'"):
        Stb(root, split="test")
    scipy.io.savemat(label, {"handPara": np.zeros((3, 20, 4))})
    with pytest.raises(DatasetError, match=r"'handPara' must have shape \(3, 21, frames\), got \(3, 20, 4\)"):
        Stb(root, split="test")
    scipy.io.savemat(label, {"handPara": np.full((3, 21, 4), np.nan)})
    with pytest.raises(DatasetError, match="'handPara' has non-finite values"):
        Stb(root, split="test")
    label.unlink()
    with pytest.raises(DatasetError, match="STB label file: no such file"):
        Stb(root, split="test")


# --------------------------------------------------------------------------------------------------
# MTC

MTC_SEQ, MTC_FRAME = "171026_pose1", "00002975"


def mtc_camera(angle):
    c, s = np.cos(angle), np.sin(angle)
    return {"K": np.array([[150.0, 0.0, 99.5], [0.0, 150.0, 74.5], [0.0, 0.0, 1.0]]),
            "R": np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]),
            "t": np.array([[5.0], [-3.0], [40.0]]),
            "distCoef": np.array([-0.2, 0.05, 0.001, -0.002, 0.01])}


def mtc_pixels_by_hand(point_world_cm, calib):
    """OpenCV's distortion written out for one point (camera pixels, centres at integers)."""
    x_cam = calib["R"] @ point_world_cm + calib["t"][:, 0]
    a, b = x_cam[0] / x_cam[2], x_cam[1] / x_cam[2]
    k1, k2, p1, p2, k3 = calib["distCoef"]
    r2 = a ** 2 + b ** 2
    scale = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    a_d = a * scale + 2 * p1 * a * b + p2 * (r2 + 2 * a ** 2)
    b_d = b * scale + p1 * (r2 + 2 * b ** 2) + 2 * p2 * a * b
    fx, fy, cx, cy = calib["K"][0, 0], calib["K"][1, 1], calib["K"][0, 2], calib["K"][1, 2]
    return np.array([fx * a_d + cx, fy * b_d + cy])


def mtc_view(inside=21, occluded=0, overlap=False):
    return {"insideImg": [1] * inside + [0] * (21 - inside), "occluded": [1] * occluded + [0] * (21 - occluded),
            "overlap": overlap}


@pytest.fixture
def mtc_root(tmp_path):
    rng = np.random.default_rng(2)
    right = rng.uniform(-8.0, 8.0, (21, 3))  # a ~16 cm hand around the origin, world cm, OpenPose order
    left = rng.uniform(-8.0, 8.0, (21, 3)) + np.array([20.0, 0.0, 0.0])
    tiny = rng.uniform(-0.5, 0.5, (21, 3))  # ~1 cm: about 4 pixels across
    persons = [
        {"seqName": MTC_SEQ, "frame_str": MTC_FRAME, "id": 0, "body": {},
         "right_hand": {"landmarks": right.reshape(-1).tolist(),
                        "2D": {0: mtc_view(), 1: mtc_view(occluded=1), 2: mtc_view(overlap=True)}},
         "left_hand": {"landmarks": left.reshape(-1).tolist(), "2D": {0: mtc_view(inside=20)}}},
        {"seqName": MTC_SEQ, "frame_str": MTC_FRAME, "id": 1, "body": {},
         "right_hand": {"landmarks": tiny.reshape(-1).tolist(), "2D": {1: mtc_view()}}},
    ]
    test_person = {"seqName": "171204_pose5", "frame_str": "00000100", "id": 0, "body": {},
                   "left_hand": {"landmarks": left.reshape(-1).tolist(), "2D": {1: mtc_view()}}}
    annotation = {"training_data": persons, "testing_data": [test_person]}
    calibration = {MTC_SEQ: {0: mtc_camera(0.1), 1: mtc_camera(-0.2), 2: mtc_camera(0.0)},
                   "171204_pose5": {1: mtc_camera(0.3)}}
    (tmp_path / "annotation").mkdir()
    with open(tmp_path / "annotation" / "annotation.pkl", "wb") as f:
        pickle.dump(annotation, f)
    with open(tmp_path / "annotation" / "camera_data.pkl", "wb") as f:
        pickle.dump(calibration, f)
    for camera in (0, 1):
        write_image(tmp_path / "hdImgs" / MTC_SEQ / MTC_FRAME / f"00_{camera:02d}_{MTC_FRAME}.jpg", 150, 200, 77)
    return tmp_path, annotation, calibration


def test_mtc_filter_frames_units_and_distortion(mtc_root):
    root, annotation, calibration = mtc_root
    data = Mtc(root, "training")
    assert [tuple(v) for v in data.views] == [(MTC_SEQ, MTC_FRAME, 0, 0, "right")]
    assert data.skipped == {"occluded": 1, "overlaps another hand": 1, "outside the image": 1, "too small": 1}
    sample = data[0]
    assert sample.side == "right" and sample.sample_id == f"{MTC_SEQ}/{MTC_FRAME}/00/0/right"
    assert sample.image.shape == (150, 200, 3) and abs(int(sample.image[0, 0, 0]) - 77) <= 2
    calib = calibration[MTC_SEQ][0]
    world = np.asarray(annotation["training_data"][0]["right_hand"]["landmarks"]).reshape(21, 3)
    np.testing.assert_allclose(sample.keypoints_3d, (world @ calib["R"].T + calib["t"][:, 0]) / 100.0, atol=1e-6)
    for joint in (0, 4, 9, 20):  # same order in, same order out: OpenPose
        np.testing.assert_allclose(sample.keypoints_2d[joint], mtc_pixels_by_hand(world[joint], calib) + 0.5,
                                   atol=1e-3)
    np.testing.assert_allclose(sample.camera_matrix[:2, 2], [100.0, 75.0])
    assert sample.visible.all()
    loose = Mtc(root, "training", max_occluded=1, skip_overlap=False, min_hand_px=0.0)
    assert [v.camera for v in loose.views] == [0, 1, 2, 1] and loose.skipped == {"outside the image": 1}
    occluded_view = loose[1]
    assert not occluded_view.visible[0] and occluded_view.visible[1:].all()  # the self-occluded keypoint
    testing = Mtc(root, "testing")
    assert [v.sequence for v in testing.views] == ["171204_pose5"] and testing.views[0].side == "left"


def test_mtc_hand_check_file_and_bad_files(mtc_root, tmp_path):
    root, annotation, calibration = mtc_root
    check = root / "a4_hands_annotated.txt"
    check.write_text(f"{MTC_SEQ} {MTC_FRAME} righ False\n{MTC_SEQ} {MTC_FRAME} left True\n")
    checked = Mtc(root, "training", hand_check_file=check)
    # Both persons' right hands of that frame are dropped (3 + 1 views); the left hand stays listed as True.
    assert len(checked) == 0 and checked.skipped["manual check"] == 4
    check.write_text(f"{MTC_SEQ} {MTC_FRAME} righ maybe\n")
    with pytest.raises(DatasetError, match="line 1 is not"):
        Mtc(root, "training", hand_check_file=check)

    path = root / "annotation" / "annotation.pkl"
    bad = {"training_data": [dict(annotation["training_data"][0])], "testing_data": []}
    bad["training_data"][0]["right_hand"] = {"landmarks": [0.0] * 60, "2D": {0: mtc_view()}}
    path.write_bytes(pickle.dumps(bad))
    with pytest.raises(DatasetError, match=r"right_hand\) 'landmarks' must hold 63 numbers, got 60"):
        Mtc(root, "training")
    bad["training_data"][0]["right_hand"] = {"landmarks": [np.nan] * 63, "2D": {}}
    path.write_bytes(pickle.dumps(bad))
    with pytest.raises(DatasetError, match="'landmarks' has non-finite values"):
        Mtc(root, "training")
    path.write_bytes(pickle.dumps({"training_data": annotation["training_data"]}))
    with pytest.raises(DatasetError, match="expected a dict with key 'testing_data'"):
        Mtc(root, "testing")
    calib_path = root / "annotation" / "camera_data.pkl"
    calib_path.write_bytes(pickle.dumps({MTC_SEQ: {1: calibration[MTC_SEQ][1]}}))
    with pytest.raises(DatasetError, match=f"sequence {MTC_SEQ} camera 0: no calibration"):
        Mtc(root, "training")
    calib_path.write_bytes(pickle.dumps({MTC_SEQ: {0: dict(calibration[MTC_SEQ][0], R=np.eye(2))}}))
    with pytest.raises(DatasetError, match=r"'R' must be a finite array of shape \(3, 3\)"):
        Mtc(root, "training")
    assert_hostile_refused(calib_path, tmp_path / "pwned_calib", lambda: Mtc(root, "training"))
    assert_hostile_refused(path, tmp_path / "pwned", lambda: Mtc(root, "training"))
    calib_path.unlink()
    with pytest.raises(DatasetError, match="MTC calibration: no such file"):
        Mtc(root, "training")


# --------------------------------------------------------------------------------------------------
# MPII+NZSL


@pytest.fixture
def mpii_root(tmp_path):
    split = tmp_path / "hand_labels" / "manual_test"
    split.mkdir(parents=True)
    rng = np.random.default_rng(3)
    points = {}
    for name, is_left in (("Ricki_unit_8.flv_000003_l", 1), ("Berlin_000002_r", 0)):
        pts = np.concatenate([rng.uniform((5.0, 5.0), (75.0, 45.0), (21, 2)), np.ones((21, 1))], axis=1)
        pts[3, 2] = 0           # an invisible point
        pts[7, :2] = (90.0, 10.0)  # a point outside the 80 x 50 image
        (split / f"{name}.json").write_text(json.dumps({"hand_pts": pts.tolist(), "is_left": is_left,
                                                        "head_size": 12.5}))
        write_image(split / f"{name}.jpg", 50, 80)
        points[name] = pts
    return tmp_path, points


def test_mpii_nzsl_reads_2d_labels(mpii_root):
    root, points = mpii_root
    data = MpiiNzsl(root, "manual_test")
    assert len(data) == 2 and data.sides == ["right", "left"]  # sorted by file name: Berlin, Ricki
    sample = data[1]
    assert sample.side == "left" and sample.sample_id == "manual_test/Ricki_unit_8.flv_000003_l"
    assert sample.keypoints_3d is None and sample.camera_matrix is None
    np.testing.assert_allclose(sample.keypoints_2d, points["Ricki_unit_8.flv_000003_l"][:, :2] + 0.5)
    assert not sample.visible[3] and not sample.visible[7] and sample.visible.sum() == 19
    assert len(MpiiNzsl(root / "hand_labels", "manual_test")) == 2


def test_mpii_nzsl_bad_files(mpii_root):
    root, points = mpii_root
    split = root / "hand_labels" / "manual_test"
    with pytest.raises(DatasetError, match="MPII\\+NZSL manual_train: no such folder"):
        MpiiNzsl(root, "manual_train")
    (split / "Berlin_000002_r.jpg").unlink()
    with pytest.raises(DatasetError, match="image: no such file .*Berlin_000002_r.jpg"):
        MpiiNzsl(root)[0]
    bad = split / "Berlin_000002_r.json"
    bad.write_text(json.dumps({"hand_pts": points["Berlin_000002_r"][:20].tolist(), "is_left": 0}))
    with pytest.raises(DatasetError, match=r"Berlin_000002_r.json: 'hand_pts' must have shape \(21, 3\)"):
        MpiiNzsl(root)
    bad.write_text("{not json")
    with pytest.raises(DatasetError, match="Berlin_000002_r.json: not valid JSON"):
        MpiiNzsl(root)


# --------------------------------------------------------------------------------------------------
# Preprocessing


def test_knuckle_length_and_rescale():
    rng = np.random.default_rng(4)
    hand = rng.normal(size=(21, 3))
    hand[9], hand[10] = (1.0, 2.0, 3.0), (1.3, 2.4, 3.0)  # middle MCP -> PIP: 0.5 long
    assert middle_knuckle_length(hand) == pytest.approx(0.5)
    for root in (0, 5):
        out = rescale_to_knuckle(hand, 0.02, root=root)
        assert middle_knuckle_length(out) == pytest.approx(0.02)
        np.testing.assert_allclose(out[root], hand[root])
        np.testing.assert_allclose(out - out[root], 0.04 * (hand - hand[root]), atol=1e-12)
    degenerate = hand.copy()
    degenerate[10] = degenerate[9]
    with pytest.raises(ValueError, match="zero length"):
        rescale_to_knuckle(degenerate, 0.02)
    with pytest.raises(ValueError, match=r"shape \(21, 3\)"):
        middle_knuckle_length(hand[:20])


def test_reference_knuckle_length_is_our_models_middle_bone(embedded_model_path):
    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.body.hand_model import make_hand_model
    from fmocap_jax.body.skeleton import JOINT_NAMES

    model = load_smplx(embedded_model_path)
    rest_joints = np.asarray(model.J_template, np.float64)
    bone = rest_joints[JOINT_NAMES.index("right_middle2")] - rest_joints[JOINT_NAMES.index("right_middle1")]
    length = reference_knuckle_length(model, make_hand_model(model, "right"))
    assert 0.01 < length < 0.06
    assert length == pytest.approx(np.linalg.norm(bone), abs=1e-6)


def test_wrist_from_palm():
    np.testing.assert_allclose(wrist_from_palm([1.0, 2.0, 3.0], [1.5, 1.0, 3.0]), [0.5, 3.0, 3.0])


def projective_sample(rng, side="left", height=40, width=60):
    camera_matrix = np.array([[80.0, 0.0, 31.0], [0.0, 80.0, 19.0], [0.0, 0.0, 1.0]])
    points = random_hand(rng, (0.0, 0.0, 0.5), spread=0.08)
    return HandSample(
        image=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
        keypoints_2d=project(points, camera_matrix).astype(np.float32),
        visible=rng.random(21) > 0.3, side=side, keypoints_3d=points.astype(np.float32),
        hand_pose=rng.normal(size=(15, 3)).astype(np.float32), global_orient=rng.normal(size=3).astype(np.float32),
        camera_matrix=camera_matrix.astype(np.float32), dataset="test", sample_id="s0")


def test_mirror_twice_is_identity_and_mirror_is_a_reflection():
    from scipy.spatial.transform import Rotation

    sample = projective_sample(np.random.default_rng(5))
    twice = mirror_sample(mirror_sample(sample))
    for field in ("image", "keypoints_2d", "visible", "keypoints_3d", "hand_pose", "global_orient", "camera_matrix"):
        np.testing.assert_allclose(getattr(twice, field), getattr(sample, field), atol=1e-5, err_msg=field)
    assert twice.side == "left"
    right = mirror_sample_to_right(sample)
    assert right.side == "right" and mirror_sample_to_right(right) is right
    check_hand_sample(right)
    np.testing.assert_allclose(right.keypoints_3d, sample.keypoints_3d * [-1.0, 1.0, 1.0])
    np.testing.assert_allclose(right.keypoints_2d[:, 0], 60.0 - sample.keypoints_2d[:, 0], atol=1e-5)
    # The mirrored camera projects the mirrored 3D onto the mirrored 2D.
    np.testing.assert_allclose(project(right.keypoints_3d, right.camera_matrix), right.keypoints_2d, atol=1e-3)
    # Rotations become M R M (M = diag(-1, 1, 1)).
    m = np.diag([-1.0, 1.0, 1.0])
    for before, after in ((sample.global_orient, right.global_orient), (sample.hand_pose[4], right.hand_pose[4])):
        np.testing.assert_allclose(Rotation.from_rotvec(after).as_matrix(),
                                   m @ Rotation.from_rotvec(before).as_matrix() @ m, atol=1e-5)


def test_mirrored_keypoints_land_on_the_flipped_pixels():
    height, width = 40, 60
    rows, cols = np.arange(21) + 5, (np.arange(21) * 7) % 53 + 3
    image = np.zeros((height, width, 3), np.uint8)
    image[rows, cols] = (0, 0, 255)
    sample = HandSample(image=image, keypoints_2d=np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float32),
                        visible=np.ones(21, bool), side="left")
    right = mirror_sample_to_right(sample)
    hit = right.image[np.floor(right.keypoints_2d[:, 1]).astype(int), np.floor(right.keypoints_2d[:, 0]).astype(int)]
    np.testing.assert_array_equal(hit, np.tile([0, 0, 255], (21, 1)))
    assert np.count_nonzero(right.image[..., 2]) == 21 and right.image[rows[0], cols[0], 2] == 0
