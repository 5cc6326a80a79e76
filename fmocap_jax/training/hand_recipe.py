"""The hand module's training recipe as a resumable run (paper section 4.1).

`HandTrainConfig` is one experiment (datasets and their sampling weights, augmentation switches,
shape on/off, resolution, optimiser, schedule); `train_hand(config, run_dir, ...)` runs it with
`runner.run_training` (the folder's files, resuming, interruption: see there) and adds
`run_dir/hand_regressor.npz`, the trained network (`regressors.frankmocap.save_regressor`; the pipeline loads it).
`evaluate_hand_network` is the held-out evaluation, used during training and by `eval_hand.py`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..body.body_model import SmplxModel
from ..geometry.camera import project_hand_weak_perspective
from ..evaluation import hand_benchmark_2d, hand_benchmark_3d
from ..body.hand_model import HandModel, hand_joints, make_hand_model
from ..regressors.outputs import fit_betas, hand_prediction_from_vector
from ..regressors.preprocess import hand_network_input
from ..regressors.frankmocap import HandRegressor, hand_regressor, init_hand_regressor, save_regressor
from .augment import TABLE4_AUGMENTATIONS
from .hand_examples import HandReference, prepare_hand_example, square_crop, stack_examples
from .hand_losses import HandLossWeights, hand_loss
from .hand_preprocess import mirror_sample_to_right, reference_knuckle_length
from .runner import RunConfig, run_training
from .samples import HandDataset, HandSample
from .streams import MixedStream

__all__ = ["HandTrainConfig", "evaluate_hand_network", "hand_reference", "predict_hand_samples", "train_hand"]

EVAL_FIELDS = ["dataset", "samples", "alignment", "auc_20_50_linspace", "auc_20_50_hand3d_slice", "auc_0_50",
               "epe_mean_mm", "auc_2d_0_30", "epe_mean_px"]


@dataclasses.dataclass(frozen=True)
class HandTrainConfig(RunConfig):
    """One hand-module training experiment (`runner.RunConfig` plus the hand's switches)."""

    augmentation: str = "full"
    """A row of table 4 (`augment.TABLE4_AUGMENTATIONS`)."""
    use_shape: bool = True
    """False: table 2's "no-shape-params" (betas fixed to zero)."""
    weights: HandLossWeights = HandLossWeights()
    synthetic_options: tuple[tuple[str, Any], ...] = ()
    """`datasets.SyntheticHandConfig` fields for the synthetic sets (training and held-out alike)."""

    def __post_init__(self):
        if self.augmentation not in TABLE4_AUGMENTATIONS:
            raise ValueError(f"augmentation must be one of {sorted(TABLE4_AUGMENTATIONS)}, got {self.augmentation!r}")
        if self.batch_size < 2 or self.image_size < 32 or self.steps < 1:
            raise ValueError("batch_size >= 2 (batch norm), image_size >= 32 and steps >= 1 are required")


def hand_reference(model: SmplxModel, hand: HandModel) -> HandReference:
    """Our model's right mean hand and middle-knuckle length, for the preprocessing."""
    return HandReference(hand_mean=np.asarray(model.right_hand_mean, np.float64).reshape(15, 3),
                         knuckle_length=float(reference_knuckle_length(model, hand)))


# --------------------------------------------------------------------------------------------------
# Prediction and evaluation on loader samples (no augmentation)
# --------------------------------------------------------------------------------------------------


def predict_hand_samples(
    net: HandRegressor, model: SmplxModel, hand: HandModel, samples: Sequence[HandSample], *,
    image_size: int = 224, batch_size: int = 32,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The network on loader samples, as the evaluation protocols need it.

    Each sample is cropped around its visible keypoints (ground-truth boxes, the paper's training-time
    rule; the benchmarks' reported numbers use it too), left hands mirrored to right, regressed in
    inference mode, and mapped back: 3D joints wrist-relative in the sample's camera frame (mirrored
    back for left hands), metres; 2D joints in the sample's image pixels.

    Returns:
        `(joints_3d (N, 21, 3), joints_2d (N, 21, 2), ok (N,) bool)`; rows with `ok` False (no visible
        keypoint) are NaN.
    """
    n = len(samples)
    j3 = np.full((n, 21, 3), np.nan)
    j2 = np.full((n, 21, 2), np.nan)
    ok = np.zeros(n, bool)
    crops, where = [], []
    for i, sample in enumerate(samples):
        right = mirror_sample_to_right(sample)
        visible = np.asarray(right.visible, bool)
        c = square_crop(right.image, np.asarray(right.keypoints_2d)[visible], image_size) if visible.any() else None
        if c is None:
            continue
        crops.append(hand_network_input(c[0]))
        where.append((i, c[1], c[2], c[3], sample.side == "left", sample.image.shape[1]))
    for start in range(0, len(crops), batch_size):
        chunk = np.stack(crops[start:start + batch_size])
        count = len(chunk)
        if count < batch_size and len(crops) > batch_size:  # one compiled shape for every chunk
            chunk = np.concatenate([chunk, np.zeros((batch_size - count, *chunk.shape[1:]), chunk.dtype)])
        vectors = hand_regressor(net, jnp.asarray(chunk))
        rel, uv = (np.asarray(a, np.float64)[:count] for a in _predicted_joints(model, hand, vectors, image_size))
        for (i, x0, y0, side, is_left, width), r, u in zip(where[start:start + batch_size], rel, uv):
            xy = u * (side / image_size) + np.array([x0, y0])
            if is_left:  # back to the unmirrored image and camera frame
                r = r * np.array([-1.0, 1.0, 1.0])
                xy = np.stack([width - xy[:, 0], xy[:, 1]], axis=1)
            j3[i], j2[i], ok[i] = r, xy, True
    return j3, j2, ok


@functools.partial(jax.jit, static_argnums=3)
@functools.partial(jax.vmap, in_axes=(None, None, 0, None))
def _predicted_joints(model, hand, vector, image_size):
    """Wrist-relative joints (the model frame is the crop's camera frame) and their crop pixels."""
    pred = hand_prediction_from_vector(vector)
    params = pred.params._replace(betas=fit_betas(pred.params.betas, model.num_betas))
    joints = hand_joints(model, hand, params)
    return joints - joints[:1], project_hand_weak_perspective(joints, pred.camera, crop_size=image_size)


def evaluate_hand_network(
    net: HandRegressor, model: SmplxModel, hand: HandModel, samples: Sequence[HandSample], *,
    image_size: int = 224, alignment: str = "hand3d",
) -> dict[str, Any]:
    """3D numbers (where the samples have 3D; `evaluation.hand_benchmark_3d`, metres -> mm) and 2D
    numbers (`hand_benchmark_2d`, the samples' pixels) of a network on a held-out set."""
    j3, j2, ok = predict_hand_samples(net, model, hand, samples, image_size=image_size)
    out: dict[str, Any] = {"samples": int(ok.sum()), "skipped": int((~ok).sum())}
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    with_3d = [i for i in idx if samples[i].keypoints_3d is not None]
    if with_3d:
        gt = np.stack([np.asarray(samples[i].keypoints_3d, np.float64) for i in with_3d])
        out.update(hand_benchmark_3d(j3[with_3d], gt - gt[:, :1], alignment=alignment, to_mm=1000.0))
    gt2 = np.stack([np.asarray(samples[i].keypoints_2d, np.float64) for i in idx])
    vis = np.stack([np.asarray(samples[i].visible, bool) for i in idx])
    r2 = hand_benchmark_2d(j2[idx], gt2, vis)
    out.update({"auc_2d_0_30": r2["auc_0_30"], "epe_mean_px": r2["epe_mean_px"]})
    return out


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


def train_hand(
    config: HandTrainConfig, run_dir: str | Path, model: SmplxModel, datasets: Sequence[HandDataset],
    eval_sets: dict[str, Sequence[HandSample]] | None = None, *, num_devices: int | None = None,
    stop_after: int | None = None, progress: bool = True, key: jax.Array | None = None,
) -> dict[str, Any]:
    """Run (or resume) one hand-module training experiment (`runner.run_training`).

    Args:
        config: the experiment.
        run_dir: its folder (an existing checkpoint there is resumed if the configuration matches).
        model: the body model (the network's hand is its right hand).
        datasets: the training datasets, in `config.datasets` order.
        eval_sets: held-out samples by name (evaluated at step 0, every `eval_every` and at the end).
        num_devices: data-parallel devices; None: the default device, no mesh.
        stop_after: stop (with a checkpoint) after this many steps in this call (tests).
        progress: draw the progress bar on stderr.
        key: the network's initialisation key (default `PRNGKey(config.seed)`).

    Returns:
        The summary (`results.json`) with `"name"`; the trained network is `run_dir/hand_regressor.npz`.
    """
    hand = make_hand_model(model, "right")
    reference = hand_reference(model, hand)
    prepare = functools.partial(prepare_hand_example, reference=reference, image_size=config.image_size,
                                augmentation=TABLE4_AUGMENTATIONS[config.augmentation])
    stream = MixedStream(datasets, [w for _, w in config.datasets], prepare, stack_examples, seed=config.seed)
    eval_sets = dict(eval_sets or {})

    def loss_fn(params, batch):
        return hand_loss(params, model, hand, batch, config.weights, use_shape=config.use_shape)

    def evaluate(params) -> list[dict]:
        return [{"dataset": name, **evaluate_hand_network(params, model, hand, samples, image_size=config.image_size)}
                for name, samples in eval_sets.items()]

    net = init_hand_regressor(jax.random.PRNGKey(config.seed) if key is None else key,
                              resnet_layers=config.resnet_layers)
    summary = run_training(
        run_dir, config_json=config.to_json(), fingerprint=config.training_fingerprint(), params=net,
        optimizer_config=config.optimizer_config(), loss_fn=loss_fn, stream=stream,
        schedule=config.schedule(),
        evaluate=evaluate if eval_sets else None, eval_fields=EVAL_FIELDS,
        finish=lambda folder, params: save_regressor(folder / "hand_regressor.npz", params),
        num_devices=num_devices, stop_after=stop_after, progress=progress)
    return {"name": config.name, **summary}
