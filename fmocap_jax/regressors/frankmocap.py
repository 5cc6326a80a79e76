"""FrankMocap's two regression networks as pure JAX functions: the hand module and the body module.

Both are a ResNet-50 trunk (`fmocap_jax.regressors.resnet`) followed by iterative error feedback (paper section
3.2-3.3; `docs/frankmocap-conventions.md` §1 and §3):

* **Hand** (`HandRegressor`, FrankMocap's `H3DWEncoder`): a 224x224 **BGR** crop normalised as
  `(x/255 - 0.5)/0.5` -> trunk -> global average pool (2048) -> relu -> `fc1` (2048->1024) -> relu
  -> `feat_encoder` (relu, Linear 1024->1024, relu) = `feat`; then, from `p = mean_params`, three
  times with shared weights `p <- p + regressor(concat[feat, p])` (Linear 1085->61). The output is
  the 61-vector `[s, tx, ty | wrist aa 3 | 15x3 finger aa | 10 betas]` (mean included).
* **Body** (`BodyRegressor`, SPIN's HMR): a 224x224 **RGB** crop with ImageNet mean/std -> trunk ->
  global average pool `xf` (2048); from `(pose, shape, cam) = (init_pose, init_shape, init_cam)`,
  three times `xc = fc2(fc1(concat[xf, pose, shape, cam]))` (2205->1024->1024, **no ReLU**, the
  dropouts are the identity at inference), `pose += decpose(xc)`, `shape += decshape(xc)`,
  `cam += deccam(xc)`. The 144-d pose is 24 joints x SPIN 6D, turned into rotation matrices by
  `rotation.rot6d_to_matrix`.

Single examples in (`hand_regressor_single`, `body_regressor_single`); the public `hand_regressor` /
`body_regressor` are `jax.jit(jax.vmap(..., in_axes=(None, 0)))` over a batch of crops. The networks
are `equinox.Module` pytrees of arrays (`Linear` layers are NamedTuples with the weight stored
`(in, out)`, i.e. torch's `W.T`), so they pass through `jax.jit` as ordinary arguments; the ResNet
parameters are `resnet.py`'s nested dict (unfolded or `fold_batch_norm`-folded: both run).

Conversion from the released PyTorch checkpoints:

* `hand_regressor_from_state_dict` / `load_frankmocap_hand`: `pose_shape_best.pth` is a plain,
  strictly loaded state_dict (`main_encoder.*` incl. `main_encoder.fc1.*`, `feat_encoder.1.*`,
  `regressor.0.*`). Every key must be used (`num_batches_tracked` excepted); the mean parameters
  are not in the checkpoint but built from `mean_mano_params.pkl`.
* `body_regressor_from_state_dict` / `load_frankmocap_body`: SPIN-style `ckpt['model']`, loaded
  with `strict=False` in the release. We require every weight the forward pass needs (a missing
  weight would silently stay randomly initialised in torch; here it is an error) and report, but
  otherwise ignore, unexpected keys (`BodyRegressor.unexpected_keys`). `module.` prefixes are
  removed. The `init_pose/init_shape/init_cam` buffers come from the checkpoint when present, else
  from `smpl_mean_params.npz` (`pose` 144, `shape` 10, `cam` 3).

Fresh, untrained networks (`init_hand_regressor`, `init_body_regressor`; the starting point for
training, and what the benchmarks run: the compute is that of trained ones): the trunk from
`resnet.init_resnet50` (torchvision's Kaiming init) with, by default, torchvision's
`zero_init_residual` (each bottleneck's last BN scale zero, so every residual branch starts at
zero); the hidden linear layers torch's `nn.Linear` default; the regression heads (hand
`regressor`, body `decpose` / `decshape` / `deccam`) Xavier uniform with gain 0.01 and zero bias,
as SPIN's. An untrained network then returns nearly its mean parameters (in inference mode, with
the fresh BN statistics; measured on a unit-variance 224x224 crop: body rotations within 0.5 degrees
of `init_pose`, hand and camera within 0.012). Without the zero residuals the trunk's pooled
features average ~20 instead of ~0.05 (the residual sums grow unchecked when BN uses running
statistics 0 / 1), and even the small heads turn some body joints by tens of degrees (77 measured).

Our own format (`save_regressor`, and both loaders read it when the path ends in `.npz`): one
`.npz` of flat float arrays named by dotted path (`resnet.layer1.0.conv1.weight` (HWIO),
`fc1.weight` (in, out), `mean_params`, ...) plus `__metadata__`, a 0-d unicode array holding JSON
`{"format": "fmocap_jax.regressor", "kind": "hand" | "body", "version": 1, ...}`. It is read
with `np.load(allow_pickle=False)`: no torch, no pickle.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..files.atomic_files import atomic_write
from ..errors import CheckpointError
from .resnet import LAYERS, init_resnet50, resnet50_features, resnet50_params_from_state_dict, resnet50_trunk_train
from ..body.hand_model import HAND_VECTOR_SIZE
from ..geometry.camera import DEFAULT_BODY_CAMERA, DEFAULT_HAND_CAMERA, UPRIGHT
from ..geometry.rotation import matrix_to_rot6d, rot6d_to_matrix
from ..files.torch_checkpoint import flatten_state_dict, load_torch_checkpoint, state_dict_from_checkpoint, strip_prefix

__all__ = [
    "BODY_NUM_ITER",
    "HAND_NUM_ITER",
    "BodyRegressor",
    "HandRegressor",
    "Linear",
    "body_regressor",
    "body_regressor_from_state_dict",
    "body_regressor_single",
    "body_regressor_train_single",
    "body_init_pose",
    "hand_mean_params",
    "hand_regressor",
    "hand_regressor_from_state_dict",
    "hand_regressor_single",
    "hand_regressor_train_single",
    "init_body_regressor",
    "init_hand_regressor",
    "load_frankmocap_body",
    "load_frankmocap_hand",
    "save_regressor",
]

HAND_NUM_ITER = 3
BODY_NUM_ITER = 3
BODY_POSE_SIZE = 144  # 24 joints x 6D
BODY_NUM_JOINTS = 24
FEATURE_SIZE = 2048
HIDDEN_SIZE = 1024
FORMAT_NAME = "fmocap_jax.regressor"
FORMAT_VERSION = 1
METADATA_KEY = "__metadata__"


# --------------------------------------------------------------------------------------------------
# Pytrees
# --------------------------------------------------------------------------------------------------


class Linear(NamedTuple):
    """A fully connected layer `y = x @ weight + bias`."""

    weight: Float[Array, "n_in n_out"]
    """(in, out): torch's `Linear.weight` transposed."""
    bias: Float[Array, "n_out"]


def _linear(layer: Linear, x: Float[Array, "n_in"]) -> Float[Array, "n_out"]:
    return x @ layer.weight.astype(x.dtype) + layer.bias.astype(x.dtype)


class HandRegressor(eqx.Module):
    """FrankMocap's hand network (`H3DWEncoder`), inference mode."""

    resnet: dict
    """ResNet-50 trunk parameters (`resnet.py` nested dict, HWIO convs); FrankMocap's `main_encoder`."""
    fc1: Linear
    """`main_encoder.fc1`: 2048 -> 1024."""
    feat_encoder: Linear
    """`feat_encoder.1`: 1024 -> 1024 (between two ReLUs)."""
    regressor: Linear
    """`regressor.0`: 1085 (= 1024 + 61) -> 61, applied `HAND_NUM_ITER` times."""
    mean_params: Float[Array, "61"]
    """The starting point of the iterations: `[5, 0, 0, 0, 0, 0, mean_pose[3:48], 0 x 10]`."""


class BodyRegressor(eqx.Module):
    """SPIN's HMR as used by FrankMocap's body module, inference mode."""

    resnet: dict
    """ResNet-50 trunk parameters (`resnet.py` nested dict, HWIO convs)."""
    fc1: Linear
    """2205 (= 2048 + 144 + 10 + 3) -> 1024."""
    fc2: Linear
    """1024 -> 1024."""
    decpose: Linear
    """1024 -> 144."""
    decshape: Linear
    """1024 -> 10."""
    deccam: Linear
    """1024 -> 3."""
    init_pose: Float[Array, "144"]
    init_shape: Float[Array, "10"]
    init_cam: Float[Array, "3"]
    unexpected_keys: tuple[str, ...] = eqx.field(static=True, default=())
    """Checkpoint keys that were ignored (torch's `strict=False` "unexpected keys"); for reporting."""


# --------------------------------------------------------------------------------------------------
# Forward passes (one example; batched by jit(vmap))
# --------------------------------------------------------------------------------------------------


def _check_image(image: Array) -> None:
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"expected one (H, W, 3) image, got shape {image.shape}; batch with jax.vmap")


def _hand_head(net: HandRegressor, x: Float[Array, "2048"]) -> Float[Array, "61"]:
    """The hand network after the trunk: pooled features -> the 61-vector (iterations included)."""
    relu = jax.nn.relu
    x = relu(_linear(net.fc1, relu(x)))  # main_encoder: flatten -> relu -> fc1 -> relu
    feat = relu(_linear(net.feat_encoder, relu(x)))  # feat_encoder: relu, linear, relu
    p = net.mean_params.astype(feat.dtype)
    for _ in range(HAND_NUM_ITER):
        p = p + _linear(net.regressor, jnp.concatenate([feat, p]))
    return p


def hand_regressor_single(net: HandRegressor, image: Float[Array, "224 224 3"]) -> Float[Array, "61"]:
    """The hand network on one crop.

    Args:
        net: the network.
        image: (224, 224, 3) float crop, **BGR**, normalised `(x/255 - 0.5)/0.5`, the right hand
            (left hands mirrored; see `preprocess.hand_crop`). Other sizes run too (the global average
            pool equals FrankMocap's `AvgPool2d(7)` only at 224).

    Returns:
        (61,) `[s, tx, ty | wrist aa (3) | 15 x 3 finger aa | 10 betas]`, the mean included.
    """
    _check_image(image)
    return _hand_head(net, resnet50_features(net.resnet, image))


def hand_regressor_train_single(
    net: HandRegressor, image: Float[Array, "S S 3"], *, axis_name: str = "batch"
) -> tuple[Float[Array, "61"], dict]:
    """`hand_regressor_single` in training mode (torch's `model.train()`), for one example under
    `jax.vmap(..., axis_name=axis_name)`: every BN normalises with the statistics of the whole
    vmapped batch (`resnet.resnet50_trunk_train`). FrankMocap's hand network has no dropout.

    Returns:
        `(vector, batch_stats)`: the (61,) output and the BN batch statistics, to be applied with
        `resnet.update_running_stats` (identical across the batch: vmap them with `out_axes=None`).
    """
    _check_image(image)
    fmap, stats = resnet50_trunk_train(net.resnet, image, axis_name=axis_name)
    return _hand_head(net, jnp.mean(fmap, axis=(0, 1))), stats


def _body_head(
    net: BodyRegressor, xf: Float[Array, "2048"]
) -> tuple[Float[Array, "24 3 3"], Float[Array, "10"], Float[Array, "3"]]:
    """HMR's iterative regressor after the trunk (dropouts are the identity: inference and our
    training alike; SPIN's dropout is not reproduced)."""
    pose = net.init_pose.astype(xf.dtype)
    shape = net.init_shape.astype(xf.dtype)
    cam = net.init_cam.astype(xf.dtype)
    for _ in range(BODY_NUM_ITER):
        xc = jnp.concatenate([xf, pose, shape, cam])
        xc = _linear(net.fc2, _linear(net.fc1, xc))  # drop1 / drop2: identity
        pose = pose + _linear(net.decpose, xc)
        shape = shape + _linear(net.decshape, xc)
        cam = cam + _linear(net.deccam, xc)
    rotmats = jax.vmap(rot6d_to_matrix)(pose.reshape(BODY_NUM_JOINTS, 6))
    return rotmats, shape, cam


def body_regressor_single(
    net: BodyRegressor, image: Float[Array, "224 224 3"]
) -> tuple[Float[Array, "24 3 3"], Float[Array, "10"], Float[Array, "3"]]:
    """SPIN's HMR on one crop.

    Args:
        net: the network.
        image: (224, 224, 3) float crop, **RGB**, `x/255` then ImageNet mean/std (see
            `preprocess.body_crop`).

    Returns:
        `(rotmats, betas, camera)`: rotmats (24, 3, 3) SMPL joint rotations (SPIN 6D -> matrix;
        SMPL-X uses joints 0-21), betas (10,), camera (3,) `[s, tx, ty]` (scale then translate).
    """
    _check_image(image)
    return _body_head(net, resnet50_features(net.resnet, image))


def body_regressor_train_single(
    net: BodyRegressor, image: Float[Array, "S S 3"], *, axis_name: str = "batch"
) -> tuple[tuple[Float[Array, "24 3 3"], Float[Array, "10"], Float[Array, "3"]], dict]:
    """`body_regressor_single` in training mode for one example under
    `jax.vmap(..., axis_name=axis_name)` (batch-statistics BN, as `hand_regressor_train_single`).

    Returns:
        `((rotmats, betas, camera), batch_stats)`.
    """
    _check_image(image)
    fmap, stats = resnet50_trunk_train(net.resnet, image, axis_name=axis_name)
    return _body_head(net, jnp.mean(fmap, axis=(0, 1))), stats


@jax.jit
def hand_regressor(net: HandRegressor, images: Float[Array, "B 224 224 3"]) -> Float[Array, "B 61"]:
    """`hand_regressor_single` over a batch: (B, 224, 224, 3) BGR crops -> (B, 61)."""
    return jax.vmap(hand_regressor_single, in_axes=(None, 0))(net, images)


@jax.jit
def body_regressor(
    net: BodyRegressor, images: Float[Array, "B 224 224 3"]
) -> tuple[Float[Array, "B 24 3 3"], Float[Array, "B 10"], Float[Array, "B 3"]]:
    """`body_regressor_single` over a batch: (B, 224, 224, 3) RGB crops -> rotmats (B, 24, 3, 3),
    betas (B, 10), camera (B, 3)."""
    return jax.vmap(body_regressor_single, in_axes=(None, 0))(net, images)


# --------------------------------------------------------------------------------------------------
# Conversion from torch state dicts (numpy arrays)
# --------------------------------------------------------------------------------------------------


def _take(sd: Mapping[str, np.ndarray], key: str, shape: tuple[int, ...], consumed: set[str]) -> np.ndarray:
    if key not in sd:
        raise CheckpointError(f"checkpoint lacks key {key!r} (shape {shape})")
    arr = np.asarray(sd[key], dtype=np.float32)
    if arr.shape != shape:
        raise CheckpointError(f"checkpoint key {key!r} has shape {arr.shape}, expected {shape}")
    consumed.add(key)
    return arr


def _take_linear(sd, prefix: str, n_in: int, n_out: int, consumed: set[str]) -> Linear:
    w = _take(sd, f"{prefix}.weight", (n_out, n_in), consumed)
    b = _take(sd, f"{prefix}.bias", (n_out,), consumed)
    return Linear(jnp.asarray(np.ascontiguousarray(w.T)), jnp.asarray(b))


def hand_mean_params(mean_pose: np.ndarray) -> np.ndarray:
    """FrankMocap's hand `mean_params` (61,): `DEFAULT_HAND_CAMERA` `[5, 0, 0]` + `[0, 0, 0]` (wrist) +
    `mean_pose[3:48]` (fingers) + `zeros(10)` (betas).

    Args:
        mean_pose: (48,) `mean_mano_params.pkl['mean_pose']` (its wrist part is not used).
    """
    mean_pose = np.asarray(mean_pose, dtype=np.float64).reshape(-1)
    if mean_pose.shape != (48,):
        raise CheckpointError(f"mean_pose must have 48 entries, got shape {mean_pose.shape}")
    return np.concatenate([DEFAULT_HAND_CAMERA, [0.0, 0.0, 0.0], mean_pose[3:48], np.zeros(10)]).astype(np.float32)


def hand_regressor_from_state_dict(sd: Mapping[str, np.ndarray], mean_pose: np.ndarray) -> HandRegressor:
    """FrankMocap's hand checkpoint (`pose_shape_best.pth` state_dict) as a `HandRegressor`.

    Args:
        sd: flat `name -> array` state dict (numpy arrays; e.g. from `torch_checkpoint`). A uniform
            `module.` prefix is tolerated.
        mean_pose: (48,) `mean_mano_params.pkl['mean_pose']`.

    Returns:
        The network.

    Raises:
        CheckpointError: a key is missing or mis-shaped, or a key is left unused (strict loading;
            `num_batches_tracked` excepted); the message names the key(s).
    """
    sd = strip_prefix(sd)
    resnet, consumed = resnet50_params_from_state_dict(sd, prefix="main_encoder.")
    consumed = set(consumed)
    fc1 = _take_linear(sd, "main_encoder.fc1", FEATURE_SIZE, HIDDEN_SIZE, consumed)
    feat = _take_linear(sd, "feat_encoder.1", HIDDEN_SIZE, HIDDEN_SIZE, consumed)
    reg = _take_linear(sd, "regressor.0", HIDDEN_SIZE + HAND_VECTOR_SIZE, HAND_VECTOR_SIZE, consumed)
    unused = sorted(k for k in sd if k not in consumed and not k.endswith("num_batches_tracked"))
    if unused:
        raise CheckpointError(f"hand checkpoint has {len(unused)} unexpected key(s): {unused[:8]}")
    return HandRegressor(resnet=resnet, fc1=fc1, feat_encoder=feat, regressor=reg,
                         mean_params=jnp.asarray(hand_mean_params(mean_pose)))


_BODY_INIT = (("init_pose", "pose", BODY_POSE_SIZE), ("init_shape", "shape", 10), ("init_cam", "cam", 3))


def body_regressor_from_state_dict(
    sd: Mapping[str, np.ndarray], mean_params: Mapping[str, np.ndarray] | None = None
) -> BodyRegressor:
    """A SPIN/FrankMocap body checkpoint's weights (`ckpt['model']`) as a `BodyRegressor`.

    Args:
        sd: flat `name -> array` state dict; `module.` prefixes are removed.
        mean_params: `smpl_mean_params.npz` contents (`pose` 144, `shape` 10, `cam` 3; any shape with
            that many entries), used for each `init_*` buffer the checkpoint lacks. May be None when the
            checkpoint has all three buffers.

    Returns:
        The network; `unexpected_keys` lists the keys that were ignored (torch `strict=False`).

    Raises:
        CheckpointError: a needed weight is missing or mis-shaped, or an `init_*` buffer is in
            neither the checkpoint nor `mean_params`.
    """
    sd = strip_prefix(sd)
    resnet, consumed = resnet50_params_from_state_dict(sd, prefix="")
    consumed = set(consumed)
    in1 = FEATURE_SIZE + BODY_POSE_SIZE + 10 + 3
    fc1 = _take_linear(sd, "fc1", in1, HIDDEN_SIZE, consumed)
    fc2 = _take_linear(sd, "fc2", HIDDEN_SIZE, HIDDEN_SIZE, consumed)
    decpose = _take_linear(sd, "decpose", HIDDEN_SIZE, BODY_POSE_SIZE, consumed)
    decshape = _take_linear(sd, "decshape", HIDDEN_SIZE, 10, consumed)
    deccam = _take_linear(sd, "deccam", HIDDEN_SIZE, 3, consumed)
    init = {}
    for buf, npz_key, n in _BODY_INIT:
        if buf in sd:
            arr = np.asarray(sd[buf], dtype=np.float32)
            where = f"checkpoint buffer {buf!r}"
            consumed.add(buf)
        elif mean_params is not None and npz_key in mean_params:
            arr = np.asarray(mean_params[npz_key], dtype=np.float32)
            where = f"mean params {npz_key!r}"
        else:
            raise CheckpointError(
                f"body checkpoint has no {buf!r} buffer and no SMPL mean params ({npz_key!r}) were given")
        if arr.size != n:
            raise CheckpointError(f"{where} has shape {arr.shape}, expected {n} entries")
        init[buf] = jnp.asarray(arr.reshape(n))
    unexpected = tuple(sorted(k for k in sd if k not in consumed and not k.endswith("num_batches_tracked")))
    return BodyRegressor(resnet=resnet, fc1=fc1, fc2=fc2, decpose=decpose, decshape=decshape,
                         deccam=deccam, unexpected_keys=unexpected, **init)


# --------------------------------------------------------------------------------------------------
# Initialisation (untrained networks)
# --------------------------------------------------------------------------------------------------

def body_init_pose() -> np.ndarray:
    """The default `init_pose` (144,): SPIN 6D of 24 rotations, the root a half turn about x (the
    model upright in the camera frame, y down, facing the camera), every other joint the identity."""
    rotmats = np.broadcast_to(np.eye(3), (BODY_NUM_JOINTS, 3, 3)).copy()
    rotmats[0] = UPRIGHT
    return np.concatenate([matrix_to_rot6d(r) for r in rotmats]).astype(np.float32)  # numpy in, numpy out


def _init_linear(key: jax.Array, n_in: int, n_out: int, dtype) -> Linear:
    """torch's `nn.Linear` default: weight and bias uniform in +-1/sqrt(n_in)."""
    kw, kb = jax.random.split(key)
    bound = 1.0 / math.sqrt(n_in)
    return Linear(jax.random.uniform(kw, (n_in, n_out), dtype, -bound, bound),
                  jax.random.uniform(kb, (n_out,), dtype, -bound, bound))


def _init_head(key: jax.Array, n_in: int, n_out: int, dtype, gain: float = 0.01) -> Linear:
    """A regression head: Xavier (Glorot) uniform weight with `gain` (SPIN's
    `xavier_uniform_(..., gain=0.01)`), zero bias."""
    bound = gain * math.sqrt(6.0 / (n_in + n_out))
    return Linear(jax.random.uniform(key, (n_in, n_out), dtype, -bound, bound), jnp.zeros((n_out,), dtype))


def _vector(value, default, n: int, name: str, dtype) -> jax.Array:
    arr = np.asarray(default if value is None else value, np.float64)
    if arr.size != n:
        raise ValueError(f"{name} must have {n} entries, got shape {arr.shape}")
    return jnp.asarray(arr.reshape(n), dtype)


def _init_trunk(key: jax.Array, dtype, zero_init_residual: bool, layers: tuple[int, ...]) -> dict:
    """`init_resnet50`, optionally with torchvision's `zero_init_residual` (every `bn3.weight` zero)."""
    params = init_resnet50(key, dtype, layers=layers)
    if zero_init_residual:
        for layer, blocks in params.items():
            if layer.startswith("layer"):
                for block in blocks.values():
                    block["bn3"]["weight"] = jnp.zeros_like(block["bn3"]["weight"])
    return params


def init_hand_regressor(
    key: jax.Array, mean_pose=None, dtype=jnp.float32, *, zero_init_residual: bool = True,
    resnet_layers: tuple[int, ...] = LAYERS,
) -> HandRegressor:
    """A freshly initialised hand network (see the module docstring for the scheme).

    The first call compiles one random-number program per parameter shape (~10-20 s on the 2-core
    machine); later calls, and `init_body_regressor` after it (same trunk shapes), take well under a second.

    Args:
        key: a JAX PRNG key; the same key gives the same network.
        mean_pose: (48,) MANO mean pose (`mean_mano_params.pkl['mean_pose']`, its wrist part unused)
            for `mean_params`; None: zeros (the mean hand is then the model's own).
        dtype: parameter dtype.
        zero_init_residual: zero every bottleneck's last BN scale (torchvision's option).
        resnet_layers: the trunk's bottlenecks per stage; ResNet-50's (3, 4, 6, 3) by default
            (`resnet.init_resnet50`).

    Returns:
        The network; `mean_params` = `hand_mean_params(mean_pose)`.
    """
    k_resnet, k_fc1, k_feat, k_reg = jax.random.split(key, 4)
    mean = hand_mean_params(np.zeros(48) if mean_pose is None else mean_pose)
    return HandRegressor(
        resnet=_init_trunk(k_resnet, dtype, zero_init_residual, resnet_layers),
        fc1=_init_linear(k_fc1, FEATURE_SIZE, HIDDEN_SIZE, dtype),
        feat_encoder=_init_linear(k_feat, HIDDEN_SIZE, HIDDEN_SIZE, dtype),
        regressor=_init_head(k_reg, HIDDEN_SIZE + HAND_VECTOR_SIZE, HAND_VECTOR_SIZE, dtype),
        mean_params=jnp.asarray(mean, dtype),
    )


def init_body_regressor(
    key: jax.Array, init_pose=None, init_shape=None, init_cam=None, dtype=jnp.float32, *,
    zero_init_residual: bool = True, resnet_layers: tuple[int, ...] = LAYERS,
) -> BodyRegressor:
    """A freshly initialised body network (SPIN's HMR; see the module docstring for the scheme).

    Args:
        key: a JAX PRNG key; the same key gives the same network.
        init_pose: (144,) 24 joints x SPIN 6D (any shape with 144 entries); None: `body_init_pose()`
            (upright, facing the camera, every joint at rest).
        init_shape: (10,) betas; None: zeros.
        init_cam: (3,) `[s, tx, ty]`; None: `DEFAULT_BODY_CAMERA` `[0.9, 0, 0]`.
        dtype: parameter dtype (the init buffers too).
        zero_init_residual: zero every bottleneck's last BN scale (torchvision's option).
        resnet_layers: the trunk's bottlenecks per stage; ResNet-50's (3, 4, 6, 3) by default.

    Returns:
        The network (no unexpected keys).

    Raises:
        ValueError: an init vector has the wrong number of entries, or `resnet_layers` is not four positive
            integers.
    """
    init = {"init_pose": _vector(init_pose, body_init_pose(), BODY_POSE_SIZE, "init_pose", dtype),
            "init_shape": _vector(init_shape, np.zeros(10), 10, "init_shape", dtype),
            "init_cam": _vector(init_cam, DEFAULT_BODY_CAMERA, 3, "init_cam", dtype)}
    k_resnet, k_fc1, k_fc2, k_pose, k_shape, k_cam = jax.random.split(key, 6)
    n_in = FEATURE_SIZE + BODY_POSE_SIZE + 10 + 3
    return BodyRegressor(
        resnet=_init_trunk(k_resnet, dtype, zero_init_residual, resnet_layers),
        fc1=_init_linear(k_fc1, n_in, HIDDEN_SIZE, dtype),
        fc2=_init_linear(k_fc2, HIDDEN_SIZE, HIDDEN_SIZE, dtype),
        decpose=_init_head(k_pose, HIDDEN_SIZE, BODY_POSE_SIZE, dtype),
        decshape=_init_head(k_shape, HIDDEN_SIZE, 10, dtype),
        deccam=_init_head(k_cam, HIDDEN_SIZE, 3, dtype),
        **init,
    )


# --------------------------------------------------------------------------------------------------
# Our own .npz format
# --------------------------------------------------------------------------------------------------


def _flatten_tree(tree: Mapping, prefix: str, out: dict[str, np.ndarray]) -> None:
    for k, v in tree.items():
        if isinstance(v, Mapping):
            _flatten_tree(v, f"{prefix}{k}.", out)
        else:
            out[f"{prefix}{k}"] = np.asarray(v)


def _unflatten_tree(flat: Mapping[str, np.ndarray]) -> dict:
    tree: dict = {}
    for name, v in flat.items():
        *heads, last = name.split(".")
        t = tree
        for h in heads:
            t = t.setdefault(h, {})
        t[last] = jnp.asarray(v)
    return tree


_LINEARS = {"hand": ("fc1", "feat_encoder", "regressor"),
            "body": ("fc1", "fc2", "decpose", "decshape", "deccam")}
_VECTORS = {"hand": ("mean_params",), "body": ("init_pose", "init_shape", "init_cam")}


def save_regressor(path: str | os.PathLike[str], net: HandRegressor | BodyRegressor) -> None:
    """Write a network to our `.npz` format (see the module docstring), atomically.

    The file is written to a temporary file in the same directory and renamed over `path`, so a
    reader never sees a partial file. Read it back with `load_frankmocap_hand` / `load_frankmocap_body`.

    Args:
        path: destination; must end in `.npz`.
        net: a `HandRegressor` or `BodyRegressor`.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"save_regressor writes .npz files, got {path}")
    kind = "hand" if isinstance(net, HandRegressor) else "body" if isinstance(net, BodyRegressor) else None
    if kind is None:
        raise TypeError(f"expected a HandRegressor or BodyRegressor, got {type(net).__name__}")
    arrays: dict[str, np.ndarray] = {}
    _flatten_tree(net.resnet, "resnet.", arrays)
    for name in _LINEARS[kind]:
        layer = getattr(net, name)
        arrays[f"{name}.weight"] = np.asarray(layer.weight)
        arrays[f"{name}.bias"] = np.asarray(layer.bias)
    for name in _VECTORS[kind]:
        arrays[name] = np.asarray(getattr(net, name))
    meta = {"format": FORMAT_NAME, "kind": kind, "version": FORMAT_VERSION}
    if kind == "body":
        meta["unexpected_keys"] = list(net.unexpected_keys)
    arrays[METADATA_KEY] = np.array(json.dumps(meta))

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def _load_npz(path: Path, kind: str) -> HandRegressor | BodyRegressor:
    _check_exists(path, f"{kind} regressor file")
    try:
        with np.load(path, allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise CheckpointError(f"{path}: unreadable regressor file ({type(e).__name__}: {e})") from None
    if METADATA_KEY not in flat:
        raise CheckpointError(f"{path}: not an fmocap_jax regressor file (no {METADATA_KEY!r} entry)")
    try:
        meta = json.loads(str(flat.pop(METADATA_KEY)))
    except ValueError:
        raise CheckpointError(f"{path}: corrupt {METADATA_KEY!r} entry") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{path}: not an fmocap_jax regressor file")
    if meta.get("kind") != kind:
        raise CheckpointError(f"{path}: holds a {meta.get('kind')!r} regressor, expected {kind!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {meta.get('version')!r}, this code reads {FORMAT_VERSION}")
    resnet = _unflatten_tree({k[len("resnet."):]: v for k, v in flat.items() if k.startswith("resnet.")})
    fields: dict = {"resnet": resnet}
    try:
        for name in _LINEARS[kind]:
            fields[name] = Linear(jnp.asarray(flat[f"{name}.weight"]), jnp.asarray(flat[f"{name}.bias"]))
        for name in _VECTORS[kind]:
            fields[name] = jnp.asarray(flat[name])
    except KeyError as e:
        raise CheckpointError(f"{path}: regressor file lacks entry {e.args[0]!r}") from None
    if kind == "hand":
        return HandRegressor(**fields)
    return BodyRegressor(unexpected_keys=tuple(meta.get("unexpected_keys", ())), **fields)


# --------------------------------------------------------------------------------------------------
# Loaders
# --------------------------------------------------------------------------------------------------


def _check_exists(path: str | os.PathLike[str], what: str) -> None:
    """`CheckpointError` (one line) when `path` is not a file."""
    if not Path(path).is_file():
        reason = "is a directory" if Path(path).is_dir() else "no such file"
        raise CheckpointError(f"{path}: {reason} ({what})")


def _torch_state_dict(path: Path) -> dict[str, np.ndarray]:
    obj = load_torch_checkpoint(path)
    return flatten_state_dict(state_dict_from_checkpoint(obj))


def load_frankmocap_hand(
    checkpoint_path: str | os.PathLike[str], mean_params_path: str | os.PathLike[str] | None = None
) -> HandRegressor:
    """Load the hand network.

    Args:
        checkpoint_path: FrankMocap's `pose_shape_best.pth` (read without torch), or a `.npz` written
            by `save_regressor`.
        mean_params_path: `mean_mano_params.pkl` (a dict with `mean_pose` (48,), read with
            `safe_load_pickle`); required for a `.pth`, ignored for our `.npz`.

    The checkpoint is checked first (that it exists, then that it reads), then the mean file, so
    the error names the first file that is wrong.

    Raises:
        CheckpointError: unreadable file, missing/mis-shaped/unexpected keys, wrong kind.
    """
    path = Path(checkpoint_path)
    if path.suffix == ".npz":
        return _load_npz(path, "hand")
    state_dict = _torch_state_dict(path)
    if mean_params_path is None:
        raise CheckpointError(f"{path}: a FrankMocap hand checkpoint needs its mean_mano_params.pkl "
                              "(fmocap run --hand-mean, convert-checkpoint --mean-params)")
    from ..files.safe_pickle import MALFORMED_PICKLE_ERRORS, safe_load_pickle

    _check_exists(mean_params_path, "mean params")
    try:
        mean = safe_load_pickle(mean_params_path)
    except (OSError, *MALFORMED_PICKLE_ERRORS) as e:
        raise CheckpointError(f"{mean_params_path}: cannot read mean params ({type(e).__name__}: {e})") from None
    if not isinstance(mean, Mapping) or "mean_pose" not in mean:
        raise CheckpointError(f"{mean_params_path}: expected a dict with key 'mean_pose'")
    return hand_regressor_from_state_dict(state_dict, np.asarray(mean["mean_pose"]))


def load_frankmocap_body(
    checkpoint_path: str | os.PathLike[str], mean_params_path: str | os.PathLike[str] | None = None
) -> BodyRegressor:
    """Load the body network.

    Args:
        checkpoint_path: a SPIN/FrankMocap body checkpoint (`.pt`, weights under `ckpt['model']`, or a
            plain state_dict; read without torch), or a `.npz` written by `save_regressor`.
        mean_params_path: `smpl_mean_params.npz` (`pose`, `shape`, `cam`), used for the `init_*`
            buffers the checkpoint lacks; ignored for our `.npz`.

    The checkpoint is checked first (that it exists, then that it reads), then the mean file.

    Raises:
        CheckpointError: unreadable file, missing/mis-shaped keys, no init parameters, wrong kind.
    """
    path = Path(checkpoint_path)
    if path.suffix == ".npz":
        return _load_npz(path, "body")
    state_dict = _torch_state_dict(path)
    mean = None
    if mean_params_path is not None:
        _check_exists(mean_params_path, "SMPL mean params")
        try:
            with np.load(mean_params_path, allow_pickle=False) as z:
                mean = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as e:
            raise CheckpointError(f"{mean_params_path}: cannot read SMPL mean params ({e})") from None
    return body_regressor_from_state_dict(state_dict, mean)
