"""Body shape (betas) from a detector's metric 3D landmarks: bone lengths matched by least squares.

MediaPipe's pose world landmarks (`Detection.world_landmarks.pose`, (33, 4) metres `(x, y, z,
visibility)`, axes of an OpenCV camera, origin at the hips' centre) give lengths that do not
depend on the camera: the upper arms, forearms, thighs and shins, the shoulder and hip widths, and
a height chain (ankle -> knee -> hip -> hips' centre -> shoulders' centre -> nose, averaged over
the sides; a bone seen on both sides counts at the longer side's length, since a bone pointing at
the camera reads short). `betas_from_world_landmarks` finds the first `num_betas` betas whose rest-pose model
(`J_template + J_shapedirs beta`, the nose a vertex joint) has those lengths, where both ends of a
length are seen:

    minimise  sum_i  c_i ((L_i(beta) - m_i) / noise)^2  +  |beta|^2      (noise: `LENGTH_NOISE_M`)

`m_i` the landmarks' length, `L_i` the model's, `c_i` the product of its ends' visibilities and
of their keypoint-table weights (`keypoints.MEDIAPIPE_HOLISTIC`: the hips are approximate
correspondences, weight 0.5), `|beta|^2` the betas' standard-normal prior (which also fixes the
directions no length sees). Each `L_i` is the norm of a function linear in beta, so the problem is
solved by Gauss-Newton (`GAUSS_NEWTON_STEPS` steps of a 10 x 10 system, numpy, no compiling).

The parent-child lengths (arm, leg segments, hip width: both hips hang from the pelvis) are the same
in every pose; the shoulder width and the height chain pass through the spine, collars and neck, so
a bent or hunched person reads shorter there than at rest. MediaPipe's world landmarks are metric
only as far as its own model of an average body makes them, so their overall scale carries little
information; their proportions carry more.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..body import skeleton
from ..body.body_model import SmplxModel
from ..errors import FmocapError
from .keypoints import MEDIAPIPE_HOLISTIC

__all__ = ["BODY_LENGTHS", "GAUSS_NEWTON_STEPS", "LENGTH_NOISE_M", "MIN_LANDMARK_VISIBILITY", "BodyLengths",
           "betas_from_world_landmarks", "landmark_lengths", "model_lengths"]

LENGTH_NOISE_M = 0.03
"""The error of a landmark length, metres (the cost of one unit of a beta): MediaPipe's left and
right bones disagree by a median 4.8 cm on bus.jpg and zidane.jpg (upper arms, forearms and shins
with both ends of visibility over 0.5, 7 pairs: 1.0-18.7 cm; a forearm pointing at the camera reads
6 cm), so one length is off by about 4.8 / sqrt(2) = 3.4 cm. The betas then move only as far as
several lengths agree (one unit of a beta changes a bone by 1.0-4.0 cm in the embedded model)."""
GAUSS_NEWTON_STEPS = 8
"""Gauss-Newton steps from the mean shape (each length is the norm of an affine function of beta:
nearly linear; measured converged to 1e-9 m in 4)."""
MIN_LANDMARK_VISIBILITY = 0.5
"""A landmark below this visibility does not measure a length (the detector's threshold for a
seen keypoint)."""

_POSE = {name: i for i, name in enumerate(MEDIAPIPE_HOLISTIC.keypoint_names[:33])}

BODY_LENGTHS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("left_upper_arm", (("left_shoulder", "left_elbow"),)),
    ("right_upper_arm", (("right_shoulder", "right_elbow"),)),
    ("left_forearm", (("left_elbow", "left_wrist"),)),
    ("right_forearm", (("right_elbow", "right_wrist"),)),
    ("left_thigh", (("left_hip", "left_knee"),)),
    ("right_thigh", (("right_hip", "right_knee"),)),
    ("left_shin", (("left_knee", "left_ankle"),)),
    ("right_shin", (("right_knee", "right_ankle"),)),
    ("shoulder_width", (("left_shoulder", "right_shoulder"),)),
    ("hip_width", (("left_hip", "right_hip"),)),
    ("height", (("left_ankle", "left_knee"), ("left_knee", "left_hip"), ("right_ankle", "right_knee"),
                ("right_knee", "right_hip"), ("hips", "shoulders"), ("shoulders", "nose"))),
)
"""Each length by name: a chain of landmark pairs whose distances add up (`hips` and `shoulders`
are the centres of the two; the height chain counts each leg at half weight: the two legs'
mean)."""

_HALF = {"left_ankle", "left_knee", "right_ankle", "right_knee"}  # the height chain's per-leg links
_NAMES = [name for name, _ in BODY_LENGTHS]
_SIDE_PAIRS = tuple((_NAMES.index(f"left_{bone}"), _NAMES.index(f"right_{bone}"))
                    for bone in ("upper_arm", "forearm", "thigh", "shin"))


class BodyLengths(NamedTuple):
    """Lengths by `BODY_LENGTHS` order, metres, and how much each counts."""

    lengths: np.ndarray
    """(L,) metres."""
    weights: np.ndarray
    """(L,) visibility times keypoint-table weight, 0 where an end is unseen."""


def _link_factor(a: str, b: str, chain_len: int) -> float:
    """A link's share of its length: the height chain's leg links count half (two legs, one height)."""
    return 0.5 if chain_len > 1 and (a in _HALF or b in _HALF) else 1.0


def _points(named) -> dict[str, np.ndarray]:
    """Landmark name -> point (3,) or (..., 3), with the `hips` and `shoulders` centres added."""
    out = dict(named)
    out["hips"] = 0.5 * (out["left_hip"] + out["right_hip"])
    out["shoulders"] = 0.5 * (out["left_shoulder"] + out["right_shoulder"])
    return out


def landmark_lengths(world: np.ndarray, visibility: np.ndarray | None = None) -> BodyLengths:
    """The `BODY_LENGTHS` of (33, 3+) pose world landmarks (metres), with their weights.

    Args:
      world: (33, 3) or (33, 4) `(x, y, z[, visibility])`, MediaPipe's pose landmark order.
      visibility: (33,) in 0..1; default the fourth column, else all 1.
    Returns:
      `BodyLengths`: each length's weight is the product of its landmarks' visibilities (0 below
      `MIN_LANDMARK_VISIBILITY`) and their `MEDIAPIPE_HOLISTIC` weights, the smallest over a chain.
      A bone seen on both sides is given the longer side's length on both: MediaPipe's depth is its
      weakest axis, so a bone pointing at the camera reads short (zidane.jpg's pointing forearm:
      6 cm against 25 on the other side) and hardly ever long; the model's two sides are equal.
    """
    world = np.asarray(world, np.float64)
    if world.ndim != 2 or world.shape[0] != 33 or world.shape[1] not in (3, 4):
        raise FmocapError(f"pose world landmarks must be (33, 3) or (33, 4), got {world.shape}")
    if visibility is None:
        visibility = world[:, 3] if world.shape[1] == 4 else np.ones(33)
    visibility = np.nan_to_num(np.asarray(visibility, np.float64).reshape(33), nan=0.0)
    finite = np.isfinite(world[:, :3]).all(axis=1)
    seen = np.where(finite & (visibility >= MIN_LANDMARK_VISIBILITY), np.clip(visibility, 0.0, 1.0), 0.0)
    table = MEDIAPIPE_HOLISTIC.weight_array[:33]
    credit = {name: seen[i] * table[i] for name, i in _POSE.items()}
    credit["hips"] = min(credit["left_hip"], credit["right_hip"])
    credit["shoulders"] = min(credit["left_shoulder"], credit["right_shoulder"])
    points = _points({name: np.where(finite[i], world[i, :3], 0.0) for name, i in _POSE.items()})
    lengths, weights = [], []
    for _, chain in BODY_LENGTHS:
        lengths.append(sum(_link_factor(a, b, len(chain)) * float(np.linalg.norm(points[a] - points[b]))
                           for a, b in chain))
        weights.append(min(credit[a] * credit[b] for a, b in chain))
    lengths = np.array(lengths)
    for left, right in _SIDE_PAIRS:  # foreshortened bones read short: the longer side where both are seen
        if weights[left] > 0 and weights[right] > 0:
            lengths[left] = lengths[right] = max(lengths[left], lengths[right])
    return BodyLengths(lengths, np.array(weights))


def _rest_points(model: SmplxModel, num_betas: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Landmark name -> (template point (3,), shape directions (3, num_betas)) of the rest-pose model
    at the `MEDIAPIPE_HOLISTIC` joint of each landmark used."""
    template = np.asarray(model.J_template, np.float64)
    dirs = np.asarray(model.J_shapedirs, np.float64)[:num_betas]  # (B, 55, 3)
    vertex_template = np.asarray(model.keypoint_v_template, np.float64)
    vertex_dirs = np.asarray(model.keypoint_shapedirs, np.float64)[:num_betas]
    out = {}
    for name, i in _POSE.items():
        joint = MEDIAPIPE_HOLISTIC.joint_ids[i]
        if joint is None:
            continue
        if joint < skeleton.NUM_JOINTS:
            out[name] = (template[joint], dirs[:, joint].T)
        else:
            k = joint - skeleton.NUM_JOINTS
            out[name] = (vertex_template[k], vertex_dirs[:, k].T)
    for centre, (a, b) in (("hips", ("left_hip", "right_hip")), ("shoulders", ("left_shoulder", "right_shoulder"))):
        out[centre] = (0.5 * (out[a][0] + out[b][0]), 0.5 * (out[a][1] + out[b][1]))
    return out


def _lengths_and_jacobian(rest, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's (L,) `BODY_LENGTHS` at `betas` and their (L, B) derivatives."""
    lengths, jacobian = [], []
    for _, chain in BODY_LENGTHS:
        value, grad = 0.0, np.zeros(len(betas))
        for a, b in chain:
            f = _link_factor(a, b, len(chain))
            d = rest[a][0] - rest[b][0] + (rest[a][1] - rest[b][1]) @ betas
            n = max(float(np.linalg.norm(d)), 1e-12)
            value += f * n
            grad += f * (d / n) @ (rest[a][1] - rest[b][1])
        lengths.append(value)
        jacobian.append(grad)
    return np.array(lengths), np.array(jacobian)


def model_lengths(model: SmplxModel, betas: np.ndarray) -> np.ndarray:
    """(L,) the rest-pose model's `BODY_LENGTHS`, metres, at `betas` (the first len(betas))."""
    betas = np.asarray(betas, np.float64)
    return _lengths_and_jacobian(_rest_points(model, len(betas)), betas)[0]


def betas_from_world_landmarks(model: SmplxModel, world: np.ndarray, visibility: np.ndarray | None = None, *,
                               num_betas: int = 10, noise_m: float = LENGTH_NOISE_M) -> np.ndarray:
    """The betas whose rest-pose model matches the landmarks' lengths (see the module docstring).

    Args:
      model: the body model.
      world: (33, 3) or (33, 4) pose world landmarks, metres (MediaPipe's order and axes).
      visibility: (33,) in 0..1 (default: `world`'s fourth column, else all seen).
      num_betas: how many betas to fit (at most the model's).
      noise_m: a length's error, metres (default `LENGTH_NOISE_M`, MediaPipe's; exact landmarks
        take less, and the prior then pulls less).
    Returns:
      (num_betas,) float32 betas; zeros (the mean shape) where no length is seen.
    """
    num_betas = min(int(num_betas), int(model.num_betas))
    measured = landmark_lengths(world, visibility)
    rest = _rest_points(model, num_betas)
    betas = np.zeros(num_betas)
    if not np.any(measured.weights > 0):
        return betas.astype(np.float32)
    w = measured.weights / float(noise_m) ** 2
    for _ in range(GAUSS_NEWTON_STEPS):
        lengths, jac = _lengths_and_jacobian(rest, betas)
        normal = jac.T @ (w[:, None] * jac) + np.eye(num_betas)
        gradient = jac.T @ (w * (lengths - measured.lengths)) + betas
        betas = betas - np.linalg.solve(normal, gradient)
    return betas.astype(np.float32)
