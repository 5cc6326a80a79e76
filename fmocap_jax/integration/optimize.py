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
  here). The variables are flattened into one vector for optimistix (a pytree would make lineax
  materialise a block per leaf pair).
* The residuals' Jacobian (m x n a frame) is formed in closed form by `_residuals_and_jacobian`
  (the model keypoints' and wrists' derivatives along all n variables at once from
  `kinematics.keypoints_jvp`, the joints-only path with no mesh skinned; the cheap prior terms by
  `jax.jacfwd`) and handed to optimistix as the JVP of the residual function (`jax.custom_jvp`), so
  each linearisation stores one matrix and applies it with one product. About 2.5x faster than
  letting autodiff push the n tangents through the residuals.
* Graduated robustness (`FitConfig.robust_schedule`): the 20 steps may run in stages whose
  Geman-McClure scale goes from wide to narrow, so a start far from the keypoints (the mean pose, a
  limb 100 px off) is pulled in before outliers are discounted; the default is one stage.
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
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Bool, Float, Int

from ..body import skeleton
from ..body.body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..regressors.outputs import BodyPrediction, HandPrediction
from ..geometry.rotation import skew
from .copy_paste import WholeBody, copy_and_paste
from .keypoints import OPENPOSE_BODY25_HANDS, KeypointSet
from .kinematics import keypoints_3d, keypoints_jvp
from .objective import (
    FitWeights,
    KeypointObservation,
    body_pose_prior,
    hand_orient_prior,
    hand_pose_prior,
    joint_limit_prior,
    keypoint_residuals,
    keypoint_residuals_from_joints,
    legs_unseen,
    mean_reprojection_px,
    shape_prior,
    upright_prior,
)
from ..body.skeleton import HAND_ORDER
from .wrist import wrist_global_rotmats

__all__ = ["FitConfig", "FitResult", "FitVariables", "LM_STEPS", "fit_whole_body", "fit_whole_body_frames",
           "optimize_integration"]

LM_STEPS = 20
"""Levenberg-Marquardt steps, as in the paper ("20 iterations in all our experiments")."""

_NUM_HAND_POSE = 3 * skeleton.NUM_HAND_JOINTS  # 45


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
    robust_schedule: tuple[float, ...] = eqx.field(static=True, default=(1.0,))
    """Graduated robustness: the `num_steps` are split evenly into `len(robust_schedule)` stages, stage
    i solving with the Geman-McClure scale `robust_schedule[i] * weights.robust_scale` from where the
    last stage stopped (e.g. `(8, 4, 2, 1)`: 5 steps each at 8x, 4x, 2x and 1x the scale, so errors
    of 100 px and more pull a limb at first, and outliers count little at the end). `(1.0,)`: one
    stage at the scale itself. Needs `robust`."""
    adjoint: str = eqx.field(static=True, default="implicit")
    """How gradients of the solution are taken: "implicit" or "unrolled"."""

    def __check_init__(self):
        if not 0 <= self.hand_pose_dims <= _NUM_HAND_POSE:
            raise ValueError(f"hand_pose_dims must be in 0..45, got {self.hand_pose_dims}")
        if self.adjoint not in ("implicit", "unrolled"):
            raise ValueError(f"adjoint must be 'implicit' or 'unrolled', got {self.adjoint!r}")
        if self.num_steps < 1:
            raise ValueError(f"num_steps must be positive, got {self.num_steps}")
        stages = len(self.robust_schedule)
        if stages < 1 or not all(float(m) > 0 for m in self.robust_schedule):
            raise ValueError(f"robust_schedule must be positive multipliers, got {self.robust_schedule}")
        if self.num_steps % stages:
            raise ValueError(f"num_steps ({self.num_steps}) must split evenly into the {stages} robust stages")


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


def _hand_poses(params: SmplxParams) -> Array:
    """(2, 15, 3) the hand poses in `HAND_ORDER`."""
    return jnp.stack([params.left_hand_pose, params.right_hand_pose])


def _prior_terms(y: FitVariables, problem: _Problem, config: FitConfig) -> dict[str, Array]:
    """The F_pri terms that are (piecewise) linear in the variables (`objective`'s functions),
    switched by `config`; differentiated by `jax.jacfwd`."""
    w, init, prior = problem.weights, problem.init.params, problem.prior.params
    terms = {"body_pose": body_pose_prior(w, y.global_orient, y.body_pose, prior)}
    if config.hand_pose_dims:
        terms["hand_pose"] = hand_pose_prior(w, jnp.stack([y.left_hand, y.right_hand]), _hand_poses(init),
                                             _hand_poses(prior), problem.bases)
    if config.fit_shape:
        terms["shape"] = shape_prior(w, y.betas, prior.betas)
    if config.joint_limits:
        terms["joint_limits"] = joint_limit_prior(w, full_pose(problem.model, _unpack(problem, y, config.fit_shape)))
    terms["upright"] = upright_prior(w, y.global_orient, legs_unseen(config.keypoints, problem.observation))
    return terms


def _hand_orient_term(problem: _Problem, wrist_rotmats: Array) -> Array:
    return hand_orient_prior(problem.weights, wrist_rotmats, problem.target_wrists, problem.prior.hands_used)


def _residual_terms(y: FitVariables, problem: _Problem, config: FitConfig) -> dict[str, Array]:
    """Every residual term of the objective by name (values only, plain autodiff-able code)."""
    params = _unpack(problem, y, config.fit_shape)
    residuals = _prior_terms(y, problem, config)
    residuals["keypoints"] = keypoint_residuals(problem.model, params, y.camera, problem.observation,
                                                problem.weights, config.keypoints, config.robust)
    if config.hand_orient:
        residuals["hand_orient"] = _hand_orient_term(problem, wrist_global_rotmats(params))
    return residuals


def _stack_terms(terms: dict[str, Array], trailing: int = 0) -> Array:
    """The terms as one vector (or, with `trailing=1`, one matrix of rows), in sorted-name order."""
    return jnp.concatenate([terms[k].reshape((-1,) + terms[k].shape[terms[k].ndim - trailing:])
                            for k in sorted(terms)])


def _value_and_jacfwd(fn, x):
    """`(jax.jacfwd(fn)(x), fn(x))` from one forward-mode pass."""
    return jax.jacfwd(lambda x: (fn(x),) * 2, has_aux=True)(x)


def _residuals_and_jacobian(y: FitVariables, problem: _Problem, config: FitConfig) -> tuple[Array, Array]:
    """The residual vector (m,) and its Jacobian (m, n) with respect to the flattened variables.

    The keypoints and wrist orientations use the closed form of `kinematics.keypoints_jvp` along
    `d full_pose / d y` (n tangents at once); each keypoint residual depends only on its own model
    keypoint and the camera, so its derivative with respect to them takes 6 tangents for all
    keypoints together; the remaining prior terms are cheap and go through `jax.jacfwd`.
    """
    model, weights = problem.model, problem.weights
    flat, unravel = ravel_pytree(y)

    def pose_and_coeffs(z):
        params = _unpack(problem, unravel(z), config.fit_shape)
        return full_pose(model, params), shape_coefficients(params)

    (pose_t, coeff_t), (pose, coeffs) = _value_and_jacfwd(pose_and_coeffs, flat)  # (55, 3, n), (S, n)
    wrists = tuple(skeleton.WRIST_JOINTS[s] for s in HAND_ORDER) if config.hand_orient else ()
    kin = keypoints_jvp(model, pose, coeffs, tuple(config.keypoints.model_joint_ids), pose_t, coeff_t, wrists)

    def keypoint_terms(joints, camera):
        return keypoint_residuals_from_joints(joints, camera, problem.observation, weights, config.keypoints,
                                              config.robust)

    basis = jnp.eye(6, dtype=flat.dtype)
    points_t = jnp.broadcast_to(basis[:, None, :3], (6,) + kin.points.shape)
    r_kp, d_kp = jax.vmap(lambda tp, tc: jax.jvp(keypoint_terms, (kin.points, y.camera), (tp, tc)),
                          out_axes=(None, 0))(points_t, basis[:, 3:])  # d_kp (6, K, 2)
    camera_t = jax.jacfwd(lambda z: unravel(z).camera)(flat)  # (3, n)
    jacobians, residuals = _value_and_jacfwd(lambda z: _prior_terms(unravel(z), problem, config), flat)
    residuals["keypoints"] = r_kp
    jacobians["keypoints"] = (jnp.einsum("ikr,kin->krn", d_kp[:3], kin.d_points)
                              + jnp.einsum("ikr,in->krn", d_kp[3:], camera_t))
    if config.hand_orient:
        # d G / dz = skew(w) G, w the wrists' angular velocities (2, 3, n); the term is linear in G.
        spin = jax.vmap(jax.vmap(skew, in_axes=-1, out_axes=-1))(kin.angular_velocity)  # (2, 3, 3, n)
        rotations_t = jnp.einsum("hxyn,hyz->hxzn", spin, kin.rotations)
        residuals["hand_orient"], jacobians["hand_orient"] = jax.vmap(
            lambda t: jax.jvp(lambda g: _hand_orient_term(problem, g), (kin.rotations,), (t,)),
            in_axes=-1, out_axes=(None, -1))(rotations_t)
    return _stack_terms(residuals), _stack_terms(jacobians, trailing=1)


def _residual_function(config: FitConfig, unravel):
    """`(z, problem) -> residual vector` for optimistix, z the flattened `FitVariables`
    (`unravel(z)`), with the closed-form Jacobian as its JVP.

    `jax.linearize` (what Levenberg-Marquardt does every step) then stores one (m, n) matrix per
    frame and its linear map is one matmul; a flat z keeps lineax's materialised operator one block
    (a pytree of variables makes a block per leaf pair). Tangents of the problem (the weights, the
    prior, the observation: implicit gradients) go through plain autodiff of `_residual_terms`.
    """

    def plain(z, problem):
        return _stack_terms(_residual_terms(unravel(z), problem, config))

    residuals = jax.custom_jvp(plain)

    def residuals_jvp(primals, tangents):
        z, problem = primals
        t_z, t_problem = tangents
        r, jac = _residuals_and_jacobian(unravel(z), problem, config)
        out = jnp.zeros_like(r)
        if not _is_symbolic_zero(t_z):
            out = out + jac @ t_z
        if not _all_symbolic_zero(t_problem):
            diff, rest = eqx.partition(problem, eqx.is_inexact_array)
            t_diff = eqx.filter(_instantiate(problem, t_problem), eqx.is_inexact_array)
            out = out + jax.jvp(lambda d: plain(z, eqx.combine(d, rest)), (diff,), (t_diff,))[1]
        return r, out

    residuals.defjvp(residuals_jvp, symbolic_zeros=True)
    return residuals


def _is_symbolic_zero(t) -> bool:
    return isinstance(t, jax.custom_derivatives.SymbolicZero)


def _all_symbolic_zero(tangents) -> bool:
    return all(_is_symbolic_zero(t) for t in jax.tree.leaves(tangents, is_leaf=_is_symbolic_zero))


def _instantiate(primals, tangents):
    """Tangents with symbolic zeros replaced by arrays of zeros (like their primals)."""
    return jax.tree.map(lambda p, t: jnp.zeros_like(p) if _is_symbolic_zero(t) else t, primals, tangents,
                        is_leaf=_is_symbolic_zero)


def _cost(residuals: Array) -> Array:
    return 0.5 * jnp.sum(residuals * residuals)


def _check_frame(init: WholeBody, observation: KeypointObservation, config: FitConfig) -> None:
    k = config.keypoints.num_keypoints
    if init.params.body_pose.shape != (21, 3):
        raise ValueError(f"expected one frame (body_pose (21, 3)), got {init.params.body_pose.shape}; "
                         "batch with fit_whole_body_frames")
    if observation.points.shape != (k, 2) or observation.confidence.shape != (k,):
        raise ValueError(f"keypoint set {config.keypoints.name!r} has {k} keypoints: expected points ({k}, 2) "
                         f"and confidence ({k},), got {observation.points.shape} and {observation.confidence.shape}")


def _solve(fn, z0: Array, problem: _Problem, config: FitConfig) -> tuple[Array, Array]:
    """Levenberg-Marquardt for `config.num_steps` steps; returns the solution and the steps taken.

    One stage: `optx.least_squares`. A `robust_schedule` of several stages: the solver's own steps
    (`LevenbergMarquardt.init` / `.step`) in a `fori_loop`, the Geman-McClure scale of step i its
    stage's, so the trust region and the last accepted point carry over from stage to stage (a
    fresh `least_squares` per stage would restart its trust region and spend a step evaluating its
    start: measured much worse). Gradients then go through the steps (as `adjoint="unrolled"`)."""
    import lineax as lx  # here: a copy-and-paste run need not import them (~0.3 s)
    import optimistix as optx

    solver = optx.LevenbergMarquardt(rtol=0.0, atol=0.0, linear_solver=lx.Normal(lx.Cholesky()))
    stages = len(config.robust_schedule)
    if stages == 1:
        adjoint = optx.ImplicitAdjoint() if config.adjoint == "implicit" else optx.RecursiveCheckpointAdjoint()
        solution = optx.least_squares(fn, solver, z0, args=problem, max_steps=config.num_steps, throw=False,
                                      adjoint=adjoint)
        return solution.value, solution.stats["num_steps"]
    per_stage = config.num_steps // stages
    scales = jnp.repeat(jnp.asarray(config.robust_schedule, z0.dtype), per_stage) * problem.weights.robust_scale

    def at_scale(scale):
        return problem._replace(weights=eqx.tree_at(lambda w: w.robust_scale, problem.weights, scale))

    def with_aux(z, args):
        return fn(z, args), None

    tags = frozenset()
    state = solver.init(with_aux, z0, at_scale(scales[0]), {}, jax.eval_shape(fn, z0, problem), None, tags)
    dynamic, static = eqx.partition(state, eqx.is_array)  # the state's linearisation holds a jaxpr

    def step(i, carry):
        z, dynamic = carry
        z, state, _ = solver.step(with_aux, z, at_scale(scales[i]), {}, eqx.combine(dynamic, static), tags)
        return z, eqx.partition(state, eqx.is_array)[0]

    z, dynamic = jax.lax.fori_loop(0, config.num_steps, step, (z0, dynamic))
    return z, eqx.combine(dynamic, static).num_steps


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

    z0, unravel = ravel_pytree(y0)
    fn = _residual_function(config, unravel)

    z, num_steps = _solve(fn, z0, problem, config)
    y = unravel(z)
    params = _unpack(problem, y, config.fit_shape)
    ids = tuple(config.keypoints.model_joint_ids)

    def reproj(p: SmplxParams, camera: Array) -> Array:
        joints = keypoints_3d(model, full_pose(model, p), shape_coefficients(p), ids)
        return mean_reprojection_px(joints, camera, observation, config.keypoints)

    return FitResult(
        whole_body=WholeBody(params=params, camera=y.camera, hands_used=prior.hands_used),
        reproj_px_init=reproj(init.params, init.camera),
        reproj_px_final=reproj(params, y.camera),
        cost_init=_cost(fn(z0, problem)),
        cost_final=_cost(fn(z, problem)),
        num_steps=num_steps,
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
