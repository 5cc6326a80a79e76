"""Training the hand and body modules (paper sections 3.2 and 4.1).

The layers, from the bottom:

* data: `samples.HandSample` (what every hand loader yields), `datasets` (FreiHAND, HO-3D, STB, RHD,
  MTC, MPII+NZSL in their official layouts; synthetic hands), `hand_preprocess` (mirror to right,
  knuckle rescale), `augment` (table 4's switches, motion blur), `hand_examples` (sample -> crop ->
  `HandExample`), `streams` (mixed datasets, the resumable data order); bodies: `eft`,
  `datasets.synthetic_bodies`, `body_losses.BodySample`;
* losses: `hand_losses` (eq. 10-12), `body_losses` (SPIN's, with SMPL-X);
* the step: `loop` (TrainState, Adam with clipping and frozen buffers, the jit step with donated
  state and explicit BN statistics, data parallel over a `jax.sharding` mesh), `checkpoints`,
  `run_log`, `runner.run_training` (one resumable run in a folder);
* recipes: `hand_recipe.train_hand`, `body_recipe.train_body`, `experiments` (the paper's presets).
"""

from .body_losses import BodyBatch, BodyLossWeights, BodySample, body_loss, body_training_batch
from .body_recipe import BodyTrainConfig, evaluate_body_network, train_body
from .checkpoints import load_checkpoint, save_checkpoint
from .experiments import BODY_PRESETS, HAND_PRESETS, run_body_preset, run_hand_preset
from .hand_losses import HandExample, HandLossWeights, hand_loss, hand_loss_terms
from .hand_recipe import HandTrainConfig, evaluate_hand_network, predict_hand_samples, train_hand
from .loop import OptimizerConfig, TrainState, init_train_state, make_mesh, make_optimizer, make_train_step
from .runner import Schedule, run_training
from .samples import HandSample
from .streams import DataOrder, MixedStream

__all__ = [
    "BODY_PRESETS",
    "HAND_PRESETS",
    "BodyBatch",
    "BodyLossWeights",
    "BodySample",
    "BodyTrainConfig",
    "DataOrder",
    "HandExample",
    "HandLossWeights",
    "HandSample",
    "HandTrainConfig",
    "MixedStream",
    "OptimizerConfig",
    "Schedule",
    "TrainState",
    "body_loss",
    "body_training_batch",
    "evaluate_body_network",
    "evaluate_hand_network",
    "hand_loss",
    "hand_loss_terms",
    "init_train_state",
    "load_checkpoint",
    "make_mesh",
    "make_optimizer",
    "make_train_step",
    "predict_hand_samples",
    "run_body_preset",
    "run_hand_preset",
    "run_training",
    "save_checkpoint",
    "train_body",
    "train_hand",
]
