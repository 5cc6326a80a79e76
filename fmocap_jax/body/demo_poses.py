"""A few named whole-body poses (body and fingers), for demos, notebooks and tests.

Rotation vectors in radians in the SMPL-X frame (y up, +z front, the body's left is +x). In the
rest T-pose the left arm points along +x and the right along -x, palms down; so for the left hand
a finger curl is a rotation about -z and for the right hand about +z (the mirror image).
"""

from __future__ import annotations

import numpy as np

from . import skeleton

_J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
_FINGERS = ("index", "middle", "ring", "pinky")


def _curl_hand(side: str, amount: float) -> dict[str, tuple[float, float, float]]:
    """Finger flexion of every joint by `amount` radians (thumb folded across the palm)."""
    sign = -1.0 if side == "left" else 1.0
    rotations = {f"{side}_{finger}{k}": (0.0, 0.0, sign * amount) for finger in _FINGERS for k in (1, 2, 3)}
    rotations[f"{side}_thumb1"] = (0.0, sign * 0.4 * amount, sign * 0.3 * amount)
    rotations[f"{side}_thumb2"] = (0.0, sign * 0.5 * amount, 0.0)
    rotations[f"{side}_thumb3"] = (0.0, sign * 0.5 * amount, 0.0)
    return rotations


def _spread_hand(side: str) -> dict[str, tuple[float, float, float]]:
    """An open hand with the fingers spread in the palm's plane."""
    sign = -1.0 if side == "left" else 1.0
    spread = {"index": 0.25, "middle": 0.05, "ring": -0.12, "pinky": -0.3}
    return {f"{side}_{f}1": (0.0, sign * s, 0.0) for f, s in spread.items()}


def _mirror(rotations: dict[str, tuple[float, float, float]]) -> dict[str, tuple[float, float, float]]:
    swap = lambda n: n.replace("left", "#").replace("right", "left").replace("#", "right")  # noqa: E731
    return {swap(n): (x, -y, -z) for n, (x, y, z) in rotations.items()}


_ARMS_DOWN = {"left_shoulder": (0.0, 0.0, -1.2), "left_elbow": (0.0, -0.2, 0.0)}
_ARMS_DOWN |= _mirror(_ARMS_DOWN)

POSES: dict[str, dict[str, tuple[float, float, float]]] = {
    "t_pose": {},
    "relaxed": _ARMS_DOWN | _curl_hand("left", 0.3) | _curl_hand("right", 0.3),
    "wave": {
        "left_shoulder": (0.0, 0.0, -1.2), "left_elbow": (0.0, -0.3, 0.0),
        "right_shoulder": (0.0, 0.0, -0.9), "right_elbow": (0.0, 1.8, 0.0),
        "neck": (0.0, -0.2, 0.0), "head": (0.1, -0.2, 0.0),
    } | _curl_hand("left", 1.2) | _spread_hand("right"),
    "step": {
        "left_hip": (-0.6, 0.0, 0.05), "left_knee": (0.9, 0.0, 0.0), "right_hip": (0.3, 0.0, -0.05),
        "right_knee": (0.2, 0.0, 0.0), "spine1": (0.1, 0.0, 0.0),
        "left_shoulder": (0.0, 0.4, -1.1), "right_shoulder": (0.0, 0.4, 1.1),
        "left_elbow": (0.0, -0.6, 0.0), "right_elbow": (0.0, 0.6, 0.0),
    } | _curl_hand("left", 0.6) | _curl_hand("right", 0.6),
    "boxing": {
        "left_shoulder": (0.0, -1.0, -0.6), "left_elbow": (0.0, -1.9, 0.0),
        "right_shoulder": (0.0, 1.2, 0.7), "right_elbow": (0.0, 1.2, 0.0),
        "spine2": (0.0, 0.3, 0.0), "left_hip": (-0.2, 0.0, 0.1), "left_knee": (0.3, 0.0, 0.0),
    } | _curl_hand("left", 1.5) | _curl_hand("right", 1.5),
}
"""Named poses: joint name -> rotation vector (joints not named stay at zero / the mean hand)."""


def pose_vector(name: str) -> np.ndarray:
    """The (55, 3) full pose of a named pose (before adding the model's mean hand pose)."""
    pose = np.zeros((skeleton.NUM_JOINTS, 3))
    for joint, rotation in POSES[name].items():
        pose[_J[joint]] = rotation
    return pose


def pose_params(model, name: str):
    """`SmplxParams` for a named pose on `model` (zero shape and expression)."""
    import jax.numpy as jnp

    from .body_model import SmplxParams

    p = jnp.asarray(pose_vector(name), jnp.float32)
    return SmplxParams.zeros(model)._replace(
        global_orient=p[0], body_pose=p[1:22], jaw_pose=p[22], leye_pose=p[23], reye_pose=p[24],
        left_hand_pose=p[25:40], right_hand_pose=p[40:55])
