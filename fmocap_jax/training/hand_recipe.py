"""The hand module's training recipe as a resumable run (paper section 4.1; issue 6, sections 1 and 5).

`HandTrainConfig` is one experiment (datasets and their sampling weights, augmentation switches,
shape on/off, resolution, optimiser, schedule); `train_hand(config, run_dir)` runs it:

    run_dir/config.json        the configuration (a resume must match it: `config_fingerprint`)
    run_dir/checkpoint.npz     the latest `TrainState` + data order, replaced atomically
    run_dir/train_log.jsonl    a record every `log_every` steps (loss, terms, grad norm, step/s)
    run_dir/eval.csv           a row per evaluation (step, dataset, AUCs, EPEs)
    run_dir/results.json       the final evaluation and the run's summary
    run_dir/hand_regressor.npz the trained network (`regressors.save_regressor`; loads in the pipeline)

Interrupting (Ctrl-C / SIGTERM) saves a checkpoint at the current step; running the same command
again continues from it and reaches the parameters an uninterrupted run reaches (tested).
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..atomic_files import atomic_write_json
from ..body_model import SmplxModel
from ..errors import TrainingStateError
from ..evaluation import hand_benchmark_2d, hand_benchmark_3d
from ..hand_model import HandModel, hand_joints, make_hand_model
from ..preprocess import hand_crop_box
from ..regressor_outputs import _fit_betas, hand_prediction_from_vector
from ..regressors import HandRegressor, hand_regressor, init_hand_regressor, save_regressor
from .augment import TABLE4_AUGMENTATIONS
from .checkpoints import config_fingerprint, load_checkpoint, save_checkpoint
from .hand_examples import DataOrder, HandReference, MixedHandStream, _keypoint_box
from .hand_losses import HandLossWeights, hand_loss
from .hand_preprocess import mirror_sample_to_right, reference_knuckle_length
from .loop import OptimizerConfig, init_train_state, make_mesh, make_optimizer, make_train_step, replicate, shard_batch
from .run_log import CsvLog, JsonlLog, ProgressBar
from .samples import HandDataset, HandSample

__all__ = ["HandTrainConfig", "evaluate_hand_network", "hand_reference", "predict_hand_samples", "train_hand"]

EVAL_FIELDS = ["step", "dataset", "samples", "auc_20_50_linspace", "auc_20_50_hand3d_slice", "auc_0_50",
               "epe_mean_mm", "auc_2d_0_30", "epe_mean_px"]


@dataclasses.dataclass(frozen=True)
class HandTrainConfig:
    """One hand-module training experiment."""

    name: str
    datasets: tuple[tuple[str, float], ...]
    """`(dataset name, sampling weight)`; names as `datasets.open_hand_dataset` knows them."""
    eval_datasets: tuple[str, ...] = ()
    """Held-out sets evaluated during and after training."""
    augmentation: str = "full"
    """A row of table 4 (`augment.TABLE4_AUGMENTATIONS`)."""
    use_shape: bool = True
    """False: table 2's "no-shape-params" (betas fixed to zero)."""
    image_size: int = 224
    batch_size: int = 64
    steps: int = 100_000
    learning_rate: float = 1e-4
    clip_norm: float | None = None
    weights: HandLossWeights = HandLossWeights()
    seed: int = 0
    log_every: int = 10
    eval_every: int = 1000
    checkpoint_every: int = 500
    eval_samples: int | None = None
    """Evaluate on at most this many samples per set (None: all)."""
    synthetic_samples: int = 4096
    """Size of the synthetic training set when "synthetic" is among the datasets."""

    def __post_init__(self):
        if self.augmentation not in TABLE4_AUGMENTATIONS:
            raise ValueError(f"augmentation must be one of {sorted(TABLE4_AUGMENTATIONS)}, got {self.augmentation!r}")
        if self.batch_size < 2 or self.image_size < 32 or self.steps < 1:
            raise ValueError("batch_size >= 2 (batch norm), image_size >= 32 and steps >= 1 are required")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["datasets"] = [list(x) for x in self.datasets]
        d["eval_datasets"] = list(self.eval_datasets)
        d["weights"] = self.weights._asdict()
        return d

    @classmethod
    def from_json(cls, d: dict) -> HandTrainConfig:
        d = dict(d)
        d["datasets"] = tuple((str(n), float(w)) for n, w in d["datasets"])
        d["eval_datasets"] = tuple(d.get("eval_datasets", ()))
        d["weights"] = HandLossWeights(**d["weights"])
        return cls(**d)

    def training_fingerprint(self) -> str:
        """What a resume must match: everything that changes the trained parameters."""
        d = self.to_json()
        for k in ("name", "log_every", "eval_every", "eval_samples", "eval_datasets", "checkpoint_every"):
            d.pop(k)
        return config_fingerprint(d)


def hand_reference(model: SmplxModel, hand: HandModel) -> HandReference:
    """Our model's right mean hand and middle-knuckle length, for the preprocessing."""
    return HandReference(hand_mean=np.asarray(model.right_hand_mean, np.float64).reshape(15, 3),
                         knuckle_length=float(reference_knuckle_length(model, hand)))


# --------------------------------------------------------------------------------------------------
# Prediction and evaluation on loader samples (no augmentation)
# --------------------------------------------------------------------------------------------------


def _eval_crop(sample: HandSample, image_size: int):
    """The detector-style crop of a right (mirrored) sample: (crop uint8, x0, y0, side) or None."""
    visible = np.asarray(sample.visible, bool)
    if not visible.any():
        return None
    x0, y0, x1, y1 = hand_crop_box(sample.image.shape, _keypoint_box(np.asarray(sample.keypoints_2d)[visible]))
    if x1 <= x0 or y1 <= y0:
        return None
    import cv2

    side = max(x1 - x0, y1 - y0)
    square = np.zeros((side, side, 3), np.uint8)
    square[: y1 - y0, : x1 - x0] = sample.image[y0:y1, x0:x1]
    crop = cv2.resize(square, (image_size, image_size),
                      interpolation=cv2.INTER_AREA if side > image_size else cv2.INTER_LINEAR)
    return crop, x0, y0, side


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
        c = _eval_crop(right, image_size)
        if c is None:
            continue
        crops.append(((c[0].astype(np.float32) / 255.0 - 0.5) / 0.5))
        where.append((i, c[1], c[2], c[3], sample.side == "left", sample.image.shape[1]))
    joints_fn = jax.jit(jax.vmap(lambda v: _predicted_joints(model, hand, v, image_size)))
    for start in range(0, len(crops), batch_size):
        chunk = np.stack(crops[start:start + batch_size])
        count = len(chunk)
        if count < batch_size and len(crops) > batch_size:  # one compiled shape for every chunk
            chunk = np.concatenate([chunk, np.zeros((batch_size - count, *chunk.shape[1:]), chunk.dtype)])
        vectors = hand_regressor(net, jnp.asarray(chunk))
        rel, uv = (np.asarray(a, np.float64)[:count] for a in joints_fn(vectors))
        for (i, x0, y0, side, is_left, width), r, u in zip(where[start:start + batch_size], rel, uv):
            xy = u * (side / image_size) + np.array([x0, y0])
            if is_left:
                r = r * np.array([-1.0, 1.0, 1.0])
                xy = np.stack([width - xy[:, 0], xy[:, 1]], axis=1)
            j3[i], j2[i], ok[i] = r, xy, True
    return j3, j2, ok


def _predicted_joints(model, hand, vector, image_size):
    from ..camera import project_hand_weak_perspective

    pred = hand_prediction_from_vector(vector)
    params = pred.params._replace(betas=_fit_betas(pred.params.betas, model.num_betas))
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


class _Interrupt:
    """SIGINT / SIGTERM set a flag; the loop saves a checkpoint and stops after the current step."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def train_hand(
    config: HandTrainConfig, run_dir: str | Path, model: SmplxModel, datasets: Sequence[HandDataset],
    eval_sets: dict[str, Sequence[HandSample]] | None = None, *, num_devices: int | None = None,
    stop_after: int | None = None, progress: bool = True, key: jax.Array | None = None,
) -> dict[str, Any]:
    """Run (or resume) one hand-module training experiment.

    Args:
        config: the experiment.
        run_dir: its folder (created; an existing checkpoint there is resumed, if the configuration matches).
        model: the body model (the hand model is its right hand).
        datasets: the training datasets, in `config.datasets` order.
        eval_sets: held-out samples by name (evaluated at step 0, every `eval_every` and at the end).
        num_devices: data-parallel devices (a `"data"` mesh); None: the default device, no mesh.
        stop_after: stop (with a checkpoint) after this many steps in this call, as an interruption
            would (for tests); None: run to `config.steps`.
        progress: draw the progress bar on stderr.
        key: the network's initialisation key (default `PRNGKey(config.seed)`).

    Returns:
        The summary (also `results.json`): steps, first/last loss, the evaluations, timing.

    Raises:
        TrainingStateError: the run folder holds a checkpoint of another configuration, or a corrupt one.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    hand = make_hand_model(model, "right")
    reference = hand_reference(model, hand)
    stream = MixedHandStream(datasets, [w for _, w in config.datasets], reference, image_size=config.image_size,
                             augmentation=TABLE4_AUGMENTATIONS[config.augmentation], seed=config.seed)
    eval_sets = dict(eval_sets or {})
    fingerprint = config.training_fingerprint()
    atomic_write_json(run_dir / "config.json", {**config.to_json(), "fingerprint": fingerprint})

    net = init_hand_regressor(jax.random.PRNGKey(config.seed) if key is None else key)
    opt_config = OptimizerConfig(learning_rate=config.learning_rate, clip_norm=config.clip_norm)
    optimizer = make_optimizer(net, opt_config)
    state = init_train_state(net, optimizer)
    order = stream.start()
    ckpt = run_dir / "checkpoint.npz"
    log, evals = JsonlLog(run_dir / "train_log.jsonl"), CsvLog(run_dir / "eval.csv", EVAL_FIELDS)
    history: dict[str, Any] = {"loss_first": None, "evals": []}
    if ckpt.exists():
        state, meta = load_checkpoint(ckpt, state, fingerprint=fingerprint)
        order = DataOrder.from_json(meta["data_order"])
        history = meta["extra"].get("history", history)
        log.truncate_after(int(state.step))
        evals.truncate_after(int(state.step))
    elif log.path.exists() or evals.path.exists():
        raise TrainingStateError(f"{run_dir}: holds logs of a run but no checkpoint.npz; use a new folder")

    mesh = None if num_devices is None else make_mesh(num_devices)
    if mesh is not None and config.batch_size % mesh.devices.size:
        raise ValueError(f"batch_size {config.batch_size} is not a multiple of {mesh.devices.size} devices")
    state = replicate(jax.tree.map(jnp.asarray, state), mesh)

    def loss_fn(params, batch):
        return hand_loss(params, model, hand, batch, config.weights, use_shape=config.use_shape)

    step_fn = make_train_step(loss_fn, optimizer, opt_config, mesh)

    def evaluate(step: int, params) -> None:
        for name, samples in eval_sets.items():
            result = evaluate_hand_network(params, model, hand, samples, image_size=config.image_size)
            row = {"step": step, "dataset": name, **result}
            evals.append(row)
            history["evals"].append({k: row.get(k) for k in EVAL_FIELDS})

    start = int(state.step)
    if start == 0:
        evaluate(0, state.params)
    bar = ProgressBar(config.steps, start, enabled=progress)
    end = config.steps if stop_after is None else min(config.steps, start + stop_after)
    t_start, timed_from = time.perf_counter(), None
    pool = ThreadPoolExecutor(1)
    pending = pool.submit(stream.next_batch, order, config.batch_size) if start < end else None
    metrics = None
    with _Interrupt() as interrupt:
        step = start
        while step < end:
            batch, order = pending.result()
            if step + 1 < end:
                pending = pool.submit(stream.next_batch, order, config.batch_size)
            state, metrics = step_fn(state, shard_batch(batch, mesh))
            step += 1
            if timed_from is None:
                jax.block_until_ready(metrics["loss"])
                timed_from = (time.perf_counter(), step)
            loss = float(metrics["loss"])
            if not np.isfinite(loss):
                save_checkpoint(run_dir / "checkpoint_nonfinite.npz", state, fingerprint=fingerprint,
                                data_order=order.to_json())
                raise FloatingPointError(f"step {step}: the loss is {loss}; state saved to checkpoint_nonfinite.npz")
            if history["loss_first"] is None:
                history["loss_first"] = loss
            history["loss_last"] = loss
            if step % config.log_every == 0 or step == end:
                log.append({"step": step, **{k: float(v) for k, v in metrics.items()},
                            "steps_per_s": bar.rate(step), "skipped": order.skipped})
            bar.update(step, loss)
            if step % config.eval_every == 0 and step < config.steps:
                evaluate(step, state.params)
            if step % config.checkpoint_every == 0 or step == end or interrupt.requested:
                save_checkpoint(ckpt, state, fingerprint=fingerprint, data_order=order.to_json(),
                                extra={"history": history})
            if interrupt.requested:
                print(f"fmocap_jax: interrupted at step {step}; checkpoint saved, run again to resume",
                      file=sys.stderr)
                break
    pool.shutdown(wait=False, cancel_futures=True)
    step = int(state.step)
    if step >= config.steps:
        if not history["evals"] or history["evals"][-1]["step"] != step:
            evaluate(step, state.params)
        save_regressor(run_dir / "hand_regressor.npz", jax.device_get(state.params))
    steady = None
    if timed_from is not None and step > timed_from[1]:
        steady = (step - timed_from[1]) / (time.perf_counter() - timed_from[0])
    summary = {"name": config.name, "steps": step, "finished": step >= config.steps,
               "loss_first": history["loss_first"], "loss_last": history.get("loss_last"),
               "evals": history["evals"], "steps_per_s": steady,
               "wall_s": time.perf_counter() - t_start, "devices": 1 if mesh is None else mesh.devices.size}
    atomic_write_json(run_dir / "results.json", summary)
    return summary
