"""Synthetic body crops with complete annotations: the body fine-tuning's smoke data.

`SyntheticBodies(model, num_samples, seed)` is a sized, indexable collection of `training.body_losses.
BodySample`s. Sample `i` is a pure function of `(seed, i)` (`synthetic_body_sample`): its random numbers
come from `numpy.random.default_rng([seed, i])`, so any sample can be drawn alone, in any order, in any
process.

Each sample:

1. **pose**: a standing body with its arms anywhere from down to slightly raised, every joint drawn
   uniformly in a small range around that pose (`POSE_RANGES`, radians, per axis-angle component; the
   right side mirrors the left: y and z negated); hands at the model's mean pose; jaw, eyes, expression
   at rest. Global orientation `R_x(pi) R_y(yaw) R_x(pitch) R_z(roll)`: the half turn makes the model
   (y up, facing +z) upright in the camera frame (y down) and facing the camera, the yaw turns it by up to
   `max_yaw` either way, pitch and roll lean it by up to `MAX_LEAN`;
2. **shape**: 10 betas, Gaussian with `betas_std`, clipped to +-`MAX_ABS_BETA` (the embedded model's
   designed directions: height, girth, limb lengths, ...);
3. **crop**: the posed vertices' x-y bounding box in the camera frame (metres) sets SPIN's square body
   box (side `1.2 * max(w, h)`, centred, `preprocess.BODY_RESCALE`); the crop actually used is that box
   scaled by a random factor in `[1/(1+crop_jitter), 1+crop_jitter]` and shifted by up to `crop_jitter/2`
   of its side, as a detector's box would be. The body camera `[s, tx, ty]` of the centred box (for
   which `x_crop = (S/2)(s X + tx + 1)` images the camera-frame metres exactly) is carried to the jittered
   crop with `camera.body_camera_for_crop`;
4. **image**: the mesh imaged with that camera at `image_size` pixels
   (`camera.project_body_weak_perspective_3d`: crop pixels and depth) and drawn by `render.render_mesh`
   in a random colour over a random background (a colour gradient plus pixel noise), uint8 BGR.

Annotations: the BODY_25 keypoints' 3D positions (`body_losses.BODY_KEYPOINT_JOINT_IDS` of the posed
model, metres, camera frame), their 2D projections with the sample's camera (crop pixels; confidence 1
inside the crop, 0 outside), the 22 rotation matrices (SMPL-X joints 0-21, the root's the global
orientation), the 10 betas and the camera. Everything is exact: the loss of the true parameters is zero
up to float rounding.

Cost, measured on the shared 2-core CPU machine with the embedded model (11,301 vertices, 22,598 faces):
35-50 ms a sample at 64-224 px (the size matters little), about 60% of it `render_mesh`, the rest the
SMPL-X forward pass and the background; the first call also compiles the forward pass (~2 s). So a
batch of 64 takes ~3 s on one core: fine for a smoke run, or pre-render a set once.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ...body.body_model import SmplxModel, SmplxParams, smplx_forward
from ...body.hand_model import MIRROR_AXIS_ANGLE_SIGNS
from ...geometry.camera import CropInfo, body_camera_for_crop, project_body_weak_perspective_3d
from ...regressors.preprocess import BODY_RESCALE
from ...geometry.render import render_mesh
from ...geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from ...body.skeleton import JOINT_NAMES
from ..body_losses import BODY_KEYPOINT_JOINT_IDS, NUM_SUPERVISED_ROTATIONS, BodySample
from .readers import dataset_index

__all__ = ["MAX_ABS_BETA", "MAX_LEAN", "MAX_IMAGE_SIZE", "MIN_IMAGE_SIZE", "POSE_RANGES", "SyntheticBodies",
           "synthetic_body_sample"]

MIN_IMAGE_SIZE = 64
MAX_IMAGE_SIZE = 224
MAX_LEAN = 0.1
"""Largest pitch and roll of the global orientation, radians."""
MAX_ABS_BETA = 2.0

_Range = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
_SMALL = ((-0.1, 0.1),) * 3

POSE_RANGES: dict[str, _Range] = {
    "left_hip": ((-0.6, 0.2), (-0.15, 0.15), (-0.05, 0.25)),
    "left_knee": ((0.0, 0.9), (-0.05, 0.05), (-0.05, 0.05)),
    "spine1": ((-0.12, 0.12),) * 3,
    "left_ankle": ((-0.2, 0.2),) * 3,
    "spine2": ((-0.12, 0.12),) * 3,
    "spine3": ((-0.12, 0.12),) * 3,
    "left_foot": _SMALL,
    "neck": ((-0.15, 0.15),) * 3,
    "left_collar": _SMALL,
    "head": ((-0.2, 0.2),) * 3,
    "left_shoulder": ((-0.3, 0.3), (-0.5, 0.5), (-1.3, 0.3)),
    "left_elbow": ((-0.1, 0.1), (-1.6, 0.0), (-0.1, 0.1)),
    "left_wrist": ((-0.3, 0.3),) * 3,
}
"""Per body joint (left side and spine; the right side mirrors the left), the uniform range of each
axis-angle component in radians, around the T-pose: left shoulder z from -1.3 (arm down) to 0.3
(raised), elbow y from -1.6 (bent) to 0, hip x from -0.6 (thigh forward) to 0.2, knee x 0 to 0.9."""


def _mirror_name(name: str) -> str:
    return name.replace("left", "right") if name.startswith("left") else name


def _body_pose_ranges() -> tuple[np.ndarray, np.ndarray]:
    """(21, 3) low and high bounds of `body_pose` (SMPL-X joints 1-21)."""
    lo, hi = np.zeros((21, 3)), np.zeros((21, 3))
    for name, ranges in POSE_RANGES.items():
        r = np.asarray(ranges, np.float64)  # (3, 2)
        j = JOINT_NAMES.index(name) - 1
        lo[j], hi[j] = r[:, 0], r[:, 1]
        if name.startswith("left"):
            m = JOINT_NAMES.index(_mirror_name(name)) - 1
            a, b = MIRROR_AXIS_ANGLE_SIGNS * r[:, 0], MIRROR_AXIS_ANGLE_SIGNS * r[:, 1]
            lo[m], hi[m] = np.minimum(a, b), np.maximum(a, b)
    return lo, hi


_BODY_LO, _BODY_HI = _body_pose_ranges()
_axis_angles_to_matrices = jax.jit(jax.vmap(axis_angle_to_matrix))
_matrix_to_axis_angle = jax.jit(matrix_to_axis_angle)


def _rotation(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _background(rng: np.random.Generator, size: int) -> np.ndarray:
    """(size, size, 3) uint8: a random linear colour gradient plus Gaussian pixel noise (sigma 6)."""
    c0, c1 = rng.uniform(0.0, 255.0, 3), rng.uniform(0.0, 255.0, 3)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    ys, xs = np.mgrid[0:size, 0:size] / max(size - 1, 1)
    t = np.clip(0.5 + (math.cos(angle) * (xs - 0.5) + math.sin(angle) * (ys - 0.5)), 0.0, 1.0)[:, :, None]
    image = (1.0 - t) * c0[None, None, :] + t * c1[None, None, :] + rng.normal(0.0, 6.0, (size, size, 3))
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def synthetic_body_sample(
    model: SmplxModel, seed: int, index: int, image_size: int = MAX_IMAGE_SIZE, *,
    max_yaw: float = 0.7, betas_std: float = 0.7, crop_jitter: float = 0.1,
) -> BodySample:
    """Sample `index` of the synthetic body set `seed` (see the module docstring); a pure function.

    Args:
        model: the body model that poses and shapes the body.
        seed, index: non-negative integers; the sample depends on nothing else (and the options).
        image_size: side of the square crop, pixels, 64..224.
        max_yaw: largest turn of the body away from facing the camera, radians.
        betas_std: standard deviation of the betas.
        crop_jitter: relative scale and shift jitter of the crop around SPIN's box.

    Returns:
        `BodySample` (uint8 BGR crop of `image_size`; keypoints in its pixels; all annotations).
    """
    if not MIN_IMAGE_SIZE <= int(image_size) <= MAX_IMAGE_SIZE:
        raise ValueError(f"image_size must be in {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE}, got {image_size}")
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be non-negative, got {seed} and {index}")
    size = int(image_size)
    rng = np.random.default_rng([int(seed), int(index)])

    body_pose = rng.uniform(_BODY_LO, _BODY_HI)  # (21, 3) axis-angle
    yaw = rng.uniform(-max_yaw, max_yaw)
    pitch, roll = rng.uniform(-MAX_LEAN, MAX_LEAN, 2)
    root = _rotation(0, math.pi) @ _rotation(1, yaw) @ _rotation(0, pitch) @ _rotation(2, roll)
    betas = np.clip(rng.normal(0.0, betas_std, 10), -MAX_ABS_BETA, MAX_ABS_BETA)

    f32 = np.float32
    params = SmplxParams.zeros(model)._replace(
        global_orient=np.asarray(_matrix_to_axis_angle(np.asarray(root, f32)), f32),
        body_pose=np.asarray(body_pose, f32),
        betas=np.asarray(np.concatenate([betas, np.zeros(max(model.num_betas - 10, 0))])[: model.num_betas], f32))
    out = smplx_forward(model, params)
    vertices = np.asarray(out.vertices, np.float64)
    joints_3d = np.asarray(out.joints, np.float64)[np.asarray(BODY_KEYPOINT_JOINT_IDS)]

    # SPIN's square box around the body (camera-frame metres), then a detector-like jitter.
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    side = BODY_RESCALE * float(np.max(hi - lo))
    box_corner = 0.5 * (lo + hi) - 0.5 * side
    box = CropInfo(scale_ratio=np.asarray(size / side, f32), top_left=box_corner.astype(f32))
    box_camera = np.array([2.0 / side, *(-2.0 * box_corner / side - 1.0)], f32)
    jittered_side = side * math.exp(rng.uniform(-math.log1p(crop_jitter), math.log1p(crop_jitter)))
    centre = 0.5 * (lo + hi) + rng.uniform(-0.5 * crop_jitter, 0.5 * crop_jitter, 2) * side
    crop = CropInfo(scale_ratio=np.asarray(size / jittered_side, f32),
                    top_left=(centre - 0.5 * jittered_side).astype(f32))
    # float32 as stored, and the same values image the mesh and the keypoints below
    camera = np.asarray(body_camera_for_crop(box_camera, box, crop, crop_size=size), f32).astype(np.float64)

    vertices_crop = np.asarray(project_body_weak_perspective_3d(vertices, camera, size), np.float64)
    keypoints_2d = np.asarray(project_body_weak_perspective_3d(joints_3d, camera, size), np.float64)[:, :2]
    inside = np.all((keypoints_2d >= 0.0) & (keypoints_2d <= size), axis=1)

    background = _background(rng, size)
    color = rng.uniform(0.3, 0.95, 3)
    image = render_mesh(vertices_crop, np.asarray(model.faces), image=background, color=tuple(color))

    rotmats = np.concatenate([root[None], np.asarray(_axis_angles_to_matrices(params.body_pose), np.float64)])
    assert rotmats.shape == (NUM_SUPERVISED_ROTATIONS, 3, 3)
    return BodySample(
        image=image,
        keypoints_2d=keypoints_2d.astype(f32),
        keypoint_confidence=inside.astype(f32),
        joints_3d=joints_3d.astype(f32),
        body_pose=rotmats.astype(f32),
        betas=betas.astype(f32),
        camera=camera.astype(f32),  # exact: camera holds float32 values
        dataset=SyntheticBodies.name,
        sample_id=f"{seed}:{index}",
    )


class SyntheticBodies:
    """`num_samples` synthetic body crops of set `seed`: `bodies[i]` is `synthetic_body_sample(model, seed, i)`.

    Args:
        model: the body model.
        num_samples: how many samples the set has (indices 0..num_samples-1).
        seed: the set's seed.
        image_size: crop side, pixels, 64..224.
        max_yaw, betas_std, crop_jitter: see `synthetic_body_sample`.
    """

    name = "synthetic_bodies"

    def __init__(self, model: SmplxModel, num_samples: int, seed: int = 0, image_size: int = MAX_IMAGE_SIZE, *,
                 max_yaw: float = 0.7, betas_std: float = 0.7, crop_jitter: float = 0.1):
        if num_samples < 0:
            raise ValueError(f"num_samples must be non-negative, got {num_samples}")
        if not MIN_IMAGE_SIZE <= int(image_size) <= MAX_IMAGE_SIZE:
            raise ValueError(f"image_size must be in {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE}, got {image_size}")
        self.model = model
        self.num_samples = int(num_samples)
        self.seed = int(seed)
        self.image_size = int(image_size)
        self.options = {"max_yaw": max_yaw, "betas_std": betas_std, "crop_jitter": crop_jitter}

    def __len__(self) -> int:
        return self.num_samples

    def __getitem__(self, index: int) -> BodySample:
        index = dataset_index(index, self.num_samples, self.name)
        return synthetic_body_sample(self.model, self.seed, index, self.image_size, **self.options)
