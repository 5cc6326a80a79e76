"""A synthetic, fully annotated hand dataset rendered from the body model's hand (issue 6; no download).

`SyntheticHands` implements `training.samples.HandDataset`: sample `i` is a pure function of
`(seed, i)`, drawn from `np.random.default_rng([seed, i])` and rendered on demand. Each sample is
one hand of the SMPL-X model (the hand model H of `hand_model`: random finger pose, shape and
orientation), placed in front of a pinhole camera, lit, drawn over a random background, and cropped
"as the hand detector would give": the box around the 2D keypoints, squared and enlarged by
FrankMocap's 30% margin (`preprocess.HAND_MARGIN`, on all four sides: side = 1.6 x the long side of
the box), with a few percent of random jitter of centre and size, resized to `image_size` square.
The crop is rendered directly through its own intrinsics `K`: the same picture without resampling.

Frames and units (those of `training.samples`):

* **Camera frame**: x right, y down, z forward, metres; the camera sits at the origin with identity
  rotation. The hand model's output frame *is* this frame (FrankMocap's hand convention:
  `camera.project_hand_weak_perspective` projects its x, y directly), so `keypoints_3d` are
  `hand_forward(model, hand, HandParams(global_orient, hand_pose - mean, betas)).joints` plus a
  translation, and `global_orient` is the hand's `phi_h`.
* **Pixels**: `keypoints_2d = (K @ X)[:2] / Z` with the origin at the top-left *corner* of the
  top-left pixel (pixel (row, col) covers [col, col+1) x [row, row+1)), as `render.py` samples
  pixel centres at (col + 0.5, row + 0.5).
* **Poses**: `hand_pose` is the *absolute* (flat-hand) finger pose, `offset + model.<side>_hand_mean`;
  `hand_forward` takes the offset, `hand_pose - mean`. `HandScene.betas` (`SyntheticHands.scene`)
  has the shape, which `HandSample` does not carry.

How a sample is drawn (`draw_hand_scene`, then `render_hand_scene`); every step has its own child
stream of the sample's generator, so changing one range does not change what the others draw:

1. side: `sides[floor(u * len(sides))]`;
2. finger pose (`sample_finger_pose`): per joint, angles about anatomical axes of the model's rest
   hand (`finger_joint_frames`): flexion towards the palm, abduction, twist. A per-sample closure
   `g ~ U(0, 1)` shared by the fingers (coupling `closure_coupling`) sets each finger's curl, so
   fists, open hands and everything between occur; spread shrinks as a finger curls; the thumb has
   its own ranges (flexion across the palm towards the little finger, palmar abduction, twist);
   every angle gets a little noise;
3. betas `N(0, betas_std)` clipped to `+-betas_clip`;
4. global orientation: uniform on SO(3), or in a cone around "palm to the camera" (`palm_cone`),
   with a wrist bend for the forearm; both redrawn while the forearm points at the camera too
   steeply (`max_forearm_towards_camera_deg`);
5. placement: the keypoint centroid at depth `z` and image-plane offset `(X/Z, Y/Z)`;
6. crop jitter, skin tone, ambient and light direction, background, sensor noise.

A scene whose keypoints are mostly hidden (`max_occluded_fraction`, e.g. a hand behind its own
wrist) is drawn again from `default_rng([seed, i, attempt])`, attempt = 1, 2, ...

**Left hands** are drawn as the mirror image of the right-hand draw of the same `(seed, i)`: the
pose and orientation mirrored (`hand_model.mirror_axis_angles`), the placement, crop jitter and
light mirrored in x, the background and noise flipped, and then the *left* hand model posed with
those parameters and rendered. On a left-right symmetric model (the embedded one) a left sample is
therefore the horizontally flipped right sample of the same index (`tests/test_synthetic_hands.py`).

**Posing and rendering.** The body is posed so that the hand is exactly H's (`arm_pose_params`: the
wrist's global rotation is `phi_h`, fingers and shape as given) while the arm follows it rigidly,
bent at the wrist by a random `wrist_bend`; only the rendered vertices are skinned (`make_hand_rig`,
`_pose_rig`: the hand model's vertices and, with `render_forearm`, the forearm's, ~1.5k of the
body's). On a model without pose correctives (the embedded one) the 21 keypoints equal
`hand_forward`'s up to float rounding (tested to 1e-6 m); with an official model's correctives the
five fingertip vertices may differ slightly (the correctives see the shoulder and wrist bend
instead of H's wrist rotation; not measured here, no official file). `render.rasterize` z-buffers
the front-facing triangles in screen space with depth `-1/Z` (affine in screen space under
perspective, so the z-buffer is exact); shading is ours, in the camera frame: Lambert plus ambient
with smooth, perspective-correctly interpolated vertex normals turned to the viewer. Optional
supersampling (`supersample`) averages `s x s` sub-pixels (anti-aliased edges).

**Visibility**: `"in_image"` (default, the `HandSample` convention: annotated and inside the image),
or `"unoccluded"`: also not hidden by another part of the hand or arm, judged on the z-buffer: the
surface in front of a keypoint must lie within `occlusion_radius_scale * r_j + occlusion_slack_m`
of it along the ray, `r_j` being the joint's distance to the nearest vertex of the rest hand (its own
flesh; the parent joint's for the five fingertips, which are surface vertices). Every sample's
flags are in `SyntheticHandRender.occluded` (`SyntheticHands.render`).
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from ... import skeleton
from ...body_model import (
    SmplxModel,
    SmplxParams,
    blend_shapes,
    full_pose,
    pose_correctives,
    pose_features,
    rest_joints,
    rigid_transform,
    shape_coefficients,
    skin,
    smplx_joints,
)
from ...hand_model import MIRROR_AXIS_ANGLE_SIGNS, HandModel, local_faces, make_hand_model
from ...preprocess import HAND_MARGIN
from ...render import rasterize
from ...rotation import axis_angle_to_matrix
from ..samples import HAND_SIDES, NUM_HAND_KEYPOINTS, HandSample

__all__ = [
    "BACKGROUND_KINDS",
    "DATASET_NAME",
    "ORIENTATION_MODES",
    "SKIN_TONES_BGR",
    "VISIBILITY_MODES",
    "HandRig",
    "HandScene",
    "RestHandAxes",
    "SyntheticHandArrays",
    "SyntheticHandConfig",
    "SyntheticHandRender",
    "SyntheticHands",
    "arm_pose_params",
    "crop_camera_matrix",
    "draw_hand_scene",
    "finger_joint_frames",
    "forearm_vertex_ids",
    "make_hand_rig",
    "mirror_hand_scene",
    "palm_to_camera_rotation",
    "project_points",
    "random_background",
    "render_hand",
    "render_hand_scene",
    "rest_hand_axes",
    "rest_hand_joints",
    "sample_finger_pose",
    "sample_global_orient",
    "wrist_joint_frame",
]

DATASET_NAME = "synthetic"

ORIENTATION_MODES = ("uniform", "palm_cone")
BACKGROUND_KINDS = ("gradient", "blobs", "stripes")
VISIBILITY_MODES = ("in_image", "unoccluded")

SKIN_TONES_BGR: tuple[tuple[float, float, float], ...] = (
    (0.77, 0.88, 1.00),  # RGB (255, 224, 196), very light
    (0.71, 0.80, 1.00),  # RGB (255, 205, 180)
    (0.65, 0.76, 0.95),  # RGB (241, 194, 167)
    (0.41, 0.67, 0.88),  # RGB (224, 172, 105)
    (0.35, 0.53, 0.78),  # RGB (198, 134, 89)
    (0.26, 0.40, 0.63),  # RGB (160, 102, 66)
    (0.14, 0.33, 0.55),  # RGB (141, 85, 36)
    (0.13, 0.22, 0.36),  # RGB (92, 56, 33), very dark
)
"""Base skin colours, (B, G, R) in 0..1, from very light to very dark."""

# SMPL-X hand-pose order of the fingers: index, middle, pinky, ring (3 joints each), then thumb.
_THUMB = slice(12, 15)
_SPREAD_SIGN = (1.0, 0.0, -1.0, -1.0)  # index towards the thumb, ring and pinky away; middle either way
_OPENPOSE_WRIST, _OPENPOSE_INDEX1, _OPENPOSE_MIDDLE1, _OPENPOSE_PINKY1 = 0, 5, 9, 17
_MIN_DEPTH_M = 0.01  # vertices closer to the camera plane than this are dropped from rendering
_MAX_SCENE_DRAWS = 20  # renders of a sample before keeping one with too many occluded keypoints
_MAX_ORIENTATION_DRAWS = 100  # redraws of orientation and wrist bend before keeping the last one
_ARM_JOINTS = {"right": (17, 19), "left": (16, 18)}  # (shoulder, elbow) SMPL-X joints of each side

# Child streams of a sample's generator, one per drawing step (fixed order: never reorder).
_STREAMS = ("side", "pose", "betas", "orientation", "placement", "crop", "appearance", "background", "wrist")


def _check_range(name: str, value, lo: float = -np.inf, hi: float = np.inf) -> None:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        low = high = np.nan
    if not (np.isfinite(low) and np.isfinite(high) and lo <= low <= high <= hi):
        raise ValueError(f"SyntheticHandConfig.{name} must be a finite range (lo, hi) with "
                         f"{lo} <= lo <= hi <= {hi}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SyntheticHandConfig:
    """The ranges `SyntheticHands` draws from. Angles in degrees, lengths in metres.

    Finger angles are absolute (flat-hand convention) and measured about the anatomical axes of
    `finger_joint_frames`: flexion > 0 curls towards the palm, abduction > 0 turns towards the
    thumb side, twist about the bone. A finger's curl `c` in 0..1 maps each flexion range
    `(lo, hi)` to `lo + c (hi - lo)`.
    """

    # --- finger pose --------------------------------------------------------------------------
    finger_mcp_flexion_deg: tuple[float, float] = (-15.0, 85.0)
    """Knuckle (index1, middle1, ...) flexion over curl 0..1; < 0 is hyperextension."""
    finger_pip_flexion_deg: tuple[float, float] = (-5.0, 100.0)
    """Middle joint (index2, ...) flexion over curl 0..1."""
    finger_dip_flexion_deg: tuple[float, float] = (-5.0, 75.0)
    """End joint (index3, ...) flexion over curl 0..1."""
    finger_spread_deg: tuple[float, float, float, float] = (18.0, 6.0, 22.0, 12.0)
    """Largest knuckle abduction of index, middle, pinky, ring (SMPL-X order): the index spreads
    towards the thumb, ring and pinky away from it, the middle finger either way."""
    spread_range: tuple[float, float] = (-0.3, 1.0)
    """Per-sample spread factor (times `finger_spread_deg`; < 0 presses the fingers together)."""
    spread_flexion_damping: float = 0.6
    """Spread is scaled by `1 - damping * curl` (a fist cannot spread its fingers)."""
    closure_coupling: float = 0.6
    """Curl of a finger = `coupling * g + (1 - coupling) * u_finger`, g and u ~ U(0, 1)."""
    closure_noise: float = 0.1
    """Std of independent noise added to the curl of each joint (in curl units, then clipped)."""
    thumb_cmc_flexion_deg: tuple[float, float] = (-15.0, 40.0)
    """thumb1 flexion across the palm (towards the little finger's knuckle) over curl 0..1."""
    thumb_cmc_palmar_deg: tuple[float, float] = (-10.0, 35.0)
    """thumb1 palmar abduction (out of the palm's plane, to the palm side), uniform."""
    thumb_cmc_twist_deg: tuple[float, float] = (-15.0, 15.0)
    """thumb1 twist about its bone, uniform."""
    thumb_mcp_flexion_deg: tuple[float, float] = (-10.0, 50.0)
    """thumb2 flexion over curl 0..1."""
    thumb_ip_flexion_deg: tuple[float, float] = (-15.0, 70.0)
    """thumb3 flexion over curl 0..1."""
    joint_noise_deg: float = 4.0
    """Std of Gaussian noise on every angle of every finger joint (clipped at 3 std)."""
    wrist_flexion_deg: tuple[float, float] = (-45.0, 45.0)
    """Bend of the wrist between forearm and hand (> 0 towards the palm), uniform; only the rendered
    forearm's direction depends on it, not the hand's pose or orientation."""
    wrist_deviation_deg: tuple[float, float] = (-15.0, 15.0)
    """Sideways bend of the wrist (> 0 towards the thumb), uniform."""
    max_forearm_towards_camera_deg: float = 50.0
    """Orientation and wrist bend are redrawn while the forearm (wrist to elbow) points towards the
    camera by more than this angle out of the image plane (it would hide the hand); 90 keeps all."""

    # --- shape, orientation, placement --------------------------------------------------------
    betas_std: float = 1.0
    """Std of the shape coefficients."""
    betas_clip: float = 2.0
    """Shape coefficients are clipped to +-this."""
    orientation: str = "uniform"
    """"uniform": global orientation uniform on SO(3); "palm_cone": the palm normal within
    `palm_cone_deg` of the direction to the camera, rolled by `roll_range_deg` about the view axis."""
    palm_cone_deg: float = 60.0
    """Half-angle of the palm cone (uniform on the spherical cap), degrees."""
    roll_range_deg: tuple[float, float] = (-180.0, 180.0)
    """"palm_cone" only: in-plane rotation, from fingers pointing up in the image (0)."""
    depth_range_m: tuple[float, float] = (0.3, 0.8)
    """Camera-frame depth of the keypoint centroid, metres."""
    image_offset: float = 0.4
    """Largest |X/Z| and |Y/Z| of the keypoint centroid (tan of the off-axis angle): hands away from
    the optical axis are seen in perspective, as in a full image."""

    # --- crop ---------------------------------------------------------------------------------
    crop_margin: float = HAND_MARGIN
    """FrankMocap's margin on each side, as a fraction of the squared box's side."""
    crop_center_jitter: float = 0.05
    """Largest shift of the crop centre per axis, fraction of the crop side (uniform)."""
    crop_scale_jitter: float = 0.05
    """Crop side times `exp(U(-j, j))`."""

    # --- appearance ---------------------------------------------------------------------------
    skin_tones_bgr: tuple[tuple[float, float, float], ...] = SKIN_TONES_BGR
    """Base skin colours, (B, G, R) in 0..1; one is drawn per sample."""
    skin_tone_noise: float = 0.06
    """Per-channel multiplicative noise on the skin colour, `1 + U(-n, n)`."""
    ambient_range: tuple[float, float] = (0.25, 0.6)
    """Ambient share of the intensity; Lambert gets the rest."""
    light_cone_deg: float = 70.0
    """The direction towards the light lies within this angle of the direction to the camera."""
    background_kinds: tuple[str, ...] = BACKGROUND_KINDS
    """Backgrounds drawn from, uniformly: smooth two-colour "gradient", colour "blobs" (an
    upsampled random colour grid with ellipses), "stripes" (blurred, random period and angle)."""
    background_bgr: tuple[int, int, int] | None = None
    """When set, every background is this flat (B, G, R) uint8 colour (tests, debugging)."""
    sensor_noise_std: tuple[float, float] = (0.0, 4.0)
    """Range of the per-sample std of Gaussian pixel noise, in 0..255 intensity levels."""
    supersample: int = 1
    """Render at `supersample x image_size` and average down (anti-aliasing; cost ~ its square)."""
    cull_back_faces: bool = True
    """Rasterise only the faces turned towards the camera (`render_hand`); half the work."""
    render_forearm: bool = True
    """Also render the forearm (the vertices nearest to the side's elbow, on the wrist's side of it),
    so that the arm leaves the crop instead of ending in the hand subset's open cut."""

    # --- annotations --------------------------------------------------------------------------
    visibility: str = "in_image"
    """"in_image" or "unoccluded" (see the module docstring)."""
    occlusion_radius_scale: float = 1.5
    """A keypoint is occluded when the surface in front of it is farther than `occlusion_radius_scale`
    times its rest radius plus `occlusion_slack_m` (see the module docstring)."""
    occlusion_slack_m: float = 0.003
    max_occluded_fraction: float = 0.75
    """A scene with more occluded keypoints than this (e.g. the hand hidden behind its own wrist) is
    redrawn (`draw_hand_scene`'s `attempt`), whatever `visibility` says: a detector would not box
    a hand it cannot see. 1 keeps every scene."""

    def __post_init__(self):
        for name in ("finger_mcp_flexion_deg", "finger_pip_flexion_deg", "finger_dip_flexion_deg",
                     "thumb_cmc_flexion_deg", "thumb_cmc_palmar_deg", "thumb_cmc_twist_deg",
                     "thumb_mcp_flexion_deg", "thumb_ip_flexion_deg", "roll_range_deg",
                     "wrist_flexion_deg", "wrist_deviation_deg"):
            _check_range(name, getattr(self, name), -180.0, 180.0)
        _check_range("spread_range", self.spread_range)
        _check_range("depth_range_m", self.depth_range_m, 1e-2)
        _check_range("ambient_range", self.ambient_range, 0.0, 1.0)
        _check_range("sensor_noise_std", self.sensor_noise_std, 0.0)
        if len(self.finger_spread_deg) != 4 or not all(0.0 <= s <= 90.0 for s in self.finger_spread_deg):
            raise ValueError(f"SyntheticHandConfig.finger_spread_deg must be 4 angles in [0, 90], "
                             f"got {self.finger_spread_deg!r}")
        for name in ("spread_flexion_damping", "closure_coupling", "max_occluded_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SyntheticHandConfig.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        for name in ("closure_noise", "joint_noise_deg", "betas_std", "betas_clip", "crop_center_jitter",
                     "crop_scale_jitter", "skin_tone_noise", "occlusion_radius_scale", "occlusion_slack_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"SyntheticHandConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.orientation not in ORIENTATION_MODES:
            raise ValueError(f"SyntheticHandConfig.orientation must be one of {ORIENTATION_MODES}, "
                             f"got {self.orientation!r}")
        if not 0.0 <= self.palm_cone_deg <= 180.0 or not 0.0 <= self.light_cone_deg < 90.0:
            raise ValueError("SyntheticHandConfig: palm_cone_deg must lie in [0, 180] and light_cone_deg "
                             f"in [0, 90), got {self.palm_cone_deg!r} and {self.light_cone_deg!r}")
        if not 0.0 <= self.max_forearm_towards_camera_deg <= 90.0:
            raise ValueError("SyntheticHandConfig.max_forearm_towards_camera_deg must lie in [0, 90], "
                             f"got {self.max_forearm_towards_camera_deg!r}")
        if not 0.0 <= self.image_offset <= 2.0:
            raise ValueError(f"SyntheticHandConfig.image_offset must lie in [0, 2], got {self.image_offset!r}")
        if not 0.0 <= self.crop_margin <= 2.0:
            raise ValueError(f"SyntheticHandConfig.crop_margin must lie in [0, 2], got {self.crop_margin!r}")
        if not self.skin_tones_bgr or any(len(t) != 3 or not all(0.0 <= c <= 1.0 for c in t)
                                          for t in self.skin_tones_bgr):
            raise ValueError("SyntheticHandConfig.skin_tones_bgr must be a non-empty list of (B, G, R) "
                             f"colours in 0..1, got {self.skin_tones_bgr!r}")
        if not self.background_kinds or any(k not in BACKGROUND_KINDS for k in self.background_kinds):
            raise ValueError(f"SyntheticHandConfig.background_kinds must name some of {BACKGROUND_KINDS}, "
                             f"got {self.background_kinds!r}")
        if self.background_bgr is not None and (
                len(self.background_bgr) != 3 or not all(int(c) == c and 0 <= c <= 255 for c in self.background_bgr)):
            raise ValueError(f"SyntheticHandConfig.background_bgr must be None or 3 integers in 0..255, "
                             f"got {self.background_bgr!r}")
        if int(self.supersample) != self.supersample or not 1 <= self.supersample <= 8:
            raise ValueError(f"SyntheticHandConfig.supersample must be an integer in 1..8, got {self.supersample!r}")
        if self.visibility not in VISIBILITY_MODES:
            raise ValueError(f"SyntheticHandConfig.visibility must be one of {VISIBILITY_MODES}, "
                             f"got {self.visibility!r}")


# ----------------------------------------------------------------------------------------------
# The rest hand: joints, anatomical axes, palm orientation (load-time numpy)


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / np.linalg.norm(vector, axis=-1, keepdims=True)


def rest_hand_joints(model: SmplxModel, side: str) -> np.ndarray:
    """The 21 joints of one hand in the flat rest pose (all joints 0, flat fingers, betas 0).

    Returns:
      (21, 3) float64, OpenPose hand order, model frame (y up, +z front), metres, absolute (not
      relative to `*_index1`).
    """
    rest = SmplxParams.zeros(model)._replace(right_hand_pose=-model.right_hand_mean,
                                             left_hand_pose=-model.left_hand_mean)
    joints = np.asarray(smplx_joints(model, rest), np.float64)
    ids = skeleton.RIGHT_HAND_OPENPOSE_JOINTS if side == "right" else skeleton.LEFT_HAND_OPENPOSE_JOINTS
    return joints[np.asarray(ids)]


def _palm_normal(joints: np.ndarray, side: str) -> np.ndarray:
    """Unit normal out of the palm, from wrist, index1 and pinky1 of (..., 21, 3) joints."""
    to_index = joints[..., _OPENPOSE_INDEX1, :] - joints[..., _OPENPOSE_WRIST, :]
    to_pinky = joints[..., _OPENPOSE_PINKY1, :] - joints[..., _OPENPOSE_WRIST, :]
    normal = np.cross(to_index, to_pinky) if side == "right" else np.cross(to_pinky, to_index)
    return _unit(normal)


def _finger_frame(bone: np.ndarray, palm: np.ndarray) -> np.ndarray:
    """Columns: flexion `b x n` (n: palm normal orthogonal to the unit bone b), abduction `-n`, twist `b`."""
    palm_side = _unit(palm - (palm @ bone) * bone)
    return np.stack([np.cross(bone, palm_side), -palm_side, bone], axis=1)


def wrist_joint_frame(rest_joints: np.ndarray) -> np.ndarray:
    """The wrist's anatomical axes at rest (right hand), as `finger_joint_frames` builds a finger's.

    Columns: flexion (positive towards the palm), deviation (positive towards the thumb side), twist,
    for the "bone" wrist -> middle1. Returns (3, 3) float64, model frame.
    """
    rest_joints = np.asarray(rest_joints, np.float64)
    bone = _unit(rest_joints[_OPENPOSE_MIDDLE1] - rest_joints[_OPENPOSE_WRIST])
    return _finger_frame(bone, _palm_normal(rest_joints, "right"))


def finger_joint_frames(rest_joints: np.ndarray) -> np.ndarray:
    """Anatomical axes of the 15 finger joints of a right hand at rest, as rotation-vector bases.

    For joint k (SMPL-X hand order) with bone direction `b` (to its child joint or fingertip) the
    columns of `frames[k]` are three unit rotation axes (model frame): for the four fingers,
    flexion `a = b x n` (n: palm normal made orthogonal to b; a positive angle moves the bone towards
    the palm side), abduction `-n` (positive towards the thumb side) and twist `b`; for the thumb,
    flexion towards the little finger's knuckle `u` (`b x u`, u orthogonal to b), palmar abduction
    (positive towards the palm side) and twist `b`. The absolute rotation vector of joint k is
    `frames[k] @ (flexion, abduction, twist)` in radians: SMPL-X joint rotations act in the parent's
    rest-aligned frame, so these axes stay anatomical down each finger.

    Args:
      rest_joints: (21, 3) right-hand joints in the flat rest pose (`rest_hand_joints`), OpenPose order.
    Returns:
      (15, 3, 3) float64.
    """
    rest_joints = np.asarray(rest_joints, np.float64)
    if rest_joints.shape != (NUM_HAND_KEYPOINTS, 3) or not np.all(np.isfinite(rest_joints)):
        raise ValueError(f"rest_joints must be finite with shape (21, 3), got {rest_joints.shape}")
    palm = _palm_normal(rest_joints, "right")
    # OpenPose rows: wrist, then per finger (thumb, index, middle, ring, pinky) 3 joints and the tip.
    openpose_finger = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "pinky": 17}
    smplx_order = ("index", "middle", "pinky", "ring", "thumb")
    frames = np.zeros((15, 3, 3))
    for finger_index, finger in enumerate(smplx_order):
        first = openpose_finger[finger]
        for joint in range(3):
            bone = _unit(rest_joints[first + joint + 1] - rest_joints[first + joint])
            if finger != "thumb":
                frame = _finger_frame(bone, palm)
            else:
                target = rest_joints[_OPENPOSE_PINKY1] - rest_joints[first + joint]
                across = _unit(target - (target @ bone) * bone)
                flexion = np.cross(bone, across)
                # Rotating about -s * across moves the bone towards s * flexion; s: the palm's side.
                palmar_sign = 1.0 if flexion @ palm >= 0.0 else -1.0
                frame = np.stack([flexion, -palmar_sign * across, bone], axis=1)
            frames[3 * finger_index + joint] = frame
    return frames


def palm_to_camera_rotation(rest_joints: np.ndarray) -> np.ndarray:
    """The rotation that turns a right rest hand's palm to the camera, fingers up in the image.

    Maps the palm normal to -z (towards a camera at the origin looking along +z) and the direction
    wrist -> middle1 (made orthogonal to the normal) to -y (up in the image).

    Args:
      rest_joints: (21, 3) right-hand joints at rest, OpenPose order.
    Returns:
      (3, 3) float64 rotation matrix (model frame -> camera frame).
    """
    palm = _palm_normal(np.asarray(rest_joints, np.float64), "right")
    up = rest_joints[_OPENPOSE_MIDDLE1] - rest_joints[_OPENPOSE_WRIST]
    up = _unit(up - (up @ palm) * palm)
    source = np.stack([up, palm, np.cross(up, palm)], axis=1)
    target = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]).T  # -y, -z, x
    return target @ source.T


class RestHandAxes(NamedTuple):
    """The right rest hand's axes the draws are built on (`rest_hand_axes`); model frame."""

    finger_frames: np.ndarray
    """(15, 3, 3) `finger_joint_frames`."""
    wrist_frame: np.ndarray
    """(3, 3) `wrist_joint_frame`."""
    palm_rotation: np.ndarray
    """(3, 3) `palm_to_camera_rotation`."""
    forearm_direction: np.ndarray
    """(3,) unit vector from the right wrist to the right elbow at rest."""


def rest_hand_axes(model: SmplxModel) -> RestHandAxes:
    """The axes of the model's right hand at rest (flat fingers, betas 0)."""
    rest = rest_hand_joints(model, "right")
    joints = np.asarray(model.J_template, np.float64)
    elbow, wrist = _ARM_JOINTS["right"][1], skeleton.WRIST_JOINTS["right"]
    return RestHandAxes(finger_frames=finger_joint_frames(rest), wrist_frame=wrist_joint_frame(rest),
                        palm_rotation=palm_to_camera_rotation(rest),
                        forearm_direction=_unit(joints[elbow] - joints[wrist]))


def _rest_joint_radii(model: SmplxModel, hand: HandModel) -> np.ndarray:
    """(21,) distance of each joint to the nearest rest-hand vertex (fingertips: their parent's)."""
    joints = rest_hand_joints(model, hand.side)
    vertices = np.asarray(model.v_template, np.float64)[np.asarray(hand.vertex_ids)]
    radii = np.array([np.sqrt(((vertices - joint) ** 2).sum(axis=1).min()) for joint in joints])
    tips = np.array([4, 8, 12, 16, 20])
    radii[tips] = radii[tips - 1]
    return radii


def forearm_vertex_ids(model: SmplxModel, side: str) -> np.ndarray:
    """Body-mesh ids of one forearm: vertices whose nearest rest joint is the side's elbow and that
    lie on the wrist's side of it (ascending int64)."""
    vertices = np.asarray(model.v_template, np.float64)
    joints = np.asarray(model.J_template, np.float64)
    distance2 = (joints * joints).sum(axis=1)[None, :] - 2.0 * vertices @ joints.T
    elbow = _ARM_JOINTS[side][1]
    wrist = skeleton.WRIST_JOINTS[side]
    towards_wrist = (vertices - joints[elbow]) @ (joints[wrist] - joints[elbow]) > 0.0
    return np.flatnonzero((np.argmin(distance2, axis=1) == elbow) & towards_wrist)


class HandRig(NamedTuple):
    """The mesh one side renders, with the model's arrays restricted to it (`make_hand_rig`).

    Nr skinned vertices: the hand model's (first, in its order), the forearm's when rendered, and
    any fingertip vertex not among them.
    """

    hand: HandModel
    """The side's hand model."""
    vertex_ids: np.ndarray
    """(Nr,) int64 body-mesh ids of the skinned vertices."""
    faces: np.ndarray
    """(Fr, 3) int64 body faces among the hand's and forearm's vertices, indexing `vertex_ids`."""
    v_template: jax.Array
    """(Nr, 3) `model.v_template` rows."""
    shapedirs: jax.Array
    """(S, Nr, 3) `model.shapedirs` columns."""
    posedirs: jax.Array | None
    """(486, Nr, 3) `model.posedirs` columns; None when they are all zero (the embedded model)."""
    skin_joints: jax.Array
    """(Nr, K) `model.skin_joints` rows."""
    skin_weights: jax.Array
    """(Nr, K) `model.skin_weights` rows."""
    keypoint_rows: jax.Array
    """(21,) int32 rows of `concat(55 posed joints, Nr skinned vertices)` that are the OpenPose keypoints."""
    joint_radii: np.ndarray
    """(21,) float64 rest radius of each keypoint for the occlusion test, metres."""


def make_hand_rig(model: SmplxModel, hand: HandModel, render_forearm: bool = True) -> HandRig:
    """The rendered mesh of one side (the hand model's vertices, plus the forearm's when asked).

    Load-time numpy work: the model's per-vertex arrays restricted to these vertices, so that a
    sample skins ~2k vertices instead of the whole body.
    """
    ids = np.asarray(hand.vertex_ids, np.int64)
    if render_forearm:
        forearm = forearm_vertex_ids(model, hand.side)
        ids = np.concatenate([ids, forearm[~np.isin(forearm, ids)]])
    faces = local_faces(np.asarray(model.faces), ids)
    keypoint_rows = []
    for joint in hand.openpose_joint_ids:
        if joint < skeleton.NUM_JOINTS:
            keypoint_rows.append(joint)
            continue
        vertex = skeleton.VERTEX_JOINT_IDS[joint - skeleton.NUM_JOINTS]
        if vertex not in ids:
            ids = np.append(ids, vertex)
        keypoint_rows.append(skeleton.NUM_JOINTS + int(np.flatnonzero(ids == vertex)[0]))
    posedirs = np.asarray(model.posedirs)[:, ids]
    return HandRig(
        hand=hand, vertex_ids=ids, faces=faces,
        v_template=jnp.asarray(np.asarray(model.v_template)[ids]),
        shapedirs=jnp.asarray(np.asarray(model.shapedirs)[:, ids]),
        posedirs=jnp.asarray(posedirs) if np.any(posedirs) else None,
        skin_joints=jnp.asarray(np.asarray(model.skin_joints)[ids]),
        skin_weights=jnp.asarray(np.asarray(model.skin_weights)[ids]),
        keypoint_rows=jnp.asarray(keypoint_rows, jnp.int32),
        joint_radii=_rest_joint_radii(model, hand))


def arm_pose_params(model: SmplxModel, side: str, hand_pose_offset: np.ndarray, global_orient: np.ndarray,
                    wrist_bend: np.ndarray, betas: np.ndarray) -> SmplxParams:
    """Whole-body parameters that pose the hand as `hand_model.hand_to_smplx_params` does, with the arm.

    The wrist's global rotation is `phi_h = global_orient` in both: here the shoulder gets
    `R_phi R_bend^T` and the wrist the local bend `R_bend` (elbow and all other body joints 0), so the
    hand and every joint and vertex skinned to it are the same up to a translation, while the arm
    follows the hand rigidly, bent at the wrist by `wrist_bend`.

    Args:
      model: the body model.
      side: "right" or "left".
      hand_pose_offset: (15, 3) finger pose as an offset from the side's mean hand.
      global_orient: (3,) `phi_h`, axis-angle.
      wrist_bend: (3,) local wrist rotation, axis-angle.
      betas: (num_betas,) shape.
    Returns:
      `SmplxParams` of numpy float32 arrays.
    """
    dtype = np.float32
    shoulder = (Rotation.from_rotvec(np.asarray(global_orient, np.float64))
                * Rotation.from_rotvec(np.asarray(wrist_bend, np.float64)).inv()).as_rotvec()
    body_pose = np.zeros((21, 3), dtype)
    body_pose[_ARM_JOINTS[side][0] - 1] = shoulder
    body_pose[skeleton.WRIST_JOINTS[side] - 1] = wrist_bend
    zeros = np.zeros((15, 3), dtype)
    hand_pose = np.asarray(hand_pose_offset, dtype)
    return SmplxParams(
        global_orient=np.zeros(3, dtype), body_pose=body_pose, jaw_pose=np.zeros(3, dtype),
        leye_pose=np.zeros(3, dtype), reye_pose=np.zeros(3, dtype),
        left_hand_pose=hand_pose if side == "left" else zeros,
        right_hand_pose=hand_pose if side == "right" else zeros,
        betas=np.asarray(betas, dtype), expression=np.zeros(model.num_expression, dtype))


@jax.jit
def _pose_rig(model: SmplxModel, rig: HandRig, params: SmplxParams, origin_joint: jax.Array):
    """`smplx_forward` restricted to the rig's vertices (the same steps: shape, pose correctives,
    forward kinematics, skinning). Returns the skinned vertices (Nr, 3) and the 21 keypoints (21, 3),
    relative to the origin joint; model frame, metres."""
    rotmats = jax.vmap(axis_angle_to_matrix)(full_pose(model, params))
    coeffs = shape_coefficients(params)
    posed_joints, transforms = rigid_transform(rotmats, rest_joints(model, coeffs), model.parents)
    vertices = rig.v_template + blend_shapes(coeffs, rig.shapedirs)
    if rig.posedirs is not None:
        vertices = vertices + pose_correctives(pose_features(rotmats), rig.posedirs)
    vertices = skin(vertices, transforms, rig.skin_joints, rig.skin_weights)
    origin = posed_joints[origin_joint]
    keypoints = jnp.concatenate([posed_joints, vertices])[rig.keypoint_rows]
    return vertices - origin[None, :], keypoints - origin[None, :]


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
    e1 = _unit(np.cross(axis, helper))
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
        light = _unit(np.asarray(light_dir, np.float64))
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
    vertices, joints = _pose_rig(model, rig._replace(vertex_ids=None, faces=None, joint_radii=None), params,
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


# ----------------------------------------------------------------------------------------------
# The dataset


class SyntheticHandArrays(NamedTuple):
    """Many samples stacked (numpy), N of them, S x S images; fields as in `HandSample`."""

    images: np.ndarray
    """(N, S, S, 3) uint8 BGR."""
    keypoints_2d: np.ndarray
    """(N, 21, 2) float32 pixels."""
    visible: np.ndarray
    """(N, 21) bool."""
    keypoints_3d: np.ndarray
    """(N, 21, 3) float32 camera frame, metres."""
    hand_pose: np.ndarray
    """(N, 15, 3) float32 absolute finger axis-angles."""
    global_orient: np.ndarray
    """(N, 3) float32."""
    camera_matrix: np.ndarray
    """(N, 3, 3) float32."""
    betas: np.ndarray
    """(N, num_betas) float32 shape coefficients the hands were posed with."""
    sides: np.ndarray
    """(N,) str "right" / "left"."""
    indices: np.ndarray
    """(N,) int64 sample indices."""


class SyntheticHands:
    """Synthetic hands rendered from a body model's hand: a `training.samples.HandDataset`.

    Args:
      model: the body model (`body_model.load_smplx`; the embedded model when no SMPL-X file).
      hand_models: `{side: HandModel}` (e.g. with FrankMocap's 778-vertex subsets); None builds
        `make_hand_model(model, side)` (the paper's nearest-joint rule) for each side of `sides`.
      num_samples: the dataset's length.
      seed: sample i is a pure function of `(seed, i)`.
      image_size: side of the square output crop, pixels.
      sides: the hands drawn from, uniformly ("right", "left" or both).
      config: the ranges (`SyntheticHandConfig`).
      cache_size: keep this many most recently generated samples (0: none).
    """

    name = DATASET_NAME

    def __init__(
        self,
        model: SmplxModel,
        hand_models: Mapping[str, HandModel] | None = None,
        *,
        num_samples: int,
        seed: int = 0,
        image_size: int = 128,
        sides: Sequence[str] = ("right",),
        config: SyntheticHandConfig = SyntheticHandConfig(),
        cache_size: int = 0,
    ):
        if int(num_samples) != num_samples or num_samples < 0:
            raise ValueError(f"num_samples must be a non-negative integer, got {num_samples!r}")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if int(image_size) != image_size or image_size < 8:
            raise ValueError(f"image_size must be an integer >= 8, got {image_size!r}")
        sides = tuple(sides)
        if not sides or any(side not in HAND_SIDES for side in sides):
            raise ValueError(f"sides must name some of {HAND_SIDES}, got {sides!r}")
        if not isinstance(config, SyntheticHandConfig):
            raise TypeError(f"config must be a SyntheticHandConfig, got {type(config).__name__}")
        if int(cache_size) != cache_size or cache_size < 0:
            raise ValueError(f"cache_size must be a non-negative integer, got {cache_size!r}")
        rigs = {}
        for side in dict.fromkeys(sides):
            hand = make_hand_model(model, side) if hand_models is None else hand_models.get(side)
            if hand is None:
                raise ValueError(f"hand_models has no {side!r} hand model (sides={sides})")
            if hand.side != side:
                raise ValueError(f"hand_models[{side!r}] is a {hand.side} hand model")
            rigs[side] = make_hand_rig(model, hand, config.render_forearm)
        self.model = model
        self.rigs = rigs
        self.hand_models = {side: rig.hand for side, rig in rigs.items()}
        self.num_samples = int(num_samples)
        self.seed = int(seed)
        self.image_size = int(image_size)
        self.sides = sides
        self.config = config
        self.cache_size = int(cache_size)
        self.rest_axes = rest_hand_axes(model)
        self._cache: OrderedDict[int, SyntheticHandRender] = OrderedDict()

    def __len__(self) -> int:
        return self.num_samples

    def _index(self, index) -> int:
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise TypeError(f"synthetic hand indices must be integers, got {type(index).__name__}")
        index = int(index)
        if not -self.num_samples <= index < self.num_samples:
            raise IndexError(f"sample {index} out of range for {self.num_samples} synthetic hands")
        return index % self.num_samples

    def sample_id(self, index: int) -> str:
        """The stable id of sample `index`: `"<seed>-<index>"` (the side is in the sample)."""
        return f"{self.seed}-{self._index(index):07d}"

    def scene(self, index: int) -> HandScene:
        """The drawn parameters of sample `index` (betas included, which `HandSample` lacks).

        Renders the sample (the accepted draw depends on the occlusion check), or takes it from the
        cache."""
        return self.render(index).scene

    def render(self, index: int) -> SyntheticHandRender:
        """Sample `index` with its scene, coverage, depth buffer and occlusion flags."""
        index = self._index(index)
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        for attempt in range(_MAX_SCENE_DRAWS):
            scene = draw_hand_scene(self.seed, index, self.sides, self.rest_axes, self.model.num_betas,
                                    self.image_size, self.config, attempt)
            result = render_hand_scene(self.model, self.rigs[scene.side], scene, self.image_size, self.config,
                                       self.sample_id(index))
            if result.occluded.mean() <= self.config.max_occluded_fraction:
                break
        if self.cache_size:
            self._cache[index] = result
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return result

    def __getitem__(self, index: int) -> HandSample:
        sample = self.render(index).sample
        if not self.cache_size:
            return sample
        return sample._replace(**{field: np.copy(value) for field, value in sample._asdict().items()
                                  if isinstance(value, np.ndarray)})

    def materialize(self, indices: Sequence[int] | None = None) -> SyntheticHandArrays:
        """Generate samples (all by default) and stack them; each equals `self[i]` exactly."""
        indices = range(self.num_samples) if indices is None else indices
        renders = [self.render(i) for i in indices]
        samples = [r.sample for r in renders]
        size = self.image_size

        def stack(values, shape, dtype):
            return np.stack(values) if values else np.zeros((0, *shape), dtype)

        return SyntheticHandArrays(
            images=stack([s.image for s in samples], (size, size, 3), np.uint8),
            keypoints_2d=stack([s.keypoints_2d for s in samples], (NUM_HAND_KEYPOINTS, 2), np.float32),
            visible=stack([s.visible for s in samples], (NUM_HAND_KEYPOINTS,), bool),
            keypoints_3d=stack([s.keypoints_3d for s in samples], (NUM_HAND_KEYPOINTS, 3), np.float32),
            hand_pose=stack([s.hand_pose for s in samples], (15, 3), np.float32),
            global_orient=stack([s.global_orient for s in samples], (3,), np.float32),
            camera_matrix=stack([s.camera_matrix for s in samples], (3, 3), np.float32),
            betas=stack([r.scene.betas for r in renders], (self.model.num_betas,), np.float32),
            sides=np.array([s.side for s in samples], dtype="<U5"),
            indices=np.array([self._index(i) for i in indices], dtype=np.int64),
        )
