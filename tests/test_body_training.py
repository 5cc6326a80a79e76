"""Body fine-tuning pieces: SPIN's losses with our SMPL-X (hand-computed values, masks, gradients), the EFT
loader on small fixture files, the synthetic bodies and the batch arrays; one training-mode network compile,
of a trunk with one bottleneck per stage (the loss's path through the network is the same at every depth;
ResNet-50 itself is checked against torch in test_resnet.py and test_regressors.py)."""

from __future__ import annotations

import contextlib
import functools
import json
import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmocap_jax.body.body_model import load_smplx, smplx_joints
from fmocap_jax.geometry.camera import project_body_weak_perspective
from fmocap_jax.errors import DatasetError
from fmocap_jax.regressors.preprocess import IMAGENET_MEAN, IMAGENET_STD
from fmocap_jax.regressors.outputs import BodyPrediction, body_prediction_to_smplx
from fmocap_jax.regressors.frankmocap import init_body_regressor
from fmocap_jax.geometry.rotation import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix
from fmocap_jax.training.body_losses import (
    BODY_KEYPOINT_JOINT_IDS,
    BODY_KEYPOINT_NAMES,
    BodyBatch,
    BodyLossWeights,
    BodySample,
    body_keypoints_3d,
    body_loss,
    body_loss_from_predictions,
    body_training_batch,
    normalised_body_projection,
)
from fmocap_jax.training.datasets.synthetic_bodies import SyntheticBodies, synthetic_body_sample
from fmocap_jax.training.eft import EftFits, eft_keypoints_to_body25

K = len(BODY_KEYPOINT_NAMES)
KP = {name: i for i, name in enumerate(BODY_KEYPOINT_NAMES)}
W = BodyLossWeights()


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


def _rotations(seed: int, n: int, scale: float = 0.4) -> jnp.ndarray:
    aa = scale * np.random.default_rng(seed).standard_normal((n, 3))
    return jax.vmap(axis_angle_to_matrix)(jnp.asarray(aa))


def _upright(rotmats: jnp.ndarray) -> jnp.ndarray:
    """Root turned upright in the camera frame (the half turn about x), as the network predicts it."""
    half_turn = jnp.diag(jnp.array([1.0, -1.0, -1.0]))
    return rotmats.at[0].set(half_turn @ rotmats[0])


def _exact_example(model, seed: int) -> tuple[BodyPrediction, BodyBatch]:
    """A prediction and the annotations it matches exactly (3D joints translated: the loss is hip-centred)."""
    rng = np.random.default_rng(seed)
    rotmats = _upright(_rotations(seed, 24))
    betas = jnp.asarray(rng.normal(0.0, 0.5, 10))
    camera = jnp.asarray([rng.uniform(0.8, 1.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)])
    joints = body_keypoints_3d(model, rotmats, betas)
    batch = BodyBatch(
        image=jnp.zeros((8, 8, 3)),
        keypoints_2d=normalised_body_projection(joints, camera),
        keypoint_confidence=jnp.ones(K),
        joints_3d=joints + jnp.asarray([[0.3, -0.2, 5.0]]),
        has_3d=jnp.asarray(1.0),
        body_pose=rotmats[:22],
        has_pose=jnp.asarray(1.0),
        betas=betas,
        has_betas=jnp.asarray(1.0))
    return BodyPrediction(rotmats, betas, camera), batch


def _stack(items):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


@contextlib.contextmanager
def _programs_lowered():
    """The programs JAX lowers (compiles, or loads from the compilation cache) inside the block: a list
    with one entry per program."""
    lowered = []

    def listener(event: str, seconds: float, **kwargs):
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            lowered.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield lowered
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


# --------------------------------------------------------------------------------------------------
# Model keypoints and projection
# --------------------------------------------------------------------------------------------------


def test_body_keypoints_equal_smplx_joints_of_the_prediction(model):
    rotmats = _upright(_rotations(1, 24))
    betas = jnp.asarray(np.random.default_rng(2).normal(0.0, 1.0, 10))
    prediction = BodyPrediction(rotmats, betas, jnp.asarray([0.9, 0.0, 0.0]))
    reference = smplx_joints(model, body_prediction_to_smplx(model, prediction))[np.asarray(BODY_KEYPOINT_JOINT_IDS)]
    np.testing.assert_allclose(body_keypoints_3d(model, rotmats, betas), reference, atol=2e-6)
    # SMPL's palms (joints 22/23) play no part
    np.testing.assert_array_equal(body_keypoints_3d(model, rotmats.at[22:].set(jnp.eye(3)), betas),
                                  body_keypoints_3d(model, rotmats, betas))


def test_normalised_projection_is_the_body_camera_in_normalised_crop_coordinates():
    points = jnp.asarray(np.random.default_rng(3).normal(0.0, 0.5, (7, 3)))
    camera = jnp.asarray([0.93, 0.05, -0.12])
    for size in (224, 64):
        half = size / 2.0
        pixels = project_body_weak_perspective(points, camera, crop_size=size)
        np.testing.assert_allclose(normalised_body_projection(points, camera), (pixels - half) / half, atol=1e-12)


# --------------------------------------------------------------------------------------------------
# Loss values
# --------------------------------------------------------------------------------------------------


def test_zero_error_batch_leaves_only_the_camera_term(model):
    predictions, batch = (_stack(x) for x in zip(*[_exact_example(model, s) for s in (10, 11)]))
    loss, terms = body_loss_from_predictions(model, predictions, batch)
    for name in ("keypoints_2d", "joints_3d", "pose", "betas"):
        assert float(terms[name]) < 1e-12, name
    s = np.asarray(predictions.camera[:, 0])
    np.testing.assert_allclose(terms["camera"], np.mean(np.exp(-10.0 * s) ** 2), rtol=1e-12)
    np.testing.assert_allclose(loss, 60.0 * np.mean(np.exp(-20.0 * s)), rtol=1e-10)


def test_known_offsets_give_the_hand_computed_terms(model):
    prediction, exact = _exact_example(model, 12)
    theta = 0.3
    confidence = jnp.asarray(np.linspace(0.0, 1.0, K))
    batch = exact._replace(
        keypoints_2d=exact.keypoints_2d + jnp.asarray([[0.1, -0.2]]),
        keypoint_confidence=confidence,
        joints_3d=exact.joints_3d.at[KP["Nose"], 0].add(0.03),
        body_pose=exact.body_pose.at[5].set(exact.body_pose[5] @ axis_angle_to_matrix(jnp.asarray([0.0, 0.0, theta]))),
        betas=exact.betas.at[3].add(0.5))
    loss, terms = body_loss_from_predictions(model, _stack([prediction]), _stack([batch]))
    expected = {
        "keypoints_2d": float(np.mean(confidence)) * (0.1**2 + 0.2**2) / 2.0,
        "joints_3d": 0.03**2 / (K * 3),
        "pose": 4.0 * (1.0 - math.cos(theta)) / (22 * 9),  # ||R - R Rz||_F^2 = 2 (3 - tr Rz)
        "betas": 0.5**2 / 10,
        "camera": math.exp(-20.0 * float(prediction.camera[0])),
    }
    for name, value in expected.items():
        np.testing.assert_allclose(terms[name], value, rtol=1e-9, atol=1e-15, err_msg=name)
    total = 60.0 * (5.0 * expected["keypoints_2d"] + 5.0 * expected["joints_3d"] + expected["pose"]
                    + 0.001 * expected["betas"] + expected["camera"])
    np.testing.assert_allclose(loss, total, rtol=1e-9)
    # other weights scale their terms
    custom = BodyLossWeights(keypoints_2d=1.0, joints_3d=0.0, pose=0.0, betas=0.0, camera=0.0, scale=1.0)
    custom_loss, _ = body_loss_from_predictions(model, _stack([prediction]), _stack([batch]), custom)
    np.testing.assert_allclose(custom_loss, expected["keypoints_2d"], rtol=1e-9)


def test_masks_exclude_samples_and_average_over_those_that_have_the_annotation(model):
    examples = [_exact_example(model, s) for s in (20, 21, 22)]
    predictions = _stack([p for p, _ in examples])
    wrong = lambda b: b._replace(joints_3d=b.joints_3d.at[KP["Nose"], 1].add(0.1),  # noqa: E731
                                 body_pose=b.body_pose.at[0].set(jnp.eye(3)), betas=b.betas + 1.0)
    batches = [examples[0][1],
               wrong(examples[1][1])._replace(has_3d=jnp.asarray(0.0), has_pose=jnp.asarray(0.0),
                                              has_betas=jnp.asarray(0.0)),
               wrong(examples[2][1])]
    _, terms = body_loss_from_predictions(model, predictions, _stack(batches))
    _, alone = body_loss_from_predictions(model, _stack([examples[2][0]]), _stack([batches[2]]))
    for name in ("joints_3d", "pose", "betas"):
        assert float(alone[name]) > 0.0
        np.testing.assert_allclose(terms[name], alone[name] / 2.0, rtol=1e-9, err_msg=name)  # (0 + l2) / 2
    # a masked example's annotations are not read; with no example annotated the term is 0
    garbage = batches[1]._replace(joints_3d=batches[1].joints_3d + 7.0, betas=batches[1].betas - 9.0)
    _, terms_garbage = body_loss_from_predictions(model, predictions, _stack([batches[0], garbage, batches[2]]))
    for name in ("joints_3d", "pose", "betas"):
        np.testing.assert_allclose(terms_garbage[name], terms[name], rtol=1e-12)
    none = [b._replace(has_3d=jnp.asarray(0.0)) for b in batches]
    _, terms_none = body_loss_from_predictions(model, predictions, _stack(none))
    assert float(terms_none["joints_3d"]) == 0.0
    # keypoints of confidence 0 do not count, but the mean is over all K (SPIN's)
    far = examples[0][1]._replace(keypoints_2d=examples[0][1].keypoints_2d.at[0].add(5.0),
                                  keypoint_confidence=jnp.ones(K).at[0].set(0.0))
    _, terms_far = body_loss_from_predictions(model, _stack([examples[0][0]]), _stack([far]))
    assert float(terms_far["keypoints_2d"]) < 1e-12


def test_gradients_are_finite_at_zero_angle_under_jit(model):
    _, target = _exact_example(model, 30)
    batch = _stack([target, target._replace(has_3d=jnp.asarray(0.0), has_betas=jnp.asarray(0.0))])

    @jax.jit
    @functools.partial(jax.grad, argnums=(0, 1, 2, 3))
    def grads_of(axis_angles, rot6d, betas, camera):
        """Rotations as axis-angle at zero angle times SPIN's 6D at the identity (the network's form)."""
        rotmats = jax.vmap(jax.vmap(lambda a, r: axis_angle_to_matrix(a) @ rot6d_to_matrix(r)))(axis_angles, rot6d)
        return body_loss_from_predictions(model, BodyPrediction(rotmats, betas, camera), batch)[0]

    identity6d = jnp.broadcast_to(matrix_to_rot6d(jnp.eye(3)), (2, 24, 6))
    grads = grads_of(jnp.zeros((2, 24, 3)), identity6d, jnp.zeros((2, 10)), jnp.asarray([[0.9, 0.0, 0.0]] * 2))
    for g in grads:
        assert np.all(np.isfinite(g)) and float(jnp.sum(g**2)) > 0.0
    assert float(jnp.abs(grads[0][:, 22:]).max()) == 0.0  # the palms are not supervised


# --------------------------------------------------------------------------------------------------
# Synthetic bodies
# --------------------------------------------------------------------------------------------------


def _assert_same_sample(a: BodySample, b: BodySample):
    for name in ("image", "keypoints_2d", "keypoint_confidence", "joints_3d", "body_pose", "betas", "camera"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_synthetic_sample_is_a_pure_function_of_seed_and_index(model):
    bodies = SyntheticBodies(model, 5, seed=7, image_size=64)
    later = bodies[3]
    _assert_same_sample(SyntheticBodies(model, 5, seed=7, image_size=64)[3], later)
    _assert_same_sample(synthetic_body_sample(model, 7, 3, 64), later)
    assert not np.array_equal(bodies[2].body_pose, later.body_pose)
    assert not np.array_equal(SyntheticBodies(model, 5, seed=8, image_size=64)[3].body_pose, later.body_pose)
    assert len(bodies) == 5 and later.sample_id == "7:3" and later.dataset == "synthetic_bodies"
    with pytest.raises(IndexError):
        bodies[5]
    with pytest.raises(ValueError, match="image_size"):
        SyntheticBodies(model, 5, image_size=32)


def test_synthetic_keypoints_are_the_projected_joints_and_the_annotations_are_exact(model):
    size = 96
    bodies = SyntheticBodies(model, 4, seed=1, image_size=size)
    samples = [bodies[0]]  # compiles the forward pass (once: ~2 s; a sample then costs tens of ms)
    with _programs_lowered() as lowered:
        samples += [bodies[i] for i in range(1, 4)]
    assert lowered == [], lowered  # the later samples reuse the first's programs
    for s in samples:
        assert s.image.shape == (size, size, 3) and s.image.dtype == np.uint8
        projected = project_body_weak_perspective(jnp.asarray(s.joints_3d, jnp.float64),
                                                  jnp.asarray(s.camera, jnp.float64), crop_size=size)
        np.testing.assert_allclose(s.keypoints_2d, projected, atol=1e-3)
        # the 3D joints are what the loss computes from the annotated rotations and betas
        np.testing.assert_allclose(body_keypoints_3d(model, jnp.asarray(s.body_pose), jnp.asarray(s.betas)),
                                   s.joints_3d, atol=2e-5)
        # the whole body is in the crop, filling about 1/1.2 of it; upright and facing the camera
        assert np.all(s.keypoint_confidence == 1.0)
        assert np.all((s.keypoints_2d > 0) & (s.keypoints_2d < size))
        extent = np.ptp(s.keypoints_2d, axis=0).max() / size
        assert 0.4 < extent < 1.0
        assert s.joints_3d[KP["Nose"], 1] < s.joints_3d[KP["MidHip"], 1] < s.joints_3d[KP["RAnkle"], 1]
        assert s.joints_3d[KP["Nose"], 2] < s.joints_3d[KP["Neck"], 2]
    # the true parameters have zero loss (up to float rounding), apart from the camera term
    batch = body_training_batch(samples, dtype=np.float64)
    rotmats = jnp.concatenate([jnp.asarray(batch.body_pose), jnp.broadcast_to(jnp.eye(3), (4, 2, 3, 3))], axis=1)
    truth = BodyPrediction(rotmats, jnp.asarray(batch.betas), jnp.asarray([s.camera for s in samples], jnp.float64))
    _, terms = body_loss_from_predictions(model, truth, jax.tree.map(jnp.asarray, batch))
    assert float(terms["keypoints_2d"]) < 1e-10 and float(terms["joints_3d"]) < 1e-9
    assert float(terms["pose"]) < 1e-12 and float(terms["betas"]) < 1e-12


def test_synthetic_body_pixels_are_rendered_at_the_torso(model):
    sample = synthetic_body_sample(model, 2, 0, 128)
    u, v = np.floor(0.5 * (sample.keypoints_2d[KP["Neck"]] + sample.keypoints_2d[KP["MidHip"]])).astype(int)
    torso = sample.image[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3).astype(float)
    # the mesh is one colour, smoothly shaded: a 3x3 patch of it varies far less than the background's noise (sigma 6)
    corner = sample.image[:5, :5].reshape(-1, 3).astype(float)
    assert torso.std(axis=0).max() < 4.0 < corner.std(axis=0).min()


# --------------------------------------------------------------------------------------------------
# EFT loader
# --------------------------------------------------------------------------------------------------


def _eft_entry(pose: np.ndarray, **changes) -> dict:
    keypoints = np.zeros((49, 3))
    keypoints[25 + 6] = [30.0, 40.0, 1.0]  # SPIN GT "Right Wrist"
    keypoints[25 + 2] = [44.0, 56.0, 1.0]  # SPIN GT "Right Hip"
    keypoints[0] = [70.0, 20.0, 1.0]  # OpenPose Nose (the GT nose is unannotated)
    keypoints[25 + 19] = [1.0, 2.0, 0.0]
    keypoints[8] = [50.0, 60.0, 0.8]  # OpenPose MidHip
    entry = {"parm_pose": pose.tolist(), "parm_shape": [0.5] * 10, "parm_cam": [0.9, 0.0, 0.1],
             "bbox_scale": 0.6, "bbox_center": [50.0, 50.0], "gt_keypoint_2d": keypoints.tolist(),
             "joint_validity_openpose18": [1] * 18, "smpltype": "smpl", "annotId": 123,
             "imageName": "some/dir/img_000001.png"}
    entry.update(changes)
    return entry


@pytest.fixture
def eft_files(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    image = np.full((100, 120, 3), 90, np.uint8)
    image[38:44, 28:34] = (0, 0, 255)  # a red square around the right wrist (30, 40)
    cv2.imwrite(str(images / "img_000001.png"), image)
    pose = np.asarray(_rotations(40, 24))
    broken = _eft_entry(pose)
    del broken["parm_pose"]
    entries = [_eft_entry(pose), broken, _eft_entry(pose, gt_keypoint_2d=np.zeros((48, 3)).tolist()),
               _eft_entry(2.0 * pose), _eft_entry(pose, bbox_center=[float("nan"), 1.0]),
               _eft_entry(pose, imageName="missing.jpg"), _eft_entry(pose, parm_pose=pose.reshape(-1).tolist()),
               _eft_entry(pose, parm_pose=[[1.0, 0.0], [0.0]])]
    path = tmp_path / "COCO2014-All-ver01.json"
    path.write_text(json.dumps({"ver": 0.1, "data": entries, "meta": {"dbname": "COCO2014-All"}}))
    return path, images, pose


def test_eft_loader_maps_keypoints_crops_and_skips_bad_entries(eft_files):
    path, images, pose = eft_files
    fits = EftFits(path, images, crop_size=60)
    assert len(fits) == 3 and fits.version == 0.1
    assert [i for i, _ in fits.skipped] == [1, 2, 3, 4, 7]
    np.testing.assert_allclose(fits.entries[2].pose, pose)  # a flattened pose list is accepted
    reasons = " | ".join(r for _, r in fits.skipped)
    for word in ("parm_pose", "gt_keypoint_2d", "rotation", "bbox_center"):
        assert word in reasons
    sample = fits[0]
    # SPIN's square: side 200 * 0.6 = 120 px from (-10, -10), resampled to 60 px: u = 0.5 (x + 10)
    assert sample.image.shape == (60, 60, 3)
    np.testing.assert_allclose(sample.keypoints_2d[KP["RWrist"]], [20.0, 25.0], atol=1e-5)
    np.testing.assert_allclose(sample.keypoints_2d[KP["RHip"]], [27.0, 33.0], atol=1e-5)
    assert sample.keypoint_confidence[KP["RWrist"]] == 1.0
    assert sample.keypoint_confidence[KP["RHip"]] == 0.5  # approximate correspondence
    assert sample.keypoint_confidence[KP["Nose"]] == 0.0 and sample.keypoint_confidence[KP["MidHip"]] == 0.0
    assert np.count_nonzero(sample.keypoint_confidence) == 2
    np.testing.assert_array_equal(sample.image[25, 20], [0, 0, 255])  # the red square, at the wrist
    np.testing.assert_array_equal(sample.image[0, 0], [0, 0, 0])  # outside the image: zeros
    np.testing.assert_allclose(sample.body_pose, pose[:22], atol=1e-6)
    assert sample.betas is None and sample.joints_3d is None and sample.sample_id == "img_000001.png#123"
    np.testing.assert_allclose(fits.entries[0].spin_camera, [0.9, 0.0, 0.1])
    with pytest.raises(DatasetError, match="missing.jpg"):
        fits[1]
    # OpenPose detections where SPIN's weight says so
    with_openpose = EftFits(path, images, crop_size=60, openpose_weight=0.5, use_keypoint_weights=False)[0]
    np.testing.assert_allclose(with_openpose.keypoints_2d[KP["Nose"]], [40.0, 15.0], atol=1e-5)
    assert with_openpose.keypoint_confidence[KP["Nose"]] == 0.5
    np.testing.assert_allclose(with_openpose.keypoint_confidence[KP["MidHip"]], 0.4, rtol=1e-6)
    assert with_openpose.keypoint_confidence[KP["RHip"]] == 1.0


def test_eft_keypoint_mapping_prefers_the_annotated_ground_truth():
    keypoints = np.zeros((49, 3))
    keypoints[KP["LKnee"]] = [5.0, 6.0, 1.0]  # OpenPose left knee
    keypoints[25 + 4] = [7.0, 8.0, 1.0]  # SPIN GT left knee
    keypoints[KP["LBigToe"]] = [9.0, 9.5, 1.0]  # only OpenPose has toes
    points, confidence = eft_keypoints_to_body25(keypoints, openpose_weight=1.0)
    np.testing.assert_array_equal(points[KP["LKnee"]], [7.0, 8.0])
    np.testing.assert_array_equal(points[KP["LBigToe"]], [9.0, 9.5])
    assert confidence[KP["LKnee"]] == 1.0 and confidence[KP["LBigToe"]] == 1.0
    assert np.count_nonzero(confidence) == 2


@pytest.mark.parametrize("content", ['{"ver": 0.1, "data": [', "[1, 2, 3]", '{"ver": 0.1}'])
def test_eft_corrupt_file_is_one_line_dataset_error(tmp_path, content):
    path = tmp_path / "fits.json"
    path.write_text(content)
    with pytest.raises(DatasetError) as info:
        EftFits(path, tmp_path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message


def test_eft_missing_file_or_folder_is_dataset_error(tmp_path):
    with pytest.raises(DatasetError, match="nope.json"):
        EftFits(tmp_path / "nope.json", tmp_path)
    with pytest.raises(DatasetError, match="no_images"):
        EftFits(tmp_path / "nope.json", tmp_path / "no_images")


# --------------------------------------------------------------------------------------------------
# Batch arrays, and the network in training mode (the file's one network compile)
# --------------------------------------------------------------------------------------------------


def test_body_training_batch_arrays(model, eft_files):
    path, images, _ = eft_files
    eft_sample = EftFits(path, images, crop_size=60)[0]
    synthetic = synthetic_body_sample(model, 0, 0, 64)
    batch = body_training_batch([eft_sample, synthetic], image_size=32)
    assert batch.image.shape == (2, 32, 32, 3) and batch.image.dtype == np.float32
    np.testing.assert_array_equal(batch.has_pose, [1.0, 1.0])
    np.testing.assert_array_equal(batch.has_3d, [0.0, 1.0])
    np.testing.assert_array_equal(batch.has_betas, [0.0, 1.0])
    np.testing.assert_allclose(batch.keypoints_2d[0, KP["RWrist"]], [20.0 / 30 - 1, 25.0 / 30 - 1], atol=1e-6)
    np.testing.assert_allclose(batch.keypoints_2d[1], synthetic.keypoints_2d / 32.0 - 1.0, atol=1e-6)
    np.testing.assert_array_equal(batch.betas[0], np.zeros(10))
    np.testing.assert_array_equal(batch.joints_3d[0], np.zeros((K, 3)))
    same_size = body_training_batch([synthetic])
    bgr = synthetic.image[5, 7].astype(np.float32)
    np.testing.assert_allclose(same_size.image[0, 5, 7], (bgr[::-1] / 255.0 - IMAGENET_MEAN) / IMAGENET_STD, rtol=1e-6)
    with pytest.raises(ValueError, match="different sizes"):
        body_training_batch([eft_sample, synthetic])
    with pytest.raises(ValueError, match="keypoints_2d"):
        body_training_batch([synthetic._replace(keypoints_2d=np.zeros((24, 2), np.float32))])
    with pytest.raises(ValueError, match="non-finite"):
        body_training_batch([synthetic._replace(betas=np.full(10, np.nan, np.float32))])


def test_body_loss_trains_the_network_in_training_mode(model):
    bodies = SyntheticBodies(model, 2, seed=5, image_size=64)
    batch = jax.tree.map(jnp.asarray, body_training_batch([bodies[0], bodies[1]], image_size=32))
    net = init_body_regressor(jax.random.PRNGKey(0), resnet_layers=(1, 1, 1, 1))
    step = jax.jit(jax.value_and_grad(lambda n, b: body_loss(model, n, b), has_aux=True))
    (loss, (terms, stats)), grads = step(net, batch)
    weighted = 60.0 * (5 * terms["keypoints_2d"] + 5 * terms["joints_3d"] + terms["pose"]
                       + 0.001 * terms["betas"] + terms["camera"])
    np.testing.assert_allclose(loss, weighted, rtol=1e-5)
    assert all(float(terms[t]) > 0.0 for t in ("keypoints_2d", "joints_3d", "pose", "betas"))
    leaves = [np.asarray(g) for g in jax.tree.leaves(grads)]  # numpy: no per-shape eager compiles
    assert all(np.all(np.isfinite(g)) for g in leaves)
    assert np.abs(np.asarray(grads.resnet["conv1"]["weight"])).max() > 0.0
    assert np.abs(np.asarray(grads.decpose.weight)).max() > 0.0
    assert stats["bn1"]["mean"].shape == (64,) and stats["layer4"]["0"]["bn3"]["var"].shape == (2048,)
    # a small gradient step lowers the loss
    norm2 = sum(float(np.sum(np.square(g, dtype=np.float64))) for g in leaves)
    lr = 0.01 * float(loss) / norm2
    stepped = jax.tree.map(lambda p, g: np.asarray(p) - np.asarray(lr * np.asarray(g), np.asarray(p).dtype), net, grads)
    (loss2, _), _ = step(stepped, batch)
    assert float(loss2) < float(loss)
