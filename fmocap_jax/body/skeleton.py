"""The SMPL-X skeleton: joint names, the kinematic tree and the index sets that other modules share.

Everything here is static structure (Python tuples and ints), never traced. Facts from
`docs/smplx-format.md` and `docs/frankmocap-conventions.md`.
"""

from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
    "left_eye_smplhf", "right_eye_smplhf",
    "left_index1", "left_index2", "left_index3", "left_middle1", "left_middle2", "left_middle3",
    "left_pinky1", "left_pinky2", "left_pinky3", "left_ring1", "left_ring2", "left_ring3",
    "left_thumb1", "left_thumb2", "left_thumb3",
    "right_index1", "right_index2", "right_index3", "right_middle1", "right_middle2",
    "right_middle3", "right_pinky1", "right_pinky2", "right_pinky3", "right_ring1",
    "right_ring2", "right_ring3", "right_thumb1", "right_thumb2", "right_thumb3",
)
"""The 55 skeleton joints of SMPL-X, in model order."""

PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)
"""Parent of each of the 55 joints (`kintree_table[0]` of the official files); -1 for the root."""

NUM_JOINTS = 55
NUM_BODY_JOINTS = 21  # body_pose joints 1..21
NUM_HAND_JOINTS = 15  # per hand
NUM_POSE_BASIS = (NUM_JOINTS - 1) * 9  # 486

# Index ranges of the pose vector's parts, as joint indices.
GLOBAL_ORIENT_JOINT = 0
BODY_JOINTS = tuple(range(1, 22))
JAW_JOINT, LEFT_EYE_JOINT, RIGHT_EYE_JOINT = 22, 23, 24
LEFT_HAND_JOINTS = tuple(range(25, 40))
RIGHT_HAND_JOINTS = tuple(range(40, 55))
LEFT_WRIST, RIGHT_WRIST = 20, 21
WRIST_JOINTS = {"left": LEFT_WRIST, "right": RIGHT_WRIST}
"""SMPL-X joint index of each wrist, by side."""

HAND_ORDER = ("left", "right")
"""The two hands' names, and their order wherever the hands are stacked or listed by position (hand
`h` of a `(2, ...)` array, of `hands_present`, `hands_used` or a pair of boxes is `HAND_ORDER[h]`).
SMPL-X's own order: its left hand's joints (25-39) come before its right hand's (40-54)."""

VERTEX_JOINT_NAMES: tuple[str, ...] = (
    "nose", "reye", "leye", "rear", "lear",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
    "lthumb", "lindex", "lmiddle", "lring", "lpinky",
    "rthumb", "rindex", "rmiddle", "rring", "rpinky",
)
"""The 21 vertex joints that follow the 55 skeleton joints in the 127-joint output (smplx order)."""

VERTEX_JOINT_IDS: tuple[int, ...] = (
    9120, 9929, 9448, 616, 6,
    5770, 5780, 8846, 8463, 8474, 8635,
    5361, 4933, 5058, 5169, 5286,
    8079, 7669, 7794, 7905, 8022,
)
"""Vertex ids of the vertex joints in the official SMPL-X topology. The embedded model puts its own
keypoint vertices at these same ids, so that `smplx` and fmocap_jax agree on it too."""

NUM_LANDMARKS = 51
NUM_OUTPUT_JOINTS = NUM_JOINTS + len(VERTEX_JOINT_IDS) + NUM_LANDMARKS  # 127

# The 21 hand joints in OpenPose hand order: wrist, thumb1-3, thumb tip, index1-3, index tip,
# middle1-3, middle tip, ring1-3, ring tip, pinky1-3, pinky tip. Indices into the 127 joints.
_RIGHT_HAND_SOURCE = (RIGHT_WRIST, *RIGHT_HAND_JOINTS, 71, 72, 73, 74, 75)
_LEFT_HAND_SOURCE = (LEFT_WRIST, *LEFT_HAND_JOINTS, 66, 67, 68, 69, 70)
_OPENPOSE_HAND_ORDER = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
RIGHT_HAND_OPENPOSE_JOINTS: tuple[int, ...] = tuple(_RIGHT_HAND_SOURCE[i] for i in _OPENPOSE_HAND_ORDER)
LEFT_HAND_OPENPOSE_JOINTS: tuple[int, ...] = tuple(_LEFT_HAND_SOURCE[i] for i in _OPENPOSE_HAND_ORDER)
HAND_ORIGIN_JOINT = {"right": 40, "left": 25}
"""FrankMocap expresses hand outputs relative to the index-finger knuckle (`*_index1`)."""


def kinematic_chain(joint: int) -> tuple[int, ...]:
    """Joints from the root down to `joint` (inclusive), e.g. (0, 3, 6, 9, 14, 17, 19, 21) for 21."""
    chain = []
    while joint != -1:
        chain.append(joint)
        joint = PARENTS[joint]
    return tuple(reversed(chain))


def depth_levels(parents: tuple[int, ...] = PARENTS) -> tuple[tuple[int, ...], ...]:
    """Joints grouped by depth in the tree (root first), for level-wise forward kinematics."""
    depth = [0] * len(parents)
    for j, p in enumerate(parents):
        if p >= j and p != -1:
            raise ValueError(f"parents must be topologically ordered; joint {j} has parent {p}")
        depth[j] = 0 if p == -1 else depth[p] + 1
    return tuple(tuple(j for j in range(len(parents)) if depth[j] == d) for d in range(max(depth) + 1))
