"""The generic training machinery: state, one jit-compiled step, data parallelism.

A training run is a pure step `state, batch -> state, metrics` over explicit pytrees:

* `TrainState`: the step counter, the network (an `equinox.Module` whose ResNet holds the BN running
  statistics), and the optax state. The BN statistics are *carried explicitly*: the loss returns the
  batch's statistics and the step writes them into the network with `resnet.update_running_stats`;
  the optimiser never touches them (`trainable_mask`: running statistics and the regressors' fixed
  starting points `mean_params` / `init_*`, buffers in FrankMocap and SPIN, are not trained).
* `make_optimizer`: Adam (paper: 1e-4 for the hand module, 5e-5 for the body fine-tune), optionally
  after global-norm gradient clipping, masked to the trainable leaves.
* `make_train_step`: `jax.jit` with the state's buffers **donated** (the old state's memory is reused
  for the new one). With a `Mesh` it is the data-parallel step: the batch is sharded along the mesh's
  `"data"` axis, the state replicated, and XLA's SPMD partitioner turns the batch means (loss, BN
  statistics, gradients) into cross-device reductions. The program is the one-device program, so 2
  devices give the 1-device result up to float rounding (reductions in another order).

Multi-host (several machines, each with its own devices): call
`jax.distributed.initialize(coordinator_address="host0:1234", num_processes=P, process_id=i)` in every
process before anything else touches JAX (the experiment scripts do it when `--coordinator` is given),
then `make_mesh()` spans `jax.devices()` (all processes' devices). Each process feeds the rows of the
global batch that live on its own devices (`jax.make_array_from_process_local_data`, used by
`shard_batch`); everything else is unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..regressors.resnet import update_running_stats

__all__ = [
    "DATA_AXIS",
    "OptimizerConfig",
    "TrainState",
    "init_train_state",
    "make_mesh",
    "make_optimizer",
    "make_train_step",
    "shard_batch",
    "trainable_mask",
]

DATA_AXIS = "data"
_FROZEN_NAMES = frozenset({"running_mean", "running_var", "mean_params", "init_pose", "init_shape", "init_cam"})


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """Adam and its options."""

    learning_rate: float = 1e-4
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    clip_norm: float | None = None
    """Clip the gradients to this global norm first; None: no clipping."""
    bn_momentum: float = 0.1
    """torch's BN running-statistics momentum."""


class TrainState(eqx.Module):
    """Everything a step changes."""

    step: jax.Array
    """() int32: optimiser steps taken."""
    params: Any
    """The network (BN running statistics inside its ResNet)."""
    opt_state: Any
    """optax state of `make_optimizer`."""


def _leaf_name(path) -> str:
    last = path[-1]
    for attr in ("key", "name"):
        if hasattr(last, attr):
            return str(getattr(last, attr))
    return str(last)


def trainable_mask(params: Any) -> Any:
    """A pytree of bools like `params`: False for BN running statistics and the regressors' fixed
    starting vectors (`mean_params`, `init_pose`, `init_shape`, `init_cam`), True elsewhere."""
    return jax.tree_util.tree_map_with_path(lambda p, _: _leaf_name(p) not in _FROZEN_NAMES, params)


def make_optimizer(params: Any, config: OptimizerConfig = OptimizerConfig()) -> optax.GradientTransformation:
    """Adam (with optional global-norm clipping) on the trainable leaves of `params`; the frozen leaves
    get zero updates."""
    adam = optax.adam(config.learning_rate, b1=config.b1, b2=config.b2, eps=config.eps)
    train = adam if config.clip_norm is None else optax.chain(optax.clip_by_global_norm(config.clip_norm), adam)
    labels = jax.tree.map(lambda m: "train" if m else "frozen", trainable_mask(params))
    return optax.multi_transform({"train": train, "frozen": optax.set_to_zero()}, labels)


def init_train_state(params: Any, optimizer: optax.GradientTransformation) -> TrainState:
    """Step 0: the network and a fresh optimiser state."""
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params))


def make_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D device mesh with axis `"data"` over the first `num_devices` devices (all by default).

    Raises:
        ValueError: more devices asked for than there are (one line, with the XLA flag to fake them on CPU).
    """
    devices = jax.devices()
    n = len(devices) if num_devices is None else int(num_devices)
    if not 1 <= n <= len(devices):
        raise ValueError(
            f"{n} devices asked for, {len(devices)} available ({devices[0].platform}); on CPU start Python "
            f"with XLA_FLAGS=--xla_force_host_platform_device_count={n}")
    return Mesh(np.asarray(devices[:n]), (DATA_AXIS,))


def shard_batch(batch: Any, mesh: Mesh | None) -> Any:
    """Put a host batch (numpy arrays with a leading batch axis) on the devices: split along the
    mesh's data axis (each process passes its local rows), or onto the default device without a mesh.

    Raises:
        ValueError: the batch size is not a multiple of the number of devices.
    """
    if mesh is None:
        return jax.tree.map(jnp.asarray, batch)
    n = mesh.devices.size
    sizes = {np.shape(x)[0] for x in jax.tree.leaves(batch)}
    if any(s * jax.process_count() % n for s in sizes):
        raise ValueError(f"the global batch ({sorted(sizes)} per process) must be a multiple of the {n} devices")
    sharding = NamedSharding(mesh, PartitionSpec(DATA_AXIS))
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), batch)


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """A pytree on every device of the mesh (unchanged without one)."""
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


def make_train_step(
    loss_fn: Callable[[Any, Any], tuple[jax.Array, tuple[dict, dict]]],
    optimizer: optax.GradientTransformation,
    config: OptimizerConfig = OptimizerConfig(),
    mesh: Mesh | None = None,
) -> Callable[[TrainState, Any], tuple[TrainState, dict]]:
    """One optimiser step, jit-compiled, the state's buffers donated.

    Args:
        loss_fn: `(params, batch) -> (loss, (terms, batch_stats))` (e.g. `hand_loss` with its
            model arguments bound); `batch_stats` as `resnet50_trunk_train` returns them.
        optimizer: from `make_optimizer`.
        config: `bn_momentum` is used here.
        mesh: a device mesh (`make_mesh`) for data parallelism; None: the default device.

    Returns:
        `step(state, batch) -> (state, metrics)`; metrics: `loss`, each term, `grad_norm` (before
        clipping), all scalars. Do not use `state` after passing it in (its buffers are donated).
    """
    def step(state: TrainState, batch) -> tuple[TrainState, dict]:
        (loss, (terms, stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch)
        grads = jax.tree.map(lambda g, m: g if m else jnp.zeros_like(g), grads, trainable_mask(grads))
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        params = eqx.tree_at(lambda p: p.resnet, params,
                             update_running_stats(params.resnet, stats, config.bn_momentum))
        metrics = {"loss": loss, **terms, "grad_norm": optax.tree.norm(grads)}
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), metrics

    if mesh is None:
        return jax.jit(step, donate_argnums=0)
    replicated = NamedSharding(mesh, PartitionSpec())
    batch_sharding = NamedSharding(mesh, PartitionSpec(DATA_AXIS))
    return jax.jit(step, donate_argnums=0, in_shardings=(replicated, batch_sharding),
                   out_shardings=(replicated, replicated))
