"""The synthetic hand dataset: determinism, the camera and crop against hand computations, keypoints on
the rendered hand, the absolute pose re-posed by `hand_forward`, left = mirrored right, orientation
cones, occlusion, and the config's checks."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fmocap_jax.body.body_model import load_smplx
from fmocap_jax.body.hand_model import HandParams, hand_forward, make_hand_model
from fmocap_jax.regressors.preprocess import HAND_MARGIN
from fmocap_jax.training.datasets.synthetic_hands import (
    SyntheticHandConfig,
    SyntheticHands,
    draw_hand_scene,
    render_hand,
    render_hand_scene,
    rest_hand_joints,
)
from fmocap_jax.training.samples import check_hand_sample

ARRAY_FIELDS = ("image", "keypoints_2d", "visible", "keypoints_3d", "hand_pose", "global_orient", "camera_matrix")
TIPS = (4, 8, 12, 16, 20)
WRIST, INDEX1, MIDDLE1, PINKY1 = 0, 5, 9, 17
MIRROR_X = np.array([-1.0, 1.0, 1.0])
MIRROR_AXIS_ANGLE = np.array([1.0, -1.0, -1.0])

FLAT_HAND = dict(
    finger_mcp_flexion_deg=(0.0, 0.0), finger_pip_flexion_deg=(0.0, 0.0), finger_dip_flexion_deg=(0.0, 0.0),
    finger_spread_deg=(0.0, 0.0, 0.0, 0.0), thumb_cmc_flexion_deg=(0.0, 0.0), thumb_cmc_palmar_deg=(0.0, 0.0),
    thumb_cmc_twist_deg=(0.0, 0.0), thumb_mcp_flexion_deg=(0.0, 0.0), thumb_ip_flexion_deg=(0.0, 0.0),
    joint_noise_deg=0.0, betas_std=0.0)
"""Config ranges that draw the flat hand (absolute pose 0) with the mean shape."""


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path)


@pytest.fixture(scope="module")
def right64(model):
    return SyntheticHands(model, num_samples=12, image_size=64, seed=5)


@pytest.fixture(scope="module")
def left64(model):
    return SyntheticHands(model, num_samples=12, image_size=64, seed=5, sides=("left",))


@pytest.fixture(scope="module")
def mixed64(model):
    return SyntheticHands(model, num_samples=12, image_size=64, seed=5, sides=("right", "left"))


def _assert_same_sample(a, b):
    for field in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert (a.side, a.dataset, a.sample_id) == (b.side, b.dataset, b.sample_id)


def _palm_normal(keypoints: np.ndarray, side: str) -> np.ndarray:
    to_index, to_pinky = keypoints[INDEX1] - keypoints[WRIST], keypoints[PINKY1] - keypoints[WRIST]
    normal = np.cross(to_index, to_pinky) if side == "right" else np.cross(to_pinky, to_index)
    return normal / np.linalg.norm(normal)


# ----------------------------------------------------------------------------------------------
# Determinism and the dataset protocol


def test_a_sample_is_a_pure_function_of_seed_and_index(model, right64):
    again = SyntheticHands(model, num_samples=12, image_size=64, seed=5, cache_size=2)
    for index in (3, 0, 3, 11):  # the second 3 is a cache hit
        _assert_same_sample(right64[index], again[index])
    _assert_same_sample(right64[-1], right64[11])
    first, second = right64[0], right64[1]
    assert not np.array_equal(first.image, second.image)
    assert np.abs(first.keypoints_3d - second.keypoints_3d).max() > 1e-3
    assert np.abs(first.hand_pose - second.hand_pose).max() > 1e-2
    other_seed = SyntheticHands(model, num_samples=12, image_size=64, seed=6)[0]
    assert np.abs(first.keypoints_3d - other_seed.keypoints_3d).max() > 1e-3
    # The stream is the documented one: the same scene from the pure function.
    scene = draw_hand_scene(5, 4, ("right",), right64.rest_axes, model.num_betas, 64, right64.config)
    np.testing.assert_array_equal(scene.hand_pose, right64[4].hand_pose)


def test_samples_pass_the_sample_check_and_the_protocol(mixed64):
    assert len(mixed64) == 12 and mixed64.name == "synthetic"
    ids = set()
    for index in range(len(mixed64)):
        sample = mixed64[index]
        assert check_hand_sample(sample) is sample
        assert sample.image.shape == (64, 64, 3) and sample.image.dtype == np.uint8
        for field in ("keypoints_2d", "keypoints_3d", "hand_pose", "global_orient", "camera_matrix"):
            assert getattr(sample, field).dtype == np.float32, field
        assert sample.dataset == "synthetic"
        ids.add(sample.sample_id)
    assert len(ids) == len(mixed64)
    with pytest.raises(IndexError, match="out of range"):
        mixed64[12]
    with pytest.raises(TypeError, match="integers"):
        mixed64[1.0]


def test_materialize_stacks_exactly_the_samples(right64):
    arrays = right64.materialize([2, 7])
    assert arrays.images.shape == (2, 64, 64, 3) and arrays.betas.shape == (2, 10)
    np.testing.assert_array_equal(arrays.indices, [2, 7])
    for row, index in enumerate((2, 7)):
        sample = right64[index]
        np.testing.assert_array_equal(arrays.images[row], sample.image)
        np.testing.assert_array_equal(arrays.keypoints_3d[row], sample.keypoints_3d)
        np.testing.assert_array_equal(arrays.camera_matrix[row], sample.camera_matrix)
        np.testing.assert_array_equal(arrays.betas[row], right64.scene(index).betas)
        assert arrays.sides[row] == "right"
    empty = right64.materialize([])
    assert empty.images.shape == (0, 64, 64, 3) and empty.keypoints_2d.shape == (0, 21, 2)


# ----------------------------------------------------------------------------------------------
# Camera, crop and rendering


def test_keypoints_are_the_perspective_projection_in_the_detector_crop(mixed64):
    size = 64
    for index in range(8):
        sample, scene = mixed64[index], mixed64.scene(index)
        k = sample.camera_matrix.astype(np.float64)
        assert k[0, 1] == 0 and k[1, 0] == 0 and np.array_equal(k[2], [0.0, 0.0, 1.0])
        assert k[0, 0] == pytest.approx(k[1, 1], rel=1e-6)
        points = sample.keypoints_3d.astype(np.float64)
        assert np.all(points[:, 2] > 0.2)
        projected = points @ k.T
        np.testing.assert_allclose(projected[:, :2] / projected[:, 2:], sample.keypoints_2d, atol=2e-3)
        # The crop: the keypoints' box, squared to its long side L, side (1 + 2 * 0.3) L, jittered.
        lo, hi = sample.keypoints_2d.min(axis=0), sample.keypoints_2d.max(axis=0)
        long_side = size / ((1.0 + 2.0 * HAND_MARGIN) * np.exp(scene.crop_jitter[2]))
        assert (hi - lo).max() == pytest.approx(long_side, rel=1e-4)
        np.testing.assert_allclose((lo + hi) / 2.0, size / 2.0 - scene.crop_jitter[:2] * size, atol=2e-3)
        assert sample.visible.all()  # the margin keeps every keypoint inside the crop
        np.testing.assert_allclose(points.mean(axis=0), scene.centroid, atol=1e-6)


def test_render_hand_covers_exactly_the_pixel_centres_inside_the_projection():
    # A square at depth 2 m, half-side 0.66 m, through f = 10 px, c = 8 px: x, y in 8 +- 3.3 px,
    # so the pixel centres j + 0.5 inside are those of j = 5..10 (pixel j covers [j, j + 1)).
    k = np.array([[10.0, 0.0, 8.0], [0.0, 10.0, 8.0], [0.0, 0.0, 1.0]])
    half = 0.66
    square = np.array([[-half, -half, 2.0], [half, -half, 2.0], [half, half, 2.0], [-half, half, 2.0]])
    towards_camera = np.array([[0, 2, 1], [0, 3, 2]])  # outward normal -z
    expected = np.zeros((16, 16), bool)
    expected[5:11, 5:11] = True
    kwargs = dict(skin_bgr=(0.2, 0.4, 0.8), light_dir=(0.0, 0.0, -1.0), ambient=0.3,
                  background=np.zeros((16, 16, 3), np.uint8))
    image, coverage, depth = render_hand(square, towards_camera, k, 16, **kwargs)
    np.testing.assert_array_equal(coverage == 1.0, expected)
    np.testing.assert_allclose(depth[expected], 2.0)
    assert np.isinf(depth[~expected]).all()
    np.testing.assert_array_equal(image[expected], np.broadcast_to([51, 102, 204], (36, 3)))  # lit head-on
    assert not image[~expected].any()
    away = towards_camera[:, ::-1]
    assert not render_hand(square, away, k, 16, **kwargs)[1].any()  # culled
    np.testing.assert_array_equal(render_hand(square, away, k, 16, cull_back_faces=False, **kwargs)[1], coverage)


def test_visible_keypoints_lie_on_rendered_hand_pixels(model):
    green = (0, 255, 0)
    config = SyntheticHandConfig(background_bgr=green, sensor_noise_std=(0.0, 0.0))
    dataset = SyntheticHands(model, num_samples=10, image_size=128, sides=("right", "left"), config=config)
    tip_hits = []
    for index in range(len(dataset)):
        rendered = dataset.render(index)
        sample = rendered.sample
        background = (sample.image == np.array(green, np.uint8)).all(axis=-1)
        np.testing.assert_array_equal(background, rendered.coverage == 0.0)
        assert 0.05 < rendered.coverage.mean() < 0.95
        col, row = np.floor(sample.keypoints_2d).astype(int).T
        on_hand = ~background[row, col] & sample.visible
        # Joints lie inside the hand's volume, so they project inside its silhouette; the fingertips
        # are surface vertices, on the silhouette's edge when seen from the side.
        non_tips = [k for k in range(21) if k not in TIPS]
        assert on_hand[non_tips].all(), np.flatnonzero(~on_hand)
        tip_hits.extend(on_hand[list(TIPS)])
    assert np.mean(tip_hits) >= 0.5


def test_supersampling_antialiases_without_moving_the_annotations(model):
    plain = SyntheticHandConfig(max_occluded_fraction=1.0)
    fine = dataclasses.replace(plain, supersample=2)
    a = SyntheticHands(model, num_samples=3, image_size=64, config=plain)
    b = SyntheticHands(model, num_samples=3, image_size=64, config=fine)
    for index in range(3):
        ra, rb = a.render(index), b.render(index)
        np.testing.assert_array_equal(ra.sample.keypoints_2d, rb.sample.keypoints_2d)
        assert rb.surface_depth.shape == (128, 128)
        assert np.any((rb.coverage > 0.0) & (rb.coverage < 1.0))
        assert abs(ra.coverage.mean() - rb.coverage.mean()) < 0.02
        assert np.abs(ra.sample.image.astype(int) - rb.sample.image).mean() < 8.0


# ----------------------------------------------------------------------------------------------
# Poses and sides


def test_absolute_pose_minus_the_mean_reposes_the_keypoints(model, mixed64):
    assert np.abs(np.asarray(model.right_hand_mean)).max() > 0.1  # absolute and offset really differ
    for index in range(6):
        sample, scene = mixed64[index], mixed64.scene(index)
        mean = model.right_hand_mean if sample.side == "right" else model.left_hand_mean
        hand = mixed64.hand_models[sample.side]
        params = HandParams(global_orient=jnp.asarray(sample.global_orient),
                            hand_pose=jnp.asarray(sample.hand_pose) - mean, betas=jnp.asarray(scene.betas))
        joints = np.asarray(hand_forward(model, hand, params).joints)
        # hand_forward's joints are relative to index1 (OpenPose keypoint 5); ours are the camera frame.
        np.testing.assert_allclose(joints, sample.keypoints_3d - sample.keypoints_3d[INDEX1], atol=2e-6)


def test_zero_absolute_pose_is_the_flat_rest_hand(model):
    config = SyntheticHandConfig(**FLAT_HAND)
    dataset = SyntheticHands(model, num_samples=4, image_size=32, sides=("right", "left"), config=config)
    for index in range(4):
        sample = dataset[index]
        np.testing.assert_array_equal(sample.hand_pose, 0.0)
        rest = rest_hand_joints(model, sample.side)
        rotation = Rotation.from_rotvec(sample.global_orient.astype(np.float64)).as_matrix()
        np.testing.assert_allclose(sample.keypoints_3d - sample.keypoints_3d[WRIST], (rest - rest[WRIST]) @ rotation.T,
                                   atol=2e-6)


def test_finger_poses_vary_and_curl_towards_the_palm(model):
    arrays = SyntheticHands(model, num_samples=24, image_size=32).materialize()
    keypoints = arrays.keypoints_3d.astype(np.float64)
    normals = np.stack([_palm_normal(k, "right") for k in keypoints])
    tips, knuckles = keypoints[:, [8, 12, 16, 20]], keypoints[:, [5, 9, 13, 17]]
    reach = np.linalg.norm(tips - keypoints[:, WRIST:WRIST + 1], axis=2).mean(axis=1)
    assert np.all((reach > 0.05) & (reach < 0.2))
    assert reach.max() - reach.min() > 0.04  # fists and open hands
    palm_side = np.einsum("sfc,sc->sf", tips - knuckles, normals)
    assert (palm_side > 0.0).mean() > 0.85  # fingers bend into the palm, rarely back
    assert np.abs(arrays.hand_pose).max() < np.pi


def test_left_sample_is_the_mirrored_right_sample(right64, left64):
    size = 64
    for index in range(6):
        right, left = right64[index], left64[index]
        assert (right.side, left.side) == ("right", "left")
        same = (left.image == right.image[:, ::-1]).all(axis=-1).mean()
        assert same > 0.995
        np.testing.assert_allclose(left.keypoints_2d[:, 0], size - right.keypoints_2d[:, 0], atol=1e-3)
        np.testing.assert_allclose(left.keypoints_2d[:, 1], right.keypoints_2d[:, 1], atol=1e-3)
        np.testing.assert_allclose(left.keypoints_3d, right.keypoints_3d * MIRROR_X, atol=2e-6)
        np.testing.assert_array_equal(left.hand_pose, right.hand_pose * MIRROR_AXIS_ANGLE)
        np.testing.assert_array_equal(left.global_orient, right.global_orient * MIRROR_AXIS_ANGLE)
        assert left.camera_matrix[0, 2] == pytest.approx(size - right.camera_matrix[0, 2], abs=1e-3)
        np.testing.assert_array_equal(left.visible, right.visible)


def test_mixed_sides_draw_per_index_and_match_the_one_sided_datasets(mixed64, right64, left64):
    sides = [mixed64[index].side for index in range(len(mixed64))]
    assert set(sides) == {"right", "left"}
    for index, side in enumerate(sides):
        _assert_same_sample(mixed64[index], (right64 if side == "right" else left64)[index])


# ----------------------------------------------------------------------------------------------
# Orientation and occlusion


def test_palm_cone_turns_the_palm_to_the_camera(model):
    towards_camera = np.array([0.0, 0.0, -1.0])
    exact = SyntheticHandConfig(**FLAT_HAND, orientation="palm_cone", palm_cone_deg=0.0, roll_range_deg=(0.0, 0.0))
    for sample in SyntheticHands(model, num_samples=3, image_size=32, sides=("right", "left"), config=exact):
        keypoints = sample.keypoints_3d.astype(np.float64)
        assert _palm_normal(keypoints, sample.side) @ towards_camera == pytest.approx(1.0, abs=1e-5)
        up = keypoints[MIDDLE1] - keypoints[WRIST]
        assert abs(up[0]) < 1e-5 and up[1] < 0.0  # fingers up in the image
    cone = SyntheticHandConfig(orientation="palm_cone", palm_cone_deg=40.0)
    angles = [np.degrees(np.arccos(_palm_normal(s.keypoints_3d.astype(np.float64), s.side) @ towards_camera))
              for s in SyntheticHands(model, num_samples=10, image_size=32, sides=("right", "left"), config=cone)]
    assert max(angles) < 45.0 and max(angles) > 10.0


def test_edge_on_flat_hand_hides_the_far_fingers(model):
    config = SyntheticHandConfig(**FLAT_HAND, orientation="palm_cone", palm_cone_deg=0.0, roll_range_deg=(0.0, 0.0),
                                 visibility="unoccluded")
    dataset = SyntheticHands(model, num_samples=1, image_size=96, config=config)
    facing = dataset.render(0)
    assert not facing.occluded.any() and facing.sample.visible.all()
    index_finger, pinky = [5, 6, 7, 8], [17, 18, 19]
    for turn_deg in (90.0, -90.0):  # about the image's vertical: the palm seen edge-on
        turn = Rotation.from_rotvec([0.0, np.radians(turn_deg), 0.0])
        scene = facing.scene._replace(
            global_orient=(turn * Rotation.from_rotvec(facing.scene.global_orient)).as_rotvec().astype(np.float32))
        edge_on = render_hand_scene(model, dataset.rigs["right"], scene, 96, config)
        keypoints = edge_on.sample.keypoints_3d
        near, far = (index_finger, pinky) if keypoints[INDEX1, 2] < keypoints[PINKY1, 2] else (pinky, index_finger)
        assert not edge_on.occluded[near].any()
        assert edge_on.occluded[far[:3]].all()
        np.testing.assert_array_equal(edge_on.sample.visible, ~edge_on.occluded)


# ----------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize("bad, message", [
    (dict(orientation="cone"), "orientation"),
    (dict(depth_range_m=(0.8, 0.3)), "depth_range_m"),
    (dict(supersample=0), "supersample"),
    (dict(background_kinds=("plasma",)), "background_kinds"),
    (dict(skin_tones_bgr=((1.2, 0.5, 0.5),)), "skin_tones_bgr"),
    (dict(visibility="everything"), "visibility"),
    (dict(finger_spread_deg=(1.0, 2.0)), "finger_spread_deg"),
    (dict(joint_noise_deg=float("nan")), "joint_noise_deg"),
    (dict(background_bgr=(0, 300, 0)), "background_bgr"),
])
def test_bad_config_values_raise_one_line_errors(bad, message):
    with pytest.raises(ValueError, match=message) as error:
        SyntheticHandConfig(**bad)
    assert "\n" not in str(error.value)


def test_bad_dataset_arguments_raise(model):
    with pytest.raises(ValueError, match="num_samples"):
        SyntheticHands(model, num_samples=-1)
    with pytest.raises(ValueError, match="sides"):
        SyntheticHands(model, num_samples=1, sides=("middle",))
    with pytest.raises(ValueError, match="image_size"):
        SyntheticHands(model, num_samples=1, image_size=4)
    left = make_hand_model(model, "left")
    with pytest.raises(ValueError, match="is a left hand model"):
        SyntheticHands(model, {"right": left}, num_samples=1)
    with pytest.raises(ValueError, match="no 'right' hand model"):
        SyntheticHands(model, {"left": left}, num_samples=1)
