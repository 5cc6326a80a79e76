"""The regression stage of the pipeline: each person's body module and two hand modules.

For every detected person (paper section 4.1):

1. the body crop from the body box (`preprocess.body_crop`) and the body module (SPIN HMR);
2. the hand boxes: from the detector's hand keypoints, or (FrankMocap's fast mode, and as a
   fallback where the detector gave none) from the body module's SMPL-X hand joints projected into
   the image (`detection.hand_box_from_points`);
3. the hand crops (`preprocess.hand_crop`, left hands mirrored) and the hand module, whose left-hand
   outputs are un-flipped (`preprocess.unflip_left_hand_output`);
4. what the networks themselves output, kept for FrankMocap's pkl (`records.ModuleOutputs`,
   `module_outputs`: the body network's wrists and palms, the hand networks' orientations, Γ of
   them, cameras, betas and crops).

The networks and the landmark modules run batched over all people (or hands) of a chunk of frames,
padded to `batch_bucket(n, BATCH_QUANTUM)`: 4, 8, 16, 32, ... items (a photo of 1-4 people: 4 bodies,
of 5-8: 8; their hands 4, 8 or 16), so a handful of compiled programs serve every photo and chunk.

The modules are pluggable (`NetworkRegressors.body_source` / `hand_source`, recorded in
`summary.json`):

* `frankmocap_network`: FrankMocap's networks, where weights are given;
* `mediapipe_landmarks`: **without weights but with MediaPipe's 3D landmarks** (`landmarks=True`,
  `--detector mediapipe`), the pose world landmarks give the body pose and the hand world landmarks
  each hand's fingers and wrist orientation (`regressors.mediapipe`), the body's betas its bone
  lengths (`integration.landmark_shape`), the body camera fitted in
  closed form to all confident body keypoints of that posed body (`landmark_body_prediction`);
  the bodies of a chunk are one batched call, its hands (of both sides) another
  (`landmark_hand_predictions`);
* `mean_pose`: otherwise the module is untrained, so its prediction is the mean: the body the rest
  pose standing upright and facing the camera, its camera fitted to the torso and leg keypoints
  (`mean_body_prediction`); each hand the model's mean hand.

A module without a network is meant to be fitted to the keypoints (the optimisation of paper
section 3.4); `modules` records what ran for every person (a person without landmarks falls back
to the mean).

The demo's simulated modules (`simulated.py`) are a third kind with the same interface.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..body import skeleton
from ..body.skeleton import HAND_ORDER
from ..body.body_model import SmplxModel, SmplxParams, full_pose, shape_coefficients
from ..geometry.camera import CROP_SIZE, DEFAULT_BODY_CAMERA, DEFAULT_HAND_CAMERA, UPRIGHT, CropInfo
from ..geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from ..body.hand_model import HandParams
from ..integration.keypoints import KeypointSet
from ..integration.kinematics import keypoints_3d
from ..integration.landmark_shape import betas_from_world_landmarks
from ..integration.wrist import wrist_global_to_local, wrist_local_to_global
from ..regressors.preprocess import body_crop, hand_crop, unflip_left_hand_output
from ..regressors.outputs import (BodyPrediction, HandPrediction, body_prediction_joints_image,
                                 body_prediction_to_smplx, hand_prediction_from_vector)
from ..regressors.frankmocap import BodyRegressor, HandRegressor, body_regressor, hand_regressor
from ..regressors.mediapipe import body_rotmats_from_world_landmarks, hand_predictions_from_world_landmarks
from .detection import Detection, hand_box_from_points
from .records import ModuleOutputs
from .sources import Frame

__all__ = [
    "BATCH_QUANTUM",
    "batch_bucket",
    "MEAN_BODY_CAMERA_PARTS",
    "NetworkRegressors",
    "PersonPrediction",
    "landmark_body_prediction",
    "landmark_hand_predictions",
    "mean_body_prediction",
    "mean_hand_prediction",
    "module_outputs",
]

BATCH_QUANTUM = 4
"""The smallest batch of the modules (body crops, hand crops, landmark bodies and hands): batches
are padded to `batch_bucket(n, BATCH_QUANTUM)` items."""


def batch_bucket(n: int, quantum: int) -> int:
    """The padded size of a batch of `n` items: `quantum` times the smallest power of two that holds
    them (a chunk of 8 frames with 1-4 people a frame compiles 8, 16 and 32 only, not every
    multiple of 8 between)."""
    groups = max(-(-n // quantum), 1)
    return quantum * (1 << (groups - 1).bit_length())


MEAN_BODY_CAMERA_PARTS = ("neck", "right_hip", "left_hip", "right_knee", "left_knee", "right_ankle",
                          "left_ankle", "pelvis", "right_shoulder", "left_shoulder")
"""SMPL-X joints whose keypoints place the untrained body's camera (the arms are left out: the rest
pose's arms are spread, the person's rarely are)."""


class PersonPrediction(NamedTuple):
    """The regression stage's output for one person in one frame (numpy arrays)."""

    body: BodyPrediction
    left_hand: HandPrediction
    """Un-flipped (left-hand convention), as `copy_and_paste` takes it."""
    right_hand: HandPrediction
    hands_present: np.ndarray
    """(2,) bool, left / right: whether a hand box was found (and, with weights, regressed)."""
    body_crop: CropInfo
    hand_boxes: tuple[np.ndarray | None, np.ndarray | None]
    """Left / right `(x, y, w, h)` image pixels, or None."""
    modules: tuple[str, ...]
    """What ran: `body_regressor` or `body_mean_pose`, `{side}_hand_regressor` or `{side}_hand_mean`,
    and `fast_hand_boxes` where the boxes came from the body module."""
    module_outputs: ModuleOutputs | None = None
    """The networks' own outputs (`module_outputs`); None where no network ran (simulated modules)."""


def mean_hand_prediction(dtype=np.float32) -> HandPrediction:
    """The untrained hand module's prediction: the model's mean hand (zero offsets), FrankMocap's
    initial hand camera (`DEFAULT_HAND_CAMERA`), identity wrist orientation (ignored: the pipeline gives an
    untrained hand no orientation prior), zero betas."""
    return HandPrediction(camera=np.array(DEFAULT_HAND_CAMERA, dtype),
                          params=HandParams(np.zeros(3, dtype), np.zeros((15, 3), dtype), np.zeros(10, dtype)))


@functools.partial(jax.jit, static_argnums=1)
def _rest_keypoints(model: SmplxModel, ids: tuple[int, ...]) -> jax.Array:
    params = SmplxParams.zeros(model)
    return keypoints_3d(model, full_pose(model, params), shape_coefficients(params), ids)


def mean_body_prediction(
    model: SmplxModel, keypoints: np.ndarray, keypoint_set: KeypointSet, crop: CropInfo
) -> BodyPrediction:
    """The untrained body module's prediction: the rest pose upright and facing the camera.

    The camera `[s, tx, ty]` is the least-squares 2D scale and translation taking the rest pose's
    torso and leg keypoints (`MEAN_BODY_CAMERA_PARTS`) onto the detected ones, confidence-weighted,
    in the body crop's normalised coordinates (`u / 112 - 1`).

    Args:
      model: the body model.
      keypoints: (K, 3) `(x, y, confidence)` image pixels in `keypoint_set` order.
      keypoint_set: the detector's keypoint set.
      crop: the body crop.
    Returns:
      `BodyPrediction` (float32): rotmats (24, 3, 3) (joint 0 the half turn about x, the rest
      identity), zero betas, the fitted camera (`DEFAULT_BODY_CAMERA` when fewer than two keypoints are usable).
    """
    wanted = {skeleton.JOINT_NAMES.index(name) for name in MEAN_BODY_CAMERA_PARTS}
    rows = [i for i, j in enumerate(keypoint_set.joint_ids) if j in wanted]
    ids = tuple(keypoint_set.model_joint_ids[rows].tolist())
    model_xy = (np.asarray(_rest_keypoints(model, ids), np.float64) @ UPRIGHT.T)[:, :2]
    rotmats = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    rotmats[0] = UPRIGHT
    return BodyPrediction(rotmats=rotmats.astype(np.float32), betas=np.zeros(10, np.float32),
                          camera=_fit_body_camera(model_xy, keypoints[rows], crop).astype(np.float32))


def _fit_body_camera(model_xy: np.ndarray, keypoints: np.ndarray, crop: CropInfo) -> np.ndarray:
    """The weak-perspective camera `[s, tx, ty]` taking (N, 2) model `(x, y)` (metres, camera
    frame) onto (N, 3) `(x, y, confidence)` image keypoints: the confidence-weighted least-squares
    2D scale and translation in the body crop's normalised coordinates (`u / 112 - 1`);
    `DEFAULT_BODY_CAMERA` when fewer than two keypoints are usable."""
    ratio, top_left = float(np.asarray(crop.scale_ratio)), np.asarray(crop.top_left, np.float64)
    image_xy = (keypoints[:, :2] - top_left) * ratio / (CROP_SIZE / 2) - 1.0  # normalised crop coordinates
    usable = np.isfinite(image_xy).all(axis=1) & np.isfinite(model_xy).all(axis=1)
    weight = np.where(usable, np.nan_to_num(keypoints[:, 2]), 0.0)
    camera = np.array(DEFAULT_BODY_CAMERA)
    if np.count_nonzero(weight > 0) >= 2:
        w = weight / weight.sum()
        model_xy, image_xy = np.nan_to_num(model_xy), np.nan_to_num(image_xy)
        mean_m, mean_i = w @ model_xy, w @ image_xy
        dm, di = model_xy - mean_m, image_xy - mean_i
        denom = float(w @ np.sum(dm * dm, axis=1))
        if denom > 1e-12:
            s = max(float(w @ np.sum(dm * di, axis=1)) / denom, 1e-3)
            camera = np.array([s, *(mean_i - s * mean_m)])
    return camera


LANDMARK_MIN_CONFIDENCE = 0.5
"""Keypoints below this confidence do not place the camera of a landmark-posed body."""


@functools.partial(jax.jit, static_argnums=3)
def _landmark_bodies(model: SmplxModel, pose_world: jax.Array, betas: jax.Array,
                     ids: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
    """The bodies of (P, 33, 4) pose world landmarks `(x, y, z, visibility)` and (P, 10) betas:
    their (P, 24, 3, 3) rotations (`regressors.mediapipe.body_rotmats_from_world_landmarks`) and the
    (P, N, 3) camera-frame model keypoints `ids` of the bodies these pose, of those shapes."""

    def one(landmarks, shape):
        rotmats = body_rotmats_from_world_landmarks(model, landmarks[:, :3], landmarks[:, 3])
        body = BodyPrediction(rotmats=rotmats, betas=shape, camera=jnp.zeros(3, rotmats.dtype))
        params = body_prediction_to_smplx(model, body)
        return rotmats, keypoints_3d(model, full_pose(model, params), shape_coefficients(params), ids)

    return jax.vmap(one)(pose_world, betas)


def landmark_body_prediction(model: SmplxModel, detections: Sequence[Detection],
                             crops: Sequence[CropInfo]) -> list[BodyPrediction]:
    """The body module from MediaPipe's landmarks, for people whose detections carry them.

    The pose: `regressors.mediapipe.body_rotmats_from_world_landmarks` of each person's pose world
    landmarks. The camera: `[s, tx, ty]` fitted in closed form (as `mean_body_prediction`, but to
    every body keypoint of confidence `LANDMARK_MIN_CONFIDENCE` or more, the arms and the face
    included: the body is posed) in each person's body crop. The shape: the betas whose bone
    lengths, shoulder and hip widths and height match the world landmarks' where seen
    (`integration.landmark_shape.betas_from_world_landmarks`); the fit's shape prior then holds the
    person near them.

    Args:
      model: the body model.
      detections: P detections, each with `world_landmarks`, all of one keypoint set.
      crops: their body crops.
    Returns:
      P `BodyPrediction`s (numpy float32).
    """
    if not detections:
        return []
    keypoint_set = detections[0].keypoint_set
    rows = np.flatnonzero(keypoint_set.part_mask("body") & (keypoint_set.weight_array > 0))
    ids = tuple(keypoint_set.model_joint_ids[rows].tolist())
    poses = [np.asarray(d.world_landmarks.pose, np.float32) for d in detections]
    pose_world = np.zeros((batch_bucket(len(poses), BATCH_QUANTUM), *poses[0].shape), np.float32)  # few shapes
    pose_world[:len(poses)] = np.stack(poses)
    betas = np.zeros((len(pose_world), 10), np.float32)
    for i, pose in enumerate(poses):
        shape = betas_from_world_landmarks(model, pose)
        betas[i, :len(shape)] = shape
    with jax.enable_x64(False):
        rotmats, points = _landmark_bodies(model, jax.device_put(pose_world), jax.device_put(betas), ids)
    rotmats, points = np.asarray(rotmats)[:len(detections)], np.asarray(points, np.float64)[:len(detections)]
    out = []
    for det, crop, r, xyz, shape in zip(detections, crops, rotmats, points, betas):
        kp = det.keypoints[rows].copy()
        kp[:, 2] = np.where(kp[:, 2] >= LANDMARK_MIN_CONFIDENCE, kp[:, 2], 0.0)
        out.append(BodyPrediction(rotmats=r.astype(np.float32), betas=shape,
                                  camera=_fit_body_camera(xyz[:, :2], kp, crop).astype(np.float32)))
    return out


def landmark_hand_predictions(model: SmplxModel, hand_world: Sequence[np.ndarray],
                              sides: Sequence[str]) -> list[HandPrediction]:
    """The hand module from MediaPipe's landmarks: every hand of a chunk in one batched call
    (`regressors.mediapipe.hand_predictions_from_world_landmarks`, padded to `batch_bucket` hands).

    Args:
      model: the body model.
      hand_world: N (21, 3) MediaPipe hand world landmarks (metres, camera axes).
      sides: N `"left"` or `"right"`: whose hand each is (the person's).
    Returns:
      N `HandPrediction`s (numpy float32), each equal to `hand_prediction_from_world_landmarks` of
      its hand; a left hand in the un-flipped convention `copy_and_paste` takes.
    """
    if len(hand_world) != len(sides) or any(side not in HAND_ORDER for side in sides):
        raise ValueError(f"expected one side of {HAND_ORDER} per hand, got {len(hand_world)} hands and sides {sides}")
    if not hand_world:
        return []
    count = len(hand_world)
    batch = np.zeros((batch_bucket(count, BATCH_QUANTUM), 21, 3), np.float32)  # few shapes
    batch[:count] = np.stack(hand_world)
    right = np.zeros(len(batch), bool)
    right[:count] = [side == "right" for side in sides]
    with jax.enable_x64(False):
        predictions = hand_predictions_from_world_landmarks(model, jnp.asarray(batch), jnp.asarray(right))
    predictions = jax.tree.map(lambda a: np.asarray(a, np.float32), predictions)
    return [jax.tree.map(lambda a: a[n], predictions) for n in range(count)]


@jax.jit
def _network_outputs(body: BodyPrediction, hands: HandPrediction) -> dict[str, jax.Array]:
    """`module_outputs` before masking; `hands` stacked left, right."""
    rotmats = body.rotmats[:22]
    wrist_local, wrist_global, hand_local = [], [], []
    for h, side in enumerate(HAND_ORDER):
        local = body.rotmats[skeleton.WRIST_JOINTS[side]]
        wrist_local.append(local)
        wrist_global.append(wrist_local_to_global(rotmats, local, side))
        hand_local.append(wrist_global_to_local(rotmats, axis_angle_to_matrix(hands.params.global_orient[h]), side))
    aa = jax.vmap(matrix_to_axis_angle)
    return {"body_wrist_local": aa(jnp.stack(wrist_local)), "body_wrist_global": aa(jnp.stack(wrist_global)),
            "body_palms": aa(body.rotmats[22:24]), "hand_local_orient": aa(jnp.stack(hand_local))}


def module_outputs(body: BodyPrediction, left: HandPrediction, right: HandPrediction, body_ran: bool,
                   hand_crops: tuple[CropInfo | None, CropInfo | None]) -> ModuleOutputs:
    """What the networks output for one person, for FrankMocap's pkl (`records.ModuleOutputs`).

    Args:
      body: the body prediction (SPIN's 24 rotations: the wrists are joints 20, 21, the palms 22, 23).
      left, right: the hand predictions (the left one un-flipped).
      body_ran: whether `body` is the body network's (else its outputs are NaN).
      hand_crops: per hand, the crop its network saw, or None where no hand network ran (NaN).
    Returns:
      `ModuleOutputs`. `hand_local_orient` is Γ of the hand's orientation on `body`'s chain,
      `R_local = (R0 R3 ... R18|19)^T R_hand`, as copy-and-paste computes it.
    """
    hands = jax.tree.map(lambda a, b: np.stack([a, b]), left, right)
    values = {k: np.asarray(v, np.float32) for k, v in _network_outputs(body, hands).items()}
    values.update(hand_global_orient=np.asarray(hands.params.global_orient, np.float32),
                  hand_camera=np.asarray(hands.camera, np.float32),
                  hand_betas=np.asarray(hands.params.betas[:, :10], np.float32))
    out = ModuleOutputs.missing()._asdict()
    if body_ran:
        out.update({k: values[k] for k in ("body_wrist_local", "body_wrist_global", "body_palms")})
    for h, crop in enumerate(hand_crops):
        if crop is None:
            continue
        for k in ("hand_global_orient", "hand_local_orient", "hand_camera", "hand_betas"):
            out[k][h] = values[k][h]
        out["hand_crop_scale"][h] = np.asarray(crop.scale_ratio)
        out["hand_crop_top_left"][h] = np.asarray(crop.top_left)
    return ModuleOutputs(**out)


def _padded(crops: list[np.ndarray]) -> np.ndarray:
    """The crops stacked and zero-padded to `batch_bucket(len(crops), BATCH_QUANTUM)` (float32)."""
    n = len(crops)
    batch = np.zeros((batch_bucket(n, BATCH_QUANTUM), *crops[0].shape), np.float32)
    batch[:n] = np.stack(crops)
    return batch


class _HandJob(NamedTuple):
    """One hand of a chunk to predict."""

    slot: int
    """The person's position among the chunk's kept people."""
    hand: int
    """0 left, 1 right (`HAND_ORDER`)."""
    crop: tuple[np.ndarray, CropInfo] | None
    """The hand crop and its placement, where the hand network runs."""
    landmarks: np.ndarray | None
    """(21, 3) hand world landmarks, where they stand in for the hand network."""


@jax.jit
def _hand_joints_image(model: SmplxModel, body: BodyPrediction, crop: CropInfo) -> jax.Array:
    joints = body_prediction_joints_image(model, body, crop)
    ids = np.array([skeleton.LEFT_HAND_OPENPOSE_JOINTS, skeleton.RIGHT_HAND_OPENPOSE_JOINTS])
    return joints[ids]  # (2, 21, 2)


@dataclasses.dataclass(frozen=True, eq=False)
class NetworkRegressors:
    """FrankMocap's body and hand modules (either may be None: untrained, see the module docstring).

    Attributes:
      model: the body model.
      body: the body network, or None.
      hand: the hand network, or None.
      fast_hand_boxes: hand boxes from the body module's hand joints (FrankMocap's fast mode) even
        where the detector has hand keypoints. Needs the body network.
    """

    model: SmplxModel
    body: BodyRegressor | None = None
    hand: HandRegressor | None = None
    fast_hand_boxes: bool = False
    landmarks: bool = False
    """Where a network is None, MediaPipe's 3D landmarks (in the detections) stand in for it."""

    @property
    def body_source(self) -> str:
        """What predicts the bodies: `frankmocap_network`, `mediapipe_landmarks` or `mean_pose`."""
        return "frankmocap_network" if self.body is not None else ("mediapipe_landmarks" if self.landmarks
                                                                   else "mean_pose")

    @property
    def hand_source(self) -> str:
        """What predicts the hands: `frankmocap_network`, `mediapipe_landmarks` or `mean_hand`."""
        return "frankmocap_network" if self.hand is not None else ("mediapipe_landmarks" if self.landmarks
                                                                   else "mean_hand")

    @property
    def body_trained(self) -> bool:
        return self.body is not None

    @property
    def hand_trained(self) -> bool:
        return self.hand is not None

    def predict(self, frames: Sequence[tuple[Frame, Sequence[Detection]]]) -> list[list[PersonPrediction | None]]:
        """Every person of a chunk of frames: `frames` is `[(frame, detections), ...]`.

        Returns, per frame, per detection, its `PersonPrediction`, or None where the body crop was
        rejected (a box too small or outside the image, `preprocess.body_crop`).
        """
        images = [frame.image for frame, _ in frames]
        people = [(f, d, det) for f, (_, dets) in enumerate(frames) for d, det in enumerate(dets)]
        crops = [body_crop(images[f], det.body_box) for f, _, det in people]
        kept = [i for i, c in enumerate(crops) if c is not None]
        bodies = self._bodies([people[i][2] for i in kept], [crops[i] for i in kept])
        hand_jobs: list[_HandJob] = []
        predictions = {}
        for slot, i in enumerate(kept):
            f, _, det = people[i]
            info = crops[i][1]
            modules = [self._body_label(det)]
            boxes = list(det.hand_boxes)
            if self.body is not None and (self.fast_hand_boxes or any(b is None for b in boxes)):
                projected = np.asarray(_hand_joints_image(self.model, bodies[slot], info))
                for h in range(2):
                    if self.fast_hand_boxes or boxes[h] is None:
                        points = np.concatenate([projected[h], np.ones((21, 1))], axis=1)
                        boxes[h] = hand_box_from_points(points, images[f].shape)
                modules.append("fast_hand_boxes")
            for h, side in enumerate(HAND_ORDER):
                if boxes[h] is None:
                    continue
                crop = hand_crop(images[f], boxes[h], side) if self.hand is not None else None
                if self.hand is not None and crop is None:
                    boxes[h] = None
                    continue
                hand_jobs.append(_HandJob(slot, h, crop, self._hand_landmarks(det, side)))
            predictions[i] = (slot, info, tuple(boxes), modules)
        hands = {(job.slot, job.hand): (job, *result) for job, result in zip(hand_jobs, self._hands(hand_jobs))}
        out: list[list[PersonPrediction | None]] = [[None] * len(dets) for _, dets in frames]
        for i, (slot, info, boxes, modules) in predictions.items():
            f, d, _ = people[i]
            hand_pred = [mean_hand_prediction(), mean_hand_prediction()]
            hand_crops: list[CropInfo | None] = [None, None]
            present = np.zeros(2, bool)
            for h in range(2):
                if (slot, h) in hands:
                    job, hand_pred[h], label = hands[slot, h]
                    present[h], hand_crops[h] = True, None if job.crop is None else job.crop[1]
                    modules.append(label)
            outputs = module_outputs(bodies[slot], hand_pred[0], hand_pred[1], self.body is not None,
                                     tuple(hand_crops))
            out[f][d] = PersonPrediction(bodies[slot], hand_pred[0], hand_pred[1], present, info, boxes,
                                         tuple(modules), outputs)
        return out

    def _has_landmarks(self, det: Detection) -> bool:
        return (self.landmarks and det.world_landmarks is not None
                and np.isfinite(det.world_landmarks.pose).all())

    def _body_label(self, det: Detection) -> str:
        if self.body is not None:
            return "body_regressor"
        return "body_mediapipe_landmarks" if self._has_landmarks(det) else "body_mean_pose"

    def _bodies(self, detections: list[Detection], crops: list[tuple[np.ndarray, CropInfo]]) -> list[BodyPrediction]:
        if not crops:
            return []
        if self.body is None:
            out = [None] * len(detections)
            posed = [i for i, det in enumerate(detections) if self._has_landmarks(det)]
            for i, pred in zip(posed, landmark_body_prediction(self.model, [detections[i] for i in posed],
                                                               [crops[i][1] for i in posed])):
                out[i] = pred
            return [pred if pred is not None else mean_body_prediction(self.model, det.keypoints, det.keypoint_set, info)
                    for pred, det, (_, info) in zip(out, detections, crops)]
        rotmats, betas, camera = (np.asarray(a) for a in body_regressor(self.body, _padded([c for c, _ in crops])))
        return [BodyPrediction(rotmats[i], betas[i], camera[i]) for i in range(len(crops))]

    def _hand_landmarks(self, det: Detection, side: str) -> np.ndarray | None:
        """The (21, 3) hand world landmarks that stand in for the hand network, or None."""
        if not self.landmarks or self.hand is not None or det.world_landmarks is None:
            return None
        points = getattr(det.world_landmarks, f"{side}_hand")
        return points if points is not None and np.isfinite(points).all() else None

    def _hands(self, jobs: list[_HandJob]) -> list[tuple[HandPrediction, str]]:
        """Each job's hand prediction and its `modules` label: all hand crops of the chunk in one
        network batch, or all hand landmarks in one batched call, the rest the mean hand."""
        if self.hand is not None:
            if not jobs:
                return []
            vectors = np.asarray(hand_regressor(self.hand, _padded([job.crop[0] for job in jobs])))[: len(jobs)]
            return [(hand_prediction_from_vector(unflip_left_hand_output(vector) if job.hand == 0 else vector),
                     f"{HAND_ORDER[job.hand]}_hand_regressor") for job, vector in zip(jobs, vectors)]
        posed = [k for k, job in enumerate(jobs) if job.landmarks is not None]
        out = [(mean_hand_prediction(), f"{HAND_ORDER[job.hand]}_hand_mean") for job in jobs]
        landmark = landmark_hand_predictions(self.model, [jobs[k].landmarks for k in posed],
                                             [HAND_ORDER[jobs[k].hand] for k in posed])
        for k, prediction in zip(posed, landmark):
            out[k] = (prediction, f"{HAND_ORDER[jobs[k].hand]}_hand_mediapipe_landmarks")
        return out

