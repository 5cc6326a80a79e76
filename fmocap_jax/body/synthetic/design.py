"""The body design: seeded proportions, the 55 joint positions of the T-pose, the digit layout of the hands,
named feature points, and the implicit-surface tree of the body (designed on the left, mirrored to the right)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmocap_jax.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

from ._common import FINGERS, J, mirror_joint, mirror_points
from .implicit import Node, box, cone, ellipsoid


@dataclass(frozen=True)
class Design:
    """The designed body. joints (55, 3) m; bone_ends (55, 3): the far end of each joint's bone; points:
    named feature points (3,) m (floor, head centre and top, nose tip, mouth, toes, heels, fingertips);
    tree: the implicit surface."""

    joints: np.ndarray
    bone_ends: np.ndarray
    points: dict
    tree: Node


def _proportions(seed: int) -> dict:
    """Seeded proportion factors (dimensionless, ~1): a few percent of jitter each, clipped at 1.5 sigma."""
    rng = np.random.default_rng(seed)
    sigma = {"scale": 0.012, "leg": 0.015, "arm": 0.015, "torso": 0.015, "girth": 0.03, "shoulder": 0.02,
             "hip": 0.02, "head": 0.015, "hand": 0.015, "finger": 0.02}
    return {k: 1.0 + s * float(np.clip(rng.standard_normal(), -1.5, 1.5)) for k, s in sigma.items()}


def _fan(degrees: float) -> tuple:
    """A unit direction in the xz-plane, `degrees` from +x toward +z (the thumb side of the left hand)."""
    a = np.radians(degrees)
    return np.cos(a), 0.0, np.sin(a)


# Left-hand digits relative to the wrist joint (metres, before the hand factor): the first joint (MCP; the
# thumb's CMC), the direction, segment lengths (joint 1 -> 2 -> 3 -> the tip's surface) and radii at the
# joints and the tip. The palm faces -y; the fingers fan out slightly in z; the thumb points forward,
# down and out.
_DIGITS = {
    "index": ((0.092, 0.0, 0.027), _fan(6.0), (0.040, 0.024, 0.021), (0.0092, 0.0083, 0.0074, 0.0066)),
    "middle": ((0.095, 0.0, 0.0075), _fan(1.0), (0.044, 0.027, 0.022), (0.0094, 0.0085, 0.0076, 0.0068)),
    "pinky": ((0.083, 0.0, -0.029), _fan(-12.0), (0.032, 0.019, 0.019), (0.0079, 0.0071, 0.0064, 0.0058)),
    "ring": ((0.091, 0.0, -0.0115), _fan(-5.0), (0.041, 0.026, 0.021), (0.0089, 0.0080, 0.0071, 0.0064)),
    "thumb": ((0.020, -0.013, 0.021), (0.55, -0.30, 0.78), (0.045, 0.032, 0.029),
              (0.0125, 0.0105, 0.0094, 0.0084)),
}


def _design_hand(joints: np.ndarray, points: dict, f: dict) -> list:
    """Fill the 15 finger joints of the LEFT hand into `joints` (55, 3) and return the hand primitives:
    the palm, the thenar eminence and the hard union of the five digits (each a chain of tapered
    capsules). Records the fingertip surface points as points['left_<finger>_tip']."""
    w = joints[J["left_wrist"]]
    hs, fl = f["hand"] * f["scale"], f["finger"]
    digits = []
    for name in FINGERS:
        base, direction, lengths, radii = _DIGITS[name]
        d = np.asarray(direction) / np.linalg.norm(direction)
        j1 = J[f"left_{name}1"]
        chain = [w + hs * np.asarray(base)]
        for seg in lengths:
            chain.append(chain[-1] + hs * fl * seg * d)
        joints[j1:j1 + 3] = chain[:3]
        r = [hs * x for x in radii]
        ends = [chain[1], chain[2], chain[3] - r[3] * d]  # the tip sphere ends on chain[3]
        cones = tuple(cone(chain[i], ends[i], r[i], r[i + 1], (j1 + i,)) for i in range(3))
        digits.append(Node("min", 0.0, cones))
        points[f"left_{name}_tip"] = chain[3]
    palm = box(w + hs * np.array([0.052, -0.002, -0.002]), hs * np.array([0.045, 0.0135, 0.041]),
               hs * 0.011, (J["left_wrist"],))
    thenar = ellipsoid(w + hs * np.array([0.036, -0.010, 0.024]), hs * np.array([0.034, 0.0135, 0.021]),
                       (J["left_wrist"], J["left_thumb1"]))
    return [palm, thenar, Node("min", 0.0, tuple(digits))]


def make_design(seed: int) -> Design:
    """The designed body for a seed: joint positions, feature points and the implicit surface tree."""
    f = _proportions(seed)
    s = f["scale"]
    joints = np.zeros((NUM_JOINTS, 3))

    def put(name, parent, offset, fx=1.0, fy=1.0, fz=1.0):
        joints[J[name]] = joints[J[parent]] + s * np.array(offset) * np.array([fx, fy, fz])

    # Spine and head (pelvis at the origin), left limbs; the right side is mirrored below.
    t, hd = f["torso"], f["head"]
    put("spine1", "pelvis", (0, 0.105, -0.02), fy=t)
    put("spine2", "spine1", (0, 0.12, 0.01), fy=t)
    put("spine3", "spine2", (0, 0.06, 0.005), fy=t)
    put("neck", "spine3", (0, 0.185, -0.025), fy=t)
    put("head", "neck", (0, 0.095, 0.025), hd, hd, hd)
    put("jaw", "head", (0, 0.06, 0.005), hd, hd, hd)
    put("left_eye_smplhf", "head", (0.032, 0.10, 0.08), hd, hd, hd)
    put("left_hip", "pelvis", (0.085, -0.085, -0.005), fx=f["hip"])
    put("left_knee", "left_hip", (0.010, -0.385, 0.005), fy=f["leg"])
    put("left_ankle", "left_knee", (0.010, -0.380, -0.04), fy=f["leg"])
    put("left_foot", "left_ankle", (0.010, -0.055, 0.13))
    put("left_collar", "spine3", (0.075, 0.115, -0.015), fx=f["shoulder"])
    put("left_shoulder", "left_collar", (0.11, 0.03, -0.01), fx=f["shoulder"])
    put("left_elbow", "left_shoulder", (0.26, 0.0, -0.01), fx=f["arm"])
    put("left_wrist", "left_elbow", (0.255, 0.0, 0.005), fx=f["arm"])
    points: dict = {}
    hand = _design_hand(joints, points, f)

    g = f["girth"]
    P = {name: joints[i] for i, name in enumerate(JOINT_NAMES)}
    floor = P["left_ankle"][1] - 0.08 * s
    head_c = P["head"] + s * hd * np.array([0, 0.10, 0.01])
    points.update(floor=np.array([0.0, floor, 0.0]), head_centre=head_c,
                  head_top=head_c + s * hd * np.array([0, 0.105, 0.0]))
    sx = np.array([g, 1.0, g])  # girth scales the horizontal radii of the trunk

    # Trunk and neck; the left shoulder, arm and buttock; the left leg and foot (bone ids as in JOINT_NAMES).
    trunk = [
        ellipsoid(P["pelvis"] + s * np.array([0, -0.025, -0.012]), s * sx * np.array([0.145, 0.115, 0.100]),
                  (0, 3)),
        ellipsoid(P["spine1"] + s * np.array([0, 0.045, 0.022]), s * sx * np.array([0.135, 0.14, 0.097]),
                  (0, 3, 6)),
        ellipsoid(P["spine3"] + s * np.array([0, 0.045, 0.01]), s * sx * np.array([0.150, 0.135, 0.100]),
                  (6, 9, 13, 14, 12)),
        cone(P["neck"] + s * np.array([0, -0.02, 0.0]), P["head"] + s * np.array([0, 0.02, 0.01]),
             s * g * 0.058, s * g * 0.050, (12, 9, 15)),
    ]
    upper = [
        cone(P["neck"] + s * np.array([0.0, -0.03, 0.0]), P["left_shoulder"] + s * np.array([-0.01, 0.01, 0.0]),
             s * g * 0.055, s * g * 0.048, (9, J["left_collar"])),
        ellipsoid(P["left_shoulder"] + s * np.array([0.01, 0.0, 0.0]), s * g * np.array([0.062, 0.055, 0.055]),
                  (J["left_collar"], J["left_shoulder"])),
        cone(P["left_shoulder"], P["left_elbow"], s * g * 0.046, s * g * 0.036,
             (J["left_shoulder"], J["left_elbow"])),
        ellipsoid((P["left_shoulder"] + P["left_elbow"]) / 2 + s * np.array([0, -0.004, 0.004]),
                  s * g * np.array([0.10, 0.042, 0.043]), (J["left_shoulder"], J["left_elbow"])),
        cone(P["left_elbow"], P["left_wrist"] - s * np.array([0.01, 0, 0]), s * g * 0.035, s * g * 0.025,
             (J["left_shoulder"], J["left_elbow"], J["left_wrist"])),
        ellipsoid(P["left_elbow"] + s * np.array([0.075, 0.0, 0.0]), s * g * np.array([0.09, 0.036, 0.040]),
                  (J["left_elbow"],)),
        ellipsoid(P["left_wrist"] + s * np.array([-0.012, -0.002, 0.0]), s * np.array([0.03, 0.019, 0.029]),
                  (J["left_elbow"], J["left_wrist"])),
        ellipsoid(P["left_hip"] + s * np.array([0.005, -0.02, -0.045]), s * sx * np.array([0.072, 0.09, 0.07]),
                  (0, J["left_hip"])),
    ]
    leg = [
        cone(P["left_hip"], P["left_knee"], s * g * 0.070, s * g * 0.048, (J["left_hip"], J["left_knee"])),
        ellipsoid(P["left_hip"] + 0.3 * (P["left_knee"] - P["left_hip"]) + s * np.array([0.01, 0, 0.005]),
                  s * g * np.array([0.064, 0.16, 0.075]), (J["left_hip"], J["left_knee"])),
        ellipsoid(P["left_knee"] + s * np.array([0, 0, 0.005]), s * g * np.array([0.05, 0.055, 0.052]),
                  (J["left_hip"], J["left_knee"])),
        cone(P["left_knee"], P["left_ankle"], s * g * 0.047, s * g * 0.030, (J["left_knee"], J["left_ankle"])),
        ellipsoid(P["left_knee"] + 0.32 * (P["left_ankle"] - P["left_knee"]) + s * np.array([0, 0, -0.02]),
                  s * g * np.array([0.05, 0.11, 0.052]), (J["left_knee"],)),
        ellipsoid(P["left_ankle"], s * np.array([0.032, 0.035, 0.035]), (J["left_knee"], J["left_ankle"])),
    ]
    a = P["left_ankle"]
    big_toe = np.array([a[0] - 0.018 * s, floor + 0.014 * s, a[2] + 0.19 * s])
    small_toe = np.array([a[0] + 0.040 * s, floor + 0.011 * s, a[2] + 0.15 * s])
    heel = np.array([a[0], floor + 0.035 * s, a[2] - 0.015 * s])
    leg += [
        ellipsoid(heel, s * np.array([0.033, 0.035, 0.035]), (J["left_ankle"],)),
        box(np.array([a[0] + 0.005 * s, floor + 0.025 * s, a[2] + 0.08 * s]), s * np.array([0.036, 0.025, 0.09]),
            0.015 * s, (J["left_ankle"], J["left_foot"])),
        cone(a + s * np.array([0, -0.01, 0.01]), P["left_foot"] + s * np.array([0, 0.005, 0]), 0.030 * s,
             0.022 * s, (J["left_ankle"],)),
        cone(big_toe, small_toe, 0.014 * s, 0.011 * s, (J["left_foot"],)),
    ]
    points.update(left_big_toe=big_toe + np.array([0, 0, 0.014 * s]),
                  left_small_toe=small_toe + np.array([0, 0, 0.011 * s]), left_heel=heel)

    # Head: cranium, lower face, brow ridge, eye bulges, nose, lips, ears.
    e = P["left_eye_smplhf"]
    hs = s * hd

    def at(dx, dy, dz):
        return head_c + hs * np.array([dx, dy, dz])

    face = [
        ellipsoid(at(0, 0, 0), hs * np.array([0.077, 0.107, 0.099]), (15,)),
        ellipsoid(at(0, -0.065, 0.027), hs * np.array([0.055, 0.050, 0.066]), (15, 22)),
        ellipsoid(at(0, 0.022, 0.072), hs * np.array([0.060, 0.011, 0.026]), (15,)),
        ellipsoid(e + np.array([0, 0, 0.012 * hs]), hs * np.full(3, 0.0125), (15, 23)),
        ellipsoid(mirror_points(e) + np.array([0, 0, 0.012 * hs]), hs * np.full(3, 0.0125), (15, 24)),
        cone(at(0, -0.004, 0.090), at(0, -0.040, 0.112), 0.007 * hs, 0.011 * hs, (15,)),
        ellipsoid(at(0, -0.047, 0.102), hs * np.array([0.016, 0.008, 0.009]), (15,)),
        ellipsoid(at(0, -0.073, 0.086), hs * np.array([0.025, 0.011, 0.013]), (15, 22)),
        ellipsoid(at(0.075, -0.02, -0.015), hs * np.array([0.012, 0.030, 0.020]), (15,)),
        ellipsoid(at(-0.075, -0.02, -0.015), hs * np.array([0.012, 0.030, 0.020]), (15,)),
    ]
    points.update(nose_tip=at(0, -0.040, 0.123), mouth=at(0, -0.073, 0.099))

    # Mirror the left side onto the right.
    for j in range(NUM_JOINTS):
        if JOINT_NAMES[j].startswith("left_"):
            joints[mirror_joint(j)] = mirror_points(joints[j])
    for name in list(points):
        if name.startswith("left_"):
            points["right_" + name[5:]] = mirror_points(points[name])
    # The legs join the trunk smoothly but each other only by a hard min, so the thighs stay apart.
    legs = Node("min", 0.0, (Node("lse", 0.02, tuple(leg)),
                             Node("lse", 0.02, tuple(_mirror_tree(x) for x in leg))))
    body = trunk + upper + [_mirror_tree(x) for x in upper] + [legs]
    tree = Node("lse", 0.012, (
        Node("lse", 0.02, tuple(body)),
        Node("lse", 0.008, tuple(face)),
        Node("lse", 0.005, tuple(hand)),
        Node("lse", 0.005, tuple(_mirror_tree(x) for x in hand)),
    ))
    return Design(joints, _bone_ends(joints, points), points, tree)


def _mirror_tree(node):
    """A primitive or primitive tree mirrored across x = 0, with its bones mapped to the other side."""
    if isinstance(node, Node):
        return Node(node.mode, node.k, tuple(_mirror_tree(c) for c in node.children))
    bones = tuple(mirror_joint(b) for b in node.bones)
    if node.kind == "cone":
        a, b, ra, rb = node.params
        return cone(mirror_points(a), mirror_points(b), ra, rb, bones)
    if node.kind == "ellipsoid":
        return ellipsoid(mirror_points(node.params[0]), node.params[1], bones)
    c, half, rr = node.params
    return box(mirror_points(c), half, rr, bones)


def _bone_ends(joints: np.ndarray, points: dict) -> np.ndarray:
    """(55, 3): the far end of each joint's bone (its single child, or a designed end for branching and
    leaf joints: pelvis -> spine1, spine3 -> neck, wrist -> middle knuckle, head -> crown, fingers -> tips)."""
    ends = np.zeros_like(joints)
    for j in range(NUM_JOINTS):
        children = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
        if len(children) == 1:
            ends[j] = joints[children[0]]
    ends[J["pelvis"]] = joints[J["spine1"]]
    ends[J["spine3"]] = joints[J["neck"]]
    ends[J["head"]] = points["head_top"]
    ends[J["jaw"]] = points["mouth"] - np.array([0, 0.03, 0])
    for side in ("left", "right"):
        ends[J[f"{side}_wrist"]] = joints[J[f"{side}_middle1"]]
        ends[J[f"{side}_eye_smplhf"]] = joints[J[f"{side}_eye_smplhf"]] + np.array([0, 0, 0.02])
        ends[J[f"{side}_foot"]] = (points[f"{side}_big_toe"] + points[f"{side}_small_toe"]) / 2
        for name in FINGERS:
            ends[J[f"{side}_{name}3"]] = points[f"{side}_{name}_tip"]
    return ends


def designed_joints(seed: int = 0) -> np.ndarray:
    """(55, 3) float64: the joint positions (m) the generator designs for `seed`; the written
    J_regressor @ v_template reproduces them."""
    return make_design(seed).joints.copy()
