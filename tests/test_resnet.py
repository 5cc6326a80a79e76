"""fmocap_jax.regressors.resnet against a torch ResNet-50 with torchvision's module names.

torchvision is not installed, so `torch_reference.ResNet50Trunk` re-creates torchvision's `resnet50`
trunk (v1.5 Bottleneck, stride on the 3x3 conv) with the same attribute names, hence the same
`state_dict()` keys. Its weights are random and its BN running statistics randomised (so BN matters), then
converted with `resnet50_params_from_state_dict`.

Tolerances (float32 on both sides): compared as `max|ours - torch| <= tol * max|torch|` per output,
tol 1e-4 (measured 1.0e-6 at 64x64 and 1.6e-6 at 224x224, folded 1.2e-6 / 1.7e-6; the feature
scale is ~3e4..8e4 with these weights). Training mode: 5e-4 (measured 7e-5: batch statistics over
few pixels, 12 per channel in layer4, amplify rounding); running-stat update measured 1.5e-5. Images are small (64x64, batch 2-3) except one 224x224 check of the 7x7 map.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from torch_reference import ResNet50Trunk, numpy_state_dict, randomise

from fmocap_jax.errors import CheckpointError, FmocapError
from fmocap_jax.regressors.resnet import (
    fold_batch_norm,
    init_resnet50,
    resnet50_features,
    resnet50_params_from_state_dict,
    resnet50_state_dict_shapes,
    resnet50_trunk,
    resnet50_trunk_train,
    stage_depths,
    update_running_stats,
)

torch.set_num_threads(2)
TOL = 1e-4
TRAIN_TOL = 5e-4  # batch statistics over few pixels (layer4: 3 x 2 x 2) amplify rounding


@pytest.fixture(scope="module")
def torch_model():
    torch.manual_seed(0)
    return randomise(ResNet50Trunk(), 0)


@pytest.fixture(scope="module")
def state_dict(torch_model):
    return numpy_state_dict(torch_model)


@pytest.fixture(scope="module")
def params(state_dict):
    p, consumed = resnet50_params_from_state_dict(state_dict)
    assert consumed == set(state_dict)  # the trunk model has no fc: everything is used
    return p


@pytest.fixture(scope="module")
def features_jit():
    return jax.jit(jax.vmap(resnet50_trunk, in_axes=(None, 0)))


def _images(n, size, seed=0):
    return np.random.default_rng(seed).standard_normal((n, size, size, 3)).astype(np.float32)


def _torch_trunk(model, images_nhwc):
    with torch.no_grad():
        y = model(torch.from_numpy(images_nhwc.transpose(0, 3, 1, 2).copy()))
    return y.numpy().transpose(0, 2, 3, 1)


def _rel_err(ours, ref):
    return float(np.max(np.abs(np.asarray(ours, np.float64) - ref)) / np.max(np.abs(ref)))


def test_state_dict_keys_match_torchvision_names(torch_model):
    sd = torch_model.state_dict()
    expected = resnet50_state_dict_shapes()
    got = {k: tuple(v.shape) for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    assert got == expected
    assert len(expected) == 265


def test_inference_matches_torch_eval(torch_model, params, features_jit):
    images = _images(2, 64)
    ref = _torch_trunk(torch_model, images)
    fmap, inter = features_jit(params, jnp.asarray(images))
    assert fmap.shape == (2, 2, 2, 2048) and fmap.dtype == jnp.float32
    assert [inter[k].shape[1:] for k in ("stem", "layer1", "layer2", "layer3", "layer4")] == [
        (16, 16, 64), (16, 16, 256), (8, 8, 512), (4, 4, 1024), (2, 2, 2048)]
    assert _rel_err(fmap, ref) < TOL
    feats = jax.vmap(resnet50_features, in_axes=(None, 0))(params, jnp.asarray(images))
    assert feats.shape == (2, 2048)
    assert _rel_err(feats, ref.mean(axis=(1, 2))) < TOL


def test_inference_224_and_jit_single_example(torch_model, params):
    image = _images(1, 224, seed=1)
    ref = _torch_trunk(torch_model, image)[0]
    f = jax.jit(resnet50_trunk)
    fmap, _ = f(params, jnp.asarray(image[0]))
    assert fmap.shape == (7, 7, 2048)
    assert _rel_err(fmap, ref) < TOL
    feats = jax.jit(resnet50_features)(params, jnp.asarray(image[0]))
    # FrankMocap's AvgPool2d(7) on the 7x7 map
    pooled = torch.nn.functional.avg_pool2d(torch.from_numpy(ref.transpose(2, 0, 1)[None]), 7)
    assert _rel_err(feats, pooled.numpy().reshape(2048)) < TOL


def test_folded_matches_unfolded(params, features_jit):
    folded = fold_batch_norm(params)
    assert "bn1" not in folded and "bn1" in params  # input untouched
    assert set(folded["layer1"]["0"]) == {"conv1", "conv2", "conv3", "downsample"}
    assert set(folded["layer1"]["0"]["downsample"]) == {"0"}
    assert folded["conv1"]["bias"].shape == (64,)
    images = jnp.asarray(_images(2, 64, seed=2))
    a, _ = features_jit(params, images)
    b, _ = features_jit(folded, images)  # a new tree structure: a second compilation
    assert _rel_err(b, np.asarray(a, np.float64)) < TOL
    with pytest.raises(ValueError, match="unfolded"):
        jax.vmap(partial(resnet50_trunk_train, folded), axis_name="batch")(images)


def test_odd_size_maxpool_padding(torch_model, params):
    """Odd sizes exercise the -inf padding of the max pool and the strided convs' edges."""
    images = _images(1, 45, seed=3) - 3.0  # mostly-negative inputs: zero padding would differ
    ref = _torch_trunk(torch_model, images)
    fmap, _ = jax.jit(resnet50_trunk)(params, jnp.asarray(images[0]))
    assert fmap.shape == ref.shape[1:]
    assert _rel_err(fmap, ref[0]) < TOL


def test_training_bn_matches_torch_train(state_dict, params):
    model = ResNet50Trunk()
    model.load_state_dict({k: torch.from_numpy(v) for k, v in state_dict.items()})
    model.train()
    images = _images(3, 64, seed=4)
    ref = _torch_trunk(model, images)  # updates model's running stats (momentum 0.1)

    fn = jax.jit(
        jax.vmap(partial(resnet50_trunk_train, params), axis_name="batch", out_axes=(0, None))
    )
    fmap, stats = fn(jnp.asarray(images))
    assert _rel_err(fmap, ref) < TRAIN_TOL
    assert set(stats["layer1"]["0"]["downsample"]) == {"1"}
    assert stats["layer4"]["2"]["bn3"]["var"].shape == (2048,)

    new = update_running_stats(params, stats)
    sd_after = model.state_dict()
    for key in ("bn1", "layer1.0.bn2", "layer2.0.downsample.1", "layer4.2.bn3"):
        node = new
        for part in key.split("."):
            node = node[part]
        for stat in ("running_mean", "running_var"):
            want = sd_after[f"{key}.{stat}"].numpy()
            np.testing.assert_allclose(node[stat], want, rtol=1e-4, atol=1e-4 * np.abs(want).max())
    # untouched parameters stay; default out_axes (stats with a batch axis) also accepted
    assert new["conv1"]["weight"] is params["conv1"]["weight"]
    stats_b = jax.tree.map(lambda s: jnp.stack([s, s]), stats)
    upd = update_running_stats(params, stats_b)
    assert upd["bn1"]["running_mean"].shape == (64,)
    np.testing.assert_array_equal(upd["bn1"]["running_var"], new["bn1"]["running_var"])


def test_conversion_strict(state_dict):
    sd = dict(state_dict)
    del sd["layer3.4.bn2.running_var"]
    with pytest.raises(CheckpointError, match=r"layer3\.4\.bn2\.running_var"):
        resnet50_params_from_state_dict(sd)
    sd = dict(state_dict)
    sd["layer2.1.conv2.weight"] = np.zeros((128, 128, 1, 3), np.float32)
    with pytest.raises(FmocapError, match=r"layer2\.1\.conv2\.weight.*\(128, 128, 1, 3\)"):
        resnet50_params_from_state_dict(sd)
    # prefixed, with extra keys left for the caller
    sd = {"backbone." + k: v for k, v in state_dict.items()}
    sd["fc.weight"] = np.zeros((10, 2048), np.float32)
    p, consumed = resnet50_params_from_state_dict(sd, prefix="backbone.")
    assert set(sd) - consumed == {"fc.weight"}
    assert p["layer1"]["0"]["downsample"]["0"]["weight"].shape == (1, 1, 64, 256)  # HWIO
    np.testing.assert_array_equal(
        p["layer2"]["0"]["conv2"]["weight"],
        state_dict["layer2.0.conv2.weight"].transpose(2, 3, 1, 0))
    with pytest.raises(CheckpointError, match=r"backbone\.conv1\.weight"):
        resnet50_params_from_state_dict(state_dict, prefix="backbone.")


def test_init_statistics(features_jit):
    p = jax.jit(init_resnet50)(jax.random.PRNGKey(0))  # one compilation, not one per shape
    shapes = resnet50_state_dict_shapes()
    flat = {}
    for k in shapes:
        node = p
        for part in k.split("."):
            node = node[part]
        flat[k] = node
    for k, (o, i, kh, kw) in ((k, s) for k, s in shapes.items() if len(s) == 4):
        w = np.asarray(flat[k])
        assert w.shape == (kh, kw, i, o) and w.dtype == np.float32
        if w.size >= 16384:
            std = np.sqrt(2.0 / (o * kh * kw))
            assert abs(w.std() / std - 1) < 0.05, k
            assert abs(w.mean()) < 0.05 * std, k
    assert np.all(np.asarray(flat["layer3.0.bn1.weight"]) == 1)
    assert np.all(np.asarray(flat["layer3.0.bn1.bias"]) == 0)
    assert np.all(np.asarray(flat["layer4.0.downsample.1.running_mean"]) == 0)
    assert np.all(np.asarray(flat["layer4.0.downsample.1.running_var"]) == 1)
    # initialised params run (and give finite features)
    fmap, _ = features_jit(p, jnp.asarray(_images(2, 64)))  # same shapes: compiled already
    assert bool(jnp.all(jnp.isfinite(fmap))) and float(jnp.max(fmap)) > 0


def test_a_shallower_trunk_runs_the_blocks_its_parameters_hold():
    """`init_resnet50(layers=...)`: ResNet-50's shapes for the blocks it has; every function runs the
    blocks in the tree. A (1, 2, 1, 1) trunk whose extra block has a zero residual branch (its last BN
    scale and shift 0) is the identity there, so it gives the (1, 1, 1, 1) trunk's output."""
    init = jax.jit(init_resnet50, static_argnames="layers")  # one program, not one per shape
    deep = init(jax.random.PRNGKey(1), layers=(1, 2, 1, 1))
    assert stage_depths(deep) == (1, 2, 1, 1)
    shapes = resnet50_state_dict_shapes()
    for path, leaf in jax.tree_util.tree_leaves_with_path(deep):
        name = ".".join(k.key for k in path)
        torch_shape = shapes[name]  # every parameter is ResNet-50's, with its shape (OIHW -> HWIO)
        assert leaf.shape == (torch_shape[2:] + torch_shape[1::-1] if len(torch_shape) == 4 else torch_shape), name
    bn3 = deep["layer2"]["1"]["bn3"]
    deep["layer2"]["1"]["bn3"] = {**bn3, "weight": jnp.zeros_like(bn3["weight"]), "bias": jnp.zeros_like(bn3["bias"])}
    shallow = {**deep, "layer2": {"0": deep["layer2"]["0"]}}
    images = jnp.asarray(_images(2, 32))
    trunk = jax.jit(jax.vmap(resnet50_trunk, in_axes=(None, 0)))
    (fmap_deep, inter), (fmap_shallow, _) = trunk(deep, images), trunk(shallow, images)
    assert fmap_deep.shape == (2, 1, 1, 2048) and inter["layer2"].shape == (2, 4, 4, 512)
    np.testing.assert_allclose(fmap_deep, fmap_shallow, rtol=0, atol=1e-6 * float(jnp.abs(fmap_shallow).max()))
    train = jax.jit(jax.vmap(resnet50_trunk_train, in_axes=(None, 0), axis_name="batch", out_axes=(0, None)))
    updated = jax.jit(update_running_stats)(shallow, train(shallow, images)[1])
    folded = jax.jit(fold_batch_norm)(updated)
    assert stage_depths(updated) == stage_depths(folded) == (1, 1, 1, 1)
    np.testing.assert_allclose(trunk(folded, images)[0], trunk(updated, images)[0],
                               rtol=1e-4, atol=1e-4 * float(jnp.abs(fmap_shallow).max()))
    for bad in ((1, 0, 1, 1), (1, 1, 1)):
        with pytest.raises(ValueError, match="stage depths"):
            init_resnet50(jax.random.PRNGKey(0), layers=bad)
