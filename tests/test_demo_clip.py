"""The demo clip (`pipeline/demo_clip.py`): the files it writes, and that they show the known truth.

One short clip (24 frames, 1 s at 24 fps: a little over one wave) is written once for the module.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import full_pose, load_smplx, shape_coefficients
from fmocap_jax.geometry.camera import CropInfo, crop_to_image, project_body_weak_perspective
from fmocap_jax.integration.keypoints import OPENPOSE_BODY25_HANDS
from fmocap_jax.integration.kinematics import keypoints_3d
from fmocap_jax.integration.objective import JOINT_LIMITS
from fmocap_jax.pipeline.demo_clip import (DETECTION_CONFIDENCE, PERSON_HEIGHT_FRACTION, read_demo_truth,
                                           waving_motion, write_demo_clip)
from fmocap_jax.pipeline.openpose import OpenPoseFolder
from fmocap_jax.pipeline.sources import open_source

NUM_FRAMES = 24
SIZE = (480, 640)
NOISE_PX = 2.0
_KP = {name: i for i, name in enumerate(OPENPOSE_BODY25_HANDS.keypoint_names)}


@pytest.fixture(scope="module")
def model():
    return load_smplx(None)


@pytest.fixture(scope="module")
def clip(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    (out / "keypoints").mkdir()
    (out / "keypoints" / f"clip_{NUM_FRAMES:012d}_keypoints.json").write_text("{}")  # of an earlier, longer clip
    return write_demo_clip(out, model, num_frames=NUM_FRAMES, size=SIZE, noise_px=NOISE_PX, seed=3)


def _read_video(path):
    return [frame.image for frame in open_source(path).frames()]


def _read_json_keypoints(path) -> np.ndarray:
    (person,) = json.loads(path.read_text())["people"]
    flat = person["pose_keypoints_2d"] + person["hand_left_keypoints_2d"] + person["hand_right_keypoints_2d"]
    return np.asarray(flat, np.float64).reshape(-1, 3)


def test_writes_the_files_and_nothing_else(clip):
    """Also: no temporary files left, and an earlier clip's extra keypoint file removed."""
    out = clip.video.parent
    assert sorted(p.name for p in out.iterdir()) == ["clip.mp4", "keypoints", "truth.npz"]
    names = [p.name for p in sorted(clip.keypoints_dir.iterdir())]
    assert names == [f"clip_{i:012d}_keypoints.json" for i in range(NUM_FRAMES)]
    assert list(clip.keypoint_files) == sorted(clip.keypoints_dir.iterdir())
    folder = OpenPoseFolder(clip.keypoints_dir, NUM_FRAMES)
    assert folder.file_for(5, f"clip_{5:012d}") == clip.keypoint_files[5]


def test_video_reads_back(clip):
    frames = _read_video(clip.video)
    assert len(frames) == NUM_FRAMES
    assert all(f.shape == (*SIZE, 3) for f in frames)
    # The person moves; the background outside every frame's silhouette stays put (up to the codec).
    assert np.abs(frames[0].astype(int) - frames[10]).max() > 50
    still = ~clip.truth.silhouettes.any(axis=0)
    assert np.abs(frames[0].astype(int) - frames[10])[still].mean() < 2.0


def test_truth_round_trip(clip):
    truth = read_demo_truth(clip.truth_path)
    for a, b in zip(truth.params, clip.truth.params):
        np.testing.assert_array_equal(a, b)
        assert a.shape[0] == NUM_FRAMES
    for name in ("camera", "joints_image", "keypoints_image", "silhouettes"):
        np.testing.assert_array_equal(getattr(truth, name), getattr(clip.truth, name))
    assert float(truth.crop.scale_ratio) == float(clip.truth.crop.scale_ratio)
    np.testing.assert_array_equal(truth.crop.top_left, clip.truth.crop.top_left)
    assert (truth.fps, truth.image_size) == (clip.truth.fps, SIZE)
    assert truth.joints_image.shape == (NUM_FRAMES, skeleton.NUM_JOINTS, 2)
    assert truth.keypoints_image.shape == (NUM_FRAMES, 67, 2)


def test_truth_keypoints_are_the_projected_model(model, clip):
    """The stored keypoints are `synthetic_clip`'s projection of the stored parameters."""
    truth = clip.truth
    crop = CropInfo(jnp.asarray(truth.crop.scale_ratio), jnp.asarray(truth.crop.top_left))
    ids = tuple(int(i) for i in OPENPOSE_BODY25_HANDS.model_joint_ids)

    def project(params, camera):
        joints = keypoints_3d(model, full_pose(model, params), shape_coefficients(params), ids)
        return crop_to_image(project_body_weak_perspective(joints, camera), crop)

    frames = np.array([0, NUM_FRAMES // 2])
    params = type(truth.params)(*(jnp.asarray(f[frames], jnp.float32) for f in truth.params))
    points = jax.jit(jax.vmap(project))(params, jnp.asarray(truth.camera[frames], jnp.float32))
    np.testing.assert_allclose(np.asarray(points), truth.keypoints_image[frames], atol=0.05)


def test_detections_are_truth_plus_noise(clip):
    detected = np.stack([_read_json_keypoints(p) for p in clip.keypoint_files])
    np.testing.assert_allclose(detected, clip.detections, atol=1e-9)
    np.testing.assert_array_equal(detected[..., 2], DETECTION_CONFIDENCE)
    errors = np.linalg.norm(detected[..., :2] - clip.truth.keypoints_image, axis=-1)
    # Per-coordinate N(0, sigma^2): the 2D error is Rayleigh, mean sigma sqrt(pi / 2); 1608 samples.
    assert errors.mean() == pytest.approx(NOISE_PX * np.sqrt(np.pi / 2), rel=0.08)
    assert errors.max() < 6 * NOISE_PX


def test_person_fills_the_frame_and_covers_its_keypoints(clip):
    sil = clip.truth.silhouettes
    rows = np.nonzero(sil.any(axis=(0, 2)))[0]
    cols = np.nonzero(sil.any(axis=(0, 1)))[0]
    assert (rows.max() - rows.min() + 1) / SIZE[0] == pytest.approx(PERSON_HEIGHT_FRACTION, abs=0.01)
    assert rows.min() > 0 and rows.max() < SIZE[0] - 1 and cols.min() > 0 and cols.max() < SIZE[1] - 1
    inner = ["Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
             "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "hand_right_middle1", "hand_left_middle1"]
    points = clip.truth.keypoints_image[:, [_KP[n] for n in inner]]
    x, y = np.floor(points[..., 0]).astype(int), np.floor(points[..., 1]).astype(int)
    covered = sil[np.arange(NUM_FRAMES)[:, None], y, x]
    assert covered.all(), [inner[k] for k in np.nonzero(~covered.all(axis=0))[0]]


def test_motion_is_smooth_and_waves(clip):
    joints = clip.truth.joints_image  # (T, 55, 2) pixels
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1)
    assert step.max() < 25.0
    accel = np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1)
    assert accel.max() < 10.0
    # The right wrist swings side to side (a few tens of pixels each way), the elbow much less.
    wrist_x = clip.truth.keypoints_image[:, _KP["RWrist"], 0]
    elbow_x = clip.truth.keypoints_image[:, _KP["RElbow"], 0]
    assert np.ptp(wrist_x) > 50.0
    assert np.ptp(elbow_x) < 0.4 * np.ptp(wrist_x)
    turns = np.count_nonzero(np.diff(np.sign(np.diff(wrist_x))))
    assert turns >= 2
    # The wave is up high: the right wrist above the head's nose.
    assert (clip.truth.keypoints_image[:, _KP["RWrist"], 1] < clip.truth.keypoints_image[:, _KP["Nose"], 1]).all()
    # The right fingers open and close: the middle fingertip's distance to the wrist varies.
    tip = np.linalg.norm(clip.truth.keypoints_image[:, _KP["hand_right_middle4"]]
                         - clip.truth.keypoints_image[:, _KP["hand_right_wrist"]], axis=-1)
    assert tip.max() > 1.4 * tip.min()


def test_waving_motion_is_deterministic_and_within_limits(model):
    params, cameras = waving_motion(model, 40)
    again, cameras_again = waving_motion(model, 40)
    for a, b in zip(params, again):
        np.testing.assert_array_equal(a, b)
        assert a.shape[0] == 40 and a.dtype == jnp.float32
    np.testing.assert_array_equal(cameras, cameras_again)
    assert cameras.shape == (40, 3) and (np.asarray(cameras[:, 0]) > 0).all()
    betas = np.asarray(params.betas)
    assert (betas == betas[0]).all() and np.abs(betas[0]).max() > 0.3
    poses = np.stack([np.asarray(full_pose(model, type(params)(*(f[i] for f in params)))) for i in range(40)])
    for joint, component, lo, hi in JOINT_LIMITS:
        values = poses[:, joint, component]
        assert (values >= lo - 1e-6).all() and (values <= hi + 1e-6).all(), skeleton.JOINT_NAMES[joint]
    assert np.abs(np.diff(poses, axis=0)).max() < 0.25  # radians per frame at 24 fps
