"""torchvision's ResNet-50 (v1.5) as pure JAX functions: FrankMocap's hand-module encoder.

Architecture (torchvision `resnet50`, the bottleneck "v1.5" with the stride on the 3x3 conv):
stem conv 7x7/2 pad 3 (no bias) -> BN -> ReLU -> max pool 3/2 pad 1 (padding counts as -inf, as in
torch), then layers of (3, 4, 6, 3) bottleneck blocks of widths 64/128/256/512 (output x4), strides
1/2/2/2, BN eps 1e-5. A 224x224 image gives a 7x7x2048 trunk map; `resnet50_features` takes its
global average (FrankMocap's `AvgPool2d(7)` on that 7x7 map) -> (2048,). No `fc` layer.

Layouts: one example at a time, channels last. Images are (H, W, 3) (float, already normalised the
way the checkpoint expects); feature maps (h, w, C); convolution weights HWIO (kh, kw, in, out).
Batch with `jax.vmap(resnet50_features, in_axes=(None, 0))(params, images)`; `jax.jit` works (the
parameter dict is an ordinary pytree argument, so one compilation per input shape/dtype).

Parameters are a nested dict mirroring torchvision's `state_dict()` names, split at the dots::

    params["conv1"]["weight"]                      (7, 7, 3, 64)      HWIO
    params["bn1"]["weight" | "bias" | "running_mean" | "running_var"]   (64,)
    params["layer1"]["0"]["conv1"]["weight"]       (1, 1, 64, 64)
    params["layer1"]["0"]["bn1"][...]
    params["layer1"]["0"]["downsample"]["0"]["weight"], params[...]["downsample"]["1"][...]

`resnet50_params_from_state_dict` converts a flat torch state_dict (OIHW conv weights) to this form
(strictly) and `init_resnet50` draws torchvision's initialisation.

Stage depths: ResNet-50's are `LAYERS` = (3, 4, 6, 3) bottlenecks. `init_resnet50(key, layers=(1, 1, 1, 1))`
draws a shallower trunk of the same stem, widths, strides and output (2048 channels at 1/32 of the
input): far less to compile and run, for tests of the training machinery around the network. Every
function here reads the depths from the parameter tree's structure (`stage_depths`: the number of
blocks under `layer1`..`layer4`), which is static under `jax.jit`, so no depth argument is passed
around; the torch conversion is ResNet-50's only.

Batch norm:

* inference (`resnet50_trunk`, `resnet50_features`): running statistics.
* folded (`fold_batch_norm`): each conv followed by BN becomes one conv with a bias: the conv's dict
  gains `"bias"` (out,) and its weight is scaled; the BN entry is removed. The same
  `resnet50_trunk` / `resnet50_features` run folded parameters: every conv/BN pair is looked up by
  structure (a BN entry present -> conv then BN; absent -> conv with bias), so folded, unfolded and
  (pointlessly) mixed trees all work.
* training (`resnet50_trunk_train`): batch statistics across the batch, which under `jax.vmap`
  means across the named vmapped axis (`jax.lax.pmean`); it also returns, per BN layer, the batch
  mean and the unbiased variance that torch uses for its running-stat update, and
  `update_running_stats` applies that update (momentum 0.1, torch's convention).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import CheckpointError

BN_EPS = 1e-5
LAYERS = (3, 4, 6, 3)
WIDTHS = (64, 128, 256, 512)
STRIDES = (1, 2, 2, 2)
EXPANSION = 4
STAGES = ("stem", "layer1", "layer2", "layer3", "layer4")

_BN_KEYS = ("weight", "bias", "running_mean", "running_var")


# --------------------------------------------------------------------------------------------------
# Architecture description (shared by conversion, initialisation and the forward pass)
# --------------------------------------------------------------------------------------------------


def stage_depths(params: Mapping) -> tuple[int, ...]:
    """The number of bottlenecks in each of the four stages of a parameter tree ((3, 4, 6, 3) for ResNet-50)."""
    return tuple(len(params[f"layer{i + 1}"]) for i in range(len(WIDTHS)))


def _check_depths(layers: tuple[int, ...]) -> tuple[int, ...]:
    layers = tuple(layers)
    if len(layers) != len(WIDTHS) or not all(isinstance(n, (int, np.integer)) and n >= 1 for n in layers):
        raise ValueError(f"ResNet stage depths must be {len(WIDTHS)} positive integers, got {layers}")
    return tuple(int(n) for n in layers)


def _blocks(layers: tuple[int, ...] = LAYERS) -> Iterator[tuple[str, str, int, int, int, bool]]:
    """Yield (layer name, block index, in channels, width, stride, has downsample) per bottleneck."""
    inplanes = 64
    for li, (n, width, stride) in enumerate(zip(layers, WIDTHS, STRIDES, strict=True)):
        for bi in range(n):
            s = stride if bi == 0 else 1
            down = bi == 0 and (s != 1 or inplanes != width * EXPANSION)
            yield f"layer{li + 1}", str(bi), inplanes, width, s, down
            inplanes = width * EXPANSION


def _conv_bn_specs(layers: tuple[int, ...] = LAYERS) -> Iterator[tuple[str, str, tuple[int, int, int, int]]]:
    """Yield (conv path, BN path, OIHW weight shape) for every conv/BN pair, dotted torch names."""
    yield "conv1", "bn1", (64, 3, 7, 7)
    for layer, b, cin, width, _, down in _blocks(layers):
        p = f"{layer}.{b}"
        yield f"{p}.conv1", f"{p}.bn1", (width, cin, 1, 1)
        yield f"{p}.conv2", f"{p}.bn2", (width, width, 3, 3)
        yield f"{p}.conv3", f"{p}.bn3", (width * EXPANSION, width, 1, 1)
        if down:
            yield f"{p}.downsample.0", f"{p}.downsample.1", (width * EXPANSION, cin, 1, 1)


def resnet50_state_dict_shapes() -> dict[str, tuple[int, ...]]:
    """The torchvision ResNet-50 trunk's state_dict keys and shapes (OIHW), without `fc` and
    `num_batches_tracked`: 265 entries."""
    out: dict[str, tuple[int, ...]] = {}
    for conv, bn, shape in _conv_bn_specs():
        out[f"{conv}.weight"] = shape
        for k in _BN_KEYS:
            out[f"{bn}.{k}"] = (shape[0],)
    return out


def _set(tree: dict, dotted: str, value) -> None:
    *heads, last = dotted.split(".")
    for h in heads:
        tree = tree.setdefault(h, {})
    tree[last] = value


def _get(tree: Mapping, dotted: str):
    for h in dotted.split("."):
        tree = tree[h]
    return tree


def _has(tree: Mapping, dotted: str) -> bool:
    for h in dotted.split("."):
        if not isinstance(tree, Mapping) or h not in tree:
            return False
        tree = tree[h]
    return True


# --------------------------------------------------------------------------------------------------
# Parameters: conversion, initialisation, folding
# --------------------------------------------------------------------------------------------------


def resnet50_params_from_state_dict(
    state_dict: Mapping[str, np.ndarray], prefix: str = ""
) -> tuple[dict, set[str]]:
    """Convert a torchvision ResNet-50 state_dict (flat, OIHW conv weights) to nested HWIO params.

    Args:
        state_dict: flat mapping `name -> array` (numpy arrays; anything `np.asarray` accepts, e.g.
            CPU torch tensors). Keys beyond the trunk's (e.g. `fc.*`, other modules) are left alone.
        prefix: prepended to every expected key, e.g. `"encoder."` for a ResNet nested in a model.

    Returns:
        `(params, consumed)`: the nested float32 parameter dict (see the module docstring) and the
        set of state_dict keys it accounts for: every trunk key read, plus the
        `<prefix>...num_batches_tracked` keys present (deliberately ignored), so that
        `set(state_dict) - consumed` is exactly what the caller has left to use.

    Raises:
        CheckpointError: an expected key is missing or has the wrong shape (the message names it).
    """
    params: dict = {}
    consumed: set[str] = set()
    for name, shape in resnet50_state_dict_shapes().items():
        key = prefix + name
        if key not in state_dict:
            raise CheckpointError(f"ResNet-50 checkpoint lacks key {key!r} (shape {shape})")
        arr = np.asarray(state_dict[key], dtype=np.float32)
        if arr.shape != shape:
            raise CheckpointError(
                f"ResNet-50 checkpoint key {key!r} has shape {arr.shape}, expected {shape}"
            )
        if arr.ndim == 4:
            arr = np.ascontiguousarray(arr.transpose(2, 3, 1, 0))  # OIHW -> HWIO
        _set(params, name, jnp.asarray(arr))
        consumed.add(key)
    for key in state_dict:
        if key.startswith(prefix) and key.endswith(".num_batches_tracked"):
            consumed.add(key)
    return params, consumed


def init_resnet50(key: jax.Array, dtype=jnp.float32, *, layers: tuple[int, ...] = LAYERS) -> dict:
    """torchvision's initialisation of the ResNet-50 trunk (or of a shallower one, `layers`).

    Convolutions: kaiming normal, mode fan_out, ReLU gain: N(0, 2 / (out * kh * kw)); BN weight 1,
    bias 0, running mean 0, running variance 1 (torchvision's default `zero_init_residual=False`).

    Args:
        key: a JAX PRNG key.
        dtype: parameter dtype.
        layers: bottlenecks per stage (static); ResNet-50's (3, 4, 6, 3) by default.

    Returns:
        The nested parameter dict (HWIO conv weights).

    Raises:
        ValueError: `layers` is not four positive integers.
    """
    specs = list(_conv_bn_specs(_check_depths(layers)))
    keys = jax.random.split(key, len(specs))
    params: dict = {}
    for k, (conv, bn, (o, i, kh, kw)) in zip(keys, specs, strict=True):
        std = math.sqrt(2.0 / (o * kh * kw))
        _set(params, f"{conv}.weight", std * jax.random.normal(k, (kh, kw, i, o), dtype))
        _set(params, f"{bn}.weight", jnp.ones((o,), dtype))
        _set(params, f"{bn}.bias", jnp.zeros((o,), dtype))
        _set(params, f"{bn}.running_mean", jnp.zeros((o,), dtype))
        _set(params, f"{bn}.running_var", jnp.ones((o,), dtype))
    return params


def fold_batch_norm(params: dict, eps: float = BN_EPS) -> dict:
    """Fold every inference-mode BN into the convolution before it.

    `conv(x, w) * s + (beta - mean * s)` with `s = gamma / sqrt(var + eps)` becomes
    `conv(x, w * s) + b`: each conv dict becomes `{"weight": (kh, kw, in, out), "bias": (out,)}` and
    its BN entry (`bn1`, `bn2`, `bn3`, `downsample.1`) is removed. Run the result through the same
    `resnet50_trunk` / `resnet50_features`. Inference only (training needs the BN parameters).

    Args:
        params: unfolded nested parameters (left unchanged).
        eps: BN epsilon.

    Returns:
        A new nested dict in folded form.
    """
    out = jax.tree.map(lambda a: a, params)  # a structural copy (leaves shared)
    for conv, bn, _ in _conv_bn_specs(stage_depths(params)):
        b = _get(params, bn)
        scale = b["weight"] * jax.lax.rsqrt(b["running_var"] + eps)
        _set(out, f"{conv}.weight", _get(params, f"{conv}.weight") * scale[None, None, None])
        _set(out, f"{conv}.bias", b["bias"] - b["running_mean"] * scale)
        *parent, last = bn.split(".")
        del (_get(out, ".".join(parent)) if parent else out)[last]
    return out


def update_running_stats(params: dict, batch_stats: dict, momentum: float = 0.1) -> dict:
    """torch's running-stat update: `running = (1 - momentum) * running + momentum * batch`.

    Args:
        params: unfolded nested parameters.
        batch_stats: from `resnet50_trunk_train`: per BN layer `{"mean": (C,), "var": (C,)}` (var
            unbiased), in the parameter tree's structure. Stats with a leading batch axis (what a
            plain `jax.vmap` returns; all rows equal) are accepted: the first row is used.
        momentum: torch's BN momentum.

    Returns:
        New parameters with updated `running_mean` / `running_var`; all else unchanged.
    """
    out = jax.tree.map(lambda a: a, params)
    for _, bn, _ in _conv_bn_specs(stage_depths(params)):
        s = _get(batch_stats, bn)
        b = dict(_get(params, bn))
        for stat, name in (("mean", "running_mean"), ("var", "running_var")):
            v = s[stat]
            v = v[0] if v.ndim == 2 else v
            b[name] = (1.0 - momentum) * b[name] + momentum * v.astype(b[name].dtype)
        _set(out, bn, b)
    return out


# --------------------------------------------------------------------------------------------------
# Forward
# --------------------------------------------------------------------------------------------------


def _conv(x: jax.Array, w: jax.Array, stride: int, pad: int) -> jax.Array:
    """(H, W, I) x (kh, kw, I, O) -> (h, w, O), torch's symmetric zero padding.

    Unpadded 1x1 convolutions (two thirds of ResNet-50's, and most of its FLOPs) are written as a
    matmul `(h*w, I) @ (I, O)` (after subsampling the input for stride 2): XLA's CPU backend sends
    that to its GEMM, which on the 2-core benchmark machine made the whole trunk ~1.4x faster than
    its generic convolution path (`experiments/bench_resnet.py`). Same result up to float rounding.
    """
    kh, kw, _, o = w.shape
    if kh == 1 and kw == 1 and pad == 0:
        if stride != 1:
            x = x[::stride, ::stride]
        h, ww, c = x.shape
        y = jax.lax.dot_general(x.reshape(h * ww, c), w.reshape(c, o).astype(x.dtype),
                                (((1,), (0,)), ((), ())))
        return y.reshape(h, ww, o)
    return _conv_xla(x, w, stride, pad)


def _conv_xla(x: jax.Array, w: jax.Array, stride: int, pad: int) -> jax.Array:
    """`_conv` through `lax.conv_general_dilated` for every kernel size."""
    y = jax.lax.conv_general_dilated(
        x[None],
        w.astype(x.dtype),
        window_strides=(stride, stride),
        padding=((pad, pad), (pad, pad)),
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    return y[0]


def _bn_infer(x: jax.Array, b: Mapping) -> jax.Array:
    scale = b["weight"] * jax.lax.rsqrt(b["running_var"] + BN_EPS)
    shift = b["bias"] - b["running_mean"] * scale
    return x * scale.astype(x.dtype)[None, None] + shift.astype(x.dtype)[None, None]


def _bn_train(x: jax.Array, b: Mapping, axis_name: str, stats: dict, path: str) -> jax.Array:
    """BN with statistics over this example's pixels and the named (vmapped) batch axis."""
    h, w, _ = x.shape
    mean = jax.lax.pmean(jnp.mean(x, axis=(0, 1), keepdims=True), axis_name)
    xc = x - mean
    var = jax.lax.pmean(jnp.mean(xc * xc, axis=(0, 1), keepdims=True), axis_name)  # biased
    n = jax.lax.psum(1, axis_name) * h * w
    _set(stats, path, {"mean": mean[0, 0], "var": var[0, 0] * (n / max(n - 1, 1))})
    scale = b["weight"].astype(x.dtype)[None, None] * jax.lax.rsqrt(var + BN_EPS)
    return xc * scale + b["bias"].astype(x.dtype)[None, None]


def _conv_bn(p: Mapping, conv: str, bn: str, x, stride: int, pad: int, train):
    """conv then BN (inference, training) or, for folded params, conv plus bias."""
    c = _get(p, conv)
    y = _conv(x, c["weight"], stride, pad)
    if not _has(p, bn):
        if train is not None:
            raise ValueError("resnet50_trunk_train needs unfolded parameters (BN entries)")
        return y + c["bias"].astype(y.dtype)[None, None]
    if train is None:
        return _bn_infer(y, _get(p, bn))
    axis_name, stats, prefix = train
    return _bn_train(y, _get(p, bn), axis_name, stats, prefix + bn)


def _max_pool_3x3_s2(x: jax.Array) -> jax.Array:
    return jax.lax.reduce_window(
        x, -jnp.inf, jax.lax.max, (3, 3, 1), (2, 2, 1), ((1, 1), (1, 1), (0, 0))
    )


def _trunk(params: Mapping, image: jax.Array, train) -> tuple[jax.Array, dict]:
    relu = jax.nn.relu
    x = relu(_conv_bn(params, "conv1", "bn1", image, 2, 3, train))
    x = _max_pool_3x3_s2(x)
    inter = {"stem": x}
    for layer, b, _, _, stride, down in _blocks(stage_depths(params)):
        p = params[layer][b]
        t = None if train is None else (train[0], train[1], f"{layer}.{b}.")
        y = relu(_conv_bn(p, "conv1", "bn1", x, 1, 0, t))
        y = relu(_conv_bn(p, "conv2", "bn2", y, stride, 1, t))
        y = _conv_bn(p, "conv3", "bn3", y, 1, 0, t)
        sc = _conv_bn(p, "downsample.0", "downsample.1", x, stride, 0, t) if down else x
        x = relu(y + sc)
        inter[layer] = x
    return x, inter


def resnet50_trunk(params: Mapping, image: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The ResNet-50 trunk on one image, inference mode (running BN statistics).

    Args:
        params: nested parameters, unfolded or folded (`fold_batch_norm`); detected per conv.
        image: (H, W, 3) float image, channels last. Computation runs in `image.dtype` (weights are
            cast to it), so a bfloat16 image gives a bfloat16 pass.

    Returns:
        `(feature_map, intermediates)`: feature_map (ceil(H/32), ceil(W/32), 2048) (7x7 for 224);
        intermediates maps `"stem"` (after the max pool, (H/4, W/4, 64)) and `"layer1"`..`"layer4"`
        (H/4 x 256, H/8 x 512, H/16 x 1024, H/32 x 2048) to each stage's output.
    """
    return _trunk(params, image, None)


def resnet50_features(params: Mapping, image: jax.Array) -> jax.Array:
    """Global-average-pooled trunk features of one image: (H, W, 3) -> (2048,).

    For a 224x224 input this is FrankMocap's `AvgPool2d(7)` on the 7x7 map, flattened.
    """
    fmap, _ = _trunk(params, image, None)
    return jnp.mean(fmap, axis=(0, 1))


def resnet50_trunk_train(
    params: Mapping, image: jax.Array, *, axis_name: str = "batch"
) -> tuple[jax.Array, dict]:
    """The trunk in training mode (torch `model.train()`): BN uses the batch's statistics.

    Written for one example and run under `jax.vmap(..., axis_name=axis_name)`: each BN normalises
    with the mean and biased variance over all pixels of all examples (via `jax.lax.pmean` over the
    named axis; the variance is computed centred, `pmean(mean((x - mean)^2))`, which equals
    `E[x^2] - mean^2` but without its float32 cancellation). Running statistics are not used or
    changed: pass the returned stats to `update_running_stats`.

        fmap, stats = jax.vmap(partial(resnet50_trunk_train, params), axis_name="batch",
                               out_axes=(0, None))(images)
        params = update_running_stats(params, stats)

    (`out_axes=(0, None)` works because the stats are identical across the batch; with the default
    out_axes they come back with a leading batch axis, which `update_running_stats` also accepts.)

    Args:
        params: unfolded nested parameters.
        image: (H, W, 3) float image.
        axis_name: the vmapped axis to take statistics over.

    Returns:
        `(feature_map, batch_stats)`: feature_map (h, w, 2048) as in `resnet50_trunk`; batch_stats a
        nested dict shaped like the BN part of `params` (`stats["bn1"]`,
        `stats["layer1"]["0"]["downsample"]["1"]`, ...) of `{"mean": (C,), "var": (C,)}` with the
        batch mean and the unbiased batch variance (n / (n - 1), n = batch * h * w, as torch).
    """
    stats: dict = {}
    fmap, _ = _trunk(params, image, (axis_name, stats, ""))
    return fmap, stats
