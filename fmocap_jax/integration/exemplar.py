"""The exemplar fine-tuning prior (paper section 3.4, after Joo et al., "Exemplar Fine-Tuning").

Instead of a pose prior term, the paper fine-tunes the body module M_B on each frame: its weights
become the variables, and the network's own structure keeps the pose plausible. Here the whole
body is copy-and-paste of the fine-tuned body prediction with the hand modules' outputs (Γ
included, so the hands' orientations hold and the arms move to put them at their keypoints), and
the loss is the 2D term of `objective.py` (same keypoint sets, weights, Geman-McClure) plus the
shape regulariser. It is minimised by Adam (optax) for a few steps, every frame from the original
weights (the paper's per-frame, independent fine-tuning). Batch norm uses the running statistics
(inference mode) throughout.

Selectable as the prior of the optimisation integration: `exemplar_fine_tune` gives the frame's
whole body directly; passing it to `fit_whole_body` as the prior (and, with the body's wrists, as the
initialisation) then refines the wrists and fingers against the regressor-style prior.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ..body.body_model import SmplxModel
from ..regressors.outputs import BodyPrediction, HandPrediction
from ..regressors.frankmocap import BodyRegressor, body_regressor_single
from .copy_paste import WholeBody, copy_and_paste
from .keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from .objective import FitWeights, KeypointObservation, as_weight, keypoint_residuals

__all__ = ["ExemplarConfig", "ExemplarResult", "exemplar_fine_tune"]


class ExemplarConfig(eqx.Module):
    """Exemplar fine-tuning settings; `weights` and `learning_rate` are traced, the rest static."""

    weights: FitWeights = eqx.field(default_factory=FitWeights)
    learning_rate: Array = eqx.field(default=5e-6, converter=as_weight)
    """Adam's step size (EFT's setting)."""
    keypoints: KeypointSet = eqx.field(static=True, default=OPENPOSE_BODY25_HANDS)
    steps: int = eqx.field(static=True, default=20)


class ExemplarResult(NamedTuple):
    whole_body: WholeBody
    """Copy-and-paste of the fine-tuned body prediction with the hands."""
    body: BodyPrediction
    """The fine-tuned network's prediction."""
    losses: Float[Array, "steps+1"]
    """The loss before each step and after the last."""


def _predict(model, net, image, left_hand, right_hand, hands_present) -> tuple[BodyPrediction, WholeBody]:
    """The network's body prediction and its copy-and-paste with the hands."""
    body = BodyPrediction(*body_regressor_single(net, image))
    return body, copy_and_paste(model, body, left_hand, right_hand, hands_present)


def _loss(model, config: ExemplarConfig, whole: WholeBody, observation) -> Array:
    w = config.weights
    r2d = keypoint_residuals(model, whole.params, whole.camera, observation, w, config.keypoints)
    return 0.5 * (jnp.sum(r2d * r2d) + w.shape_regularizer * jnp.sum(whole.params.betas * whole.params.betas))


_FROZEN = ("running_mean", "running_var", "init_pose", "init_shape", "init_cam")


def _trainable_spec(net: BodyRegressor):
    """True for the network's weights; False for batch-norm statistics and the initial estimates."""
    def trainable(path, leaf):
        names = {getattr(k, "key", getattr(k, "name", None)) for k in path}
        return eqx.is_inexact_array(leaf) and not names & set(_FROZEN)
    return jax.tree_util.tree_map_with_path(trainable, net)


@jax.jit
def exemplar_fine_tune(
    model: SmplxModel,
    config: ExemplarConfig,
    net: BodyRegressor,
    image: Float[Array, "224 224 3"],
    left_hand: HandPrediction,
    right_hand: HandPrediction,
    hands_present: Bool[Array, "2"],
    observation: KeypointObservation,
) -> ExemplarResult:
    """Fine-tune the body network on one frame and integrate its prediction (see the module docstring).

    Args:
      model: the body model.
      config: weights, learning rate and step count.
      net: the body regressor (its weights are the variables; the original is not changed).
      image: (224, 224, 3) the frame's body crop, normalised as `body_regressor` expects.
      left_hand, right_hand, hands_present: the hand modules' outputs (left un-flipped), as for
        `copy_and_paste`.
      observation: the frame's keypoints in `config.keypoints` order, with the body crop.
    Returns:
      `ExemplarResult`.
    """
    import optax  # here: a run that never fine-tunes need not import it (~0.4 s)

    trainable, static = eqx.partition(net, _trainable_spec(net))
    optimizer = optax.adam(config.learning_rate)

    def loss_of(params):
        _, whole = _predict(model, eqx.combine(params, static), image, left_hand, right_hand, hands_present)
        return _loss(model, config, whole, observation)

    def step(carry, _):
        params, opt_state = carry
        loss, grads = jax.value_and_grad(loss_of)(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss

    (params, _), losses = jax.lax.scan(step, (trainable, optimizer.init(trainable)), None, length=config.steps)
    body, whole = _predict(model, eqx.combine(params, static), image, left_hand, right_hand, hands_present)
    final_loss = _loss(model, config, whole, observation)
    return ExemplarResult(whole_body=whole, body=body, losses=jnp.concatenate([losses, final_loss[None]]))
