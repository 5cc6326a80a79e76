"""The crop camera and the renderer of a synthetic hand scene (numpy, `render.rasterize`)."""

from __future__ import annotations

from typing import NamedTuple

import cv2
import jax.numpy as jnp
import numpy as np

from ....body.body_model import SmplxModel
from ....geometry.render import rasterize
from ...samples import NUM_HAND_KEYPOINTS, HandSample

from .config import DATASET_NAME, SyntheticHandConfig
from .rig import HandRig, arm_pose_params, pose_rig, unit_vectors
from .scene import HandScene

_MIN_DEPTH_M = 0.01  # vertices closer to the camera plane than this are dropped from rendering


# ----------------------------------------------------------------------------------------------
# Camera, crop and rendering


def project_points(points: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """Pinhole projection `(K @ X)[:2] / Z`.

    Args:
      points: (N, 3) camera frame (x right, y down, z forward), Z > 0.
      camera_matrix: (3, 3) intrinsics K, pixels.
    Returns:
      (N, 2) float64 pixels, origin at the top-left corner of the top-left pixel.
    """
    homogeneous = np.asarray(points, np.float64) @ np.asarray(camera_matrix, np.float64).T
    return homogeneous[:, :2] / homogeneous[:, 2:]


def crop_camera_matrix(keypoints_3d: np.ndarray, image_size: int, margin: float,
                       jitter: np.ndarray = np.zeros(3)) -> np.ndarray:
    """Intrinsics of the detector-style square crop around projected keypoints, resized to `image_size`.

    In normalised image coordinates `(X/Z, Y/Z)` (a unit-focal camera; the original image's focal
    length and resolution drop out of the crop): the keypoints' box, squared about its centre to its
    long side `L`, enlarged by `margin * L` on each side (FrankMocap: side `(1 + 2 margin) L`), then
    the centre shifted by `jitter[:2]` times the side and the side scaled by `exp(jitter[2])`.

    Args:
      keypoints_3d: (N, 3) camera frame, Z > 0.
      image_size: output side, pixels.
      margin: the crop margin (`preprocess.HAND_MARGIN`).
      jitter: (3,) `(dx, dy, log_scale)`.
    Returns:
      (3, 3) float64 `K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`, `f = image_size / side`.
    """
    normalised = keypoints_3d[:, :2] / keypoints_3d[:, 2:]
    lo, hi = normalised.min(axis=0), normalised.max(axis=0)
    side = max(float((hi - lo).max()), 1e-9) * (1.0 + 2.0 * margin) * np.exp(jitter[2])
    centre = (lo + hi) / 2.0 + jitter[:2] * side
    focal = image_size / side
    corner = centre - side / 2.0
    return np.array([[focal, 0.0, -focal * corner[0]], [0.0, focal, -focal * corner[1]], [0.0, 0.0, 1.0]])


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (zero for vertices without faces)."""
    corners = vertices[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    summed = np.stack([np.bincount(faces.ravel(), np.repeat(face_normals[:, c], 3), minlength=len(vertices))
                       for c in range(3)], axis=1)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    return np.divide(summed, length, out=np.zeros_like(summed), where=length > 1e-20)


def render_hand(
    vertices: np.ndarray,
    faces: np.ndarray,
    camera_matrix: np.ndarray,
    image_size: int,
    *,
    skin_bgr: np.ndarray,
    light_dir: np.ndarray,
    ambient: float,
    background: np.ndarray,
    noise: np.ndarray | None = None,
    supersample: int = 1,
    cull_back_faces: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render a camera-frame mesh through a pinhole camera over a background.

    Args:
      vertices: (V, 3) camera frame, metres (x right, y down, z forward).
      faces: (F, 3) int vertex indices.
      camera_matrix: (3, 3) K of the output image, pixels.
      image_size: output side S, pixels.
      skin_bgr: (3,) surface colour (B, G, R) in 0..1.
      light_dir: (3,) direction towards the light, camera frame.
      ambient: ambient share; intensity = ambient + (1 - ambient) max(n . l, 0), n turned to the viewer.
      background: (S, S, 3) uint8 BGR.
      noise: optional (S, S, 3) float intensity noise added last.
      supersample: render at `supersample * S` and average `supersample^2` sub-pixels.
      cull_back_faces: skip the faces turned away from the camera (about half the rasterising
        work); needs outward winding (SMPL-X's and the embedded model's) and changes only what an
        open cut lets one see (the inside of the surface).
    Returns:
      image: (S, S, 3) uint8 BGR.
      coverage: (S, S) float32 in 0..1, the fraction of each pixel the mesh covers.
      surface_depth: (s S, s S) float64 camera-frame Z (metres) of the nearest surface at each
        sub-pixel centre, +inf where uncovered (s = supersample).
    """
    scale = int(supersample)
    size = image_size * scale
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.all(np.isfinite(vertices)):
        raise ValueError(f"vertices must be finite with shape (V, 3), got shape {vertices.shape}")
    if np.shape(camera_matrix) != (3, 3) or not np.all(np.isfinite(camera_matrix)):
        raise ValueError(f"camera_matrix must be a finite (3, 3) array, got shape {np.shape(camera_matrix)}")
    if background.shape != (image_size, image_size, 3) or background.dtype != np.uint8:
        raise ValueError(f"background must be ({image_size}, {image_size}, 3) uint8, "
                         f"got {background.shape} {background.dtype}")
    if noise is not None and noise.shape != background.shape:
        raise ValueError(f"noise must have the background's shape {background.shape}, got {noise.shape}")
    render_k = np.diag([float(scale), float(scale), 1.0]) @ np.asarray(camera_matrix, np.float64)
    depth = vertices[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        screen = np.concatenate([project_points(vertices, render_k), -1.0 / depth[:, None]], axis=1)
    screen[~(depth > _MIN_DEPTH_M)] = np.nan  # rasterize draws nothing that touches these
    drawn = faces
    if cull_back_faces:  # keep the faces whose outward normal n has n . (camera - corner) > 0
        corners = vertices[faces]
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        drawn = faces[np.einsum("fc,fc->f", normals, corners[:, 0]) < 0.0]
    face_id, inverse_depth = rasterize(screen, drawn, (size, size))
    covered = np.flatnonzero(face_id.ravel() >= 0)
    colour = np.zeros((size * size, 3))
    if len(covered):
        rows, cols = np.divmod(covered, size)
        hit = drawn[face_id.ravel()[covered]]  # (P, 3)
        pixel = np.stack([cols + 0.5, rows + 0.5], axis=1)
        corner = screen[hit][..., :2]  # (P, 3, 2)
        e1, e2, rel = corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0], pixel - corner[:, 0]
        area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        w1 = (rel[:, 0] * e2[:, 1] - rel[:, 1] * e2[:, 0]) / area
        w2 = (e1[:, 0] * rel[:, 1] - e1[:, 1] * rel[:, 0]) / area
        weights = np.stack([1.0 - w1 - w2, w1, w2], axis=1) / depth[hit]  # perspective-correct
        weights /= weights.sum(axis=1, keepdims=True)
        normal = np.einsum("pk,pkc->pc", weights, _vertex_normals(vertices, faces)[hit])
        ray = np.concatenate([pixel, np.ones((len(pixel), 1))], axis=1) @ np.linalg.inv(render_k).T
        normal *= np.where(np.einsum("pc,pc->p", normal, ray) > 0.0, -1.0, 1.0)[:, None]
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
        light = unit_vectors(np.asarray(light_dir, np.float64))
        intensity = ambient + (1.0 - ambient) * np.maximum(normal @ light, 0.0)
        colour[covered] = 255.0 * intensity[:, None] * np.asarray(skin_bgr, np.float64)[None, :]
    mask = (face_id >= 0).astype(np.float32)
    colour = colour.reshape(size, size, 3).astype(np.float32)
    if scale > 1:
        colour = cv2.resize(colour, (image_size, image_size), interpolation=cv2.INTER_AREA)
        coverage = cv2.resize(mask, (image_size, image_size), interpolation=cv2.INTER_AREA)
    else:
        coverage = mask
    image = colour + (1.0 - coverage[..., None]) * background.astype(np.float32)
    if noise is not None:
        image = image + noise
    with np.errstate(divide="ignore"):
        surface_depth = -1.0 / inverse_depth
    surface_depth[face_id < 0] = np.inf
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), coverage, surface_depth


class SyntheticHandRender(NamedTuple):
    """One rendered sample with the renderer's by-products (for tests and debugging)."""

    sample: HandSample
    scene: HandScene
    coverage: np.ndarray
    """(S, S) float32 fraction of each output pixel covered by the hand."""
    surface_depth: np.ndarray
    """(s S, s S) float64 camera-frame Z of the nearest hand surface per sub-pixel, +inf elsewhere."""
    occluded: np.ndarray
    """(21,) bool: a part of the hand lies in front of the keypoint (see the module docstring)."""


def render_hand_scene(
    model: SmplxModel,
    rig: HandRig,
    scene: HandScene,
    image_size: int,
    config: SyntheticHandConfig,
    sample_id: str = "",
) -> SyntheticHandRender:
    """Pose, place, crop and render one scene (`rig.hand.side` must be `scene.side`).

    The body is posed by `arm_pose_params` (the hand as `hand_model.hand_forward` poses it, the arm
    following); the keypoints are its 21 hand joints, moved so that their centroid is at
    `scene.centroid`: camera frame = hand model frame + a translation.

    Args:
      model: the body model.
      rig: the scene side's `HandRig`.
      scene: the drawn scene.
      image_size: output side S, pixels.
      config: the ranges (crop margin, supersampling, visibility).
      sample_id: the id written into the sample.
    """
    side = rig.hand.side
    if side != scene.side:
        raise ValueError(f"the scene is of a {scene.side} hand, the rig of a {side} hand")
    mean = np.asarray(model.right_hand_mean if side == "right" else model.left_hand_mean, np.float32)
    params = arm_pose_params(model, side, np.asarray(scene.hand_pose, np.float32) - mean, scene.global_orient,
                             scene.wrist_bend, scene.betas)
    vertices, joints = pose_rig(model, rig._replace(vertex_ids=None, faces=None, joint_radii=None), params,
                                 jnp.asarray(rig.hand.origin_joint, jnp.int32))
    joints = np.asarray(joints, np.float64)
    translation = scene.centroid - joints.mean(axis=0)
    keypoints_3d = joints + translation
    vertices = np.asarray(vertices, np.float64) + translation
    camera_matrix = crop_camera_matrix(keypoints_3d, image_size, config.crop_margin, scene.crop_jitter)
    keypoints_2d = project_points(keypoints_3d, camera_matrix)
    image, coverage, surface_depth = render_hand(
        vertices, rig.faces, camera_matrix, image_size, skin_bgr=scene.skin_bgr,
        light_dir=scene.light_dir, ambient=scene.ambient, background=scene.background, noise=scene.noise,
        supersample=config.supersample, cull_back_faces=config.cull_back_faces)
    inside = np.all((keypoints_2d >= 0.0) & (keypoints_2d < image_size), axis=1) & (keypoints_3d[:, 2] > 0.0)
    occluded = np.zeros(NUM_HAND_KEYPOINTS, bool)
    sub = np.clip(np.floor(keypoints_2d[inside] * config.supersample).astype(np.int64), 0,
                  image_size * config.supersample - 1)
    in_front = surface_depth[sub[:, 1], sub[:, 0]]
    ray_length = np.linalg.norm(keypoints_3d[inside], axis=1) / keypoints_3d[inside, 2]
    gap = (keypoints_3d[inside, 2] - in_front) * ray_length  # metres along the ray; -inf if uncovered
    occluded[inside] = gap > config.occlusion_radius_scale * rig.joint_radii[inside] + config.occlusion_slack_m
    visible = inside & ~occluded if config.visibility == "unoccluded" else inside
    sample = HandSample(
        image=image, keypoints_2d=keypoints_2d.astype(np.float32), visible=visible, side=scene.side,
        keypoints_3d=keypoints_3d.astype(np.float32), hand_pose=np.asarray(scene.hand_pose, np.float32),
        global_orient=np.asarray(scene.global_orient, np.float32), camera_matrix=camera_matrix.astype(np.float32),
        dataset=DATASET_NAME, sample_id=sample_id)
    return SyntheticHandRender(sample=sample, scene=scene, coverage=coverage, surface_depth=surface_depth,
                               occluded=occluded)


