"""The integration stage of the pipeline: each person's whole body from its module predictions.

`copy-paste` runs `copy_and_paste` (paper eq. 7-8); `optimize` runs `fit_whole_body_frames`
(paper eq. 9, 20 Levenberg-Marquardt steps) from copy-and-paste without Γ under the prior with Γ.
People are batched over a chunk of frames and padded to `FIT_BATCH` times a power of two
(`batch_bucket`: 8, 16, 32, ...), so a few compiled programs serve every chunk whatever the number
of people: a photo of 1-8 people and every chunk of 8 frames with one person a frame use the
8-person programs (compiling the fit takes ~30 s on 2 cores; a new batch size would compile
again). The fit frame by frame (`batch_quantum=1`) pads a frame's people to 1, 2, 4, 8, ...

Runs in 32-bit JAX (`jax.enable_x64(False)`) whatever the process's setting: the pipeline's arrays
are float32, and optimistix keeps its trust-region step in the default float dtype, which under
x64 would mix float64 into a float32 solve.

The fit's weights follow what ran: an untrained module's prediction (the mean pose or mean hand,
`modules.py`) is a poor prior, MediaPipe's landmarks a rough one, so their prior weights are
lowered (`fit_weights`), and a start from the landmarks runs the 20 steps with a robust scale going
from wide to narrow (`robust_schedule`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np

from ..body.body_model import SmplxModel, full_pose, shape_coefficients
from ..integration.copy_paste import WholeBody, copy_and_paste
from ..integration.keypoints import KeypointSet
from ..integration.kinematics import keypoints_3d
from ..integration.objective import FitWeights, KeypointObservation, mean_reprojection_px
from ..integration.optimize import FitConfig, fit_whole_body_frames
from .modules import PersonPrediction, batch_bucket

__all__ = ["FIT_BATCH", "IntegrationResult", "LANDMARK_ROBUST_SCHEDULE", "fit_weights", "integrate_people",
           "observation_of", "robust_schedule"]

FIT_BATCH = 8
"""People per compiled integration batch (padded), the smallest bucket of `modules.batch_bucket`."""



class IntegrationResult(NamedTuple):
    """One person's integrated whole body (numpy arrays)."""

    whole_body: WholeBody
    reproj_px: float | None
    """Mean 2D error (original-image pixels) over the observed keypoints; None without keypoints."""
    reproj_px_init: float | None
    """The same for the optimisation's start (copy-and-paste without Γ); None in copy-paste mode."""


LANDMARK_ROBUST_SCHEDULE = (8.0, 4.0, 2.0, 1.0)
"""`FitConfig.robust_schedule` of a fit started from MediaPipe's landmarks: the Geman-McClure scale
goes from 8x to 1x over the 20 steps (5 each), so limbs far from their keypoints are pulled in
before outliers are discounted. Only with 3D evidence: from the mean pose (no 3D) it halves the 2D
error on the demo clip but doubles the 3D one (limbs bent the wrong way in depth; 16 frames: 4.7 px
/ 192 mm against 11.6 px / 83 mm), so that start keeps one stage."""


def fit_weights(body_source: str, hand_source: str) -> FitWeights:
    """The objective's weights for what ran (`NetworkRegressors.body_source` / `hand_source`).

    * networks (`frankmocap_network`, or the demo's `simulated` modules): `FitWeights()`;
    * MediaPipe's landmarks (`mediapipe_landmarks`): their 3D pose is a real but rough prior
      (depth from one view, no shape): body-pose prior 10 (from 100), fingers 3 (from 10), the
      hand orientation prior as with a network;
    * the mean pose / mean hand (`mean_pose`, `mean_hand`): body-pose prior 1, finger prior 1,
      hand-orientation prior 0 (the mean hand has no orientation).
    """
    defaults = FitWeights()
    body = {"mean_pose": 1.0, "mediapipe_landmarks": 10.0}.get(body_source, float(defaults.body_pose))
    hand = {"mean_hand": 1.0, "mediapipe_landmarks": 3.0}.get(hand_source, float(defaults.hand_pose))
    orient = 0.0 if hand_source == "mean_hand" else float(defaults.hand_orient)
    return FitWeights(body_pose=body, hand_pose=hand, hand_orient=orient)


def robust_schedule(body_source: str) -> tuple[float, ...]:
    """`FitConfig.robust_schedule` for a body start from `body_source`: `LANDMARK_ROBUST_SCHEDULE`
    from MediaPipe's landmarks, one stage otherwise (a network's start is near the keypoints; the
    mean pose has no 3D evidence to keep wide-scale steps from bending limbs the wrong way)."""
    return LANDMARK_ROBUST_SCHEDULE if body_source == "mediapipe_landmarks" else (1.0,)


def observation_of(keypoints: np.ndarray, prediction: PersonPrediction) -> KeypointObservation:
    """The fit's observation of one person: (K, 3) `(x, y, confidence)` keypoints and the body crop."""
    crop = type(prediction.body_crop)(*(np.asarray(a, np.float32) for a in prediction.body_crop))
    return KeypointObservation(points=np.asarray(keypoints[:, :2], np.float32),
                               confidence=np.asarray(keypoints[:, 2], np.float32), crop=crop)


def _stack(items: Sequence, size: int):
    """Stack pytrees along a new leading axis, padded to `size` with copies of the first."""
    items = list(items) + [items[0]] * (size - len(items))
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *items)


@jax.jit
def _copy_paste_batch(model: SmplxModel, body, left, right, present) -> WholeBody:
    return jax.vmap(copy_and_paste, in_axes=(None, 0, 0, 0, 0))(model, body, left, right, present)


@jax.jit
def _copy_paste_init_batch(model: SmplxModel, body, left, right, present) -> WholeBody:
    paste = lambda b, lh, rh, p: copy_and_paste(model, b, lh, rh, p, convert_wrists=False)  # noqa: E731
    return jax.vmap(paste)(body, left, right, present)


@functools.partial(jax.jit, static_argnums=1)
def _reprojection_batch(model: SmplxModel, keypoint_set: KeypointSet, whole_body: WholeBody, observation):
    ids = tuple(keypoint_set.model_joint_ids)

    def one(wb: WholeBody, obs: KeypointObservation):
        joints = keypoints_3d(model, full_pose(model, wb.params), shape_coefficients(wb.params), ids)
        return mean_reprojection_px(joints, wb.camera, obs, keypoint_set)

    return jax.vmap(one)(whole_body, observation)


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def integrate_people(
    model: SmplxModel,
    mode: str,
    predictions: Sequence[PersonPrediction],
    observations: Sequence[KeypointObservation] | None,
    config: FitConfig | None = None,
    *,
    starts: Sequence[WholeBody | None] | None = None,
    batch_quantum: int = FIT_BATCH,
) -> list[IntegrationResult]:
    """Integrate a chunk's people.

    Args:
      model: the body model.
      mode: "copy-paste" or "optimize".
      predictions: the people's module predictions.
      observations: their keypoints (`observation_of`), or None (no detector keypoints: copy-paste
        only, no reprojection error).
      config: the fit's configuration (its keypoint set must be the observations'); required for
        "optimize".
      starts: per person, a whole body (numpy; its camera in this person's crop) to start the
        optimisation from instead of copy-and-paste without Γ (a warm start: the person's fit in the
        previous frame), or None for that default start. The prior is copy-and-paste with Γ either way.
      batch_quantum: people are padded to `batch_bucket(n, batch_quantum)` (the fit frame by frame
        passes 1: one or two people a frame).
    Returns:
      One `IntegrationResult` per person, in order.
    """
    if not predictions:
        return []
    with jax.enable_x64(False):
        return _integrate(model, mode, predictions, observations, config, starts, batch_quantum)


def _with_starts(init: WholeBody, starts: Sequence[WholeBody | None]) -> WholeBody:
    """The batch `init` with row i replaced by `starts[i]` where that is not None."""
    rows = [i for i, start in enumerate(starts) if start is not None]
    if not rows:
        return init
    init = jax.tree.map(lambda x: np.array(x), init)
    for i in rows:
        for leaf, value in zip(jax.tree.leaves(init), jax.tree.leaves(starts[i])):
            leaf[i] = value
    return init


def _integrate(model, mode, predictions, observations, config, starts, batch_quantum) -> list[IntegrationResult]:
    n = len(predictions)
    size = batch_bucket(n, batch_quantum)
    batch = _stack([(p.body, p.left_hand, p.right_hand, p.hands_present) for p in predictions], size)
    prior = _copy_paste_batch(model, *batch)
    if mode == "copy-paste":
        final, init_reproj = prior, None
        reproj = (_reprojection_batch(model, config.keypoints, prior, _stack(observations, size))
                  if observations is not None else None)
    elif mode == "optimize":
        if observations is None or config is None:
            raise ValueError("the optimisation needs keypoints and a FitConfig")
        init = _copy_paste_init_batch(model, *batch)
        if starts is not None:
            init = _with_starts(init, starts)
        result = fit_whole_body_frames(model, config, prior, init, _stack(observations, size))
        final, reproj, init_reproj = result.whole_body, result.reproj_px_final, result.reproj_px_init
    else:
        raise ValueError(f"mode must be 'copy-paste' or 'optimize', got {mode!r}")
    final, reproj, init_reproj = jax.tree.map(np.asarray, (final, reproj, init_reproj))  # numpy rows: no XLA slices
    out = []
    for i in range(n):
        wb = jax.tree.map(lambda x: x[i], final)
        out.append(IntegrationResult(wb, None if reproj is None else _finite(reproj[i]),
                                     None if init_reproj is None else _finite(init_reproj[i])))
    return out
