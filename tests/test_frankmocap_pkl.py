"""`fmocap run --export pkl` against FrankMocap's `save_pred_to_pkl` (its demo's `--save_pred_pkl`).

One run: conftest's `network_run` (`fmocap run --export pkl` on the shared 8-frame demo clip with both
networks, initialised weights, copy-and-paste; `test_pipeline_run.py`'s copy-and-paste test reads it
too), then the pickles are checked key by key against the table below (written from FrankMocap's
`integration/copy_and_paste.py`, `bodymocap/body_mocap_api.py`, `handmocap/hand_mocap_api.py`,
`mocap_utils/demo_utils.py`), the networks' own wrists and hand outputs against a rerun of the module
stage, the 49 joints against FrankMocap's rule applied to `smplx`'s own output, and the mesh as
FrankMocap's reader (`demo/demo_visualize_prediction.py`) rebuilds it (these recomputations on
`CHECKED_FRAMES`, a frame of each chunk). Missing modules, the extra regressor option and older run
folders are checked on the same run's records, without another run.
"""

from __future__ import annotations

import json
import pickle
import pickletools
import shutil
from collections import OrderedDict

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
import smplx
import torch

from fmocap_jax.body.body_model import SmplxParams, load_smplx, smplx_forward
from fmocap_jax.body.spin_joints import default_extra_regressor
from fmocap_jax.errors import FmocapError
from fmocap_jax.geometry.camera import CropInfo, body_camera_to_image
from fmocap_jax.geometry.rotation import axis_angle_to_matrix
from fmocap_jax.integration.wrist import wrist_global_rotmats
from fmocap_jax.pipeline.exports import read_track
from fmocap_jax.pipeline.frankmocap_pkl import write_frankmocap_pickles
from fmocap_jax.pipeline.modules import NetworkRegressors
from fmocap_jax.pipeline.openpose import OpenPoseFolder
from fmocap_jax.pipeline.records import ModuleOutputs, read_frame_record, record_path
from fmocap_jax.pipeline.sources import open_source
from fmocap_jax.regressors.frankmocap import load_frankmocap_body, load_frankmocap_hand
from fmocap_jax.regressors.preprocess import hand_crop
from helpers import DEMO_CLIP_FRAMES, DEMO_CLIP_SIZE, one_line_error

NUM_FRAMES = DEMO_CLIP_FRAMES
SIZE = DEMO_CLIP_SIZE
CHECKED_FRAMES = (0, 5)
"""The frames whose pickles are checked against a recomputation (one in each chunk of 4)."""
F32 = np.float32

# FrankMocap's per-person entry without --save_mesh: key -> (type, shape, dtype); "float" is a Python
# float (224 / an int), "array-or-None" keys are None for a missing hand.
BODY_KEYS = {
    "faces": (np.ndarray, None, "int"),                     # smplx_model.faces, (F, 3)
    "bbox_scale_ratio": (float, None, None),                 # crop_bboxInfo: 224 / new_img.shape[0]
    "bbox_top_left": (np.ndarray, (2,), np.int64),           # np.array(ul) of transform(...).astype(int)
    "pred_camera": (np.ndarray, (3,), F32),                  # pred_camera.cpu().numpy().ravel()
    "pred_body_pose": (np.ndarray, (1, 72), F32),
    "pred_betas": (np.ndarray, (1, 10), F32),
    "pred_body_joints_img": (np.ndarray, (49, 3), F32),
    "pred_lhand_joints_img": (np.ndarray, (21, 3), F32),
    "pred_rhand_joints_img": (np.ndarray, (21, 3), F32),
    "left_hand_local_orient_body": (np.ndarray, (1, 3), F32),
    "left_hand_global_orient_body": (np.ndarray, (1, 3), F32),
    "right_hand_local_orient_body": (np.ndarray, (1, 3), F32),
    "right_hand_global_orient_body": (np.ndarray, (1, 3), F32),
    "pred_left_hand_pose": (np.ndarray, (1, 45), F32),
    "pred_right_hand_pose": (np.ndarray, (1, 45), F32),
}
HAND_KEYS = {
    "{side}_hand_local_orient_hand": (np.ndarray, (1, 3), F32),
    "{side}_hand_global_orient_hand": (np.ndarray, (1, 3), F32),
    "pred_{side}_hand_betas": (np.ndarray, (1, 10), F32),     # pred_res['pred_shape_params']
    "{side}_hand_camera": (np.ndarray, (3,), F32),            # pred_res['cams'][0, :]
    "{side}_hand_bbox_scale_ratio": (float, None, None),      # final_size / new_size
    "{side}_hand_bbox_top_left": (np.ndarray, (2,), np.int32),  # np.array(bbox_processed[:2])
}
TOP_KEYS = ["demo_type", "smpl_type", "image_path", "body_bbox_list", "hand_bbox_list", "save_mesh",
            "pred_output_list"]
# FrankMocap's SPIN joints: SMPL-X joints 0-21, 28, 43, 55-75, then the 9 extra, by JOINT_MAP.
SPIN45 = [*range(22), 28, 43, *range(55, 76)]
JOINT_MAP = [24, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34,
             8, 5, 45, 46, 4, 7, 21, 19, 17, 16, 18, 20, 47, 48, 49, 50, 51, 52, 53, 24, 26, 25, 28, 27]
OPENPOSE_SMPLX = [55, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7, 56, 57, 58, 59, 60, 61, 62, 63, 64, 65]
EXTRA_ROWS = [i for i, j in enumerate(JOINT_MAP) if j >= 45]
# smplx_hand_to_panoptic of smpl.py over [wrist] + 15 finger joints + 5 fingertip vertex joints
PANOPTIC = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]
HAND_SOURCE = {"left": [20, *range(25, 40), *range(66, 71)], "right": [21, *range(40, 55), *range(71, 76)]}
CHAIN = {"left": (0, 3, 6, 9, 13, 16, 18), "right": (0, 3, 6, 9, 14, 17, 19)}  # the wrist's parents
WRIST = {"left": 20, "right": 21}


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


@pytest.fixture(scope="module")
def run(network_run):
    """The folder of conftest's `network_run` (read-only)."""
    return network_run[0]


def _load(out, frame: int) -> dict:
    with open(out / "mocap" / f"clip_{frame:012d}_prediction_result.pkl", "rb") as f:
        return pickle.load(f)


def _records(out):
    return [read_frame_record(record_path(out, i)) for i in range(NUM_FRAMES)]


def _people(records):
    return {(f, p): {k: v[p] for k, v in r.arrays.items()} for f, r in enumerate(records) for p in range(r.num_people)}


def _video(run):
    """The run's input."""
    return json.loads((run / "run.json").read_text())["input"]


def _rot(aa) -> np.ndarray:
    return np.asarray(axis_angle_to_matrix(jnp.asarray(np.reshape(aa, 3), jnp.float64)))


def _chain(rotmats, side) -> np.ndarray:
    g = np.eye(3)
    for j in CHAIN[side]:
        g = g @ np.asarray(rotmats[j], np.float64)
    return g


def _check_type(key, value, spec):
    kind, shape, dtype = spec
    assert type(value) is kind, (key, type(value))
    if kind is np.ndarray:
        if shape is not None:
            assert value.shape == shape, (key, value.shape)
        if dtype == "int":
            assert value.dtype.kind in "iu" and value.ndim == 2 and value.shape[1] == 3, key
        else:
            assert value.dtype == dtype, (key, value.dtype)


def _frankmocap_image_points(points, camera, scale, top_left):
    """FrankMocap's `convert_smpl_to_bbox` (scale, then translate) and `convert_bbox_to_oriIm`."""
    p = np.asarray(points, np.float64).copy()
    p *= camera[0]
    p[:, :2] += camera[1:]
    p *= 112.0
    p /= scale
    p[:, :2] += np.asarray(top_left) + 112.0 / scale
    return p


def _reader_body(embedded_model_path, person):
    """What FrankMocap's reader (`__calc_mesh`, `_calc_body_mesh`) computes from a person, with the
    `smplx` package itself: SMPL-X vertices and joints of `pred_body_pose` (its last two joints, the
    palms, dropped as its SMPLX wrapper does), betas and hand poses."""
    ref = smplx.SMPLX(model_path=str(embedded_model_path), ext="npz", use_pca=False, num_betas=10,
                      num_expression_coeffs=10)
    pose = torch.from_numpy(person["pred_body_pose"])
    with torch.no_grad():
        out = ref(global_orient=pose[:, :3], body_pose=pose[:, 3:66], betas=torch.from_numpy(person["pred_betas"]),
                  left_hand_pose=torch.from_numpy(person["pred_left_hand_pose"]),
                  right_hand_pose=torch.from_numpy(person["pred_right_hand_pose"]))
    return out.vertices[0].numpy().astype(np.float64), out.joints[0].numpy().astype(np.float64)


# --------------------------------------------------------------------------------------------------


def test_every_key_type_and_shape_is_frankmocaps(run, model):
    for frame in range(NUM_FRAMES):
        data = _load(run, frame)
        assert type(data) is OrderedDict and list(data) == TOP_KEYS
        assert data["demo_type"] == "frank" and data["smpl_type"] == "smplx" and data["save_mesh"] is False
        assert len(data["body_bbox_list"]) == len(data["hand_bbox_list"]) == len(data["pred_output_list"]) == 1
        assert data["body_bbox_list"][0].shape == (4,)
        assert set(data["hand_bbox_list"][0]) == {"left_hand", "right_hand"}
        (person,) = data["pred_output_list"]
        expected = dict(BODY_KEYS)
        for side in ("left", "right"):
            expected.update({k.format(side=side): v for k, v in HAND_KEYS.items()})
        assert set(person) == set(expected) and len(person) == 27
        assert not any("vertices" in key for key in person)  # save_mesh False
        for key, spec in expected.items():
            _check_type(key, person[key], spec)
            if isinstance(person[key], np.ndarray) and person[key].dtype.kind == "f":
                assert np.isfinite(person[key]).all(), key
        np.testing.assert_array_equal(person["faces"], np.asarray(model.faces))


def test_pickles_load_with_numpy_1_names(run):
    """NumPy 1 (FrankMocap's environment) cannot import NumPy 2's `numpy._core`: the arrays are
    pickled under `numpy.core.multiarray`, which both load."""
    data = (run / "mocap" / "clip_000000000000_prediction_result.pkl").read_bytes()
    assert b"numpy._core" not in data
    names = {arg for op, arg, _ in pickletools.genops(data) if op.name in ("GLOBAL", "STACK_GLOBAL")}
    assert names == {"collections OrderedDict", "numpy.core.multiarray _reconstruct", "numpy ndarray", "numpy dtype"}


def test_the_networks_own_wrists_and_hand_outputs(run, model, demo_clip, network_files):
    """`*_orient_body`: the body network's wrist (local) and on its chain (global);
    `*_global_orient_hand`: the hand network's; `*_local_orient_hand`: Γ of it, which copy-and-paste
    pastes into `pred_body_pose`; hand betas, cameras and crops: the hand module's. Checked against a
    rerun of the module stage on the frame."""
    body_file, hand_file = network_files
    nets = NetworkRegressors(model, load_frankmocap_body(body_file), load_frankmocap_hand(hand_file))
    folder = OpenPoseFolder(demo_clip.keypoints_dir, NUM_FRAMES)
    for frame in (f for f in open_source(demo_clip.video).frames() if f.index in CHECKED_FRAMES):
        dets = folder.detections(frame.index, frame.name, frame.image.shape)
        (pred,), = nets.predict([(frame, dets)])
        person = _load(run, frame.index)["pred_output_list"][0]
        rotmats = np.asarray(pred.body.rotmats, np.float64)
        pose = person["pred_body_pose"].reshape(24, 3)
        for side, hand in (("left", pred.left_hand), ("right", pred.right_hand)):
            w = WRIST[side]
            np.testing.assert_allclose(_rot(person[f"{side}_hand_local_orient_body"]), rotmats[w], atol=2e-5)
            np.testing.assert_allclose(_rot(person[f"{side}_hand_global_orient_body"]),
                                       _chain(rotmats, side) @ rotmats[w], atol=2e-5)
            np.testing.assert_allclose(person[f"{side}_hand_global_orient_hand"][0], hand.params.global_orient,
                                       atol=1e-5)
            gamma = _chain(rotmats, side).T @ _rot(hand.params.global_orient)
            np.testing.assert_allclose(_rot(person[f"{side}_hand_local_orient_hand"]), gamma, atol=2e-5)
            np.testing.assert_allclose(_rot(pose[w]), gamma, atol=2e-5)  # the pasted wrist
            np.testing.assert_allclose(person[f"pred_{side}_hand_betas"][0], hand.params.betas, atol=1e-5)
            np.testing.assert_allclose(person[f"{side}_hand_camera"], hand.camera, atol=1e-5)
            np.testing.assert_allclose(person[f"pred_{side}_hand_pose"].reshape(15, 3), hand.params.hand_pose,
                                       atol=1e-5)
            h = ("left", "right").index(side)
            _, crop = hand_crop(frame.image, pred.hand_boxes[h], side)
            assert person[f"{side}_hand_bbox_scale_ratio"] == float(crop.scale_ratio)
            np.testing.assert_array_equal(person[f"{side}_hand_bbox_top_left"], crop.top_left)
        for j in (22, 23):  # SPIN's palms, as the body network gave them
            np.testing.assert_allclose(_rot(pose[j]), rotmats[j], atol=2e-5)
        np.testing.assert_allclose(person["pred_camera"], pred.body.camera, atol=1e-6)
        assert person["bbox_scale_ratio"] == pytest.approx(float(pred.body_crop.scale_ratio), rel=1e-9)
        np.testing.assert_array_equal(person["bbox_top_left"], pred.body_crop.top_left)


def test_49_joints_and_the_mesh_as_frankmocaps_reader_rebuilds_them(run, model, embedded_model_path):
    """FrankMocap's rule on `smplx`'s own output of the pkl's parameters gives the pkl's 49 and hand
    joints; the first 25 (OpenPose) are the track's SMPL-X joints; the extra rows are our default
    regressor applied to the image-space vertices; the reader's mesh lands where ours does."""
    track = read_track(run / "tracks" / "track_000.npz")
    extra = default_extra_regressor(model).astype(np.float64)
    for frame in CHECKED_FRAMES:
        person = _load(run, frame)["pred_output_list"][0]
        cam, scale, top_left = person["pred_camera"], person["bbox_scale_ratio"], person["bbox_top_left"]
        vertices, joints = _reader_body(embedded_model_path, person)
        vertices_img = _frankmocap_image_points(vertices, cam, scale, top_left)
        joints49 = np.concatenate([joints[SPIN45], extra @ vertices])[JOINT_MAP]
        np.testing.assert_allclose(person["pred_body_joints_img"], _frankmocap_image_points(joints49, cam, scale,
                                                                                          top_left), atol=2e-3)
        for side, key in (("left", "pred_lhand_joints_img"), ("right", "pred_rhand_joints_img")):
            hand = joints[HAND_SOURCE[side]][PANOPTIC]
            np.testing.assert_allclose(person[key], _frankmocap_image_points(hand, cam, scale, top_left), atol=2e-3)
        np.testing.assert_allclose(person["pred_body_joints_img"][:25, :2], track["joints_image"][frame][OPENPOSE_SMPLX],
                                   atol=2e-3)
        np.testing.assert_allclose(person["pred_body_joints_img"][EXTRA_ROWS], extra @ vertices_img, atol=2e-3)
        # the reader's mesh is ours: the track's parameters through our forward and body camera
        params = SmplxParams(*(jnp.asarray(track[f][frame]) for f in SmplxParams._fields))
        crop = CropInfo(jnp.asarray(track["crop_scale"][frame]), jnp.asarray(track["crop_top_left"][frame]))
        ours = body_camera_to_image(smplx_forward(model, params).vertices, jnp.asarray(track["camera"][frame]), crop)
        np.testing.assert_allclose(vertices_img, np.asarray(ours), atol=2e-3)


def test_an_extra_joint_regressor_file_gives_the_extra_rows(run, model, tmp_path, embedded_model_path):
    rng = np.random.default_rng(0)
    regressor = rng.random((9, model.num_vertices)) * (rng.random((9, model.num_vertices)) < 0.01)
    regressor /= regressor.sum(axis=1, keepdims=True)  # a joint regressor: each row a vertex average
    path = tmp_path / "J_regressor_extra_smplx.npy"
    np.save(path, regressor.astype(np.float32))
    records = _records(run)
    out = tmp_path / "out"
    out.mkdir()
    write_frankmocap_pickles(out, model, _video(run), records, _people(records), path)
    for frame in CHECKED_FRAMES:
        person = _load(out, frame)["pred_output_list"][0]
        vertices, _ = _reader_body(embedded_model_path, person)
        vertices_img = _frankmocap_image_points(vertices, person["pred_camera"], person["bbox_scale_ratio"],
                                                person["bbox_top_left"])
        np.testing.assert_allclose(person["pred_body_joints_img"][EXTRA_ROWS],
                                   regressor.astype(np.float32).astype(np.float64) @ vertices_img, atol=2e-3)
        default = _load(run, frame)["pred_output_list"][0]["pred_body_joints_img"]
        others = [i for i in range(49) if i not in EXTRA_ROWS]
        np.testing.assert_array_equal(person["pred_body_joints_img"][others], default[others])


def test_image_paths_a_video_frame_written_beside_the_pkl_and_a_folder_file(run, model, demo_clip, tmp_path):
    frames = list(open_source(demo_clip.video).frames())
    for frame in frames:
        path = _load(run, frame.index)["image_path"]
        assert path == str((run / "mocap" / f"{frame.name}.jpg").absolute())
        image = cv2.imread(path)
        assert image.shape == (*SIZE, 3) and np.abs(image.astype(int) - frame.image.astype(int)).mean() < 3.0
    folder = tmp_path / "images"
    folder.mkdir()
    for frame in frames:
        cv2.imwrite(str(folder / f"{frame.name}.png"), frame.image)
    records = _records(run)
    out = tmp_path / "out"
    out.mkdir()
    write_frankmocap_pickles(out, model, folder, records, _people(records))
    for frame in frames:
        assert _load(out, frame.index)["image_path"] == str((folder / f"{frame.name}.png").absolute())
    assert not list((out / "mocap").glob("*.jpg"))


def test_missing_modules_give_frankmocaps_none_entries_and_the_fit(run, model, tmp_path):
    """A hand whose network did not run: its `*_hand` keys, betas, camera and crop are None (as
    FrankMocap writes for a missing hand). A body whose network did not run: the `*_orient_body` are
    the integrated body's wrists and the palms zero."""
    records = _records(run)
    people = _people(records)
    person = dict(people[(0, 0)])
    missing = ModuleOutputs.missing()._asdict()
    for key in ("body_wrist_local", "body_wrist_global", "body_palms"):
        person[key] = missing[key]
    for key in ("hand_global_orient", "hand_local_orient", "hand_camera", "hand_betas", "hand_crop_scale",
                "hand_crop_top_left"):
        person[key] = person[key].copy()
        person[key][0] = np.nan
    people[(0, 0)] = person
    out = tmp_path / "out"
    out.mkdir()
    write_frankmocap_pickles(out, model, _video(run), records, people)
    entry = _load(out, 0)["pred_output_list"][0]
    for key in HAND_KEYS:
        assert entry[key.format(side="left")] is None, key
        _check_type(key, entry[key.format(side="right")], HAND_KEYS[key])
    assert entry["pred_left_hand_pose"].shape == (1, 45)
    np.testing.assert_array_equal(entry["pred_body_pose"].reshape(24, 3)[22:], 0.0)
    params = SmplxParams(*(jnp.asarray(person[f]) for f in SmplxParams._fields))
    fitted = np.asarray(wrist_global_rotmats(params), np.float64)
    for h, side in enumerate(("left", "right")):
        np.testing.assert_allclose(entry[f"{side}_hand_local_orient_body"][0], person["body_pose"][WRIST[side] - 1],
                                   atol=1e-6)
        np.testing.assert_allclose(_rot(entry[f"{side}_hand_global_orient_body"]), fitted[h], atol=2e-5)


def test_bad_extra_joint_regressor_exits_2_with_one_line(tmp_path, capsys, model, demo_clip, embedded_model_path):
    base = ["run", str(demo_clip.video), "--keypoints", str(demo_clip.keypoints_dir), "--smplx-model", str(embedded_model_path),
            "--export", "pkl", "--quiet"]
    wrong = tmp_path / "wrong_shape.npy"
    np.save(wrong, np.zeros((9, 10)))
    nan = tmp_path / "nan.npy"
    bad = np.full((9, model.num_vertices), 0.0)
    bad[0, 0] = np.nan
    np.save(nan, bad)
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(b"not an npy file")
    for path, needle in ((wrong, "(9, 10)"), (nan, "non-finite"), (garbage, "garbage.npy"),
                         (tmp_path / "absent.npy", "absent.npy")):
        one_line_error(capsys, [*base, "--out", str(tmp_path / "o"), "--extra-joint-regressor", str(path)], needle)
    one_line_error(capsys, ["run", str(demo_clip.video), "--keypoints", str(demo_clip.keypoints_dir), "--out",
                            str(tmp_path / "o"), "--extra-joint-regressor", str(wrong)], "--export pkl")


def test_a_run_folder_of_an_older_version_is_refused_on_resume(network_run, tmp_path, capsys):
    run, argv = network_run
    old = tmp_path / "old"
    shutil.copytree(run, old)
    record = old / "frames" / "000000.npz"
    with np.load(record) as data:
        arrays = {k: data[k] for k in data.files if k not in ModuleOutputs._fields}
    np.savez(record, **arrays)
    with pytest.raises(FmocapError, match="older"):
        read_frame_record(record)
    same_command = [str(old) if arg == str(run) else arg for arg in argv]  # the run's own options
    one_line_error(capsys, [*same_command, "--resume"], "older")
