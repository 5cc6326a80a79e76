"""The `make demo` input: a short synthetic clip of a person waving, with its known truth.

`waving_motion` builds the motion: the right upper arm out to the side and rolled so that the bent
elbow holds the forearm up, palm to the camera; the elbow swings the forearm side to side (a wave)
while the right fingers open and close; the left arm hangs relaxed; the body sways a little (yaw,
lateral bend, head). Everything is a smooth, deterministic function of time.

`write_demo_clip` renders it with the embedded body model (`render.render_mesh`) over a plain
background (a wall gradient, a floor, a soft shadow) and writes, in `out_dir`:

* `clip.mp4`: the frames (codec 'mp4v'), moved into place atomically;
* `keypoints/clip_{i:012d}_keypoints.json`: a simulated OpenPose detector, per frame: the true
  67 `OPENPOSE_BODY25_HANDS` keypoints projected to the image, plus Gaussian pixel noise, with one
  confidence for all (OpenPose's video naming, so `OpenPoseFolder` matches them to the frames);
* `truth.npz` (last, so its presence means a complete clip): the parameters and what they image
  to; see `DemoTruth` and `read_demo_truth`.

Frames: the parameters put the body in the camera frame of the body camera (x right, y down, the
camera looking along +z; `camera.py`): the global orientation is a half turn about x (the model's
y up to the image's y down, its front towards the camera) composed with the sway's yaw, as in
`integration/synthetic_clip.py`. The per-frame body camera `[s, tx, ty]` refers to one fixed
`CropInfo` for the whole clip, chosen so that the person spans `PERSON_HEIGHT_FRACTION` of the image
height (raised hand to feet, over all frames), centred. Pixels are original-image pixels.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from ..body import skeleton
from ..files.atomic_files import atomic_write
from ..body.body_model import SmplxModel, SmplxParams, load_smplx, smplx_forward
from ..geometry.camera import CropInfo, body_camera_to_image, project_body_weak_perspective_3d
from ..integration.keypoints import OPENPOSE_BODY25_HANDS
from ..geometry.render import render_mesh
from .openpose import write_openpose_frame
from .overlay import FrameWriter

__all__ = ["DEMO_FPS", "DETECTION_CONFIDENCE", "PERSON_COLOR", "PERSON_HEIGHT_FRACTION", "VIDEO_NAME", "DemoClip", "DemoTruth",
           "demo_background", "keypoint_file_name", "keypoint_file_name_pattern", "read_demo_truth",
           "waving_motion", "write_demo_clip"]

DEMO_FPS = 24.0
"""Frame rate of the demo clip, frames per second."""

PERSON_HEIGHT_FRACTION = 0.8
"""Share of the image height the person spans, top of the raised hand to the soles (all frames);
standing (head to soles) is about 0.73 of the image."""

DETECTION_CONFIDENCE = 0.9
"""Confidence the simulated detector gives every keypoint."""

PERSON_COLOR = (0.55, 0.65, 0.85)
"""(B, G, R) in 0..1 of the rendered person: a skin tone (MediaPipe's hand model finds hands of this
colour on our renders, not of the renderer's default blue, which the overlays use)."""

VIDEO_NAME = "clip.mp4"
KEYPOINTS_DIR = "keypoints"
TRUTH_NAME = "truth.npz"

_J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
_BETAS = (0.8, -0.5, 0.4, 0.3, -0.3, 0.2, -0.2, 0.1, 0.15, -0.1)
"""The clip's body shape (the first `num_betas` are used, zeros after)."""
_CAMERA_SCALE = 0.85
_WAVE_HZ, _GRIP_HZ, _SWAY_HZ = 1.25, 0.6, 0.35
_FINGER_OPEN, _FINGER_CLOSED = -0.05, 1.25
"""Flexion (radians about the finger joints' z axes, full pose: mean hand included) of the right
index-to-pinky joints when open and closed; within `integration.objective.JOINT_LIMITS`."""
_LEFT_CURL = 0.35


class DemoTruth(NamedTuple):
    """What the clip shows (T frames; numpy arrays, float64 unless noted)."""

    params: SmplxParams
    """Each field with a leading T axis; hand poses are offsets from the model's mean hand."""
    camera: np.ndarray
    """(T, 3) body camera `[s, tx, ty]` of `crop`."""
    crop: CropInfo
    """The fixed body crop: `scale_ratio` (), `top_left` (2,) image pixels."""
    joints_image: np.ndarray
    """(T, 55, 2) the SMPL-X skeleton joints, image pixels."""
    keypoints_image: np.ndarray
    """(T, 67, 2) the true `OPENPOSE_BODY25_HANDS` keypoints, image pixels (before detector noise)."""
    silhouettes: np.ndarray
    """(T, H, W) bool, the pixels the person covers."""
    fps: float
    image_size: tuple[int, int]
    """(H, W) pixels."""


class DemoClip(NamedTuple):
    """The files `write_demo_clip` wrote and what is in them."""

    video: Path
    keypoints_dir: Path
    keypoint_files: tuple[Path, ...]
    """One OpenPose JSON file per frame, in frame order."""
    truth_path: Path
    truth: DemoTruth
    detections: np.ndarray
    """(T, 67, 3) the simulated detector's `(x, y, confidence)`, image pixels, as written."""


def keypoint_file_name(frame: int, stem: str = Path(VIDEO_NAME).stem) -> str:
    """OpenPose's name for a video frame's keypoint file: `{stem}_{frame:012d}_keypoints.json`."""
    return f"{stem}_{frame:012d}_keypoints.json"


def keypoint_file_name_pattern(stem: str = Path(VIDEO_NAME).stem) -> str:
    """A glob pattern matching `keypoint_file_name(frame, stem)` for every frame."""
    return f"{stem}_{'[0-9]' * 12}_keypoints.json"


def waving_motion(
    model: SmplxModel, num_frames: int, fps: float = DEMO_FPS, dtype=jnp.float32
) -> tuple[SmplxParams, jax.Array]:
    """The waving motion (module docstring): per-frame SMPL-X parameters and body cameras.

    Args:
      model: the body model (its mean hand is subtracted so the fingers reach the intended poses,
        and it sizes `betas` and `expression`).
      num_frames: T.
      fps: frames per second (the motion is a function of time in seconds).
      dtype: floating dtype of the outputs.
    Returns:
      params: `SmplxParams`, every field with a leading T axis; the global orientation turns the
        model into the camera frame (y down, front towards the camera).
      cameras: (T, 3) body camera `[s, tx, ty]` (a small side-to-side drift of the body).
    """
    t = np.arange(num_frames) / float(fps)
    wave = np.sin(2 * np.pi * _WAVE_HZ * t)
    grip = 0.5 - 0.5 * np.cos(2 * np.pi * _GRIP_HZ * t)  # 0 open .. 1 closed, open at t = 0
    sway = np.sin(2 * np.pi * _SWAY_HZ * t)

    flip = Rotation.from_rotvec([np.pi, 0.0, 0.0])  # model y up -> image y down, front to the camera
    global_orient = (flip * Rotation.from_euler("y", 0.12 * sway[:, None])).as_rotvec()

    pose = np.zeros((num_frames, skeleton.NUM_JOINTS, 3))

    def set_joint(name: str, x=0.0, y=0.0, z=0.0) -> None:
        """Joint `name`'s rotation vector in every frame (each component a number or (T,) array)."""
        pose[:, _J[name]] = np.stack(np.broadcast_arrays(x, y, z, t)[:3], axis=-1)

    # Right arm: roll the upper arm a quarter turn about its own axis (-x) so that elbow flexion
    # lifts the forearm up in the frontal plane, raise it a little; the elbow swings the forearm.
    raise_roll = Rotation.from_euler("z", (-0.2 - 0.08 * wave)[:, None]) * Rotation.from_rotvec([-np.pi / 2, 0.0, 0.0])
    pose[:, _J["right_shoulder"]] = raise_roll.as_rotvec()
    set_joint("right_elbow", y=1.45 + 0.6 * wave)
    set_joint("right_wrist", z=0.15 * wave)
    set_joint("left_shoulder", y=0.05 * sway, z=-1.2 + 0.04 * sway)
    set_joint("left_elbow", y=-0.25 + 0.05 * sway)
    set_joint("spine1", z=0.04 * sway)
    set_joint("spine2", y=0.05 * sway, z=0.02 * sway)
    set_joint("neck", x=0.05, y=-0.05 * sway)
    set_joint("head", x=0.03 * np.sin(2 * np.pi * _GRIP_HZ * t), y=0.08 * sway, z=-0.04 * sway)
    for side, sign in (("left", -1.0), ("right", 1.0)):
        set_joint(f"{side}_hip", z=-sign * 0.05)
        set_joint(f"{side}_knee", x=0.06)
        set_joint(f"{side}_ankle", x=-0.04)

    # Fingers (full pose, mean hand included): the right hand opens and closes (thumb folding
    # across the palm), the left rests half curled.
    flex = _FINGER_OPEN + (_FINGER_CLOSED - _FINGER_OPEN) * grip
    for finger in ("index", "middle", "ring", "pinky"):
        for k in (1, 2, 3):
            set_joint(f"right_{finger}{k}", z=flex)
            set_joint(f"left_{finger}{k}", z=-_LEFT_CURL)
    for side, amount in (("right", grip), ("left", _LEFT_CURL)):
        mirror = 1.0 if side == "right" else -1.0  # left: the mirror image, (x, -y, -z)
        set_joint(f"{side}_thumb1", x=0.8 * amount, y=-0.2 * mirror * amount)
        set_joint(f"{side}_thumb2", x=0.5 * amount)
        set_joint(f"{side}_thumb3", x=0.6 * amount)

    hand_rows = np.asarray(skeleton.LEFT_HAND_JOINTS), np.asarray(skeleton.RIGHT_HAND_JOINTS)
    left_hand = pose[:, hand_rows[0]] - np.asarray(model.left_hand_mean, np.float64)[None]
    right_hand = pose[:, hand_rows[1]] - np.asarray(model.right_hand_mean, np.float64)[None]
    betas = np.zeros(model.num_betas)
    betas[:min(len(_BETAS), model.num_betas)] = _BETAS[:model.num_betas]

    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    frames = lambda a: cast(np.broadcast_to(a, (num_frames, *np.shape(a))))  # noqa: E731
    params = SmplxParams(
        global_orient=cast(global_orient),
        body_pose=cast(pose[:, 1:1 + skeleton.NUM_BODY_JOINTS]),
        jaw_pose=frames(np.zeros(3)),
        leye_pose=frames(np.zeros(3)),
        reye_pose=frames(np.zeros(3)),
        left_hand_pose=cast(left_hand),
        right_hand_pose=cast(right_hand),
        betas=frames(betas),
        expression=frames(np.zeros(model.num_expression)),
    )
    cameras = cast(np.stack([np.full_like(t, _CAMERA_SCALE), 0.02 * sway, 0.005 * wave], axis=1))
    return params, cameras


@jax.jit
def _posed_frames(model: SmplxModel, params: SmplxParams) -> tuple[jax.Array, jax.Array]:
    """(T, V, 3) vertices and (T, 76, 3) skeleton and vertex joints, metres, camera frame."""
    out = jax.vmap(smplx_forward, in_axes=(None, 0))(model, params)
    return out.vertices, out.joints[:, :skeleton.NUM_JOINTS + len(skeleton.VERTEX_JOINT_IDS)]


def _to_image(points: np.ndarray, cameras: np.ndarray, crop: CropInfo) -> np.ndarray:
    """(T, N, 3) camera-frame points (metres) to image pixels and depth (`body_camera_to_image`)."""
    crop = CropInfo(jnp.asarray(crop.scale_ratio), jnp.asarray(crop.top_left))
    return np.asarray(_frames_to_image(jnp.asarray(points), jnp.asarray(cameras), crop), np.float64)


_frames_to_image = jax.jit(jax.vmap(body_camera_to_image, in_axes=(0, 0, None)))


def _fit_crop(vertices: np.ndarray, cameras: np.ndarray, size: tuple[int, int]) -> CropInfo:
    """The fixed crop that centres the clip's vertices (T, V, 3) in the image and makes their
    bounding box over all frames `PERSON_HEIGHT_FRACTION` of the image height (`size` = (H, W))."""
    crop_px = np.asarray(jax.vmap(project_body_weak_perspective_3d)(jnp.asarray(vertices), jnp.asarray(cameras)))
    lo, hi = crop_px[..., :2].min(axis=(0, 1)), crop_px[..., :2].max(axis=(0, 1))
    ratio = (hi[1] - lo[1]) / (PERSON_HEIGHT_FRACTION * size[0])  # crop pixels per image pixel
    top_left = np.array([size[1], size[0]]) / 2.0 - (lo + hi) / (2.0 * ratio)
    return CropInfo(scale_ratio=np.float64(ratio), top_left=top_left)


def demo_background(size: tuple[int, int], floor_y: float, feet_x: float) -> np.ndarray:
    """A plain scene: a wall with a soft vertical gradient, a floor from `floor_y` down (its own
    gradient) and a soft shadow ellipse centred at (`feet_x`, `floor_y` + 4% of H).

    Args:
      size: (H, W) pixels.
      floor_y: image row (pixels) of the wall / floor boundary.
      feet_x: image column (pixels) of the shadow's centre.
    Returns:
      (H, W, 3) uint8 BGR.
    """
    height, width = size
    rows = np.arange(height, dtype=np.float64)[:, None, None]
    wall_top, wall_bottom = np.array([205.0, 196.0, 186.0]), np.array([232.0, 228.0, 222.0])
    floor_near, floor_far = np.array([120.0, 140.0, 158.0]), np.array([160.0, 178.0, 192.0])
    wall = wall_top + (wall_bottom - wall_top) * (rows / max(floor_y, 1.0))
    floor = floor_far + (floor_near - floor_far) * ((rows - floor_y) / max(height - floor_y, 1.0))
    image = np.where(rows < floor_y, wall, floor) * np.ones((1, width, 1))
    shadow = np.zeros(size, np.float32)
    centre = (int(round(feet_x)), int(round(floor_y + 0.04 * height)))
    cv2.ellipse(shadow, centre, (int(0.12 * width), int(0.025 * height)), 0.0, 0.0, 360.0, 1.0, -1)
    shadow = cv2.GaussianBlur(shadow, (0, 0), 0.01 * height + 1.0)
    image *= 1.0 - 0.35 * shadow[:, :, None]
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def write_demo_clip(
    out_dir: str | os.PathLike,
    model: SmplxModel | None = None,
    num_frames: int = 48,
    size: tuple[int, int] = (480, 640),
    fps: float = DEMO_FPS,
    noise_px: float = 2.0,
    seed: int = 0,
) -> DemoClip:
    """Renders `waving_motion` and writes the clip, its keypoint files and its truth (module docstring).

    Args:
      out_dir: output folder (created); existing files of the same names are replaced.
      model: the body model; None uses the embedded synthetic model.
      num_frames: T >= 1.
      size: (H, W) of the frames, pixels.
      fps: frame rate, frames per second.
      noise_px: standard deviation of the detector's Gaussian noise per coordinate, image pixels.
      seed: seed of the noise.
    Returns:
      `DemoClip`: the paths written, the truth and the detections.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be at least 1, got {num_frames}")
    height, width = size
    out = Path(out_dir)
    keypoints_dir = out / KEYPOINTS_DIR
    keypoints_dir.mkdir(parents=True, exist_ok=True)
    truth_path = out / TRUTH_NAME
    truth_path.unlink(missing_ok=True)  # written last again: present only beside a complete clip
    model = load_smplx(None) if model is None else model
    params, cameras = waving_motion(model, num_frames, fps)
    vertices, joints = (np.asarray(a, np.float64) for a in _posed_frames(model, params))
    cameras = np.asarray(cameras, np.float64)
    crop = _fit_crop(vertices, cameras, size)
    vertices_image = _to_image(vertices, cameras, crop)
    joints_image = _to_image(joints, cameras, crop)[..., :2]
    keypoints_image = joints_image[:, OPENPOSE_BODY25_HANDS.model_joint_ids]

    floor_y = float(vertices_image[..., 1].max()) - 0.06 * height
    background = demo_background(size, floor_y, float(np.median(vertices_image[:, :, 0])))
    faces = np.asarray(model.faces)
    silhouettes = np.zeros((num_frames, height, width), bool)
    video = out / VIDEO_NAME
    with FrameWriter(video, fps, kind="mp4") as writer:
        for i in range(num_frames):
            frame, silhouettes[i] = render_mesh(vertices_image[i], faces, image=background, color=PERSON_COLOR,
                                                return_mask=True)
            writer.write(frame)

    rng = np.random.default_rng(seed)
    noisy = keypoints_image + rng.normal(0.0, noise_px, keypoints_image.shape)
    detections = np.concatenate([noisy, np.full((*noisy.shape[:2], 1), DETECTION_CONFIDENCE)], axis=-1)
    keypoint_files = tuple(keypoints_dir / keypoint_file_name(i, video.stem) for i in range(num_frames))
    for path, people in zip(keypoint_files, detections):
        write_openpose_frame(path, [people])
    for stale in set(keypoints_dir.glob(keypoint_file_name_pattern(video.stem))) - set(keypoint_files):
        stale.unlink()  # frames of an earlier, longer clip

    truth = DemoTruth(
        params=SmplxParams(*(np.asarray(f, np.float64) for f in params)),
        camera=cameras, crop=crop, joints_image=joints_image[:, :skeleton.NUM_JOINTS],
        keypoints_image=keypoints_image, silhouettes=silhouettes, fps=float(fps), image_size=(height, width))
    _write_truth(truth_path, truth)
    return DemoClip(video, keypoints_dir, keypoint_files, truth_path, truth, detections)


def _write_truth(path: Path, truth: DemoTruth) -> None:
    """`truth` as a compressed `.npz`, atomically (the silhouettes bit-packed along the rows)."""
    arrays = {name: value for name, value in zip(SmplxParams._fields, truth.params)}
    arrays.update(
        camera=truth.camera, crop_scale_ratio=np.asarray(truth.crop.scale_ratio),
        crop_top_left=np.asarray(truth.crop.top_left), joints_image=truth.joints_image,
        keypoints_image=truth.keypoints_image, silhouettes_packed=np.packbits(truth.silhouettes, axis=-1),
        fps=np.float64(truth.fps), image_size=np.asarray(truth.image_size, np.int64))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(buffer.getvalue()))


def read_demo_truth(path: str | os.PathLike) -> DemoTruth:
    """The `DemoTruth` of a `truth.npz` written by `write_demo_clip`."""
    with np.load(path) as data:
        size = tuple(int(v) for v in data["image_size"])
        return DemoTruth(
            params=SmplxParams(*(data[name] for name in SmplxParams._fields)),
            camera=data["camera"],
            crop=CropInfo(scale_ratio=data["crop_scale_ratio"][()], top_left=data["crop_top_left"]),
            joints_image=data["joints_image"],
            keypoints_image=data["keypoints_image"],
            silhouettes=np.unpackbits(data["silhouettes_packed"], axis=-1, count=size[1]).astype(bool),
            fps=float(data["fps"]),
            image_size=size,
        )
