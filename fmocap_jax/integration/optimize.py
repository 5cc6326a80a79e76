"""Integration by optimisation (paper section 3.4, eq. 9), solved with optimistix Levenberg-Marquardt.

    minimise F([phi_w, theta_w, beta_w, c_w]) = F_2d + F_pri          (`objective.py`)

* Initialised by copy-and-paste **without** Γ: the body module's wrists are kept and the
  optimisation finds them (paper: "we do not apply Γ ... the wrist orientations of the hands can be
  obtained by minimizing"). The prior is the copy-and-paste result *with* Γ.
* Variables: global orientation (3), body pose (21 x 3, axis-angle), `hand_pose_dims` finger
  coordinates per hand, betas, body camera `[s, tx, ty]`. Jaw, eyes and expression stay as given.
* `optimistix.LevenbergMarquardt` for exactly `num_steps` (20) steps (the tolerances are 0, so it
  never stops early; `FitResult.num_steps` reports the count), with the damped normal equations
  solved by Cholesky (`lineax.Normal(lineax.Cholesky())`; optimistix's default QR costs ~10x more
  here). The model keypoints use the closed-form Jacobian of `kinematics.py` (the joints-only path:
  no mesh is skinned).
* Static structure (`FitConfig`'s switches, the keypoint set, sizes) is compiled in; the weights
  (`FitWeights`) are traced, so new weights reuse the compiled program.
* Frames with missing keypoints (confidence 0 or non-finite), a missing hand, or no keypoints at
  all give finite results: the prior then holds the pose.
* Differentiable: `FitConfig.adjoint = "implicit"` (default) differentiates the solution by the
  implicit function theorem at the returned point (exact at a minimum, an approximation after 20
  steps if not converged); `"unrolled"` differentiates through the 20 steps (exact for the returned
  point, costlier).

Written for one frame; `fit_whole_body_frames` is the jit-compiled vmap over frames.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .. import skeleton
from ..body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..regressor_outputs import BodyPrediction, HandPrediction
from .copy_paste import WholeBody, copy_and_paste
from .keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from .kinematics import keypoints_3d
from .objective import (
    FitWeights,
    KeypointObservation,
    joint_limit_residuals,
    keypoint_residuals,
    mean_reprojection_px,
    safe_sqrt,
)
from .wrist import HAND_ORDER, wrist_global_rotmats

__all__ = ["FitConfig", "FitResult", "FitVariables", "LM_STEPS", "fit_whole_body", "fit_whole_body_frames",
           "optimize_integration"]

LM_STEPS = 20
"""Levenberg-Marquardt steps, as in the paper ("20 iterations in all our experiments")."""

_NUM_HAND_POSE = 3 * skeleton.NUM_HAND_JOINTS  # 45
_WRIST_ROWS = tuple(skeleton.WRIST_JOINTS[s] - 1 for s in HAND_ORDER)  # body_pose rows of the wrists


class FitConfig(eqx.Module):
    """What to fit and how. `weights` are traced; every other field is static (changing it recompiles)."""

    weights: FitWeights = eqx.field(default_factory=FitWeights)
    keypoints: KeypointSet = eqx.field(static=True, default=OPENPOSE_BODY25_HANDS)
    hand_pose_dims: int = eqx.field(static=True, default=6)
    """Finger coordinates fitted per hand: the first k hand-PCA components (45: the full pose; 0:
    fingers fixed at the hand module's pose). Each doubles into the system LM solves, so it sets
    the speed: see `experiments/bench_integration.py`."""
    robust: bool = eqx.field(static=True, default=True)
    """Geman-McClure on the 2D errors (False: plain squared pixels)."""
    joint_limits: bool = eqx.field(static=True, default=True)
    hand_orient: bool = eqx.field(static=True, default=True)
    """The prior pulling the wrists' global orientation toward the hand modules'."""
    fit_shape: bool = eqx.field(static=True, default=True)
    num_steps: int = eqx.field(static=True, default=LM_STEPS)
    adjoint: str = eqx.field(static=True, default="implicit")
    """How gradients of the solution are taken: "implicit" or "unrolled"."""

    def __check_init__(self):
        if not 0 <= self.hand_pose_dims <= _NUM_HAND_POSE:
            raise ValueError(f"hand_pose_dims must be in 0..45, got {self.hand_pose_dims}")
        if self.adjoint not in ("implicit", "unrolled"):
            raise ValueError(f"adjoint must be 'implicit' or 'unrolled', got {self.adjoint!r}")
        if self.num_steps < 1:
            raise ValueError(f"num_steps must be positive, got {self.num_steps}")


class FitVariables(NamedTuple):
    """The optimisation variables of one frame."""

    global_orient: Float[Array, "3"]
    body_pose: Float[Array, "21 3"]
    left_hand: Float[Array, "k"]
    """Finger coordinates (`FitConfig.hand_pose_dims`), offsets from the initial fingers."""
    right_hand: Float[Array, "k"]
    betas: Float[Array, "B"]
    camera: Float[Array, "3"]


class FitResult(NamedTuple):
    """The optimisation's output for one frame."""

    whole_body: WholeBody
    reproj_px_init: Float[Array, ""]
    """Mean 2D error (original-image pixels) of the initialisation over the observed keypoints."""
    reproj_px_final: Float[Array, ""]
    cost_init: Float[Array, ""]
    """`0.5 * sum(r**2)` at the start and the end."""
    cost_final: Float[Array, ""]
    num_steps: Int[Array, ""]
    """Levenberg-Marquardt steps taken (= `FitConfig.num_steps`)."""


def _hand_basis(model: SmplxModel, side: str, dims: int, dtype) -> Array:
    if dims == _NUM_HAND_POSE:
        return jnp.eye(_NUM_HAND_POSE, dtype=dtype)
    components = model.left_hand_components if side == "left" else model.right_hand_components
    return components[:dims].astype(dtype)


class _Problem(NamedTuple):
    """Everything the residuals need besides the variables (traced)."""

    model: SmplxModel
    weights: FitWeights
    init: WholeBody
    prior: WholeBody
    observation: KeypointObservation
    bases: Array  # (2, k, 45)
    target_wrists: Array  # (2, 3, 3)


def _unpack(problem: _Problem, y: FitVariables, fit_shape: bool) -> SmplxParams:
    init = problem.init.params
    left = init.left_hand_pose + (y.left_hand @ problem.bases[0]).reshape(-1, 3)
    right = init.right_hand_pose + (y.right_hand @ problem.bases[1]).reshape(-1, 3)
    return init._replace(global_orient=y.global_orient, body_pose=y.body_pose, left_hand_pose=left,
                         right_hand_pose=right, betas=y.betas if fit_shape else init.betas)


def _residuals(y: FitVariables, problem: _Problem, config: FitConfig):
    w = problem.weights
    model, prior = problem.model, problem.prior
    params = _unpack(problem, y, config.fit_shape)
    pose = full_pose(model, params)
    residuals = {"keypoints": keypoint_residuals(model, params, y.camera, problem.observation, w,
                                                 config.keypoints, config.robust)}

    keep = np.array([r for r in range(skeleton.NUM_BODY_JOINTS) if r not in _WRIST_ROWS])
    body = jnp.concatenate([y.global_orient[None], y.body_pose[keep]])
    body_prior = jnp.concatenate([prior.params.global_orient[None], prior.params.body_pose[keep]])
    residuals["body_pose"] = safe_sqrt(w.body_pose) * (body - body_prior)

    if config.hand_pose_dims:
        start = jnp.stack([(problem.init.params.left_hand_pose - prior.params.left_hand_pose).reshape(-1),
                           (problem.init.params.right_hand_pose - prior.params.right_hand_pose).reshape(-1)])
        z = jnp.stack([y.left_hand, y.right_hand])
        residuals["hand_pose"] = safe_sqrt(w.hand_pose) * (z + jnp.einsum("hp,hkp->hk", start, problem.bases))

    if config.hand_orient:
        present = jnp.asarray(prior.hands_used, pose.dtype)[:, None, None]
        residuals["hand_orient"] = safe_sqrt(w.hand_orient) * present * (wrist_global_rotmats(params) - problem.target_wrists)

    if config.fit_shape:
        total = w.shape + w.shape_regularizer
        target = jnp.where(total > 0, w.shape / jnp.where(total > 0, total, 1.0), 0.0) * prior.params.betas
        residuals["shape"] = safe_sqrt(total) * (y.betas - target)

    if config.joint_limits:
        residuals["joint_limits"] = safe_sqrt(w.joint_limits) * joint_limit_residuals(pose)
    return residuals


def _cost(residuals) -> Array:
    return 0.5 * sum(jnp.sum(r * r) for r in jax.tree.leaves(residuals))


def _check_frame(init: WholeBody, observation: KeypointObservation, config: FitConfig) -> None:
    k = config.keypoints.num_keypoints
    if init.params.body_pose.shape != (21, 3):
        raise ValueError(f"expected one frame (body_pose (21, 3)), got {init.params.body_pose.shape}; "
                         "batch with fit_whole_body_frames")
    if observation.points.shape != (k, 2) or observation.confidence.shape != (k,):
        raise ValueError(f"keypoint set {config.keypoints.name!r} has {k} keypoints: expected points ({k}, 2) "
                         f"and confidence ({k},), got {observation.points.shape} and {observation.confidence.shape}")


@jax.jit
def fit_whole_body(
    model: SmplxModel, config: FitConfig, prior: WholeBody, init: WholeBody, observation: KeypointObservation
) -> FitResult:
    """Fit one frame's whole body to its 2D keypoints under the prior (paper eq. 9).

    Args:
      model: the body model (`flat_hand_mean=False`, as the hand module's poses assume).
      config: weights (traced) and switches (static).
      prior: the regressors' whole body, copy-and-paste *with* Γ (`copy_and_paste(...)`); its
        `hands_used` says which hands have a prediction (the hand-orientation prior is off for the
        others; their fingers are held at the prior's pose, the mean hand for a missing hand).
      init: the starting point, copy-and-paste *without* Γ (`copy_and_paste(..., convert_wrists=False)`).
      observation: the frame's keypoints in `config.keypoints` order, image pixels, with the body crop.
    Returns:
      `FitResult` with the fitted `WholeBody` (its `hands_used` copied from the prior).
    """
    _check_frame(init, observation, config)
    dtype = init.params.body_pose.dtype
    dims = config.hand_pose_dims
    bases = jnp.stack([_hand_basis(model, s, dims, dtype) for s in HAND_ORDER]).reshape(2, dims, _NUM_HAND_POSE)
    problem = _Problem(model, config.weights, init, prior, observation, bases, wrist_global_rotmats(prior.params))
    y0 = FitVariables(init.params.global_orient, init.params.body_pose, jnp.zeros(dims, dtype),
                      jnp.zeros(dims, dtype), init.params.betas, init.camera)

    def fn(y, problem):
        return _residuals(y, problem, config)

    solver = optx.LevenbergMarquardt(rtol=0.0, atol=0.0, linear_solver=lx.Normal(lx.Cholesky()))
    adjoint = optx.ImplicitAdjoint() if config.adjoint == "implicit" else optx.RecursiveCheckpointAdjoint()
    solution = optx.least_squares(fn, solver, y0, args=problem, max_steps=config.num_steps, throw=False,
                                  adjoint=adjoint)
    y = solution.value
    params = _unpack(problem, y, config.fit_shape)
    ids = tuple(config.keypoints.model_joint_ids)

    def reproj(p: SmplxParams, camera: Array) -> Array:
        joints = keypoints_3d(model, full_pose(model, p), shape_coefficients(p), ids)
        return mean_reprojection_px(joints, camera, observation, config.keypoints)

    return FitResult(
        whole_body=WholeBody(params=params, camera=y.camera, hands_used=prior.hands_used),
        reproj_px_init=reproj(init.params, init.camera),
        reproj_px_final=reproj(params, y.camera),
        cost_init=_cost(fn(y0, problem)),
        cost_final=_cost(fn(y, problem)),
        num_steps=solution.stats["num_steps"],
    )


fit_whole_body_frames = jax.jit(jax.vmap(fit_whole_body, in_axes=(None, None, 0, 0, 0)))
"""`fit_whole_body` over frames: `prior`, `init` and `observation` with a leading frame axis."""


@jax.jit
def optimize_integration(
    model: SmplxModel,
    config: FitConfig,
    body: BodyPrediction,
    left_hand: HandPrediction,
    right_hand: HandPrediction,
    hands_present: Bool[Array, "2"],
    observation: KeypointObservation,
) -> FitResult:
    """The optimisation integration of one frame from the regressors' outputs and its keypoints.

    Builds the prior (copy-and-paste with Γ) and the initialisation (without Γ), then
    `fit_whole_body`. Batch with `jax.vmap(optimize_integration, in_axes=(None, None, 0, 0, 0, 0, 0))`.
    """
    prior = copy_and_paste(model, body, left_hand, right_hand, hands_present)
    init = copy_and_paste(model, body, left_hand, right_hand, hands_present, convert_wrists=False)
    return fit_whole_body(model, config, prior, init, observation)
