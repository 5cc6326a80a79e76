"""2D keypoint sets and their SMPL-X counterparts, one table per detector.

Each set lists, per detector keypoint, the SMPL-X joint it corresponds to (an index into the 127
joints of `smplx_joints`: 55 skeleton joints, then the 21 vertex joints, see `skeleton.py`) or
`None` where the model has no counterpart, and the part it belongs to (`body`, `left_hand`,
`right_hand`), which selects its objective weight. Keypoint order is the detector's: OpenPose
JSON's `pose_keypoints_2d`, `hand_left_keypoints_2d`, `hand_right_keypoints_2d` concatenated;
MediaPipe's 33 pose landmarks, then its left- and right-hand landmarks.

Correspondences are approximate where the detector's point is not a model joint: OpenPose's
hips and MidHip sit a little off SMPL-X's hip joints and pelvis, and MediaPipe's pose landmarks for
the hands (pinky, index, thumb) are knuckles. These get a reduced `weights` entry; points with no
counterpart (MediaPipe's inner/outer eye corners and mouth) get `None`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..body import skeleton

__all__ = ["KEYPOINT_PARTS", "KeypointSet", "MEDIAPIPE_HOLISTIC", "OPENPOSE_BODY25_HANDS", "keypoint_set"]

KEYPOINT_PARTS = ("body", "left_hand", "right_hand")

_J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
_J.update({name: skeleton.NUM_JOINTS + i for i, name in enumerate(skeleton.VERTEX_JOINT_NAMES)})


@dataclasses.dataclass(frozen=True)
class KeypointSet:
    """A detector's keypoints mapped to SMPL-X joints (static data: hashable, never traced)."""

    name: str
    keypoint_names: tuple[str, ...]
    joint_ids: tuple[int | None, ...]
    """SMPL-X joint (index into the 127 joints, < 76) per keypoint; None: no counterpart."""
    parts: tuple[int, ...]
    """Index into `KEYPOINT_PARTS` per keypoint."""
    weights: tuple[float, ...]
    """Per-keypoint weight (1 for exact correspondences, less for approximate ones, 0 for None)."""

    def __post_init__(self):
        n = len(self.keypoint_names)
        if not (len(self.joint_ids) == len(self.parts) == len(self.weights) == n):
            raise ValueError(f"keypoint set {self.name!r}: table columns differ in length")
        for j in self.joint_ids:
            if j is not None and not 0 <= j < skeleton.NUM_JOINTS + len(skeleton.VERTEX_JOINT_IDS):
                raise ValueError(f"keypoint set {self.name!r}: joint {j} is not a skeleton or vertex joint")

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoint_names)

    @property
    def model_joint_ids(self) -> np.ndarray:
        """(K,) int joint ids with 0 standing in for None (its weight is 0)."""
        return np.array([0 if j is None else j for j in self.joint_ids], np.int32)

    @property
    def weight_array(self) -> np.ndarray:
        """(K,) float weights, 0 where there is no counterpart."""
        return np.array([0.0 if j is None else w for j, w in zip(self.joint_ids, self.weights)])

    def part_mask(self, part: str) -> np.ndarray:
        """(K,) bool, the keypoints of one part."""
        return np.asarray(self.parts) == KEYPOINT_PARTS.index(part)


def _hand_rows(side: str, prefix: str) -> list[tuple[str, int | None, str, float]]:
    ids = skeleton.LEFT_HAND_OPENPOSE_JOINTS if side == "left" else skeleton.RIGHT_HAND_OPENPOSE_JOINTS
    names = ["wrist"] + [f"{f}{k}" for f in ("thumb", "index", "middle", "ring", "pinky") for k in range(1, 5)]
    return [(f"{prefix}{name}", joint, f"{side}_hand", 1.0) for name, joint in zip(names, ids)]


def _build(name: str, rows: list[tuple[str, int | None, str, float]]) -> KeypointSet:
    return KeypointSet(
        name=name,
        keypoint_names=tuple(r[0] for r in rows),
        joint_ids=tuple(r[1] for r in rows),
        parts=tuple(KEYPOINT_PARTS.index(r[2]) for r in rows),
        weights=tuple(r[3] for r in rows),
    )


_APPROX = 0.5  # weight of approximate correspondences

_BODY25 = [
    ("Nose", "nose"), ("Neck", "neck"), ("RShoulder", "right_shoulder"), ("RElbow", "right_elbow"),
    ("RWrist", "right_wrist"), ("LShoulder", "left_shoulder"), ("LElbow", "left_elbow"),
    ("LWrist", "left_wrist"), ("MidHip", "pelvis"), ("RHip", "right_hip"), ("RKnee", "right_knee"),
    ("RAnkle", "right_ankle"), ("LHip", "left_hip"), ("LKnee", "left_knee"), ("LAnkle", "left_ankle"),
    ("REye", "reye"), ("LEye", "leye"), ("REar", "rear"), ("LEar", "lear"),
    ("LBigToe", "LBigToe"), ("LSmallToe", "LSmallToe"), ("LHeel", "LHeel"),
    ("RBigToe", "RBigToe"), ("RSmallToe", "RSmallToe"), ("RHeel", "RHeel"),
]
_BODY25_APPROX = {"MidHip", "RHip", "LHip"}

OPENPOSE_BODY25_HANDS = _build(
    "openpose_body25_hands",
    [(kp, _J[j], "body", _APPROX if kp in _BODY25_APPROX else 1.0) for kp, j in _BODY25]
    + _hand_rows("left", "hand_left_") + _hand_rows("right", "hand_right_"),
)
"""OpenPose BODY_25 (25) + left hand (21) + right hand (21) = 67 keypoints, JSON order."""

_MEDIAPIPE_POSE = [
    ("nose", "nose", 1.0), ("left_eye_inner", None, 0.0), ("left_eye", "leye", 1.0),
    ("left_eye_outer", None, 0.0), ("right_eye_inner", None, 0.0), ("right_eye", "reye", 1.0),
    ("right_eye_outer", None, 0.0), ("left_ear", "lear", 1.0), ("right_ear", "rear", 1.0),
    ("mouth_left", None, 0.0), ("mouth_right", None, 0.0),
    ("left_shoulder", "left_shoulder", 1.0), ("right_shoulder", "right_shoulder", 1.0),
    ("left_elbow", "left_elbow", 1.0), ("right_elbow", "right_elbow", 1.0),
    ("left_wrist", "left_wrist", 1.0), ("right_wrist", "right_wrist", 1.0),
    ("left_pinky", "left_pinky1", _APPROX), ("right_pinky", "right_pinky1", _APPROX),
    ("left_index", "left_index1", _APPROX), ("right_index", "right_index1", _APPROX),
    ("left_thumb", "left_thumb2", _APPROX), ("right_thumb", "right_thumb2", _APPROX),
    ("left_hip", "left_hip", _APPROX), ("right_hip", "right_hip", _APPROX),
    ("left_knee", "left_knee", 1.0), ("right_knee", "right_knee", 1.0),
    ("left_ankle", "left_ankle", 1.0), ("right_ankle", "right_ankle", 1.0),
    ("left_heel", "LHeel", 1.0), ("right_heel", "RHeel", 1.0),
    ("left_foot_index", "LBigToe", 1.0), ("right_foot_index", "RBigToe", 1.0),
]

MEDIAPIPE_HOLISTIC = _build(
    "mediapipe_holistic",
    [(kp, None if j is None else _J[j], "body", w) for kp, j, w in _MEDIAPIPE_POSE]
    + _hand_rows("left", "left_hand_") + _hand_rows("right", "right_hand_"),
)
"""MediaPipe pose (33) + left hand (21) + right hand (21) = 75 landmarks. MediaPipe's hand
landmark order (wrist, thumb CMC/MCP/IP/tip, index MCP/PIP/DIP/tip, ...) is OpenPose's hand order."""

_SETS = {s.name: s for s in (OPENPOSE_BODY25_HANDS, MEDIAPIPE_HOLISTIC)}


def keypoint_set(name: str) -> KeypointSet:
    """A keypoint set by name (`openpose_body25_hands`, `mediapipe_holistic`)."""
    try:
        return _SETS[name]
    except KeyError:
        raise ValueError(f"unknown keypoint set {name!r}; known: {', '.join(sorted(_SETS))}") from None
