"""MediaPipe's 3D landmarks in place of the body module M_B and the hand modules M_H.

FrankMocap regresses the body (SPIN HMR, `BodyPrediction`) and each hand (`HandPrediction`) from
image crops with trained networks (the package's `frankmocap`). Without those licensed weights,
MediaPipe's *world landmarks* stand in for them: the pose landmarker's 33 body points and the hand
landmarker's 21 points per hand, in metres. This module turns them into the same predictions the
networks give, so that copy-and-paste (paper eq. 7-8) and the optimisation (section 3.4) run on
them unchanged.

**Frames.** MediaPipe's pose world landmarks are hip-centred, x to the image's right, y down, z
away from the camera (measured on scikit-image's astronaut, who faces the camera: her left
shoulder at x +0.20 m, her nose 0.61 m above the hips and 0.27 m in front of them), the axes of an
OpenCV camera without its translation: the camera frame of `BodyPrediction`
(`UPRIGHT`, the half turn about x, is the rest pose standing upright and facing the camera). The
hand world landmarks are taken in the same axes (their origin, the hand's centre, does not
matter: only directions are used). Both outputs are therefore in one camera frame, which is what
`copy_and_paste` assumes of the body's `rotmats[0]` and the hands' `global_orient`.

**Method** (closed form, no iterations). Only bone *directions* are used, so the person's size and
MediaPipe's bone lengths do not matter. The model's rest skeleton (zero shape, zero pose: its
joints and vertex keypoints) gives the rest direction of every bone. Each joint's *global*
rotation is the rotation taking a rest frame to the observed frame built from the same two
directions (Gram-Schmidt: a primary direction, then a secondary one made perpendicular to it):

* pelvis: hip line (left hip - right hip), then the torso's up (hip centre -> shoulder centre);
  chest: the shoulder line, then the same up. The pelvis-to-chest rotation is split in equal thirds
  over spine1-3 (SMPL's spine is three joints; MediaPipe sees only its two ends). Collars identity.
* head: ear line, then ear centre -> nose; the chest-to-head rotation split in halves over neck
  and head.
* upper arm / thigh: the bone, then the elbow / knee hinge axis `upper x lower` (blended with the
  twist-free default axis so that a straight limb keeps a defined twist); forearm / shin: the bone,
  then the same hinge. Elbows and knees therefore bend only about their anatomical hinge, the
  anatomical way round (the upper bone's twist takes whatever the observation needs).
* wrist (from the pose's index and pinky points): wrist -> knuckle centre, then pinky -> index;
  ankle: heel -> foot index, then heel -> ankle. Toes and the palms (SMPL joints 22, 23) identity.
* fingers (hand landmarks): the hand's global orientation from wrist -> middle knuckle, then pinky
  knuckle -> index knuckle; every finger joint the swing (twist-free) rotation taking its rest bone
  to the observed one in its parent's frame, with the four fingers' flexion (toward the palm) and
  side-to-side spread clamped to anatomical ranges (`FINGER_FLEXION_LIMITS`); the thumb unclamped.

Local rotations follow as `R_j = G_parent(j)^T G_j`. A direction that is not defined (zero,
coincident or non-finite landmarks; NaN landmarks also count as invisible) leaves its joint as if
unseen, so every input gives finite rotations.

**Visibility.** A body landmark whose visibility is below `VISIBILITY_THRESHOLD` does not move
anything: its limb is held neutral (arms hanging down along the body, `NEUTRAL_ARM_ANGLE`; legs
straight; head, hands and feet at rest relative to their parent). The torso uses the shoulders
without the hips (and the reverse) where only one pair is visible, and stands upright facing the
camera where neither is.

**Accuracy** (`tests/test_mediapipe_regressors.py`: 8 random plausible poses of the embedded model,
any heading, synthetic landmarks made from the posed model's joints): arm, leg and hand-on-arm
bone directions < 0.001 deg (exact by construction); the feet (heel and toe are skinned vertex
keypoints, not rigid with the ankle) 1.2 deg mean, 7.8 max; torso and head (hip line, shoulder
line, pelvis -> neck, ear line, neck -> nose) 1.2 deg mean, 5.5 max (the spine's bend is split
evenly, whatever the true split); the hands' global orientation 0.015 deg, finger bones < 0.01 deg
mean, 0.5 max, also after copy-and-paste. Noise passes through, not amplified (a direction's error
is about the noise over the bone's length): with Gaussian noise of 1 cm per coordinate on the pose
landmarks, limb bones are off 5 deg mean (18 max), torso and head 5 (11); with 2.5 mm on the hand
landmarks, the pasted finger bones 9 deg mean (33 max). Real MediaPipe landmarks carry their own,
larger errors; the optimisation stage refines the result.
**Speed** (2-core CPU, shared, after compilation): body 0.85 ms for one person, 0.14 ms per person
batched (8); a hand 0.70 ms alone, 0.11 ms batched. Compilation takes ~5-10 s per shape.

Every function takes one person (one hand); batch with `jax.vmap(fn, in_axes=(None, 0, 0))` (body)
or `jax.vmap(functools.partial(fn, side=side), in_axes=(None, 0))` (hand; `side` is static).
`hand_predictions_from_world_landmarks` predicts hands of both sides in one batch (the side traced).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..body import skeleton
from ..body.body_model import SmplxModel
from ..body.hand_model import NUM_HAND_BETAS, HandParams
from ..geometry.camera import DEFAULT_BODY_CAMERA, DEFAULT_HAND_CAMERA, UPRIGHT
from ..geometry.rotation import matrix_to_axis_angle
from .outputs import BodyPrediction, HandPrediction

__all__ = [
    "FINGER_FLEXION_LIMITS",
    "NEUTRAL_ARM_ANGLE",
    "POSE_LANDMARKS",
    "VISIBILITY_THRESHOLD",
    "body_prediction_from_world_landmarks",
    "body_rotmats_from_world_landmarks",
    "hand_params_from_world_landmarks",
    "hand_prediction_from_world_landmarks",
    "hand_predictions_from_world_landmarks",
]

POSE_LANDMARKS = {
    "nose": 0, "left_ear": 7, "right_ear": 8, "left_shoulder": 11, "right_shoulder": 12,
    "left_elbow": 13, "right_elbow": 14, "left_wrist": 15, "right_wrist": 16,
    "left_pinky": 17, "right_pinky": 18, "left_index": 19, "right_index": 20,
    "left_hip": 23, "right_hip": 24, "left_knee": 25, "right_knee": 26,
    "left_ankle": 27, "right_ankle": 28, "left_heel": 29, "right_heel": 30,
    "left_foot_index": 31, "right_foot_index": 32,
}
"""The MediaPipe pose landmarks used here (index among the 33; "left" is the person's left)."""

_POSE_TO_MODEL = {
    "nose": "nose", "left_ear": "lear", "right_ear": "rear",
    "left_shoulder": "left_shoulder", "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow", "right_elbow": "right_elbow",
    "left_wrist": "left_wrist", "right_wrist": "right_wrist",
    "left_pinky": "left_pinky1", "right_pinky": "right_pinky1",
    "left_index": "left_index1", "right_index": "right_index1",
    "left_hip": "left_hip", "right_hip": "right_hip", "left_knee": "left_knee", "right_knee": "right_knee",
    "left_ankle": "left_ankle", "right_ankle": "right_ankle",
    "left_heel": "LHeel", "right_heel": "RHeel", "left_foot_index": "LBigToe", "right_foot_index": "RBigToe",
}
"""The model keypoint (skeleton or vertex joint) whose rest position stands for each landmark
(the keypoint tables' correspondences; the hips and the hand points are approximate)."""

_MODEL_INDEX = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
_MODEL_INDEX.update({name: skeleton.NUM_JOINTS + i for i, name in enumerate(skeleton.VERTEX_JOINT_NAMES)})

VISIBILITY_THRESHOLD = 0.5
"""Below this MediaPipe visibility a landmark is ignored and its limb held neutral."""
NEUTRAL_ARM_ANGLE = 1.3
"""Radians the neutral arm is lowered from the T-pose (about the body's front axis): hanging down,
clear of the body."""
_HINGE_BLEND = 0.25
"""Weight of the twist-free default hinge axis against `upper x lower` (|.| = sin of the bend): a
limb bent less than ~15 deg keeps mostly the default twist."""
FINGER_FLEXION_LIMITS = ((-0.5, 1.9, 0.6), (-0.15, 2.0, 0.35), (-0.15, 1.7, 0.35))
"""(min flexion, max flexion, max |spread|) radians for the knuckle (MCP), middle (PIP) and end
(DIP) joints of the four fingers; flexion is toward the palm. The thumb's joints are not clamped."""

_HI = jax.lax.Precision.HIGHEST


# ----------------------------------------------------------------------------------------------
# Small safe geometry, batched over leading axes (one array op for all joints of a level keeps the
# compiled program small)


def _dot(a: Array, b: Array) -> Array:
    return jnp.sum(a * b, axis=-1)


def _matmul(a: Array, b: Array) -> Array:
    return jnp.matmul(a, b, precision=_HI)


def _matvec(m: Float[Array, "*n 3 3"], v: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
    return jnp.matmul(m, v[..., None], precision=_HI)[..., 0]


def _transpose(m: Array) -> Array:
    return jnp.swapaxes(m, -1, -2)


def _unit(v: Float[Array, "*n 3"], eps: float = 1e-6) -> tuple[Float[Array, "*n 3"], Array]:
    """`(v / |v|, |v| > eps)`; where `|v| <= eps` the first is finite but meaningless."""
    n2 = _dot(v, v)[..., None]
    ok = n2 > eps * eps
    return v / jnp.sqrt(jnp.where(ok, n2, 1.0)), ok[..., 0]


def _frame(primary: Float[Array, "*n 3"], secondary: Float[Array, "*n 3"]) -> tuple[Float[Array, "*n 3 3"], Array]:
    """The right-handed orthonormal frame (columns) of a primary direction and a secondary one
    made perpendicular to it (Gram-Schmidt), and whether both were well defined."""
    e1, ok1 = _unit(primary)
    e2, ok2 = _unit(secondary - _dot(secondary, e1)[..., None] * e1)
    return jnp.stack([e1, e2, jnp.cross(e1, e2)], axis=-1), ok1 & ok2


def _frame_rotations(obs_primary, obs_secondary, rest_primary, rest_secondary) -> tuple[Array, Array]:
    """The global rotations `G = F_obs F_rest^T` taking rest pairs of directions to observed ones,
    and whether the observed pair was well defined (where not, the caller keeps the joint at rest)."""
    rest, _ = _frame(rest_primary, rest_secondary)
    observed, ok = _frame(obs_primary, obs_secondary)
    return _matmul(observed, _transpose(rest)), ok


def _skew(w: Float[Array, "*n 3"]) -> Float[Array, "*n 3 3"]:
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)


def _swing(d: Float[Array, "*n 3"], v: Float[Array, "*n 3"]) -> Float[Array, "*n 3 3"]:
    """The smallest rotation taking the unit vector `d` to the unit vector `v` (a half turn about an
    axis perpendicular to `d` when they are opposite)."""
    c = _dot(d, v)[..., None, None]
    k = _skew(jnp.cross(d, v))
    opposite = c < -1.0 + 1e-6
    eye = jnp.broadcast_to(jnp.eye(3, dtype=d.dtype), k.shape)
    rotation = eye + k + _matmul(k, k) / jnp.where(opposite, 1.0, 1.0 + c)
    # A perpendicular: d crossed with one of two fixed axes (d is parallel to at most one of them).
    first = jnp.cross(d, jnp.broadcast_to(jnp.asarray([0.6, 0.8, 0.0], d.dtype), d.shape))
    second = jnp.cross(d, jnp.broadcast_to(jnp.asarray([0.0, 0.6, 0.8], d.dtype), d.shape))
    u, _ = _unit(jnp.where((_dot(first, first) > 0.1)[..., None], first, second))
    return jnp.where(opposite, 2.0 * u[..., :, None] * u[..., None, :] - eye, rotation)


def _fraction(relative: Float[Array, "n 3 3"], parts: Float[Array, "n"]) -> Float[Array, "n 3 3"]:
    """The rotations whose `parts`-th powers are `relative`: the same axis, the angle divided
    (from the antisymmetric part and the trace; meant for angles well below pi)."""
    w = 0.5 * jnp.stack([relative[:, 2, 1] - relative[:, 1, 2], relative[:, 0, 2] - relative[:, 2, 0],
                         relative[:, 1, 0] - relative[:, 0, 1]], axis=-1)  # sin(angle) axis
    axis, ok = _unit(w, eps=1e-9)
    angle = jnp.arctan2(jnp.sqrt(_dot(w, w)), 0.5 * (jnp.trace(relative, axis1=1, axis2=2) - 1.0))
    k = _skew(jnp.where(ok[:, None], axis, 0.0))
    step = (angle / parts)[:, None, None]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=relative.dtype), k.shape)
    return eye + jnp.sin(step) * k + (1.0 - jnp.cos(step)) * _matmul(k, k)


def _clean(points: Float[Array, "N 3"], visibility: Float[Array, "N"]) -> tuple[Array, Array]:
    """NaN / inf landmarks set to 0 and made invisible; NaN visibilities count as 0."""
    finite = jnp.all(jnp.isfinite(points), axis=-1)
    points = jnp.where(finite[:, None], points, 0.0)
    visibility = jnp.where(finite & jnp.isfinite(visibility), visibility, 0.0)
    return points, visibility


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------------------------
# The body


def _rest_points(model: SmplxModel) -> Float[Array, "76 3"]:
    """The 55 rest skeleton joints then the 21 rest vertex joints (zero shape and pose, model frame)."""
    num_vj = len(skeleton.VERTEX_JOINT_IDS)
    return jnp.concatenate([model.J_template, model.keypoint_v_template[:num_vj]])


def _pairs(template: str, table: dict) -> np.ndarray:
    return np.array([table[template.format(side)] for side in skeleton.HAND_ORDER], np.int32)


def _pose(name: str) -> np.ndarray:
    """Left and right MediaPipe indices of a landmark (`"{}_elbow"`)."""
    return _pairs(name, POSE_LANDMARKS)


def _model(name: str) -> np.ndarray:
    """Left and right model keypoint (127-joint index) standing for a landmark."""
    return _pairs(name, {k: _MODEL_INDEX[v] for k, v in _POSE_TO_MODEL.items()})


def _joint(name: str) -> np.ndarray:
    """Left and right SMPL-X skeleton joints (`"{}_collar"`)."""
    return _pairs(name, _MODEL_INDEX)


# The four hinged limbs, batched: left arm, right arm, left leg, right leg.
_LIMB_TOP = np.concatenate([_pose("{}_shoulder"), _pose("{}_hip")])
_LIMB_MID = np.concatenate([_pose("{}_elbow"), _pose("{}_knee")])
_LIMB_END = np.concatenate([_pose("{}_wrist"), _pose("{}_ankle")])
_LIMB_JOINTS = np.stack([np.concatenate([_joint("{}_shoulder"), _joint("{}_hip")]),
                         np.concatenate([_joint("{}_elbow"), _joint("{}_knee")]),
                         np.concatenate([_joint("{}_wrist"), _joint("{}_ankle")])])
"""(3, 4) the limbs' top, middle and end skeleton joints."""
_LIMB_FRONT = np.array([[0.0, 0.0, 1.0]] * 2 + [[0.0, 0.0, -1.0]] * 2)
"""Where each limb's lower bone bends at rest (model frame): elbows forward, knees backward."""
_LIMB_NEUTRAL = np.stack([_rotation_z(-NEUTRAL_ARM_ANGLE), _rotation_z(NEUTRAL_ARM_ANGLE), np.eye(3), np.eye(3)])
"""The local rotation of an unseen limb's top joint: arms hanging down, legs straight."""
_PARENTS = np.array(skeleton.PARENTS[1:22], np.int32)


@jax.jit
def body_rotmats_from_world_landmarks(
    model: SmplxModel, pose_world: Float[Array, "33 3"], visibility: Float[Array, "33"]
) -> Float[Array, "24 3 3"]:
    """SMPL body rotations from MediaPipe's pose world landmarks (closed form, see the module docstring).

    Args:
      model: the body model (its rest skeleton, zero shape, gives the rest bone directions).
      pose_world: (33, 3) MediaPipe pose world landmarks: metres, hip-centred, x image-right, y
        down, z away from the camera (the camera frame). Only directions are used.
      visibility: (33,) MediaPipe visibility in [0, 1]; landmarks below `VISIBILITY_THRESHOLD` (or
        non-finite) are ignored and their limbs held neutral.
    Returns:
      (24, 3, 3) in `BodyPrediction.rotmats` layout: row 0 the global orientation (camera frame;
      `UPRIGHT` standing upright facing the camera), rows 1..21 the SMPL-X body joints' rotations
      relative to their parents, rows 22, 23 (the palms) identity. Dtype of the model's arrays.
    """
    if pose_world.shape != (33, 3) or visibility.shape != (33,):
        raise ValueError(f"expected pose_world (33, 3) and visibility (33,) of one person, got "
                         f"{pose_world.shape} and {visibility.shape}; batch with jax.vmap")
    dtype = model.J_template.dtype
    points, vis = _clean(pose_world.astype(dtype), visibility.astype(dtype))
    seen = vis >= VISIBILITY_THRESHOLD
    rest = _rest_points(model)
    eye = jnp.eye(3, dtype=dtype)
    upright = jnp.asarray(UPRIGHT, dtype)
    const = lambda a: jnp.asarray(a, dtype)  # noqa: E731

    def centre(p, ids):  # midpoint of a left/right pair
        return 0.5 * (p[ids[0]] + p[ids[1]])

    def line(p, ids):  # left minus right
        return p[ids[0]] - p[ids[1]]

    # One batch of frames: pelvis (hip line, then the torso's up), chest (shoulder line, up), head
    # (ear line, then ear centre -> nose), wrists (wrist -> knuckle centre, then pinky -> index),
    # ankles (heel -> foot index, then heel -> ankle).
    hips, shoulders, ears, nose = _pose("{}_hip"), _pose("{}_shoulder"), _pose("{}_ear"), POSE_LANDMARKS["nose"]
    index, pinky, heel, toe = _pose("{}_index"), _pose("{}_pinky"), _pose("{}_heel"), _pose("{}_foot_index")
    m_hips, m_shoulders, m_ears, m_nose = _model("{}_hip"), _model("{}_shoulder"), _model("{}_ear"), _MODEL_INDEX["nose"]
    m_index, m_pinky, m_heel, m_toe = _model("{}_index"), _model("{}_pinky"), _model("{}_heel"), _model("{}_foot_index")
    wrists, ankles = _LIMB_JOINTS[2, :2], _LIMB_JOINTS[2, 2:]
    hips_ok, shoulders_ok = jnp.all(seen[hips]), jnp.all(seen[shoulders])

    def parts(p, hip, shoulder, ear, nose_id, wrist, idx, pnk, hl, tp, ankle):
        up = centre(p, shoulder) - centre(p, hip)
        hip_line, shoulder_line = line(p, hip), line(p, shoulder)
        primary = jnp.concatenate([jnp.stack([hip_line, shoulder_line, line(p, ear)]),
                                   0.5 * (p[idx] + p[pnk]) - p[wrist], p[tp] - p[hl]])
        secondary = jnp.concatenate([jnp.stack([up, up, p[nose_id] - centre(p, ear)]),
                                     p[idx] - p[pnk], p[ankle] - p[hl]])
        return primary, secondary, hip_line, shoulder_line

    obs_p, obs_s, hip_line, shoulder_line = parts(points, hips, shoulders, ears, nose, _LIMB_END[:2], index, pinky,
                                                  heel, toe, _LIMB_END[2:])
    # Only one pair of the torso seen: its line stands in for the other's.
    obs_p = obs_p.at[0].set(jnp.where(hips_ok, hip_line, shoulder_line))
    obs_p = obs_p.at[1].set(jnp.where(shoulders_ok, shoulder_line, hip_line))
    rest_p, rest_s, _, _ = parts(rest, m_hips, m_shoulders, m_ears, m_nose, wrists, m_index, m_pinky, m_heel, m_toe,
                                 ankles)
    frames, frames_ok = _frame_rotations(obs_p, obs_s, rest_p, rest_s)

    pelvis = jnp.where(frames_ok[0] & (hips_ok | shoulders_ok), frames[0], upright)
    chest = jnp.where(frames_ok[1] & (hips_ok | shoulders_ok), frames[1], pelvis)
    head = jnp.where(frames_ok[2] & seen[nose] & jnp.all(seen[ears]), frames[2], chest)

    # Spine1-3 share the pelvis-to-chest rotation in thirds, neck and head the chest-to-head one in halves.
    steps = _fraction(jnp.stack([_matmul(pelvis.T, chest), _matmul(chest.T, head)]), const([3.0, 2.0]))
    g = [eye] * 22  # global rotation of each body joint
    g[0] = pelvis
    g[3] = _matmul(g[0], steps[0])
    g[6] = _matmul(g[3], steps[0])
    g[9] = _matmul(g[6], steps[0])
    g[13] = g[14] = g[9]  # collars at rest
    g[12] = _matmul(g[9], steps[1])
    g[15] = _matmul(g[12], steps[1])

    # The four limbs: the top bone with the hinge axis `upper x lower` (blended with the twist-free
    # default), the lower bone with the same hinge, so that it bends only about it, one way round.
    top, mid, end = (rest[ids] for ids in _LIMB_JOINTS)
    upper_rest, lower_rest = mid - top, end - mid
    hinge_rest, _ = _unit(jnp.cross(upper_rest, const(_LIMB_FRONT)))
    parent = jnp.stack([g[9], g[9], pelvis, pelvis])  # collars (at rest), pelvis
    carried = _matvec(parent, _unit(upper_rest)[0])
    (u, f), (u_ok, f_ok) = _unit(jnp.stack([points[_LIMB_MID] - points[_LIMB_TOP],
                                            points[_LIMB_END] - points[_LIMB_MID]]))
    u = jnp.where(u_ok[:, None], u, carried)
    default_hinge = _matvec(_matmul(_swing(carried, u), parent), hinge_rest)
    hinge = jnp.cross(u, f) + _HINGE_BLEND * default_hinge
    limbs, limbs_ok = _frame_rotations(jnp.concatenate([u, f]), jnp.concatenate([hinge, hinge]),
                                       jnp.concatenate([upper_rest, lower_rest]),
                                       jnp.concatenate([hinge_rest, hinge_rest]))
    upper_ok = seen[_LIMB_TOP] & seen[_LIMB_MID] & u_ok & limbs_ok[:4]
    lower_ok = upper_ok & seen[_LIMB_END] & limbs_ok[4:] & f_ok
    g_upper = jnp.where(upper_ok[:, None, None], limbs[:4], _matmul(parent, const(_LIMB_NEUTRAL)))
    g_lower = jnp.where(lower_ok[:, None, None], limbs[4:], g_upper)

    # Wrists and ankles (their frames above); the toes at rest.
    ends_ok = lower_ok & frames_ok[3:] & jnp.concatenate([seen[index] & seen[pinky], seen[heel] & seen[toe]])
    ends = jnp.where(ends_ok[:, None, None], frames[3:], g_lower)

    for k in range(4):
        g[_LIMB_JOINTS[0, k]], g[_LIMB_JOINTS[1, k]], g[_LIMB_JOINTS[2, k]] = g_upper[k], g_lower[k], ends[k]
    for foot, ankle in zip(_joint("{}_foot"), ankles):
        g[foot] = g[ankle]

    g = jnp.stack(g)
    local = _matmul(_transpose(g[_PARENTS]), g[1:])
    return jnp.concatenate([g[:1], local, jnp.broadcast_to(eye, (2, 3, 3))])


@jax.jit
def body_prediction_from_world_landmarks(
    model: SmplxModel, pose_world: Float[Array, "33 3"], visibility: Float[Array, "33"]
) -> BodyPrediction:
    """`body_rotmats_from_world_landmarks` as the body module's `BodyPrediction`.

    Returns:
      rotmats (24, 3, 3) (camera frame), betas (10,) zero, camera `DEFAULT_BODY_CAMERA` (the
      pipeline fits the body camera to the 2D keypoints).
    """
    rotmats = body_rotmats_from_world_landmarks(model, pose_world, visibility)
    return BodyPrediction(rotmats=rotmats, betas=jnp.zeros(10, rotmats.dtype),
                          camera=jnp.asarray(DEFAULT_BODY_CAMERA, rotmats.dtype))


# ----------------------------------------------------------------------------------------------
# The hands

_FINGER_ORDER = ("index", "middle", "pinky", "ring", "thumb")
"""SMPL-X's finger order in `hand_pose` (three rows each, knuckle first)."""
_FINGER_LANDMARKS = np.array([[5, 6, 7, 8], [9, 10, 11, 12], [17, 18, 19, 20], [13, 14, 15, 16], [1, 2, 3, 4]],
                             np.int32)
"""(5, 4) per finger in `_FINGER_ORDER`, its MediaPipe / OpenPose hand landmarks, knuckle to tip."""
_HAND_JOINTS = np.array([skeleton.LEFT_HAND_OPENPOSE_JOINTS, skeleton.RIGHT_HAND_OPENPOSE_JOINTS], np.int32)
"""(2, 21) the left and right hands' skeleton joints in OpenPose's (MediaPipe's) hand order."""
_FINGER_LIMITS = np.array([[FINGER_FLEXION_LIMITS[k]] * 4 + [(-3.0, 3.0, np.pi / 2)] for k in range(3)])
"""(3, 5, 3) limits per level and finger; the thumb's leave every direction as it is (short of
the opposite one)."""


@functools.partial(jax.jit, static_argnames="side")
def hand_params_from_world_landmarks(
    model: SmplxModel, hand_world: Float[Array, "21 3"], side: str
) -> HandParams:
    """SMPL-X hand parameters of one hand from MediaPipe's hand world landmarks (closed form).

    Args:
      model: the body model (its rest hand skeleton and mean hand).
      hand_world: (21, 3) MediaPipe hand world landmarks (0 wrist, 1-4 thumb, 5-8 index, 9-12
        middle, 13-16 ring, 17-20 pinky: OpenPose's hand order), metres, camera axes (x right, y
        down, z away). Only directions are used; non-finite points leave their joints at rest.
      side: static, "left" or "right": the person's hand these landmarks are of (MediaPipe's
        handedness label assumes a mirrored, selfie image: on a camera image its "Left" is the
        person's right hand).
    Returns:
      `HandParams` of the physical hand of that side, in the convention `copy_and_paste` and the
      side's `HandModel` take (a left hand *un-flipped*: the left hand's own parameters):
      `global_orient` (3,) the wrist's global rotation, axis-angle, camera frame (the frame of the
      body's `rotmats[0]`); `hand_pose` (15, 3) the finger rotations relative to their parents in
      SMPL-X order (index, middle, pinky, ring, thumb; 1-3 each), offsets from the model's mean hand
      (`full_pose` adds it back); `betas` (model.num_betas,) zero.
    """
    if side not in skeleton.HAND_ORDER:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    if hand_world.shape != (21, 3):
        raise ValueError(f"expected hand_world (21, 3) of one hand, got {hand_world.shape}; batch with jax.vmap")
    return _hand_params(model, hand_world, jnp.asarray(side == "right"))


def _hand_params(model: SmplxModel, hand_world: Float[Array, "21 3"], right: Bool[Array, ""]) -> HandParams:
    """`hand_params_from_world_landmarks` with the side traced (`right`: the right hand, else the
    left), so that one program serves hands of both sides."""
    dtype = model.J_template.dtype
    points, _ = _clean(hand_world.astype(dtype), jnp.ones(21, dtype))
    joint_ids = jnp.where(right, _HAND_JOINTS[1], _HAND_JOINTS[0])
    rest = _rest_points(model)[joint_ids]  # (21, 3) the flat hand, OpenPose order
    limits = jnp.asarray(_FINGER_LIMITS, dtype)

    wrist, wrist_ok = _frame_rotations(points[9] - points[0], points[5] - points[17],
                                       rest[9] - rest[0], rest[5] - rest[17])
    wrist = jnp.where(wrist_ok, wrist, jnp.eye(3, dtype=dtype))
    # The palm side at rest, where the fingers curl (right hand: index x pinky; the left mirrors).
    palm = jnp.cross(rest[5] - rest[0], rest[17] - rest[0]) * jnp.where(right, 1.0, -1.0).astype(dtype)
    # Per level (knuckles, middle joints, end joints) and finger: the rest bone, its curl direction
    # (toward the palm, perpendicular to it), its flexion axis and the observed bone (camera frame).
    joint, child = _FINGER_LANDMARKS[:, :3].T, _FINGER_LANDMARKS[:, 1:].T  # (3, 5)
    d, _ = _unit(rest[child] - rest[joint])
    curl, _ = _unit(palm[None, None, :] - _dot(palm[None, None, :], d)[..., None] * d)
    axis = jnp.cross(d, curl)
    bone, bone_ok = _unit(points[child] - points[joint])
    parent = jnp.broadcast_to(wrist, (5, 3, 3))
    local = []
    for level in range(3):
        v = _matvec(_transpose(parent), bone[level])  # the observed bone in the parent's frame
        v = jnp.where(bone_ok[level][:, None], v, d[level])
        dl, cl, al = d[level], curl[level], axis[level]
        # The bone's flexion toward the palm and its spread, clamped, then the swing to that direction.
        flexion = jnp.clip(jnp.arctan2(_dot(v, cl), _dot(v, dl)), limits[level, :, 0], limits[level, :, 1])
        spread = jnp.clip(jnp.arcsin(jnp.clip(_dot(v, al), -1.0, 1.0)), -limits[level, :, 2], limits[level, :, 2])
        target = jnp.cos(spread)[:, None] * (jnp.cos(flexion)[:, None] * dl + jnp.sin(flexion)[:, None] * cl) \
            + jnp.sin(spread)[:, None] * al
        local.append(_swing(dl, target))
        parent = _matmul(parent, local[-1])
    local = jnp.stack(local, axis=1).reshape(15, 3, 3)  # (finger, level) -> hand_pose rows
    axis_angles = jax.vmap(matrix_to_axis_angle)(jnp.concatenate([wrist[None], local]))
    mean = jnp.where(right, model.right_hand_mean, model.left_hand_mean)
    return HandParams(global_orient=axis_angles[0], hand_pose=axis_angles[1:] - mean,
                      betas=jnp.zeros(model.num_betas, dtype))


@functools.partial(jax.jit, static_argnames="side")
def hand_prediction_from_world_landmarks(
    model: SmplxModel, hand_world: Float[Array, "21 3"], side: str
) -> HandPrediction:
    """`hand_params_from_world_landmarks` as the hand module's `HandPrediction` (a left hand in the
    un-flipped left-hand convention, as `PersonPrediction.left_hand` holds it).

    Returns:
      camera `DEFAULT_HAND_CAMERA`, params with 10 zero betas (the regressor's size).
    """
    return _as_hand_prediction(hand_params_from_world_landmarks(model, hand_world, side))


def _as_hand_prediction(params: HandParams) -> HandPrediction:
    params = params._replace(betas=jnp.zeros(NUM_HAND_BETAS, params.betas.dtype))
    return HandPrediction(camera=jnp.asarray(DEFAULT_HAND_CAMERA, params.betas.dtype), params=params)


@jax.jit
def hand_predictions_from_world_landmarks(
    model: SmplxModel, hand_world: Float[Array, "N 21 3"], right: Bool[Array, "N"]
) -> HandPrediction:
    """`hand_prediction_from_world_landmarks` of N hands of either side in one program: hand n is
    the person's right hand where `right[n]`, else the left (un-flipped). Equal to the per-hand
    predictions; the side being traced, one compiled program per N serves every mix of sides.

    Returns:
      `HandPrediction` with a leading axis of N.
    """
    if hand_world.ndim != 3 or hand_world.shape[1:] != (21, 3) or right.shape != hand_world.shape[:1]:
        raise ValueError(f"expected hand_world (N, 21, 3) and right (N,), got {hand_world.shape} and {right.shape}")
    return jax.vmap(lambda points, r: _as_hand_prediction(_hand_params(model, points, r)))(hand_world, right)
