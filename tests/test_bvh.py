"""Tests of the BVH writer and reader: round trips against SMPL-X forward kinematics, the header,
Euler conventions checked with scipy, continuity of the angle curves, and one-line errors."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fmocap_jax.body import skeleton
from fmocap_jax.body.body_model import SmplxParams, full_pose, load_smplx, rest_joints, smplx_joints
from fmocap_jax.body.bvh import ROTATION_ORDERS, BvhFileError, bvh_joint_positions, read_bvh, write_bvh
from fmocap_jax.errors import FmocapError

NUM_FRAMES = 5
ATOL_CM = 1e-5
"""Round-trip tolerance in centimetres (1e-7 m): 6 decimals of cm and of degrees in the file."""


@pytest.fixture(scope="module")
def model(embedded_model_path):
    return load_smplx(embedded_model_path, dtype=jnp.float64)


def _rotvecs(rng, shape, max_degrees):
    """Random rotation vectors (*shape, 3): uniform directions, angles in [0, max_degrees)."""
    axis = rng.standard_normal((*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * np.radians(rng.uniform(0, max_degrees, (*shape, 1)))


def _track(model, order: str, seed: int = 0) -> SmplxParams:
    """NUM_FRAMES frames: moderate angles, large ones (up to 170 deg), gimbal lock in `order`
    (middle angle +-90 deg, random outer angles), pure +-90 deg turns about the middle axis, and
    the zero pose (the mean hand). Nonzero betas and expression, the same in every frame."""
    rng = np.random.default_rng(seed)
    locked = np.radians(np.stack([rng.uniform(-180, 180, (55,)), rng.choice([-90.0, 90.0], 55),
                                  rng.uniform(-180, 180, (55,))], axis=-1))
    pure = np.zeros((55, 3))
    pure[:, 1] = np.radians(rng.choice([-90.0, 90.0], 55))
    mean_hands = np.concatenate([np.asarray(model.left_hand_mean), np.asarray(model.right_hand_mean)])
    poses = np.stack([
        _rotvecs(rng, (55,), 40),
        _rotvecs(rng, (55,), 170),
        Rotation.from_euler(order, locked).as_rotvec(),
        Rotation.from_euler(order, pure).as_rotvec(),
        np.zeros((55, 3)),
    ])  # (T, 55, 3) local rotations with the mean hand included
    poses[:4, 25:] -= mean_hands  # SmplxParams hold offsets from the mean hand
    return SmplxParams(
        global_orient=poses[:, 0], body_pose=poses[:, 1:22], jaw_pose=poses[:, 22],
        leye_pose=poses[:, 23], reye_pose=poses[:, 24], left_hand_pose=poses[:, 25:40],
        right_hand_pose=poses[:, 40:55],
        betas=np.tile(rng.uniform(-2, 2, model.num_betas), (NUM_FRAMES, 1)),
        expression=rng.uniform(-1, 1, model.num_expression))


def _by_smplx_order(motion, per_joint: np.ndarray) -> np.ndarray:
    """Rearranges a (T, J, ...) array in file order into SMPL-X joint order."""
    return per_joint[:, [motion.joint_names.index(name) for name in skeleton.JOINT_NAMES]]


def _model_joints(model, params: SmplxParams) -> np.ndarray:
    """(T, 55, 3) SMPL-X skeleton joints, metres, no translation."""
    single = params._replace(expression=np.broadcast_to(params.expression, (NUM_FRAMES, model.num_expression)))
    return np.asarray(jax.vmap(smplx_joints, in_axes=(None, 0))(model, single))[:, :55]


@pytest.mark.parametrize("order", ROTATION_ORDERS)
def test_round_trip_matches_smplx_joints(tmp_path, model, order):
    params = _track(model, order)
    translation = np.random.default_rng(1).uniform(-2, 2, (NUM_FRAMES, 3))
    path = tmp_path / "track.bvh"
    write_bvh(path, model, params, fps=30, translation=translation, rotation_order=order)
    motion = read_bvh(path)
    positions = _by_smplx_order(motion, bvh_joint_positions(motion))
    expected = (_model_joints(model, params) + translation[:, None]) * 100.0
    np.testing.assert_allclose(positions, expected, rtol=0, atol=ATOL_CM)

    # Each joint's channels, read with scipy's intrinsic Euler convention (R = R1 @ R2 @ R3, which
    # is BVH's), give the model's local rotation.
    channel_names = [f"{axis}rotation" for axis in order]
    assert motion.channels[0] == ("Xposition", "Yposition", "Zposition", *channel_names)
    assert all(c == tuple(channel_names) for c in motion.channels[1:])
    angles = motion.motion[:, 3:].reshape(NUM_FRAMES, 55, 3)
    local = Rotation.from_euler(order, _by_smplx_order(motion, angles).reshape(-1, 3), degrees=True)
    poses = jax.vmap(full_pose, in_axes=(None, SmplxParams(0, 0, 0, 0, 0, 0, 0, None, None)))(model, params)
    np.testing.assert_allclose(local.as_matrix(), Rotation.from_rotvec(np.array(poses).reshape(-1, 3)).as_matrix(),
                               rtol=0, atol=1e-7)


def test_metres_and_default_translation(tmp_path, model):
    params = _track(model, "ZXY", seed=2)
    write_bvh(tmp_path / "m.bvh", model, params, fps=25.0, scale=1.0)
    motion = read_bvh(tmp_path / "m.bvh")
    positions = _by_smplx_order(motion, bvh_joint_positions(motion))
    np.testing.assert_allclose(positions, _model_joints(model, params), rtol=0, atol=1e-6)


def test_header_structure(tmp_path, model):
    params = _track(model, "ZXY", seed=3)
    betas = np.random.default_rng(4).uniform(-2, 2, (NUM_FRAMES, model.num_betas))  # varying: mean used
    path = tmp_path / "h.bvh"
    write_bvh(path, model, params._replace(betas=betas), fps=24)
    motion = read_bvh(path)
    text = path.read_text()

    assert text.startswith("HIERARCHY\nROOT pelvis\n")
    assert sorted(motion.joint_names) == sorted(skeleton.JOINT_NAMES)
    index = [skeleton.JOINT_NAMES.index(name) for name in motion.joint_names]
    parents = [-1 if p < 0 else index[p] for p in motion.parents]
    assert [parents[motion.joint_names.index(name)] for name in skeleton.JOINT_NAMES] == list(skeleton.PARENTS)
    assert [len(c) for c in motion.channels] == [6] + [3] * 54
    leaves = set(range(55)) - set(skeleton.PARENTS)
    assert text.count("End Site") == len(leaves) == 15
    assert motion.motion.shape == (NUM_FRAMES, 6 + 54 * 3)
    assert f"Frames: {NUM_FRAMES}\nFrame Time: " in text
    assert motion.frame_time == pytest.approx(1 / 24, rel=1e-9)

    coeffs = jnp.concatenate([jnp.asarray(betas.mean(axis=0)), jnp.asarray(params.expression)])
    rest = np.asarray(rest_joints(model, coeffs))
    offsets = _by_smplx_order(motion, motion.offsets[None])[0]
    np.testing.assert_allclose(offsets[1:], 100 * (rest[1:] - rest[list(skeleton.PARENTS[1:])]), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(offsets[0], 0.0)
    np.testing.assert_allclose(motion.motion[:, :3], np.tile(100 * rest[0], (NUM_FRAMES, 1)), rtol=0, atol=1e-6)


def test_angle_curves_are_continuous(tmp_path, model):
    """Turning past 180 degrees and through gimbal lock (90 deg about X for ZXY) without jumps."""
    degrees = np.arange(-360, 361, 10.0)
    num = len(degrees)
    zeros = np.zeros((num, 3))
    params = SmplxParams(
        global_orient=np.radians(degrees)[:, None] * np.array([1.0, 0.0, 0.0]),
        body_pose=np.broadcast_to(np.radians(degrees)[:, None, None] * np.array([0.0, 1.0, 0.0]), (num, 21, 3)),
        jaw_pose=zeros, leye_pose=zeros, reye_pose=zeros,
        left_hand_pose=np.zeros((num, 15, 3)), right_hand_pose=np.zeros((num, 15, 3)),
        betas=np.zeros(model.num_betas), expression=np.zeros(model.num_expression))
    write_bvh(tmp_path / "c.bvh", model, params, fps=30)
    angles = read_bvh(tmp_path / "c.bvh").motion[:, 3:]
    assert np.abs(np.diff(angles, axis=0)).max() <= 10.0 + 1e-6


def _sample_file(tmp_path, model) -> str:
    path = tmp_path / "good.bvh"
    write_bvh(path, model, _track(model, "ZXY"), fps=30)
    return path.read_text()


def _assert_one_line_error(path, match: str = "malformed BVH file"):
    with pytest.raises(BvhFileError, match=match) as info:
        read_bvh(path)
    assert isinstance(info.value, FmocapError)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_malformed_files_raise_one_line_errors(tmp_path, model):
    text = _sample_file(tmp_path, model)
    motion_at = text.index("MOTION")
    cases = {
        "empty": "",
        "prose": "hello world\n",
        "cut_hierarchy": text[: len(text) // 50],
        "cut_before_motion": text[:motion_at],
        "cut_in_header": text[: motion_at + 15],
        "cut_in_frames": text[: int(len(text) * 0.95)],
        "extra_value": text + "1.0\n",
        "nan_value": text.rstrip().rpartition(" ")[0] + " nan\n",
        "bad_channel": text.replace("Zrotation", "Wrotation", 1),
        "bad_offset": text.replace("OFFSET 0.000000", "OFFSET x", 1),
        "unclosed": text.replace("}\nMOTION", "MOTION"),
        "stray_brace": text.replace("MOTION", "}\nMOTION"),
        "zero_frame_time": re.sub(r"Frame Time: \S+", "Frame Time: 0", text),
    }
    for name, content in cases.items():
        path = tmp_path / f"{name}.bvh"
        path.write_text(content)
        _assert_one_line_error(path)
    garbage = tmp_path / "garbage.bvh"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    _assert_one_line_error(garbage)
    _assert_one_line_error(tmp_path / "missing.bvh", match="cannot read")


def test_reads_other_layouts_and_channel_orders(tmp_path):
    """A hand-written file: CRLF, mixed-case channels, root OFFSET added to its positions, and the
    rotation channels composed in the order listed (Yrotation then Xrotation: R = Ry @ Rx)."""
    text = "\r\n".join([
        "HIERARCHY", "ROOT hips", "{", "  OFFSET 1 2 3",
        "  CHANNELS 6 Xposition Yposition Zposition yrotation Xrotation Zrotation",
        "  JOINT child", "  {", "    OFFSET 0 0 2", "    CHANNELS 3 Xrotation Zrotation Yrotation",
        "    End Site", "    {", "      OFFSET 0 1 0", "    }", "  }", "}",
        "MOTION", "Frames:   3", "Frame Time: 0.04",
        "0 0 0 0 0 0 0 0 0", "10 0 0 90 0 0", "0 0 0", "0 0 0 90 90 0 0 0 0", ""])
    path = tmp_path / "hand.bvh"
    path.write_bytes(text.encode())
    motion = read_bvh(path)
    assert motion.joint_names == ("hips", "child") and motion.parents == (-1, 0)
    assert motion.channels[0][3] == "Yrotation" and motion.frame_time == 0.04
    expected = np.array([[[1, 2, 3], [1, 2, 5]], [[11, 2, 3], [13, 2, 3]], [[1, 2, 3], [1, 0, 3]]], float)
    np.testing.assert_allclose(bvh_joint_positions(motion), expected, rtol=0, atol=1e-12)


def test_bad_write_inputs(tmp_path, model):
    params = _track(model, "ZXY")
    path = tmp_path / "bad.bvh"
    for fps in (0, -30, float("nan"), float("inf"), "fast"):
        with pytest.raises(ValueError, match="fps"):
            write_bvh(path, model, params, fps=fps)
    with pytest.raises(ValueError, match="scale"):
        write_bvh(path, model, params, fps=30, scale=0.0)
    with pytest.raises(ValueError, match="rotation_order"):
        write_bvh(path, model, params, fps=30, rotation_order="XXY")
    with pytest.raises(ValueError, match="translation"):
        write_bvh(path, model, params, fps=30, translation=np.zeros((NUM_FRAMES + 1, 3)))
    with pytest.raises(ValueError, match="body_pose"):
        write_bvh(path, model, params._replace(body_pose=params.body_pose[:-1]), fps=30)
    with pytest.raises(ValueError, match="betas"):
        write_bvh(path, model, params._replace(betas=np.zeros((NUM_FRAMES, 3))), fps=30)
    with pytest.raises(ValueError, match="non-finite"):
        write_bvh(path, model, params._replace(jaw_pose=np.full((NUM_FRAMES, 3), np.nan)), fps=30)
    assert not path.exists()
