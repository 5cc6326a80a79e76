"""The body module's fine-tuning recipe as a resumable run (paper section 4.1).

The paper starts from SPIN's trained HMR with SMPL-X substituted for SMPL and fine-tunes it with SPIN's
losses (`training.body_losses`) on EFT pseudo ground truth (`training.eft.EftFits`: pose and 2D
keypoints, shape ignored) with Adam at 5e-5. `BodyTrainConfig` is such a run; `train_body` runs it with
`runner.run_training` (checkpoints, logs, resume, data parallel) and writes `body_regressor.npz`.
`init_from` names the starting network (FrankMocap's / SPIN's checkpoint, or one of ours); without it
the network is freshly initialised (the smoke run). Data: `"synthetic"` (bodies rendered from the
embedded model, `datasets.synthetic_bodies`) and `"eft:<fits.json>:<image folder>"`.

`evaluate_body_network` is the held-out evaluation: MPJPE and PA-MPJPE of the 25 BODY_25 keypoints
(pelvis-centred, mm) where the samples have 3D, and the 2D keypoint error in crop pixels.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..body.body_model import SmplxModel
from ..evaluation import pa_mpjpe
from ..regressors.frankmocap import body_regressor, init_body_regressor, load_frankmocap_body, save_regressor
from .body_losses import (BodyLossWeights, BodySample, body_keypoints_3d, body_loss, body_training_batch,
                          hip_centred, normalised_body_projection)
from .runner import RunConfig, run_training
from .streams import MixedStream

__all__ = ["BODY_EVAL_FIELDS", "BodyTrainConfig", "evaluate_body_network", "train_body"]

BODY_EVAL_FIELDS = ["dataset", "samples", "mpjpe_mm", "pa_mpjpe_mm", "keypoints_2d_px"]


@dataclasses.dataclass(frozen=True)
class BodyTrainConfig(RunConfig):
    """One body fine-tuning run (`runner.RunConfig` plus the body's settings). `datasets`:
    `"synthetic"` or `"eft:<fits.json>:<image folder>"` (paths relative to the data root);
    `eval_datasets`: `"synthetic:val"`."""

    init_from: str | None = None
    """The starting network (a SPIN / FrankMocap body checkpoint or our `.npz`); None: fresh."""
    steps: int = 50_000
    learning_rate: float = 5e-5
    """The paper's fine-tuning rate."""
    eval_samples: int | None = 256
    weights: BodyLossWeights = BodyLossWeights()


@jax.jit
def _predict(net, model, images):
    rotmats, betas, camera = body_regressor(net, images)
    joints = jax.vmap(body_keypoints_3d, in_axes=(None, 0, 0))(model, rotmats, betas)
    uv = jax.vmap(normalised_body_projection)(joints, camera)
    return joints, uv


def evaluate_body_network(net, model: SmplxModel, samples: Sequence[BodySample], *, image_size: int,
                          batch_size: int = 32) -> dict[str, Any]:
    """MPJPE / PA-MPJPE (mm, pelvis-centred BODY_25 keypoints, over samples with 3D) and the mean 2D
    keypoint error (crop pixels, over annotated keypoints) of a body network, inference mode."""
    joints, uv = [], []
    for start in range(0, len(samples), batch_size):
        chunk = list(samples[start:start + batch_size])
        count = len(chunk)
        chunk += [chunk[-1]] * (min(batch_size, len(samples)) - count)  # one compiled shape
        batch = body_training_batch(chunk, image_size)
        j, u = _predict(net, model, jnp.asarray(batch.image))
        joints.append(np.asarray(j)[:count])
        uv.append(np.asarray(u)[:count])
    joints, uv = np.concatenate(joints), np.concatenate(uv)
    out: dict[str, Any] = {"samples": len(samples)}
    with_3d = [i for i, s in enumerate(samples) if s.joints_3d is not None]
    if with_3d:
        gt = np.stack([np.asarray(samples[i].joints_3d, np.float64) for i in with_3d])
        pred = joints[with_3d].astype(np.float64)
        out["mpjpe_mm"] = 1000.0 * float(np.mean(np.linalg.norm(hip_centred(pred) - hip_centred(gt), axis=-1)))
        out["pa_mpjpe_mm"] = 1000.0 * pa_mpjpe(pred, gt)
    half = image_size / 2.0
    gt2 = np.stack([np.asarray(s.keypoints_2d, np.float64) * (image_size / s.image.shape[0]) for s in samples])
    conf = np.stack([np.asarray(s.keypoint_confidence) > 0 for s in samples])
    err = np.linalg.norm(uv * half + half - gt2, axis=-1)
    out["keypoints_2d_px"] = float(err[conf].mean()) if conf.any() else None
    return out


def open_body_dataset(spec: str, data_root: str | None, *, model: SmplxModel, image_size: int,
                      synthetic_samples: int, seed: int, split: str = "train"):
    """A body dataset by its `BodyTrainConfig` name."""
    from ..errors import DatasetError
    from .datasets.synthetic_bodies import SyntheticBodies
    from .eft import EftFits

    name, _, rest = spec.partition(":")
    if name == "synthetic":
        return SyntheticBodies(model, synthetic_samples, seed if split == "train" else seed + 1000,
                               image_size=max(64, min(image_size, 224)))
    if name == "eft":
        fits, _, images = rest.partition(":")
        if not fits or not images:
            raise DatasetError(f"body dataset {spec!r}: write eft:<fits.json>:<image folder>")
        root = Path(data_root) if data_root else Path(".")
        return EftFits(root / fits, root / images, crop_size=image_size)
    raise DatasetError(f"unknown body dataset {spec!r}: synthetic or eft:<fits.json>:<image folder>")


def train_body(config: BodyTrainConfig, run_dir: str | Path, model: SmplxModel, datasets: Sequence[Any],
               eval_sets: dict[str, Sequence[BodySample]] | None = None, *, num_devices: int | None = None,
               stop_after: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) a body fine-tuning run; the trained network is `run_dir/body_regressor.npz`."""
    net = (load_frankmocap_body(config.init_from) if config.init_from
           else init_body_regressor(jax.random.PRNGKey(config.seed), resnet_layers=config.resnet_layers))
    stream = MixedStream(datasets, [w for _, w in config.datasets], lambda sample, rng: sample,
                         lambda samples: body_training_batch(samples, config.image_size), seed=config.seed)
    eval_sets = dict(eval_sets or {})

    def evaluate(params) -> list[dict]:
        return [{"dataset": name, **evaluate_body_network(params, model, samples, image_size=config.image_size)}
                for name, samples in eval_sets.items()]

    summary = run_training(
        run_dir, config_json=config.to_json(), fingerprint=config.training_fingerprint(), params=net,
        optimizer_config=config.optimizer_config(),
        loss_fn=lambda params, batch: body_loss(model, params, batch, config.weights), stream=stream,
        schedule=config.schedule(),
        evaluate=evaluate if eval_sets else None, eval_fields=BODY_EVAL_FIELDS,
        finish=lambda folder, params: save_regressor(folder / "body_regressor.npz", params),
        num_devices=num_devices, stop_after=stop_after, progress=progress)
    return {"name": config.name, **summary}
