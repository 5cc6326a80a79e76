"""Drawing one synthetic hand scene: finger pose, orientation, shape, light, skin, background."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ....body.hand_model import MIRROR_AXIS_ANGLE_SIGNS

from .config import SyntheticHandConfig
from .rig import RestHandAxes, unit_vectors

# SMPL-X hand-pose order of the fingers: index, middle, pinky, ring (3 joints each), then thumb.
_THUMB = slice(12, 15)
_SPREAD_SIGN = (1.0, 0.0, -1.0, -1.0)  # index towards the thumb, ring and pinky away; middle either way
_MAX_ORIENTATION_DRAWS = 100  # redraws of orientation and wrist bend before keeping the last one

# Child streams of a sample's generator, one per drawing step (fixed order: never reorder).
_STREAMS = ("side", "pose", "betas", "orientation", "placement", "crop", "appearance", "background", "wrist")


# ----------------------------------------------------------------------------------------------
# Drawing a scene (numpy, one generator stream per step)


class HandScene(NamedTuple):
    """Everything drawn for one sample (numpy). Camera frame: x right, y down, z forward, metres."""

    side: str
    """"right" or "left"."""
    hand_pose: np.ndarray
    """(15, 3) float32 absolute finger axis-angles (flat-hand convention), SMPL-X hand order."""
    global_orient: np.ndarray
    """(3,) float32 wrist rotation `phi_h` (hand model frame = camera frame)."""
    betas: np.ndarray
    """(num_betas,) float32 shape coefficients."""
    centroid: np.ndarray
    """(3,) float64 camera-frame position of the 21 keypoints' centroid, metres."""
    crop_jitter: np.ndarray
    """(3,) float64 `(dx, dy, log_scale)`: crop-centre shift (fractions of the crop side), log size factor."""
    skin_bgr: np.ndarray
    """(3,) float64 skin colour, (B, G, R) in 0..1."""
    ambient: float
    """Ambient share of the intensity."""
    light_dir: np.ndarray
    """(3,) float64 unit direction towards the light, camera frame."""
    background: np.ndarray
    """(S, S, 3) uint8 BGR background of the output image."""
    noise: np.ndarray
    """(S, S, 3) float32 sensor noise added to the output image, intensity levels."""
    wrist_bend: np.ndarray
    """(3,) float32 local wrist rotation between forearm and hand (only the rendered arm sees it)."""


def _noisy_curl(rng: np.random.Generator, curl: float, noise: float) -> float:
    """`curl + N(0, noise)`, clipped to 0..1."""
    return float(np.clip(curl + noise * rng.standard_normal(), 0.0, 1.0))


def sample_finger_pose(rng: np.random.Generator, frames: np.ndarray, config: SyntheticHandConfig) -> np.ndarray:
    """A random absolute right-hand finger pose (see the module docstring and `SyntheticHandConfig`).

    Args:
      rng: the pose stream.
      frames: (15, 3, 3) `finger_joint_frames` of the right hand.
      config: the ranges.
    Returns:
      (15, 3) float64 absolute axis-angles, radians, SMPL-X right-hand order.
    """
    def lerp(range_deg, curl):
        return np.radians(range_deg[0] + curl * (range_deg[1] - range_deg[0]))

    closure = rng.random()
    spread = rng.uniform(*config.spread_range)
    angles = np.zeros((15, 3))  # (flexion, abduction, twist) per joint
    joint_ranges = (config.finger_mcp_flexion_deg, config.finger_pip_flexion_deg, config.finger_dip_flexion_deg)
    for finger in range(4):
        curl = config.closure_coupling * closure + (1.0 - config.closure_coupling) * rng.random()
        for joint in range(3):
            joint_curl = _noisy_curl(rng, curl, config.closure_noise)
            angles[3 * finger + joint, 0] = lerp(joint_ranges[joint], joint_curl)
        sign = _SPREAD_SIGN[finger]
        signed_spread = sign * spread if sign != 0.0 else rng.uniform(-1.0, 1.0)
        damping = 1.0 - config.spread_flexion_damping * curl
        angles[3 * finger, 1] = np.radians(config.finger_spread_deg[finger]) * signed_spread * damping
    thumb_curl = config.closure_coupling * closure + (1.0 - config.closure_coupling) * rng.random()
    thumb = np.zeros((3, 3))
    thumb[0, 0] = lerp(config.thumb_cmc_flexion_deg, _noisy_curl(rng, thumb_curl, config.closure_noise))
    thumb[0, 1] = np.radians(rng.uniform(*config.thumb_cmc_palmar_deg))
    thumb[0, 2] = np.radians(rng.uniform(*config.thumb_cmc_twist_deg))
    thumb[1, 0] = lerp(config.thumb_mcp_flexion_deg, _noisy_curl(rng, thumb_curl, config.closure_noise))
    thumb[2, 0] = lerp(config.thumb_ip_flexion_deg, _noisy_curl(rng, thumb_curl, config.closure_noise))
    angles[_THUMB] = thumb
    noise = np.clip(rng.standard_normal((15, 3)), -3.0, 3.0) * np.radians(config.joint_noise_deg)
    return np.einsum("kij,kj->ki", frames, angles + noise)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform on SO(3): a normalised 4-d Gaussian as a unit quaternion (x, y, z, w)."""
    quaternion = rng.standard_normal(4)
    return Rotation.from_quat(quaternion / np.linalg.norm(quaternion)).as_matrix()


def sample_global_orient(rng: np.random.Generator, palm_rotation: np.ndarray,
                         config: SyntheticHandConfig) -> np.ndarray:
    """A random right-hand global orientation `phi_h` (camera frame).

    "uniform": uniform on SO(3). "palm_cone": `R_tilt @ R_roll @ palm_rotation`: the palm turned to
    the camera (`palm_to_camera_rotation`), rolled about the view axis by `roll_range_deg`, then
    tilted about a random in-plane axis by an angle uniform on the spherical cap of `palm_cone_deg`.

    Returns:
      (3,) float64 axis-angle, radians.
    """
    if config.orientation == "uniform":
        return Rotation.from_matrix(_random_rotation(rng)).as_rotvec()
    roll = np.radians(rng.uniform(*config.roll_range_deg))
    cos_tilt = rng.uniform(np.cos(np.radians(config.palm_cone_deg)), 1.0)
    tilt_axis_angle = rng.uniform(0.0, 2.0 * np.pi)
    tilt_axis = np.array([np.cos(tilt_axis_angle), np.sin(tilt_axis_angle), 0.0])
    tilt = Rotation.from_rotvec(np.arccos(np.clip(cos_tilt, -1.0, 1.0)) * tilt_axis)
    rotation = tilt * Rotation.from_rotvec([0.0, 0.0, roll]) * Rotation.from_matrix(palm_rotation)
    return rotation.as_rotvec()


def _random_direction_in_cone(rng: np.random.Generator, axis: np.ndarray, half_angle: float) -> np.ndarray:
    """A unit vector uniform on the spherical cap of `half_angle` (radians) around the unit `axis`."""
    cos_angle = rng.uniform(np.cos(half_angle), 1.0)
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    sin_angle = np.sqrt(max(0.0, 1.0 - cos_angle ** 2))
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = unit_vectors(np.cross(axis, helper))
    e2 = np.cross(axis, e1)
    return cos_angle * axis + sin_angle * (np.cos(azimuth) * e1 + np.sin(azimuth) * e2)


def random_background(rng: np.random.Generator, size: int, config: SyntheticHandConfig) -> np.ndarray:
    """A cheap random background (see `SyntheticHandConfig.background_kinds`).

    Returns:
      (size, size, 3) uint8 BGR.
    """
    if config.background_bgr is not None:
        return np.broadcast_to(np.asarray(config.background_bgr, np.uint8), (size, size, 3)).copy()
    kind = config.background_kinds[int(rng.integers(len(config.background_kinds)))]
    centres = (np.arange(size, dtype=np.float32) + 0.5) / size
    x, y = centres[None, :], centres[:, None]
    colours = rng.uniform(0.0, 255.0, (2, 3)).astype(np.float32)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    along = np.float32(np.cos(angle)) * x + np.float32(np.sin(angle)) * y  # (size, size)
    if kind == "gradient":
        weight = (along - along.min()) / max(float(along.max() - along.min()), 1e-6)
        image = colours[0] + weight[..., None] * (colours[1] - colours[0])
    elif kind == "stripes":
        period = rng.uniform(0.05, 0.35)
        sharpness = rng.uniform(1.0, 8.0)
        wave = np.tanh(sharpness * np.sin(2.0 * np.pi * along / period + rng.uniform(0.0, 2.0 * np.pi)))
        weight = 0.5 + 0.5 * wave / np.tanh(sharpness)
        image = colours[0] + weight[..., None].astype(np.float32) * (colours[1] - colours[0])
    else:  # blobs
        cells = int(rng.integers(2, 7))
        grid = rng.uniform(0.0, 255.0, (cells, cells, 3)).astype(np.float32)
        image = cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        for _ in range(int(rng.integers(2, 8))):
            centre = tuple(int(c) for c in rng.uniform(0, size, 2))
            axes = tuple(int(a) for a in rng.uniform(0.05, 0.35, 2) * size + 1)
            cv2.ellipse(image, centre, axes, float(rng.uniform(0.0, 180.0)), 0.0, 360.0,
                        tuple(float(c) for c in rng.uniform(0.0, 255.0, 3)), -1)
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=float(rng.uniform(0.5, 3.0)) * size / 128.0)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def draw_hand_scene(
    seed: int,
    index: int,
    sides: Sequence[str],
    axes: RestHandAxes,
    num_betas: int,
    image_size: int,
    config: SyntheticHandConfig,
    attempt: int = 0,
) -> HandScene:
    """Everything random about sample `index`: a pure function of `(seed, index, attempt)`.

    `np.random.default_rng([seed, index])` (`[seed, index, attempt]` for a redraw, attempt > 0) is
    split (`spawn`) into one child stream per step. The right-hand scene is drawn; a left sample is
    its mirror (`mirror_hand_scene`).

    Args:
      seed, index: the dataset seed and the sample index (non-negative integers).
      sides: the sides drawn from (uniformly).
      axes: `rest_hand_axes` of the model (right hand).
      num_betas: number of shape coefficients.
      image_size: output side, pixels.
      config: the ranges.
      attempt: 0, or the number of the redraw (`SyntheticHandConfig.max_occluded_fraction`).
    """
    key = [seed, index] if attempt == 0 else [seed, index, attempt]
    streams = dict(zip(_STREAMS, np.random.default_rng(key).spawn(len(_STREAMS)), strict=True))
    side = sides[min(int(streams["side"].random() * len(sides)), len(sides) - 1)]
    hand_pose = sample_finger_pose(streams["pose"], axes.finger_frames, config)
    betas = np.clip(config.betas_std * streams["betas"].standard_normal(num_betas),
                    -config.betas_clip, config.betas_clip)
    # Orientation and wrist bend, redrawn while the forearm points at the camera too steeply.
    towards_camera_limit = np.sin(np.radians(config.max_forearm_towards_camera_deg))
    for _ in range(_MAX_ORIENTATION_DRAWS):
        global_orient = sample_global_orient(streams["orientation"], axes.palm_rotation, config)
        bend = np.radians([streams["wrist"].uniform(*config.wrist_flexion_deg),
                           streams["wrist"].uniform(*config.wrist_deviation_deg), 0.0])
        wrist_bend = axes.wrist_frame @ bend
        arm = Rotation.from_rotvec(global_orient) * Rotation.from_rotvec(wrist_bend).inv()
        if -arm.apply(axes.forearm_direction)[2] <= towards_camera_limit:
            break
    placement = streams["placement"]
    depth = placement.uniform(*config.depth_range_m)
    offset = placement.uniform(-config.image_offset, config.image_offset, 2)
    crop = streams["crop"]
    crop_jitter = np.array([*crop.uniform(-config.crop_center_jitter, config.crop_center_jitter, 2),
                            crop.uniform(-config.crop_scale_jitter, config.crop_scale_jitter)])
    look = streams["appearance"]
    tone = np.asarray(config.skin_tones_bgr[int(look.integers(len(config.skin_tones_bgr)))], np.float64)
    skin = np.clip(tone * (1.0 + look.uniform(-config.skin_tone_noise, config.skin_tone_noise, 3)), 0.0, 1.0)
    ambient = float(look.uniform(*config.ambient_range))
    light = _random_direction_in_cone(look, np.array([0.0, 0.0, -1.0]), np.radians(config.light_cone_deg))
    noise_std = look.uniform(*config.sensor_noise_std)
    noise = (noise_std * look.standard_normal((image_size, image_size, 3))).astype(np.float32)
    background = random_background(streams["background"], image_size, config)
    scene = HandScene(side="right", hand_pose=hand_pose.astype(np.float32),
                      global_orient=global_orient.astype(np.float32), betas=betas.astype(np.float32),
                      centroid=np.array([offset[0] * depth, offset[1] * depth, depth]), crop_jitter=crop_jitter,
                      skin_bgr=skin, ambient=ambient, light_dir=light, background=background, noise=noise,
                      wrist_bend=wrist_bend.astype(np.float32))
    return mirror_hand_scene(scene) if side == "left" else scene


def mirror_hand_scene(scene: HandScene) -> HandScene:
    """The mirror image (x -> -x) of a scene, with the other side's hand.

    Rotations `(x, y, z) -> (x, -y, -z)`, positions, the crop shift and the light `x -> -x`, the
    background and noise flipped left-right; betas, colours and the crop size unchanged.
    """
    flip_x = np.array([-1.0, 1.0, 1.0])
    signs = MIRROR_AXIS_ANGLE_SIGNS.astype(np.float32)
    return scene._replace(
        side="left" if scene.side == "right" else "right",
        hand_pose=scene.hand_pose * signs[None, :],
        global_orient=scene.global_orient * signs,
        wrist_bend=scene.wrist_bend * signs,
        centroid=scene.centroid * flip_x,
        crop_jitter=scene.crop_jitter * flip_x,
        light_dir=scene.light_dir * flip_x,
        background=np.ascontiguousarray(scene.background[:, ::-1]),
        noise=np.ascontiguousarray(scene.noise[:, ::-1]),
    )


