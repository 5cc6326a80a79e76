"""fmocap_jax.regressors.frankmocap against torch networks with the released key layouts (tests/torch_reference.py).

The torch networks have random weights and randomised BN statistics; they are converted through
`state_dict()` -> numpy, and through `torch.save` files read by our torch-free reader
(`fmocap_jax.files.torch_checkpoint`), including `module.` prefixes and SPIN's `{'model': ...}` layout with
and without the `init_*` buffers.

Tolerances (float32 on both sides, two random 224x224 images per network): the hand output is
compared as `max|ours - torch| <= 1e-4 * max|torch - mean_params|` (the regressed increment, so the
large mean `s = 5` cannot hide errors); body betas and camera the same against `max|torch|`, and the
rotation matrices to 1e-4 absolute (entries are in [-1, 1]). The linear layers' random weights are
scaled by 0.01 so that the outputs have realistic magnitudes (increments ~0.5-1). Measured: relative
errors about 7e-7 (hand), 2e-7 (betas, camera), 4e-7 absolute on the rotation matrices.
"""

from __future__ import annotations

import pickle

import jax
import numpy as np
import pytest
import torch

from fmocap_jax.errors import CheckpointError
from fmocap_jax.regressors.frankmocap import (
    BodyRegressor,
    HandRegressor,
    body_regressor,
    body_regressor_from_state_dict,
    hand_mean_params,
    hand_regressor,
    hand_regressor_from_state_dict,
    init_body_regressor,
    init_hand_regressor,
    load_frankmocap_body,
    load_frankmocap_hand,
    save_regressor,
)
from fmocap_jax.regressors.resnet import resnet50_state_dict_shapes
from fmocap_jax.geometry.rotation import rot6d_to_matrix
from torch_reference import HMR, HandNet, numpy_state_dict, randomise

torch.set_num_threads(2)
TOL = 1e-4


def _rel_err(ours, ref, scale=None):
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    scale = np.max(np.abs(ref)) if scale is None else scale
    return float(np.max(np.abs(ours - ref)) / scale)


def _assert_same_net(a, b, same_static=True):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    if same_static:
        assert ta == tb
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).standard_normal((2, 224, 224, 3)).astype(np.float32)


def _torch_nchw(images):
    return torch.from_numpy(images.transpose(0, 3, 1, 2).copy())


# --------------------------------------------------------------------------------------------------
# Hand
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mean_pose():
    return (0.3 * np.random.default_rng(1).standard_normal(48)).astype(np.float32)


@pytest.fixture(scope="module")
def hand_torch(mean_pose):
    torch.manual_seed(0)
    mean = torch.from_numpy(hand_mean_params(mean_pose))
    return randomise(HandNet(mean), seed=1, linear_scale=0.01)


@pytest.fixture(scope="module")
def hand_sd(hand_torch):
    return numpy_state_dict(hand_torch)


@pytest.fixture(scope="module")
def hand_net(hand_sd, mean_pose):
    return hand_regressor_from_state_dict(hand_sd, mean_pose)


def test_hand_mean_params(mean_pose):
    m = hand_mean_params(mean_pose)
    assert m.shape == (61,) and m.dtype == np.float32
    np.testing.assert_array_equal(m[:6], [5, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(m[6:51], mean_pose[3:48])
    np.testing.assert_array_equal(m[51:], 0)


def test_hand_matches_torch(hand_torch, hand_net, images):
    with torch.no_grad():
        ref = hand_torch(_torch_nchw(images)).numpy()
    ours = np.asarray(hand_regressor(hand_net, images))
    assert ours.shape == (2, 61)
    mean = np.asarray(hand_net.mean_params)
    delta = ref - mean[None]
    assert np.max(np.abs(delta)) > 1e-2  # the network does move away from the mean
    assert _rel_err(ours, ref, scale=np.max(np.abs(delta))) < TOL


def test_hand_conversion_strict(hand_sd, mean_pose, hand_net):
    assert "main_encoder.bn1.num_batches_tracked" in hand_sd  # tolerated
    prefixed = {"module." + k: v for k, v in hand_sd.items()}
    _assert_same_net(hand_regressor_from_state_dict(prefixed, mean_pose), hand_net)
    for key in ("main_encoder.fc1.weight", "regressor.0.bias", "main_encoder.layer3.2.bn2.running_var"):
        sd = dict(hand_sd)
        del sd[key]
        with pytest.raises(CheckpointError, match=key.replace(".", r"\.")):
            hand_regressor_from_state_dict(sd, mean_pose)
    sd = dict(hand_sd, **{"feat_encoder.1.weight": np.zeros((1024, 1000), np.float32)})
    with pytest.raises(CheckpointError, match=r"feat_encoder\.1\.weight.*shape"):
        hand_regressor_from_state_dict(sd, mean_pose)
    sd = dict(hand_sd, **{"main_encoder.fc.weight": np.zeros((512, 2048), np.float32)})
    with pytest.raises(CheckpointError, match=r"main_encoder\.fc\.weight"):
        hand_regressor_from_state_dict(sd, mean_pose)
    with pytest.raises(CheckpointError, match="48"):
        hand_regressor_from_state_dict(hand_sd, mean_pose[:45])


def test_single_example_shapes(hand_net, images):
    from fmocap_jax.regressors.frankmocap import body_regressor_single, hand_regressor_single

    with pytest.raises(ValueError, match="vmap"):
        hand_regressor_single(hand_net, images)  # a batch: refused at trace time
    with pytest.raises(ValueError, match="vmap"):
        body_regressor_single(None, images)


def test_hand_files(tmp_path, hand_torch, hand_net, mean_pose):
    ckpt = tmp_path / "pose_shape_best.pth"
    torch.save(hand_torch.state_dict(), ckpt)
    mean_file = tmp_path / "mean_mano_params.pkl"
    with open(mean_file, "wb") as f:
        pickle.dump({"mean_pose": mean_pose.astype(np.float64)}, f)
    loaded = load_frankmocap_hand(ckpt, mean_file)
    assert isinstance(loaded, HandRegressor)
    _assert_same_net(loaded, hand_net)
    legacy = tmp_path / "legacy.pth"  # torch's pre-1.6 format
    torch.save(hand_torch.state_dict(), legacy, _use_new_zipfile_serialization=False)
    _assert_same_net(load_frankmocap_hand(legacy, mean_file), hand_net)
    legacy.unlink()
    with pytest.raises(CheckpointError, match="mean_mano_params"):
        load_frankmocap_hand(ckpt)

    ours = tmp_path / "hand.npz"
    save_regressor(ours, hand_net)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hand.npz", "mean_mano_params.pkl",
                                                            "pose_shape_best.pth"]  # no temp left
    _assert_same_net(load_frankmocap_hand(ours), hand_net)
    with pytest.raises(CheckpointError, match="'hand' regressor, expected 'body'"):
        load_frankmocap_body(ours)


def test_save_folded_resnet(tmp_path, hand_net):
    from fmocap_jax.regressors.resnet import fold_batch_norm

    folded = HandRegressor(resnet=fold_batch_norm(hand_net.resnet), fc1=hand_net.fc1,
                           feat_encoder=hand_net.feat_encoder, regressor=hand_net.regressor,
                           mean_params=hand_net.mean_params)
    save_regressor(tmp_path / "folded.npz", folded)
    _assert_same_net(load_frankmocap_hand(tmp_path / "folded.npz"), folded)


# --------------------------------------------------------------------------------------------------
# Body
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def body_init():
    rng = np.random.default_rng(2)
    eye6 = np.tile(np.array([1, 0, 0, 1, 0, 0], np.float32), 24)
    return {"pose": (eye6 + 0.1 * rng.standard_normal(144)).astype(np.float32),
            "shape": (0.5 * rng.standard_normal(10)).astype(np.float32),
            "cam": np.array([0.9, 0.05, 0.2], np.float32)}


@pytest.fixture(scope="module")
def body_torch(body_init):
    torch.manual_seed(0)
    init = {k: torch.from_numpy(v) for k, v in body_init.items()}
    return randomise(HMR(init["pose"], init["shape"], init["cam"]), seed=3, linear_scale=0.01)


@pytest.fixture(scope="module")
def body_sd(body_torch):
    return numpy_state_dict(body_torch)


@pytest.fixture(scope="module")
def body_net(body_sd):
    return body_regressor_from_state_dict(body_sd, None)


def test_body_matches_torch(body_torch, body_net, images, body_init):
    assert body_net.unexpected_keys == ()
    with torch.no_grad():
        rot_ref, betas_ref, cam_ref = (t.numpy() for t in body_torch(_torch_nchw(images)))
    rot, betas, cam = (np.asarray(a) for a in body_regressor(body_net, images))
    assert rot.shape == (2, 24, 3, 3) and betas.shape == (2, 10) and cam.shape == (2, 3)
    assert np.max(np.abs(rot - rot_ref)) < TOL
    assert _rel_err(betas, betas_ref) < TOL
    assert _rel_err(cam, cam_ref) < TOL
    assert np.max(np.abs(betas_ref - body_init["shape"][None])) > 0.1  # the iterations do move
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), eye, atol=1e-5)


def _without_init(sd):
    return {k: v for k, v in sd.items() if not k.startswith("init_")}


def test_body_conversion(body_sd, body_net, body_init):
    # module. prefixes, init buffers from the mean params instead, unexpected keys reported
    sd = {"module." + k: v for k, v in _without_init(body_sd).items()}
    sd["module.smpl.extra_buffer"] = np.zeros(3, np.float32)
    net = body_regressor_from_state_dict(sd, body_init)
    assert net.unexpected_keys == ("smpl.extra_buffer",)
    _assert_same_net(net, body_net, same_static=False)
    # checkpoint buffers take precedence over the mean params file
    other = {k: v + 1.0 for k, v in body_init.items()}
    _assert_same_net(body_regressor_from_state_dict(body_sd, other), body_net)
    with pytest.raises(CheckpointError, match="init_pose"):
        body_regressor_from_state_dict(_without_init(body_sd), None)
    sd = dict(body_sd)
    del sd["decshape.weight"]
    with pytest.raises(CheckpointError, match=r"decshape\.weight"):
        body_regressor_from_state_dict(sd, None)
    sd = dict(body_sd, **{"fc1.weight": np.zeros((1024, 2048), np.float32)})
    with pytest.raises(CheckpointError, match=r"fc1\.weight.*shape"):
        body_regressor_from_state_dict(sd, None)


def test_body_files(tmp_path, body_torch, body_net, body_init):
    sd = body_torch.state_dict()
    with_buffers = tmp_path / "with_buffers.pt"
    torch.save({"model": {"module." + k: v for k, v in sd.items()}, "epoch": 3}, with_buffers)
    net = load_frankmocap_body(with_buffers)
    assert isinstance(net, BodyRegressor)
    _assert_same_net(net, body_net)
    legacy = tmp_path / "legacy.pt"  # torch's pre-1.6 format
    torch.save({"model": dict(sd)}, legacy, _use_new_zipfile_serialization=False)
    _assert_same_net(load_frankmocap_body(legacy), body_net)

    bare = tmp_path / "bare.pt"
    torch.save({"model": {k: v for k, v in sd.items() if not k.startswith("init_")},
                "optimizer": {"state": {}}}, bare)
    mean_file = tmp_path / "smpl_mean_params.npz"
    np.savez(mean_file, **{k: v.astype(np.float64) for k, v in body_init.items()})
    _assert_same_net(load_frankmocap_body(bare, mean_file), body_net)
    with pytest.raises(CheckpointError, match="init_pose"):
        load_frankmocap_body(bare)

    ours = tmp_path / "body.npz"
    save_regressor(ours, body_net)
    _assert_same_net(load_frankmocap_body(ours), body_net)
    with pytest.raises(CheckpointError, match="'body' regressor, expected 'hand'"):
        load_frankmocap_hand(ours)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError):
        load_frankmocap_body(tmp_path / "junk.npz")


# --------------------------------------------------------------------------------------------------
# Untrained networks (init_hand_regressor, init_body_regressor)
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fresh_hand():
    return init_hand_regressor(jax.random.PRNGKey(10))


@pytest.fixture(scope="module")
def fresh_body():
    return init_body_regressor(jax.random.PRNGKey(11))


def _check_trunk(resnet, zero_residual):
    for name, shape in resnet50_state_dict_shapes().items():
        node = resnet
        for part in name.split("."):
            node = node[part]
        assert node.dtype == np.float32, name
        assert node.shape == (shape[2], shape[3], shape[1], shape[0]) if len(shape) == 4 else shape, name
        if name.endswith("bn3.weight"):
            np.testing.assert_array_equal(node, 0.0 if zero_residual else 1.0)


def _check_uniform(layer, n_in, n_out, bound, zero_bias):
    assert layer.weight.shape == (n_in, n_out) and layer.bias.shape == (n_out,)
    assert layer.weight.dtype == layer.bias.dtype == np.float32
    w = np.asarray(layer.weight)
    assert np.abs(w).max() <= bound and np.std(w) == pytest.approx(bound / np.sqrt(3), rel=0.05)
    if zero_bias:
        np.testing.assert_array_equal(layer.bias, 0.0)
    else:
        assert np.abs(np.asarray(layer.bias)).max() <= bound


def test_init_hand_layout(fresh_hand, mean_pose):
    assert isinstance(fresh_hand, HandRegressor)
    _check_trunk(fresh_hand.resnet, zero_residual=True)
    _check_uniform(fresh_hand.fc1, 2048, 1024, 1 / np.sqrt(2048), zero_bias=False)
    _check_uniform(fresh_hand.feat_encoder, 1024, 1024, 1 / np.sqrt(1024), zero_bias=False)
    _check_uniform(fresh_hand.regressor, 1085, 61, 0.01 * np.sqrt(6 / (1085 + 61)), zero_bias=True)
    assert fresh_hand.mean_params.dtype == np.float32
    np.testing.assert_array_equal(fresh_hand.mean_params, hand_mean_params(np.zeros(48)))


def test_init_deterministic(fresh_hand, fresh_body, mean_pose):
    again = init_hand_regressor(jax.random.PRNGKey(10), mean_pose, zero_init_residual=False)
    _check_trunk(again.resnet, zero_residual=False)
    np.testing.assert_array_equal(again.mean_params, hand_mean_params(mean_pose))
    # the same key gives the same weights: all but the bn3 scales and the mean equal fresh_hand's
    plain = HandRegressor(resnet=jax.tree.map(lambda a: a, fresh_hand.resnet), fc1=fresh_hand.fc1,
                          feat_encoder=fresh_hand.feat_encoder, regressor=fresh_hand.regressor,
                          mean_params=again.mean_params)
    for layer in ("layer1", "layer2", "layer3", "layer4"):
        for block in plain.resnet[layer].values():
            block["bn3"]["weight"] = np.ones_like(block["bn3"]["weight"])
    _assert_same_net(again, plain)
    # another key, other weights (keys 10 and 11 split the same way)
    assert not np.array_equal(fresh_body.resnet["conv1"]["weight"], fresh_hand.resnet["conv1"]["weight"])


def _init_rotations():
    rot = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    rot[0] = np.diag([1.0, -1.0, -1.0])  # the half turn about x
    return rot


def test_init_body_layout(fresh_body):
    assert isinstance(fresh_body, BodyRegressor) and fresh_body.unexpected_keys == ()
    _check_trunk(fresh_body.resnet, zero_residual=True)
    _check_uniform(fresh_body.fc1, 2205, 1024, 1 / np.sqrt(2205), zero_bias=False)
    _check_uniform(fresh_body.fc2, 1024, 1024, 1 / np.sqrt(1024), zero_bias=False)
    for name, n in (("decpose", 144), ("decshape", 10), ("deccam", 3)):
        _check_uniform(getattr(fresh_body, name), 1024, n, 0.01 * np.sqrt(6 / (1024 + n)), zero_bias=True)
    rot = np.asarray(jax.vmap(rot6d_to_matrix)(fresh_body.init_pose.reshape(24, 6)))
    np.testing.assert_array_equal(rot, _init_rotations())
    np.testing.assert_array_equal(fresh_body.init_shape, 0.0)
    np.testing.assert_allclose(fresh_body.init_cam, [0.9, 0.0, 0.0], rtol=1e-7)
    assert all(v.dtype == np.float32 for v in (fresh_body.init_pose, fresh_body.init_shape, fresh_body.init_cam))
    with pytest.raises(ValueError, match="init_cam must have 3 entries"):
        init_body_regressor(jax.random.PRNGKey(11), init_cam=[0.9, 0.0])
    with pytest.raises(ValueError, match="init_pose must have 144 entries"):
        init_body_regressor(jax.random.PRNGKey(11), init_pose=np.zeros(72))


def test_init_body_custom_means_and_files(tmp_path, fresh_body):
    pose, shape, cam = np.linspace(0, 1, 144), np.ones((1, 10)), [1.0, 0.1, -0.2]
    custom = init_body_regressor(jax.random.PRNGKey(11), pose, shape, cam)
    np.testing.assert_allclose(custom.init_pose, pose, rtol=1e-6)
    np.testing.assert_array_equal(custom.init_shape, 1.0)
    np.testing.assert_allclose(custom.init_cam, cam, rtol=1e-6)
    _assert_same_net(custom.decpose, fresh_body.decpose)
    save_regressor(tmp_path / "body.npz", custom)
    _assert_same_net(load_frankmocap_body(tmp_path / "body.npz"), custom)


def test_init_outputs_near_the_mean(fresh_hand, fresh_body, images):
    """The small heads (and the zero residual branches) leave an untrained network at its mean."""
    hand = np.asarray(hand_regressor(fresh_hand, images[:1]))
    assert hand.shape == (1, 61) and np.all(np.isfinite(hand))
    assert 0 < np.abs(hand[0] - np.asarray(fresh_hand.mean_params)).max() < 0.05
    rot, betas, cam = (np.asarray(a) for a in body_regressor(fresh_body, images[:1]))
    assert rot.shape == (1, 24, 3, 3) and betas.shape == (1, 10) and cam.shape == (1, 3)
    assert all(np.all(np.isfinite(a)) for a in (rot, betas, cam))
    assert 0 < np.abs(rot[0] - _init_rotations()).max() < 0.05
    assert np.abs(betas).max() < 0.05
    np.testing.assert_allclose(cam[0], [0.9, 0.0, 0.0], atol=0.05)
