"""A procedurally generated body model in the SMPL-X `.npz` layout (the embedded synthetic model).

The licensed SMPL-X files are not available, so the project ships its own humanoid, written in the official
file layout so that both our loader and the reference `smplx` package load it unchanged. Construction:

1. Design (`_design`): the 55 joint positions of a 1.70 m neutral adult in the SMPL-X T-pose (metres, y up,
   facing +z, the body's left at +x, pelvis joint at the origin), from nominal bone offsets scaled by a few
   seeded proportion factors; the right side mirrors the left. The body is a tree of implicit primitives
   (tapered capsules, ellipsoids, rounded boxes) laid along the bones, whose nodes combine their children
   by an exponential smooth-min ("lse") or a hard min (between the fingers and between the legs, so that
   they stay apart).
2. Surface (`_build_mesh`): the field is sampled on a rectilinear grid (2.5-3 mm around the hands, 3.5 mm
   on the head, 4-5 mm elsewhere), evaluated in full only in blocks near the surface; `skimage` marching
   cubes extracts the zero level set and `fast_simplification` decimates it. A small isotropic remesher
   (edge split / collapse / flip toward a per-part edge length, tangential relaxation, projection back
   onto the implicit surface) then gives even triangles at about 11k vertices, dense on the fingers and
   face. Finally the x >= 0 half is cut at the midplane and joined to its mirror image, so the mesh is
   exactly left-right symmetric (vertex i has a mirror vertex), closed, manifold, genus 0, outward-wound.
3. Keypoints: the vertex of each of the 21 SMPL-X vertex joints (nose tip, eye fronts, ears, toes, heels,
   fingertips) is chosen geometrically and the vertex order is permuted so that it sits at its official id.
4. Rigging: `J_regressor` rows are convex combinations of the surface points hit by rays cast from each
   joint, so they reproduce the designed joints exactly. Skinning weights start from a part labelling (the
   nearest bone among those allowed for the nearest primitive) and are blended across every seam by
   area-weighted kernel averages over a joint-specific width; at most 4 non-zero weights per vertex.
5. Blend shapes: 10 shape and 10 expression directions, each a smooth displacement field of the rest
   mesh; pose correctives are zero. Hand pose space: synergy rows completed to an orthonormal basis.
6. Face landmarks: the 51 static iBUG landmarks by frontal ray casting; placeholders for the 79 x 17
   dynamic contour landmarks.

Every per-vertex array is made exactly mirror-symmetric, so joints and their shape derivatives mirror
too (FrankMocap's left-hand un-flip relies on that). Everything is deterministic in `seed`.
"""

from __future__ import annotations

import os
import pathlib
import sys
import tempfile
from dataclasses import dataclass

import numpy as np

from fmocap_jax.skeleton import (
    JOINT_NAMES,
    NUM_JOINTS,
    NUM_POSE_BASIS,
    PARENTS,
    VERTEX_JOINT_IDS,
    VERTEX_JOINT_NAMES,
)

GENERATOR_VERSION = "2"
"""Bumped whenever the generator's output changes, so that cached model files are rebuilt."""

NUM_SHAPE_SPACE = 300  # shapedirs[:, :, :300] are shape, [:, :, 300:400] expression
NUM_EXPRESSION_SPACE = 100
TARGET_VERTICES = 11000

_J = {name: i for i, name in enumerate(JOINT_NAMES)}
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # SMPL-X hand joint order


def _mirror_joint(j: int) -> int:
    """Index of the joint mirrored across the sagittal plane (left <-> right); itself on the midline."""
    name = JOINT_NAMES[j]
    if name.startswith("left_"):
        return _J["right_" + name[5:]]
    if name.startswith("right_"):
        return _J["left_" + name[6:]]
    return j


def _mirror(p: np.ndarray) -> np.ndarray:
    """Mirror points (..., 3) across the x = 0 plane."""
    return p * np.array([-1.0, 1.0, 1.0])


_MIRROR_JOINTS = np.array([_mirror_joint(j) for j in range(NUM_JOINTS)])


# ----------------------------------------------------------------------------------------------------------
# Implicit primitives and their combination tree
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Leaf:
    """One implicit primitive with an approximately 1-Lipschitz signed distance (metres, negative inside).

    kind: 'cone' (a tapered capsule a->b with radii ra, rb), 'ellipsoid' (centre, radii, axis-aligned) or
    'box' (centre, half extents, rounding radius, axis-aligned). `bones` lists the joints whose bones may
    own this primitive's surface when skinning; `lo`/`hi` are its bounding box.
    """

    kind: str
    params: tuple
    bones: tuple
    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True)
class _Node:
    """Combines its children's fields: mode 'lse' is the smooth-min -k log sum exp(-f/k), 'min' the hard min."""

    mode: str
    k: float
    children: tuple


def _cone(a, b, ra, rb, bones) -> _Leaf:
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = max(ra, rb)
    return _Leaf("cone", (a, b, float(ra), float(rb)), tuple(bones), np.minimum(a, b) - r, np.maximum(a, b) + r)


def _ellipsoid(c, radii, bones) -> _Leaf:
    c, radii = np.asarray(c, float), np.asarray(radii, float)
    return _Leaf("ellipsoid", (c, radii), tuple(bones), c - radii, c + radii)


def _box(c, half, rounding, bones) -> _Leaf:
    c, half = np.asarray(c, float), np.asarray(half, float)
    return _Leaf("box", (c, half, float(rounding)), tuple(bones), c - half, c + half)


def _norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def _leaf_sdf(leaf: _Leaf, p: np.ndarray) -> np.ndarray:
    """Signed distance (...,) of points p (..., 3) to the primitive, in p's dtype."""
    dt = p.dtype
    if leaf.kind == "cone":
        a, b, ra, rb = leaf.params
        a, ba = a.astype(dt), (b - a).astype(dt)
        pa = p - a
        t = np.clip(pa @ ba / (ba @ ba), 0.0, 1.0)
        return _norm(pa - t[..., None] * ba) - (ra + t * (rb - ra))
    if leaf.kind == "ellipsoid":
        c, r = leaf.params
        q = (p - c.astype(dt)) / r.astype(dt)
        k0 = _norm(q)
        return k0 * (k0 - 1.0) / np.maximum(_norm(q / r.astype(dt)), 1e-9)
    c, half, rr = leaf.params
    q = np.abs(p - c.astype(dt)) - (half - rr).astype(dt)
    return _norm(np.maximum(q, 0.0)) + np.minimum(q.max(axis=-1), 0.0) - rr


def _leaves(node) -> list:
    """All leaves of a tree, depth first."""
    if isinstance(node, _Leaf):
        return [node]
    return [leaf for child in node.children for leaf in _leaves(child)]


def _eval_blocks(node, pts: np.ndarray, blo: np.ndarray, bhi: np.ndarray, margin: float = 0.0):
    """Evaluate a tree on blocks of points, skipping primitives far from a block.

    pts (B, m, 3): B blocks of m points; blo, bhi (B, 3): each block's bounding box. A primitive is evaluated
    on a block only if the block lies within `margin` (grown by 10 k per smooth-min level above it) of the
    primitive's box, where it could still change the combined field. Returns (sel, vals): sorted block
    indices where the node is defined and their values (len(sel), m); elsewhere the field is large.
    """
    if isinstance(node, _Leaf):
        near = np.all(bhi >= node.lo - margin, axis=1) & np.all(blo <= node.hi + margin, axis=1)
        sel = np.nonzero(near)[0]
        return sel, _leaf_sdf(node, pts[sel])
    child_margin = margin + (10.0 * node.k if node.mode == "lse" else 0.0)
    results = [_eval_blocks(c, pts, blo, bhi, child_margin) for c in node.children]
    defined = np.zeros(len(pts), bool)
    for csel, _ in results:
        defined[csel] = True
    sel = np.nonzero(defined)[0]
    low = np.full((len(sel), pts.shape[1]), np.inf, dtype=pts.dtype)
    acc = np.zeros_like(low)
    for csel, cval in results:
        pos = np.searchsorted(sel, csel)
        if node.mode == "min":
            low[pos] = np.minimum(low[pos], cval)
            continue
        old = low[pos]
        new = np.minimum(old, cval)
        acc[pos] = acc[pos] * np.exp((new - old) / node.k) + np.exp((new - cval) / node.k)
        low[pos] = new
    if node.mode == "lse":
        low = low - node.k * np.log(acc)
    return sel, low


def _field(node, p: np.ndarray) -> np.ndarray:
    """The combined signed field (N,) at points p (N, 3), evaluating every primitive (for small N)."""
    if isinstance(node, _Leaf):
        return _leaf_sdf(node, p)
    vals = np.stack([_field(c, p) for c in node.children])
    low = vals.min(0)
    if node.mode == "min":
        return low
    return low - node.k * np.log(np.exp((low - vals) / node.k).sum(0))


# ----------------------------------------------------------------------------------------------------------
# Design: joints and primitives
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Design:
    """The designed body. joints (55, 3) m; bone_ends (55, 3): the far end of each joint's bone; points:
    named feature points (3,) m (floor, head centre and top, nose tip, mouth, toes, heels, fingertips);
    tree: the implicit surface."""

    joints: np.ndarray
    bone_ends: np.ndarray
    points: dict
    tree: _Node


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
    w = joints[_J["left_wrist"]]
    hs, fl = f["hand"] * f["scale"], f["finger"]
    digits = []
    for name in _FINGERS:
        base, direction, lengths, radii = _DIGITS[name]
        d = np.asarray(direction) / np.linalg.norm(direction)
        j1 = _J[f"left_{name}1"]
        chain = [w + hs * np.asarray(base)]
        for seg in lengths:
            chain.append(chain[-1] + hs * fl * seg * d)
        joints[j1:j1 + 3] = chain[:3]
        r = [hs * x for x in radii]
        ends = [chain[1], chain[2], chain[3] - r[3] * d]  # the tip sphere ends on chain[3]
        cones = tuple(_cone(chain[i], ends[i], r[i], r[i + 1], (j1 + i,)) for i in range(3))
        digits.append(_Node("min", 0.0, cones))
        points[f"left_{name}_tip"] = chain[3]
    palm = _box(w + hs * np.array([0.052, -0.002, -0.002]), hs * np.array([0.045, 0.0135, 0.041]),
                hs * 0.011, (_J["left_wrist"],))
    thenar = _ellipsoid(w + hs * np.array([0.036, -0.010, 0.024]), hs * np.array([0.034, 0.0135, 0.021]),
                        (_J["left_wrist"], _J["left_thumb1"]))
    return [palm, thenar, _Node("min", 0.0, tuple(digits))]


def _design(seed: int) -> _Design:
    """The designed body for a seed: joint positions, feature points and the implicit surface tree."""
    f = _proportions(seed)
    s = f["scale"]
    joints = np.zeros((NUM_JOINTS, 3))

    def put(name, parent, offset, fx=1.0, fy=1.0, fz=1.0):
        joints[_J[name]] = joints[_J[parent]] + s * np.array(offset) * np.array([fx, fy, fz])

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
    i = _J
    trunk = [
        _ellipsoid(P["pelvis"] + s * np.array([0, -0.025, -0.012]), s * sx * np.array([0.145, 0.115, 0.100]),
                   (0, 3)),
        _ellipsoid(P["spine1"] + s * np.array([0, 0.045, 0.022]), s * sx * np.array([0.135, 0.14, 0.097]),
                   (0, 3, 6)),
        _ellipsoid(P["spine3"] + s * np.array([0, 0.045, 0.01]), s * sx * np.array([0.150, 0.135, 0.100]),
                   (6, 9, 13, 14, 12)),
        _cone(P["neck"] + s * np.array([0, -0.02, 0.0]), P["head"] + s * np.array([0, 0.02, 0.01]),
              s * g * 0.058, s * g * 0.050, (12, 9, 15)),
    ]
    upper = [
        _cone(P["neck"] + s * np.array([0.0, -0.03, 0.0]), P["left_shoulder"] + s * np.array([-0.01, 0.01, 0.0]),
              s * g * 0.055, s * g * 0.048, (9, i["left_collar"])),
        _ellipsoid(P["left_shoulder"] + s * np.array([0.01, 0.0, 0.0]), s * g * np.array([0.062, 0.055, 0.055]),
                   (i["left_collar"], i["left_shoulder"])),
        _cone(P["left_shoulder"], P["left_elbow"], s * g * 0.046, s * g * 0.036,
              (i["left_shoulder"], i["left_elbow"])),
        _ellipsoid((P["left_shoulder"] + P["left_elbow"]) / 2 + s * np.array([0, -0.004, 0.004]),
                   s * g * np.array([0.10, 0.042, 0.043]), (i["left_shoulder"], i["left_elbow"])),
        _cone(P["left_elbow"], P["left_wrist"] - s * np.array([0.01, 0, 0]), s * g * 0.035, s * g * 0.025,
              (i["left_shoulder"], i["left_elbow"], i["left_wrist"])),
        _ellipsoid(P["left_elbow"] + s * np.array([0.075, 0.0, 0.0]), s * g * np.array([0.09, 0.036, 0.040]),
                   (i["left_elbow"],)),
        _ellipsoid(P["left_wrist"] + s * np.array([-0.012, -0.002, 0.0]), s * np.array([0.03, 0.019, 0.029]),
                   (i["left_elbow"], i["left_wrist"])),
        _ellipsoid(P["left_hip"] + s * np.array([0.005, -0.02, -0.045]), s * sx * np.array([0.072, 0.09, 0.07]),
                   (0, i["left_hip"])),
    ]
    leg = [
        _cone(P["left_hip"], P["left_knee"], s * g * 0.070, s * g * 0.048, (i["left_hip"], i["left_knee"])),
        _ellipsoid(P["left_hip"] + 0.3 * (P["left_knee"] - P["left_hip"]) + s * np.array([0.01, 0, 0.005]),
                   s * g * np.array([0.064, 0.16, 0.075]), (i["left_hip"], i["left_knee"])),
        _ellipsoid(P["left_knee"] + s * np.array([0, 0, 0.005]), s * g * np.array([0.05, 0.055, 0.052]),
                   (i["left_hip"], i["left_knee"])),
        _cone(P["left_knee"], P["left_ankle"], s * g * 0.047, s * g * 0.030, (i["left_knee"], i["left_ankle"])),
        _ellipsoid(P["left_knee"] + 0.32 * (P["left_ankle"] - P["left_knee"]) + s * np.array([0, 0, -0.02]),
                   s * g * np.array([0.05, 0.11, 0.052]), (i["left_knee"],)),
        _ellipsoid(P["left_ankle"], s * np.array([0.032, 0.035, 0.035]), (i["left_knee"], i["left_ankle"])),
    ]
    a = P["left_ankle"]
    big_toe = np.array([a[0] - 0.018 * s, floor + 0.014 * s, a[2] + 0.19 * s])
    small_toe = np.array([a[0] + 0.040 * s, floor + 0.011 * s, a[2] + 0.15 * s])
    heel = np.array([a[0], floor + 0.035 * s, a[2] - 0.015 * s])
    leg += [
        _ellipsoid(heel, s * np.array([0.033, 0.035, 0.035]), (i["left_ankle"],)),
        _box(np.array([a[0] + 0.005 * s, floor + 0.025 * s, a[2] + 0.08 * s]), s * np.array([0.036, 0.025, 0.09]),
             0.015 * s, (i["left_ankle"], i["left_foot"])),
        _cone(a + s * np.array([0, -0.01, 0.01]), P["left_foot"] + s * np.array([0, 0.005, 0]), 0.030 * s,
              0.022 * s, (i["left_ankle"],)),
        _cone(big_toe, small_toe, 0.014 * s, 0.011 * s, (i["left_foot"],)),
    ]
    points.update(left_big_toe=big_toe + np.array([0, 0, 0.014 * s]),
                  left_small_toe=small_toe + np.array([0, 0, 0.011 * s]), left_heel=heel)

    # Head: cranium, lower face, brow ridge, eye bulges, nose, lips, ears.
    e = P["left_eye_smplhf"]
    hs = s * hd

    def at(dx, dy, dz):
        return head_c + hs * np.array([dx, dy, dz])

    face = [
        _ellipsoid(at(0, 0, 0), hs * np.array([0.077, 0.107, 0.099]), (15,)),
        _ellipsoid(at(0, -0.065, 0.027), hs * np.array([0.055, 0.050, 0.066]), (15, 22)),
        _ellipsoid(at(0, 0.022, 0.072), hs * np.array([0.060, 0.011, 0.026]), (15,)),
        _ellipsoid(e + np.array([0, 0, 0.012 * hs]), hs * np.full(3, 0.0125), (15, 23)),
        _ellipsoid(_mirror(e) + np.array([0, 0, 0.012 * hs]), hs * np.full(3, 0.0125), (15, 24)),
        _cone(at(0, -0.004, 0.090), at(0, -0.040, 0.112), 0.007 * hs, 0.011 * hs, (15,)),
        _ellipsoid(at(0, -0.047, 0.102), hs * np.array([0.016, 0.008, 0.009]), (15,)),
        _ellipsoid(at(0, -0.073, 0.086), hs * np.array([0.025, 0.011, 0.013]), (15, 22)),
        _ellipsoid(at(0.075, -0.02, -0.015), hs * np.array([0.012, 0.030, 0.020]), (15,)),
        _ellipsoid(at(-0.075, -0.02, -0.015), hs * np.array([0.012, 0.030, 0.020]), (15,)),
    ]
    points.update(nose_tip=at(0, -0.040, 0.123), mouth=at(0, -0.073, 0.099))

    # Mirror the left side onto the right.
    for j in range(NUM_JOINTS):
        if JOINT_NAMES[j].startswith("left_"):
            joints[_mirror_joint(j)] = _mirror(joints[j])
    for name in list(points):
        if name.startswith("left_"):
            points["right_" + name[5:]] = _mirror(points[name])
    # The legs join the trunk smoothly but each other only by a hard min, so the thighs stay apart.
    legs = _Node("min", 0.0, (_Node("lse", 0.02, tuple(leg)),
                              _Node("lse", 0.02, tuple(_mirror_leaf(x) for x in leg))))
    body = trunk + upper + [_mirror_leaf(x) for x in upper] + [legs]
    tree = _Node("lse", 0.012, (
        _Node("lse", 0.02, tuple(body)),
        _Node("lse", 0.008, tuple(face)),
        _Node("lse", 0.005, tuple(hand)),
        _Node("lse", 0.005, tuple(_mirror_tree(x) for x in hand)),
    ))
    return _Design(joints, _bone_ends(joints, points), points, tree)


def _mirror_leaf(leaf: _Leaf) -> _Leaf:
    """The primitive mirrored across x = 0, with its bones mapped to the other side."""
    bones = tuple(_mirror_joint(b) for b in leaf.bones)
    if leaf.kind == "cone":
        a, b, ra, rb = leaf.params
        return _cone(_mirror(a), _mirror(b), ra, rb, bones)
    if leaf.kind == "ellipsoid":
        return _ellipsoid(_mirror(leaf.params[0]), leaf.params[1], bones)
    c, half, rr = leaf.params
    return _box(_mirror(c), half, rr, bones)


def _mirror_tree(node):
    """A primitive tree mirrored across x = 0."""
    if isinstance(node, _Leaf):
        return _mirror_leaf(node)
    return _Node(node.mode, node.k, tuple(_mirror_tree(c) for c in node.children))


def _bone_ends(joints: np.ndarray, points: dict) -> np.ndarray:
    """(55, 3): the far end of each joint's bone (its single child, or a designed end for branching and
    leaf joints: pelvis -> spine1, spine3 -> neck, wrist -> middle knuckle, head -> crown, fingers -> tips)."""
    ends = np.zeros_like(joints)
    for j in range(NUM_JOINTS):
        children = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
        if len(children) == 1:
            ends[j] = joints[children[0]]
    ends[_J["pelvis"]] = joints[_J["spine1"]]
    ends[_J["spine3"]] = joints[_J["neck"]]
    ends[_J["head"]] = points["head_top"]
    ends[_J["jaw"]] = points["mouth"] - np.array([0, 0.03, 0])
    for side in ("left", "right"):
        ends[_J[f"{side}_wrist"]] = joints[_J[f"{side}_middle1"]]
        ends[_J[f"{side}_eye_smplhf"]] = joints[_J[f"{side}_eye_smplhf"]] + np.array([0, 0, 0.02])
        ends[_J[f"{side}_foot"]] = (points[f"{side}_big_toe"] + points[f"{side}_small_toe"]) / 2
        for name in _FINGERS:
            ends[_J[f"{side}_{name}3"]] = points[f"{side}_{name}_tip"]
    return ends


# ----------------------------------------------------------------------------------------------------------
# Surface extraction
# ----------------------------------------------------------------------------------------------------------


def _axis(lo: float, hi: float, fine: list, h_fine: float, h_coarse: float) -> np.ndarray:
    """Grid node coordinates (n,) from lo to hi: spacing h_fine inside the (a, b) intervals of `fine`,
    h_coarse elsewhere (metres)."""
    cuts = sorted({lo, hi, *[min(max(x, lo), hi) for ab in fine for x in ab]})
    nodes = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        h = h_fine if any(fa <= a and b <= fb for fa, fb in fine) else h_coarse
        n = max(1, int(np.ceil((b - a) / h)))
        nodes.append(np.linspace(a, b, n + 1)[:-1])
    return np.concatenate(nodes + [np.array([hi])])


def _sample_volume(tree, axes: tuple, block: int = 4) -> np.ndarray:
    """The field on the rectilinear grid axes (x (nx,), y (ny,), z (nz,)) as float32 (nx, ny, nz).

    The grid is split into block^3 node blocks; the field is evaluated at every block centre, and fully only
    in blocks whose centre lies within 1.5 block radii of the surface. Other blocks are filled with a
    same-signed lower bound of the distance."""
    padded, counts = [], []
    for ax in axes:
        nb = -(-len(ax) // block)
        extra = nb * block + 1 - len(ax)
        padded.append(np.concatenate([ax, ax[-1] + (ax[-1] - ax[-2]) * np.arange(1, extra + 1)]))
        counts.append(nb)
    grids = [p[: n * block + 1] for p, n in zip(padded, counts)]
    lo = np.stack(np.meshgrid(*[g[:-1:block] for g in grids], indexing="ij"), -1).reshape(-1, 3)
    hi = np.stack(np.meshgrid(*[g[block::block] for g in grids], indexing="ij"), -1).reshape(-1, 3)
    centre = ((lo + hi) / 2).astype(np.float32)
    radius = (np.linalg.norm(hi - lo, axis=1) / 2).astype(np.float32)
    coarse = _field(tree, centre)
    active = np.nonzero(np.abs(coarse) < 1.5 * radius)[0]
    fill = np.sign(coarse) * np.maximum(np.abs(coarse) - radius, 1e-3)
    vol = np.repeat(fill[:, None], block ** 3, axis=1).astype(np.float32)

    nbx, nby, nbz = counts
    bi, bj, bk = np.unravel_index(active, (nbx, nby, nbz))
    r = np.arange(block)
    px = grids[0][bi[:, None] * block + r]
    py = grids[1][bj[:, None] * block + r]
    pz = grids[2][bk[:, None] * block + r]
    pts = np.stack(np.broadcast_arrays(px[:, :, None, None], py[:, None, :, None], pz[:, None, None, :]), -1)
    pts = pts.reshape(len(active), block ** 3, 3).astype(np.float32)
    sel, vals = _eval_blocks(tree, pts, lo[active].astype(np.float32), hi[active].astype(np.float32))
    vals_full = np.ones((len(active), block ** 3), np.float32)
    vals_full[sel] = vals
    vol[active] = vals_full
    vol = vol.reshape(nbx, nby, nbz, block, block, block).transpose(0, 3, 1, 4, 2, 5)
    vol = vol.reshape(nbx * block, nby * block, nbz * block)
    return vol[: len(axes[0]), : len(axes[1]), : len(axes[2])]


def _field_and_gradient(tree, p: np.ndarray, h: float = 1e-5) -> tuple:
    """The field (N,) and its forward-difference gradient (N, 3) at points p (N, 3) (float64)."""
    offsets = np.concatenate([np.zeros((1, 3)), np.eye(3) * h])
    vals = _field(tree, (p[:, None, :] + offsets).reshape(-1, 3)).reshape(len(p), 4)
    return vals[:, 0], (vals[:, 1:] - vals[:, :1]) / h


def _project(tree, p: np.ndarray, steps: int = 2) -> np.ndarray:
    """Points (N, 3) moved onto the zero level set by Newton steps along the field gradient."""
    for _ in range(steps):
        val, g = _field_and_gradient(tree, p)
        p = p - (val / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
    return p


def _vertex_neighbours(faces: np.ndarray, n: int):
    """Sparse (n, n) adjacency matrix (1 per mesh edge) of a triangle mesh."""
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    return adj


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def _relax(tree, v: np.ndarray, f: np.ndarray, iterations: int = 3, mirror=None) -> np.ndarray:
    """Tangential Laplacian relaxation of vertices (V, 3), each step re-projected onto the implicit
    surface; with `mirror` (V,) (each vertex's mirror image), kept exactly mirror-symmetric."""
    adj = _vertex_neighbours(f, len(v))
    deg = np.asarray(adj.sum(1)).ravel()
    for _ in range(iterations):
        n = _vertex_normals(v, f)
        d = adj @ v / deg[:, None] - v
        d -= (d * n).sum(1, keepdims=True) * n
        v = _project(tree, v + 0.5 * d, steps=1)
        if mirror is not None:
            v = (v + _mirror(v[mirror])) / 2
    return v


def _mirror_mesh(v: np.ndarray, f: np.ndarray) -> tuple:
    """An exactly mirror-symmetric closed mesh from a closed mesh of a (nearly) symmetric surface.

    The x >= 0 half is kept: vertices within a third of an edge of the plane x = 0 are snapped onto it,
    faces crossing it are clipped there, and the half is joined to its mirror image along the cut.
    Returns vertices (V, 3), faces (F, 3) and mirror (V,): the index of each vertex's mirror image."""
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edge_len = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    local = np.bincount(edges[:, 0], edge_len, len(v)) / np.bincount(edges[:, 0], minlength=len(v))
    for snap in (0.33, 0.2, 0.1, 0.0):
        x = np.where(np.abs(v[:, 0]) < snap * local, 0.0, v[:, 0])
        pts = np.column_stack([x, v[:, 1:]])
        cut: dict = {}  # (a, b) -> index of the new vertex where edge a-b crosses the plane
        new_pts, half = [], []
        for tri in f.tolist():
            poly = []
            for k in range(3):
                a, b = tri[k], tri[(k + 1) % 3]
                if x[a] >= 0:
                    poly.append(a)
                if x[a] * x[b] < 0:
                    key = (min(a, b), max(a, b))
                    if key not in cut:
                        t = x[a] / (x[a] - x[b])
                        p = pts[a] + t * (pts[b] - pts[a])
                        p[0] = 0.0
                        cut[key] = len(pts) + len(new_pts)
                        new_pts.append(p)
                    poly.append(cut[key])
            if len(poly) >= 3 and any(x[i] > 0 for i in tri):
                half += [[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)]
        pts = np.vstack([pts, np.reshape(new_pts, (-1, 3))])
        half = np.array(half)
        used, half = np.unique(half, return_inverse=True)
        half = half.reshape(-1, 3)
        hv = pts[used]
        on_plane = hv[:, 0] == 0.0
        copy = np.full(len(hv), -1)
        copy[~on_plane] = len(hv) + np.arange((~on_plane).sum())
        copy[on_plane] = np.flatnonzero(on_plane)
        out_v = np.vstack([hv, _mirror(hv[~on_plane])])
        out_f = np.vstack([half, copy[half][:, ::-1]])
        mirror = np.concatenate([copy, np.flatnonzero(~on_plane)])
        if _is_closed_manifold(out_f, len(out_v)) and np.all(out_v[mirror] * [-1, 1, 1] == out_v):
            return out_v, out_f, mirror
    raise RuntimeError("could not make the mesh mirror-symmetric")


# Relative target edge length per body part (fingers = 1), for the remeshing size field.
_EDGE_SCALE = {"wrist": 1.25, "head": 1.4, "jaw": 1.3, "eye_smplhf": 1.2, "neck": 2.4, "collar": 3.2,
               "shoulder": 2.8, "elbow": 2.6, "hip": 2.9, "knee": 2.6, "ankle": 2.2, "foot": 2.0}


def _target_edge_lengths(v: np.ndarray, f: np.ndarray, design: _Design, target_vertices: int) -> np.ndarray:
    """(V,) target edge length (m) per vertex: the part's relative scale (_EDGE_SCALE; 1 on the fingers,
    3.3 on the trunk) times a global length chosen so that an ideal mesh of that density has
    `target_vertices` vertices."""
    scale = [1.0 if any(x in name for x in _FINGERS) else _EDGE_SCALE.get(name.split("_", 1)[-1], 3.3)
             for name in JOINT_NAMES]
    rel = np.asarray(scale)[_part_labels(v, f, design)]
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    # An equilateral mesh of edge h has one vertex per 0.866 h^2 of area.
    base = np.sqrt((area / (0.866 * rel[f].mean(1) ** 2)).sum() / target_vertices)
    return base * rel


def _sub(p, q):
    return (p[0] - q[0], p[1] - q[1], p[2] - q[2])


def _dot(p, q):
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2]


def _cross(p, q):
    return (p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0])


class _MeshEditor:
    """Edge split, collapse and flip on a closed, consistently wound triangle mesh (plain Python; the
    mesh is small). Faces are vertex triples in winding order; removed faces and vertices become None."""

    def __init__(self, v: np.ndarray, f: np.ndarray, h: np.ndarray):
        self.pos = [tuple(p) for p in v.tolist()]
        self.h = list(h)
        self.faces = [list(t) for t in f.tolist()]
        self.vf = [set() for _ in self.pos]  # faces around each vertex
        for fi, t in enumerate(self.faces):
            for x in t:
                self.vf[x].add(fi)

    def edges(self) -> list:
        """The current edges as sorted (a, b) pairs, a < b."""
        t = np.array([t for t in self.faces if t is not None])
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        n = len(self.pos)
        key = np.unique(e[:, 0] * n + e[:, 1])
        return list(zip((key // n).tolist(), (key % n).tolist()))

    def ratio(self, a: int, b: int) -> float:
        """Edge length over its target length."""
        d = _sub(self.pos[a], self.pos[b])
        return (_dot(d, d) ** 0.5) / ((self.h[a] + self.h[b]) / 2)

    def _wing(self, a: int, b: int):
        """(f1, f2, c, d): the faces a->b->c and b->a->d of edge a-b, or None if the edge is gone."""
        if self.pos[a] is None or self.pos[b] is None:
            return None
        shared = self.vf[a] & self.vf[b]
        if len(shared) != 2:
            return None
        f1, f2 = shared
        t = self.faces[f1]
        if t[(t.index(a) + 1) % 3] != b:
            f1, f2 = f2, f1
        c = next(x for x in self.faces[f1] if x != a and x != b)
        d = next(x for x in self.faces[f2] if x != a and x != b)
        return f1, f2, c, d

    def _normal(self, t, moved: int = -1, p=None):
        q = [p if x == moved else self.pos[x] for x in t]
        return _cross(_sub(q[1], q[0]), _sub(q[2], q[0]))

    def _set_face(self, fi: int, t: list):
        self.faces[fi] = t
        for x in t:
            self.vf[x].add(fi)

    def split(self, a: int, b: int):
        """Insert a vertex at the midpoint of edge a-b, splitting its two faces."""
        wing = self._wing(a, b)
        if wing is None:
            return
        f1, f2, c, d = wing
        m = len(self.pos)
        self.pos.append(tuple((x + y) / 2 for x, y in zip(self.pos[a], self.pos[b])))
        self.h.append((self.h[a] + self.h[b]) / 2)
        self.vf.append(set())
        self.vf[b].discard(f1)
        self.vf[a].discard(f2)
        f3, f4 = len(self.faces), len(self.faces) + 1
        self.faces += [None, None]
        self._set_face(f1, [a, m, c])
        self._set_face(f3, [m, b, c])
        self._set_face(f2, [b, m, d])
        self._set_face(f4, [m, a, d])

    def collapse(self, a: int, b: int, max_ratio: float) -> bool:
        """Merge a into b at the edge midpoint, unless that breaks the link condition, leaves an edge
        longer than max_ratio times its target, or tilts a face by more than 60 degrees."""
        wing = self._wing(a, b)
        if wing is None:
            return False
        f1, f2, c, d = wing
        na = {x for fi in self.vf[a] for x in self.faces[fi]} - {a}
        nb = {x for fi in self.vf[b] for x in self.faces[fi]} - {b}
        if na & nb != {c, d} or len(self.vf[c]) <= 3 or len(self.vf[d]) <= 3:
            return False
        p = tuple((x + y) / 2 for x, y in zip(self.pos[a], self.pos[b]))
        hm = (self.h[a] + self.h[b]) / 2
        for x in na | nb:
            dd = _sub(p, self.pos[x])
            if _dot(dd, dd) > (max_ratio * (hm + self.h[x]) / 2) ** 2:
                return False
        for fi in (self.vf[a] | self.vf[b]) - {f1, f2}:
            t = self.faces[fi]
            old, new = self._normal(t), self._normal([b if x == a else x for x in t], moved=b, p=p)
            if _dot(old, new) < 0.5 * (_dot(old, old) * _dot(new, new)) ** 0.5 or _dot(new, new) < 1e-20:
                return False
        for fi, x in ((f1, c), (f2, d)):
            self.faces[fi] = None
            for y in (a, b, x):
                self.vf[y].discard(fi)
        for fi in self.vf[a]:
            self.faces[fi] = [b if x == a else x for x in self.faces[fi]]
            self.vf[b].add(fi)
        self.vf[a], self.pos[a] = set(), None
        self.pos[b], self.h[b] = p, hm
        return True

    def flip(self, a: int, b: int) -> bool:
        """Replace edge a-b by c-d where that brings the four valences closer to 6 and the two faces are
        nearly coplanar (so the surface shape does not change)."""
        wing = self._wing(a, b)
        if wing is None:
            return False
        f1, f2, c, d = wing
        if c == d or self.vf[c] & self.vf[d]:
            return False
        va, vb, vc, vd = (len(self.vf[x]) for x in (a, b, c, d))
        if (va - 7) ** 2 + (vb - 7) ** 2 + (vc - 5) ** 2 + (vd - 5) ** 2 >= \
                (va - 6) ** 2 + (vb - 6) ** 2 + (vc - 6) ** 2 + (vd - 6) ** 2:
            return False
        n1, n2 = self._normal(self.faces[f1]), self._normal(self.faces[f2])
        m1, m2 = self._normal([a, d, c]), self._normal([d, b, c])
        l1, l2, k1, k2 = (_dot(x, x) ** 0.5 for x in (n1, n2, m1, m2))
        if min(k1, k2) < 1e-14 or _dot(n1, n2) < 0.85 * l1 * l2 or _dot(m1, m2) < 0.8 * k1 * k2:
            return False
        avg = tuple(x / l1 + y / l2 for x, y in zip(n1, n2))
        if _dot(m1, avg) < 0.8 * k1 or _dot(m2, avg) < 0.8 * k2:
            return False
        self.vf[a].discard(f2)
        self.vf[b].discard(f1)
        self._set_face(f1, [a, d, c])
        self._set_face(f2, [d, b, c])
        return True

    def arrays(self) -> tuple:
        """The current mesh as compact (V, 3) vertices and (F, 3) int64 faces."""
        alive = [i for i, p in enumerate(self.pos) if p is not None]
        index = np.full(len(self.pos), -1)
        index[alive] = np.arange(len(alive))
        f = index[np.array([t for t in self.faces if t is not None], dtype=np.int64)]
        return np.array([self.pos[i] for i in alive]), f


def _remesh_step(v: np.ndarray, f: np.ndarray, h: np.ndarray) -> tuple:
    """One round of isotropic remeshing toward target edge lengths h (V,): split edges longer than 4/3 h
    (longest first, repeatedly), collapse edges shorter than 4/5 h (shortest first), flip edges toward
    valence 6. Returns the new (vertices, faces); topology stays closed and manifold."""
    ed = _MeshEditor(v, f, h)
    for _ in range(3):
        long = sorted((r, a, b) for a, b in ed.edges() if (r := ed.ratio(a, b)) > 4 / 3)
        for _, a, b in reversed(long):
            ed.split(a, b)
        if not long:
            break
    for r, a, b in sorted((ed.ratio(a, b), a, b) for a, b in ed.edges()):
        if r >= 0.8:
            break
        if ed.pos[a] is not None and ed.pos[b] is not None and ed.ratio(a, b) < 0.8:
            ed.collapse(a, b, 4 / 3)
    for a, b in ed.edges():
        ed.flip(a, b)
    return ed.arrays()


def _grid_axes(design: _Design, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """Sampling axes: 3 mm (2.5 mm across the fingers, in z) around the hands, 3.5 mm on the head,
    5 mm (4 mm in z) elsewhere."""
    w = design.joints[_J["left_wrist"]]
    head_lo = design.joints[_J["neck"]][1] + 0.06
    x = _axis(lo[0], hi[0], [(w[0] - 0.08, hi[0]), (lo[0], -w[0] + 0.08)], 0.003, 0.005)
    y = _axis(lo[1], hi[1], [(w[1] - 0.06, w[1] + 0.05)], 0.003, 0.005)
    y_head = _axis(head_lo, hi[1], [], 0.0035, 0.0035)
    y = np.concatenate([y[y < head_lo - 0.002], y_head]) if head_lo > w[1] + 0.05 else y
    z = _axis(lo[2], hi[2], [(w[2] - 0.06, w[2] + 0.13)], 0.0025, 0.004)
    return x, y, z


def _build_mesh(design: _Design, target_vertices: int = TARGET_VERTICES) -> tuple:
    """The closed, exactly mirror-symmetric surface of the design: vertices (V, 3) float64 m, faces (F, 3)
    int64 outward-wound, and mirror (V,), the index of each vertex's mirror image."""
    import fast_simplification
    from scipy.sparse.csgraph import connected_components
    from skimage import measure

    leaves = _leaves(design.tree)
    lo = np.min([leaf.lo for leaf in leaves], 0) - 0.02
    hi = np.max([leaf.hi for leaf in leaves], 0) + 0.02
    axes = _grid_axes(design, lo, hi)
    vol = _sample_volume(design.tree, axes)
    idx, faces, _, _ = measure.marching_cubes(vol, 0.0, allow_degenerate=False)
    verts = np.stack([np.interp(idx[:, k], np.arange(len(axes[k])), axes[k]) for k in range(3)], 1)

    _, comp = connected_components(_vertex_neighbours(faces, len(verts)), directed=False)
    main = np.argmax(np.bincount(comp))
    faces = faces[comp[faces[:, 0]] == main]

    # Decimate below the target (the remeshing splits back up to it); the decimation rarely leaves a
    # non-manifold fin, which a slightly different count avoids.
    for extra in range(8):
        dv, df = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int32),
                                              target_count=2 * (int(0.7 * target_vertices) - 2 - extra), agg=3)
        used, df = np.unique(df, return_inverse=True)
        f = df.reshape(-1, 3).astype(np.int64)
        if _is_closed_manifold(f, len(used)):
            break
    else:
        raise RuntimeError("mesh decimation did not give a closed manifold surface")
    v = _project(design.tree, dv[used].astype(np.float64), steps=3)
    for _ in range(3):
        v, f = _remesh_step(v, f, _target_edge_lengths(v, f, design, target_vertices))
        v = _relax(design.tree, v, f, iterations=1)
    if _signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    v, f, mirror = _mirror_mesh(v, f)
    v = _relax(design.tree, v, f, iterations=2, mirror=mirror)
    return v, f, mirror


def _is_closed_manifold(f: np.ndarray, n: int) -> bool:
    """Whether faces (F, 3) over n vertices form one closed, consistently wound genus-0 surface: every
    directed edge occurs once and its reverse once, all vertices are used, and V - E + F = 2."""
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    unique_key = np.unique(key)
    if len(unique_key) != len(key) or not np.isin(rev, unique_key).all():
        return False
    return len(np.unique(f)) == n and n - len(key) // 2 + len(f) == 2


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Signed enclosed volume (m^3) of a closed triangle mesh; positive when outward-wound."""
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


# ----------------------------------------------------------------------------------------------------------
# Keypoint vertices and the vertex order
# ----------------------------------------------------------------------------------------------------------


def _keypoint_vertices(v: np.ndarray, design: _Design, mirror: np.ndarray) -> np.ndarray:
    """(21,) vertex indices of the vertex joints, in VERTEX_JOINT_NAMES order; right-side ones are the
    mirror images (`mirror` (V,)) of the left-side ones.

    nose: the most forward head vertex; eye: the front vertex nearest the eye's forward axis; ear: the most
    lateral head vertex; big/small toe: the most forward vertex of the medial / lateral part of the foot;
    heel: the vertex farthest back-and-down on the heel; fingertip: the vertex farthest along the distal
    segment's direction, among those within 11 mm of that segment."""
    j = design.joints
    head = v[:, 1] > j[_J["neck"], 1] + 0.05

    def arg(mask, score):
        return int(np.flatnonzero(mask)[np.argmax(score[mask])])

    e = j[_J["left_eye_smplhf"]]
    a = j[_J["left_ankle"]]
    out = v[:, 0] - a[0]  # lateral offset from the ankle
    foot = (v[:, 1] < a[1] - 0.02) & (v[:, 0] > 0)
    picks = {
        "nose": arg(head, v[:, 2]),
        "lear": arg(head, v[:, 0]),
        "leye": arg(v[:, 2] > e[2], -np.linalg.norm(v[:, :2] - e[:2], axis=1)),
        "LBigToe": arg(foot & (out < 0.0), v[:, 2]),
        "LSmallToe": arg(foot & (out > 0.03), v[:, 2]),
        "LHeel": arg(foot, (v - design.points["left_heel"]) @ np.array([0.0, -0.45, -0.89])),
    }
    for name in _FINGERS:
        dip, pip = j[_J[f"left_{name}3"]], j[_J[f"left_{name}2"]]
        d = (dip - pip) / np.linalg.norm(dip - pip)
        along = np.clip((v - dip) @ d, 0.0, None)
        near = np.linalg.norm(v - dip - along[:, None] * d, axis=1) < 0.011
        picks["l" + name] = arg(near & (np.linalg.norm(v - dip, axis=1) < 0.04), (v - dip) @ d)
    for name in list(picks):
        if name[0] in "lL" and name != "nose":
            picks[("r" if name[0] == "l" else "R") + name[1:]] = int(mirror[picks[name]])
    return np.array([picks[name] for name in VERTEX_JOINT_NAMES])


def _order_vertices(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, keypoints: np.ndarray) -> tuple:
    """Permute vertices (V, 3) so that keypoints[i] lands at VERTEX_JOINT_IDS[i] (the other vertices keep
    their relative order), remapping faces (F, 3) and the mirror map (V,)."""
    order = np.full(len(v), -1)
    order[list(VERTEX_JOINT_IDS)] = keypoints
    order[order < 0] = np.setdiff1d(np.arange(len(v)), keypoints)
    new_index = np.empty(len(v), np.int64)
    new_index[order] = np.arange(len(v))
    return v[order], new_index[f], new_index[mirror[order]]


# ----------------------------------------------------------------------------------------------------------
# Joint regressor
# ----------------------------------------------------------------------------------------------------------


def _ray_hits(v: np.ndarray, f: np.ndarray, origin: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple:
    """First hits of rays origin + t dirs (R, 3 unit) with the mesh, 0 < t <= max_t (Moller-Trumbore).

    Returns (hit (R,) bool, face (R,) int, bary (R, 3)): the face hit and the barycentric coordinates
    of the hit point in it."""
    near = (np.linalg.norm(v - origin, axis=1) < max_t + 0.05)[f].any(1)
    fid = np.flatnonzero(near)
    if len(fid) == 0:
        return np.zeros(len(dirs), bool), np.zeros(len(dirs), np.int64), np.zeros((len(dirs), 3))
    tri = v[f[fid]]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(dirs[:, None, :], e2[None])
    det = (e1[None] * pvec).sum(-1)
    inv = 1.0 / np.where(np.abs(det) < 1e-12, np.inf, det)
    tvec = origin - tri[:, 0]
    u = (tvec[None] * pvec).sum(-1) * inv
    qvec = np.cross(tvec, e1)
    w = (dirs @ qvec.T) * inv
    t = (e2 * qvec).sum(-1)[None] * inv
    ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 1e-9) & (t <= max_t)
    t = np.where(ok, t, np.inf)
    first = np.argmin(t, axis=1)
    rows = np.arange(len(dirs))
    hit = np.isfinite(t[rows, first])
    uu, ww = u[rows, first], w[rows, first]
    return hit, fid[first], np.stack([1 - uu - ww, uu, ww], 1)


def _convex_weights(points: np.ndarray, target: np.ndarray):
    """Weights lam (k,) >= 0 summing to 1 with lam @ points (k, 3) == target (3,), as close to uniform
    as a simple two-step construction allows; None if the target lies outside the points' convex hull."""
    from scipy.optimize import nnls

    k = len(points)
    a = np.vstack([points.T, np.ones(k)])
    b = np.append(target, 1.0)
    scale = np.array([1.0, 1.0, 1.0, 10.0])[:, None]
    lam_n, resid = nnls(scale * a, scale[:, 0] * b)
    if resid > 1e-9:
        return None
    uniform = np.full(k, 1.0 / k)
    lam = uniform + a.T @ np.linalg.lstsq(a @ a.T, b - a @ uniform, rcond=None)[0]
    neg = lam < 0
    if neg.any():  # slide toward the exact non-negative solution until every weight is >= 0
        tau = np.max(lam[neg] / (lam[neg] - lam_n[neg]))
        lam = (1 - tau) * lam + tau * lam_n
    return np.maximum(lam, 0.0)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) roughly evenly spread unit vectors."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], 1)


def _joint_regressor(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, design: _Design) -> np.ndarray:
    """(55, V) regressor: each row a convex combination of the mesh points hit by rays cast from the
    joint (24 rays in the plane across the bone; 48 rays all around for the jaw and eyes), within the
    smallest radius (30 mm, doubling) within which 3/4 of the rays hit and the hits surround the joint.
    Rows reproduce the joints exactly; right-side rows mirror the left ones (`mirror` (V,))."""
    reg = np.zeros((NUM_JOINTS, len(v)))
    for j in range(NUM_JOINTS):
        if JOINT_NAMES[j].startswith("right_"):
            continue
        p = design.joints[j]
        if j in (_J["jaw"], _J["left_eye_smplhf"], _J["right_eye_smplhf"]):
            dirs = _fibonacci_sphere(48)
        else:
            axis = design.bone_ends[j] - p
            axis /= np.linalg.norm(axis)
            e1 = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(axis, e1)
            ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            dirs = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
        radius = 0.03
        while True:
            hit, face, bary = _ray_hits(v, f, p, dirs, radius)
            pts = (v[f[face[hit]]] * bary[hit][:, :, None]).sum(1)
            lam = _convex_weights(pts, p) if hit.mean() >= 0.75 or radius > 0.5 else None
            if lam is not None:
                break
            if radius > 1.0:
                raise RuntimeError(f"joint {JOINT_NAMES[j]} is not inside the mesh")
            radius *= 2
        np.add.at(reg[j], f[face[hit]].ravel(), (lam[:, None] * bary[hit]).ravel())
    for j in range(NUM_JOINTS):  # right joints mirror the left ones; midline rows are made symmetric
        m = _MIRROR_JOINTS[j]
        if JOINT_NAMES[j].startswith("left_"):
            reg[m] = reg[j][mirror]
        elif m == j:
            reg[j] = (reg[j] + reg[j][mirror]) / 2
    return reg


# ----------------------------------------------------------------------------------------------------------
# Skinning weights
# ----------------------------------------------------------------------------------------------------------


def _blend_width(j: int) -> float:
    """Half-width (m) of the weight blend across joint j, between its part and its parent's."""
    name = JOINT_NAMES[j].split("_", 1)[-1]
    table = {"pelvis": 0.06, "hip": 0.06, "knee": 0.045, "ankle": 0.035, "foot": 0.025, "spine1": 0.045,
             "spine2": 0.035, "spine3": 0.035, "neck": 0.035, "collar": 0.045, "shoulder": 0.05, "elbow": 0.045,
             "wrist": 0.025, "head": 0.03, "jaw": 0.015, "eye_smplhf": 0.012, "thumb1": 0.014, "thumb2": 0.012,
             "thumb3": 0.01}
    return table[name] if name in table else {"1": 0.012, "2": 0.01, "3": 0.009}[name[-1]]  # finger joints


def _chain(j: int) -> list:
    """Joints from the root down to j."""
    out = [j]
    while PARENTS[out[-1]] >= 0:
        out.append(PARENTS[out[-1]])
    return out[::-1]


def _common_ancestor(a: int, b: int) -> int:
    """The deepest joint on both root chains (a itself if it is an ancestor of b)."""
    chain_b = _chain(b)
    return [x for x in _chain(a) if x in chain_b][-1]


def _separate(a: int, b: int) -> bool:
    """Whether parts a and b must not share weights: different digits of a hand, or different legs."""
    common = _common_ancestor(a, b)
    if common in (a, b):
        return False
    legs = (_J["left_hip"], _J["right_hip"])
    return JOINT_NAMES[common].endswith("wrist") or (common == 0 and _chain(a)[1] in legs and _chain(b)[1] in legs)


_SEPARATE = np.array([[_separate(a, b) for b in range(NUM_JOINTS)] for a in range(NUM_JOINTS)])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (N,) from points p (N, 3) to the segment a-b."""
    ba = b - a
    t = np.clip((p - a) @ ba / max(ba @ ba, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ba, axis=1)


def _part_labels(v: np.ndarray, f: np.ndarray, design: _Design) -> np.ndarray:
    """(V,) the joint whose bone owns each vertex: the nearest bone among those allowed for the primitive
    nearest the vertex; then seams between digits (and legs) go to the palm (pelvis), the lower face in
    front of the jaw joint and below the mouth to the jaw, and the eye fronts to the eyes."""
    leaves = _leaves(design.tree)
    owner = np.argmin(np.stack([_leaf_sdf(leaf, v) for leaf in leaves]), axis=0)
    labels = np.zeros(len(v), np.int64)
    for li in np.unique(owner):
        idx = np.flatnonzero(owner == li)
        bones = leaves[li].bones
        dist = np.stack([_segment_distance(v[idx], design.joints[b], design.bone_ends[b]) for b in bones])
        labels[idx] = np.asarray(bones)[np.argmin(dist, axis=0)]
    # Where two parts that must not share weights touch (finger webs, the crotch), the vertices on both
    # sides of the seam go to their common ancestor (the palm, the pelvis).
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    for x, y in edges[_SEPARATE[labels[edges[:, 0]], labels[edges[:, 1]]]]:
        labels[[x, y]] = _common_ancestor(labels[x], labels[y])
    j = design.joints
    head = np.isin(labels, (_J["head"], _J["jaw"], _J["left_eye_smplhf"], _J["right_eye_smplhf"]))
    jaw = (v[:, 1] < design.points["mouth"][1]) & (v[:, 1] > j[_J["head"], 1]) & (v[:, 2] > j[_J["jaw"], 2] + 0.015)
    labels[head] = np.where(jaw[head], _J["jaw"], _J["head"])
    for name in ("left_eye_smplhf", "right_eye_smplhf"):
        front = j[_J[name]] + np.array([0.0, 0.0, 0.025])
        labels[head & (np.linalg.norm(v - front, axis=1) < 0.016)] = _J[name]
    return labels


def _vertex_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V,) a third of the area (m^2) of the faces around each vertex."""
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    return np.bincount(f.ravel(), np.repeat(area / 3, 3), minlength=len(v))


def _skinning_weights(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, labels: np.ndarray,
                      max_influences: int = 4) -> np.ndarray:
    """(V, 55) skinning weights from part labels (V,).

    For every pair of parts (a, b) that meet on the mesh (and are not _separate), with width sigma (the
    blend width of the joint between them, at least 1.6 edge lengths), F_ab(x) is the area-weighted
    kernel average of "labelled b" over the vertices labelled a or b within sigma of x. Since
    F_ab = 1 - F_ba, giving a vertex of part a the weight F_ab to b (and the rest to a) is continuous across
    the seam. Rows keep their `max_influences` largest weights (exact zeros elsewhere), normalised."""
    from scipy.spatial import cKDTree

    area = _vertex_areas(v, f)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edge_len = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    mean_edge = np.bincount(edges[:, 0], edge_len, len(v)) / np.bincount(edges[:, 0], minlength=len(v))
    part_edge = {p: float(np.median(mean_edge[labels == p])) for p in np.unique(labels)}
    trees = {p: cKDTree(v[labels == p]) for p in part_edge}
    members = {p: np.flatnonzero(labels == p) for p in part_edge}
    weights = np.zeros((len(v), NUM_JOINTS))
    weights[np.arange(len(v)), labels] = 1.0
    for a in part_edge:
        for b in part_edge:
            if b <= a or _SEPARATE[a, b]:
                continue
            if PARENTS[b] == a or PARENTS[a] == b:
                sigma = _blend_width(b if PARENTS[b] == a else a)
            else:
                sigma = min(_blend_width(a), _blend_width(b))
            sigma = max(sigma, 1.6 * max(part_edge[a], part_edge[b]))
            ia, ib = members[a], members[b]
            cand = np.concatenate([ia[trees[b].query(v[ia], distance_upper_bound=sigma)[0] < sigma],
                                   ib[trees[a].query(v[ib], distance_upper_bound=sigma)[0] < sigma]])
            if len(cand) == 0:
                continue
            both = np.concatenate([ia, ib])
            pairs = cKDTree(v[cand]).sparse_distance_matrix(cKDTree(v[both]), sigma, output_type="ndarray")
            k = (1 - (pairs["v"] / sigma) ** 2) ** 2 * area[both[pairs["j"]]]
            frac_b = np.bincount(pairs["i"], k * (labels[both[pairs["j"]]] == b), len(cand)) / \
                np.bincount(pairs["i"], k, len(cand))
            in_a = labels[cand] == a
            weights[cand[in_a], b] += frac_b[in_a]
            weights[cand[~in_a], a] += 1 - frac_b[~in_a]
    cross = weights.sum(1) - 1
    weights[np.arange(len(v)), labels] = np.maximum(1 - cross, 0.0)
    weights /= weights.sum(1, keepdims=True)
    cutoff = -np.sort(-weights, axis=1)[:, max_influences - 1: max_influences]
    weights[(weights < cutoff) | (weights < 1e-3)] = 0.0
    weights = (weights + weights[mirror][:, _MIRROR_JOINTS]) / 2  # exactly mirror-symmetric
    for i in np.flatnonzero((weights > 0).sum(1) > max_influences):
        row = weights[i]
        while (row > 0).sum() > max_influences:  # drop the smallest (on the midline: with its mirror)
            k = np.flatnonzero(row > 0)[np.argmin(row[row > 0])]
            row[[k, _MIRROR_JOINTS[k]] if mirror[i] == i else k] = 0.0
    return weights / weights.sum(1, keepdims=True)


# ----------------------------------------------------------------------------------------------------------
# Shape and expression blend shapes
# ----------------------------------------------------------------------------------------------------------


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 below lo, 1 above hi, a C1 cubic ramp in between."""
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _shape_directions(v: np.ndarray, f: np.ndarray, weights: np.ndarray, design: _Design) -> np.ndarray:
    """(V, 3, 10) shape directions in metres per unit beta, each about one standard deviation of:
    0 height (4 % scale from the floor), 1 girth (along the normals, 12 % of the distance to the bones on
    the trunk, 9 % on the limbs, more on the belly),
    2 leg length (4 cm), 3 arm length (3 cm), 4 shoulder width (2 cm per side), 5 hip width (1.5 cm per
    side), 6 torso length (3 cm), 7 hand size (7 %), 8 finger length (10 %), 9 head size (5 %)."""
    j, pts = design.joints, design.points
    x, y = v[:, 0], v[:, 1]
    side = np.sign(x)
    ex, ey, ez = np.eye(3)
    floor = pts["floor"][1]
    dirs = np.zeros((len(v), 3, 10))
    dirs[:, :, 0] = 0.04 * (v - np.array([0.0, floor, 0.0]))

    # Girth: the offset from each vertex's bones, blended by the skinning weights.
    radial = np.zeros_like(v)
    for b in np.flatnonzero(weights.any(0)):
        a, e = j[b], design.bone_ends[b]
        t = np.clip((v - a) @ (e - a) / ((e - a) @ (e - a)), 0, 1)
        radial += weights[:, b, None] * (v - a - t[:, None] * (e - a))
    trunk = weights[:, [0, 3, 6, 9, 13, 14]].sum(1)
    limbs = weights[:, [1, 2, 4, 5, 16, 17, 18, 19, 12]].sum(1)
    belly = np.exp(-((y - j[_J["spine1"], 1] - 0.04) / 0.09) ** 2) * np.clip(v[:, 2] / 0.1, 0, 1) * trunk
    thickness = (0.12 * trunk + 0.09 * limbs + 0.03) * np.linalg.norm(radial, axis=1) + 0.02 * belly
    dirs[:, :, 1] = thickness[:, None] * _vertex_normals(v, f)

    hip_y = j[_J["left_hip"], 1]
    dirs[:, :, 2] = -0.04 * np.clip((hip_y - y) / (hip_y - floor), 0, 1)[:, None] * ey
    sh, wr = j[_J["left_shoulder"], 0], j[_J["left_wrist"], 0]
    dirs[:, :, 3] = 0.03 * (side * _smoothstep(np.abs(x), sh, wr))[:, None] * ex
    dirs[:, :, 4] = 0.02 * (side * _smoothstep(np.abs(x), 0.04, 0.17) * _smoothstep(y, 0.25, 0.38))[:, None] * ex
    hips = side * _smoothstep(np.abs(x), 0.0, 0.1) * (1 - _smoothstep(y, -0.05, 0.15))
    dirs[:, :, 5] = 0.015 * hips[:, None] * ex
    dirs[:, :, 6] = 0.03 * _smoothstep(y, 0.0, j[_J["left_shoulder"], 1] - 0.1)[:, None] * ey
    for s in ("left", "right"):
        w = j[_J[f"{s}_wrist"]]
        hand = _smoothstep(np.abs(x), abs(w[0]) - 0.03, abs(w[0]) + 0.01) * (np.sign(x) == np.sign(w[0]))
        dirs[:, :, 7] += 0.07 * hand[:, None] * (v - w)
        for name in _FINGERS:
            j1 = _J[f"{s}_{name}1"]
            d = (j[j1 + 1] - j[j1]) / np.linalg.norm(j[j1 + 1] - j[j1])
            member = weights[:, j1:j1 + 3].sum(1)
            dirs[:, :, 8] += 0.1 * (member * np.clip((v - j[j1]) @ d, 0, None))[:, None] * d
    head_c = pts["head_centre"]
    dirs[:, :, 9] = 0.05 * _smoothstep(y, j[_J["neck"], 1] + 0.05, j[_J["neck"], 1] + 0.11)[:, None] * (v - head_c)
    return dirs


def _expression_directions(v: np.ndarray, f: np.ndarray, weights: np.ndarray, design: _Design) -> np.ndarray:
    """(V, 3, 10) expression directions on the face (metres per unit coefficient, a few mm each):
    0 mouth open (jaw rotation), 1 smile, 2 lip pucker, 3 brow raise, 4 brow furrow, 5 eyes close,
    6 cheek puff, 7 jaw forward, 8 nose wrinkle, 9 mouth stretch (corners down and out). All are
    mirror-symmetric (so that they move the joints symmetrically)."""
    j, pts = design.joints, design.points
    s = j[_J["left_eye_smplhf"], 0] / 0.032  # the head's design scale
    e = j[_J["left_eye_smplhf"]]
    mouth = pts["mouth"]
    face = _smoothstep(v[:, 2], pts["head_centre"][2] + 0.02 * s, pts["head_centre"][2] + 0.06 * s)
    face = face * weights[:, [15, 22, 23, 24]].sum(1)
    normals = _vertex_normals(v, f)
    ex, ey, ez = np.eye(3)

    def bump(centre, radius, mirror=True):
        """Gaussian (V,) of the frontal (x, y) distance to centre (and to its mirror), on the face only."""
        g = np.exp(-(np.linalg.norm(v[:, :2] - centre[:2], axis=1) / (radius * s)) ** 2)
        if mirror:
            g = g + np.exp(-(np.linalg.norm(v[:, :2] - _mirror(centre)[:2], axis=1) / (radius * s)) ** 2)
        return face * g

    side = np.sign(v[:, 0])[:, None]
    corner = mouth + s * np.array([0.024, 0.0, -0.008])
    brow = e + s * np.array([0.0, 0.026, 0.018])
    jaw = weights[:, 22] * face
    rel = v - j[_J["jaw"]]
    dirs = np.zeros((len(v), 3, 10))
    dirs[:, :, 0] = jaw[:, None] * 0.12 * (rel[:, 1:2] * ez - rel[:, 2:3] * ey)  # small rotation about x
    dirs[:, :, 1] = bump(corner, 0.014)[:, None] * (0.004 * ey + 0.002 * side * ex - 0.001 * ez)
    dirs[:, :, 2] = bump(mouth, 0.016, mirror=False)[:, None] * 0.005 * ez \
        - bump(corner, 0.01)[:, None] * 0.003 * side * ex
    dirs[:, :, 3] = bump(brow, 0.02)[:, None] * 0.004 * ey
    inner_brow = brow - s * np.array([0.018, 0.004, -0.004])
    dirs[:, :, 4] = bump(inner_brow, 0.012)[:, None] * (-0.0025 * ey - 0.002 * side * ex)
    dirs[:, :, 5] = bump(e + s * np.array([0.0, 0.007, 0.013]), 0.008)[:, None] * -0.004 * ey
    dirs[:, :, 6] = bump(mouth + s * np.array([0.042, 0.015, -0.025]), 0.02)[:, None] * 0.006 * normals
    dirs[:, :, 7] = jaw[:, None] * 0.004 * ez
    dirs[:, :, 8] = bump(pts["nose_tip"] + s * np.array([0.012, 0.012, -0.012]), 0.01)[:, None] * 0.003 * ey
    dirs[:, :, 9] = bump(corner, 0.012)[:, None] * (-0.003 * ey + 0.003 * side * ex)
    return dirs


# ----------------------------------------------------------------------------------------------------------
# Face landmarks
# ----------------------------------------------------------------------------------------------------------


def _landmark_targets(design: _Design) -> np.ndarray:
    """(51, 2): (x, y) in metres of the 51 static iBUG landmarks (points 18-68 of the 68-point scheme):
    eyebrows (subject's right, outer to inner, then left, inner to outer), nose bridge (top down) and base
    (right to left), right eye and left eye (6 each, clockwise in the image from the corner on the image's
    left), outer lip (12) and inner lip (8) contours, clockwise in the image from the right mouth corner."""
    j = design.joints
    s = j[_J["left_eye_smplhf"], 0] / 0.032
    ex, ey = j[_J["left_eye_smplhf"], 0], j[_J["left_eye_smplhf"], 1]
    ny, my = design.points["nose_tip"][1], design.points["mouth"][1]
    brow_x = np.array([0.055, 0.045, 0.034, 0.023, 0.012])
    brow_y = np.array([0.018, 0.025, 0.028, 0.027, 0.024])
    brows = [(-x, ey + s * dy) for x, dy in zip(s * brow_x, brow_y)]
    brows += [(-x, y) for x, y in brows[::-1]]
    bridge = [(0.0, ey + s * dy) for dy in (0.0, -0.013, -0.026, -0.038)]
    base = [(s * dx, ny - s * dy) for dx, dy in ((-0.016, 0.009), (-0.008, 0.012), (0, 0.012), (0.008, 0.012),
                                                   (0.016, 0.009))]
    # Around the right eye, dx toward the nose: outer corner, upper lid (2), inner corner, lower lid (2).
    eye = np.array([(-0.015, 0.0), (-0.006, 0.005), (0.005, 0.005), (0.014, -0.001), (0.005, -0.005),
                    (-0.006, -0.005)])
    right_eye = [(-ex + s * dx, ey + s * dy) for dx, dy in eye]
    left_eye = [(ex - s * dx, ey + s * dy) for dx, dy in eye[[3, 2, 1, 0, 5, 4]]]
    outer = [(-0.024, 0), (-0.015, 0.007), (-0.006, 0.010), (0, 0.009), (0.006, 0.010), (0.015, 0.007),
             (0.024, 0), (0.015, -0.009), (0.007, -0.012), (0, -0.013), (-0.007, -0.012), (-0.015, -0.009)]
    inner = [(-0.019, 0), (-0.007, 0.003), (0, 0.003), (0.007, 0.003), (0.019, 0), (0.007, -0.003),
             (0, -0.003), (-0.007, -0.003)]
    lips = [(s * dx, my + s * dy) for dx, dy in outer + inner]
    return np.array(brows + bridge + base + right_eye + left_eye + lips)


def _surface_points(v: np.ndarray, f: np.ndarray, origins: np.ndarray, dirs: np.ndarray) -> tuple:
    """Face ids (N,) and barycentric coordinates (N, 3) of the first hits of rays (N origins, N dirs)."""
    faces, barys = [], []
    for o, d in zip(origins, dirs):
        hit, face, bary = _ray_hits(v, f, o, d[None], 2.0)
        if not hit[0]:
            raise RuntimeError("a landmark ray missed the mesh")
        faces.append(face[0])
        barys.append(bary[0])
    return np.array(faces), np.array(barys)


def _landmarks(v: np.ndarray, f: np.ndarray, design: _Design) -> tuple:
    """Static landmarks: (51,) face ids and (51, 3) barycentrics, by casting rays from in front of the
    face along -z. Dynamic contour placeholders: (79, 17) and (79, 17, 3), the same 17 jaw-line points
    (subject's right ear round the chin to the left ear, iBUG 1-17) for every yaw bin."""
    xy = _landmark_targets(design)
    origins = np.column_stack([xy, np.full(len(xy), v[:, 2].max() + 0.1)])
    lmk_faces, lmk_bary = _surface_points(v, f, origins, np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    c = design.points["head_centre"]
    ang = np.radians(np.linspace(-80, 80, 17))
    height = design.points["mouth"][1] - 0.045 * (1 - np.abs(np.sin(ang))) + 0.02 * np.abs(np.sin(ang))
    origins = np.column_stack([np.zeros(17), height, np.full(17, c[2])])
    dirs = np.column_stack([np.sin(ang), np.zeros(17), np.cos(ang)])
    dyn_faces, dyn_bary = _surface_points(v, f, origins, dirs)
    return lmk_faces, lmk_bary, np.tile(dyn_faces, (79, 1)), np.tile(dyn_bary, (79, 1, 1))


# ----------------------------------------------------------------------------------------------------------
# Hand pose space
# ----------------------------------------------------------------------------------------------------------


def _hand_pose_space(design: _Design) -> tuple:
    """Right-hand PCA basis (45, 45) with orthonormal rows and relaxed mean pose (45,), axis-angle per hand
    joint (index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3), radians.

    Right-hand fingers point along -x with the palm down, so finger flexion is a rotation about +z and
    spreading about +y; the thumb flexes about the axis across its direction and the palm normal. The first
    rows are synergies (curl all, thumb opposition, spread, pointing, distal vs proximal curl), completed
    to an orthonormal basis by Gram-Schmidt over the unit vectors."""
    j = design.joints
    thumb = j[_J["right_thumb2"]] - j[_J["right_thumb1"]]
    thumb /= np.linalg.norm(thumb)
    flex_thumb = np.cross(thumb, [0.0, -1.0, 0.0])
    flex_thumb /= np.linalg.norm(flex_thumb)
    oppose = np.cross(thumb, np.array([0.0, -0.6, -1.0]) / np.linalg.norm([0.0, -0.6, -1.0]))
    oppose /= np.linalg.norm(oppose)
    z, y = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])

    def pose(fingers=((0, 0, 0),) * 4, spread=(0, 0, 0, 0), thumb_flex=(0, 0, 0), thumb_opp=0.0):
        """Finger rows: index, middle, pinky, ring flexion per joint; spread per finger; thumb."""
        p = np.zeros((15, 3))
        for k in range(4):
            p[3 * k:3 * k + 3] = np.outer(fingers[k], z)
            p[3 * k] += spread[k] * y
        p[12:15] = np.outer(thumb_flex, flex_thumb)
        p[12] += thumb_opp * oppose
        return p.ravel()

    synergies = [
        pose(((0.6, 0.7, 0.5),) * 4, thumb_flex=(0.2, 0.3, 0.4)),
        pose(((0.1, 0.1, 0.0),) * 4, thumb_flex=(0.1, 0.3, 0.3), thumb_opp=0.8),
        pose(spread=(0.3, 0.05, -0.3, -0.15), thumb_opp=-0.1),
        pose(((-0.4, -0.4, -0.3), (0.5, 0.6, 0.4), (0.5, 0.6, 0.4), (0.5, 0.6, 0.4))),
        pose(((-0.3, 0.6, 0.5),) * 4, thumb_flex=(0.0, 0.2, 0.3)),
    ]
    basis = []
    for vec in synergies + list(np.eye(45)):
        for b in basis:
            vec = vec - (vec @ b) * b
        if np.linalg.norm(vec) > 1e-6:
            basis.append(vec / np.linalg.norm(vec))
    curl = [(0.10, 0.20, 0.10), (0.15, 0.25, 0.12), (0.25, 0.30, 0.15), (0.20, 0.28, 0.13)]  # i, m, p, r
    mean = pose(curl, spread=(0.05, 0.0, -0.12, -0.06), thumb_flex=(0.1, 0.15, 0.2), thumb_opp=0.25)
    return np.array(basis[:45]), mean


def _mirror_hand_pose(p: np.ndarray) -> np.ndarray:
    """Mirror hand poses (..., 45) across x = 0: negate each joint's y and z axis-angle components."""
    return p * np.tile([1.0, -1.0, -1.0], 15)


# ----------------------------------------------------------------------------------------------------------
# Assembly and files
# ----------------------------------------------------------------------------------------------------------


def _build_arrays(seed: int) -> dict:
    """Every array of the model file, keyed and shaped as in the official SMPL-X .npz."""
    design = _design(seed)
    v, f, mirror = _build_mesh(design)
    v, f, mirror = _order_vertices(v, f, mirror, _keypoint_vertices(v, design, mirror))
    weights = _skinning_weights(v, f, mirror, _part_labels(v, f, design))
    shapedirs = np.zeros((len(v), 3, NUM_SHAPE_SPACE + NUM_EXPRESSION_SPACE))
    shapedirs[:, :, :10] = _shape_directions(v, f, weights, design)
    shapedirs[:, :, NUM_SHAPE_SPACE:NUM_SHAPE_SPACE + 10] = _expression_directions(v, f, weights, design)
    shapedirs = (shapedirs + shapedirs[mirror] * np.array([-1.0, 1.0, 1.0])[:, None]) / 2
    components, mean = _hand_pose_space(design)
    lmk_faces, lmk_bary, dyn_faces, dyn_bary = _landmarks(v, f, design)
    f32 = np.float32
    return {
        "v_template": v.astype(f32),
        "f": f.astype(np.int32),
        "kintree_table": np.stack([np.array(PARENTS), np.arange(NUM_JOINTS)]).astype(np.int64),
        "J_regressor": _joint_regressor(v, f, mirror, design).astype(f32),
        "weights": weights.astype(f32),
        "shapedirs": shapedirs.astype(f32),
        "posedirs": np.zeros((len(v), 3, NUM_POSE_BASIS), f32),
        "hands_componentsr": components.astype(f32),
        "hands_componentsl": _mirror_hand_pose(components).astype(f32),
        "hands_meanr": mean.astype(f32),
        "hands_meanl": _mirror_hand_pose(mean).astype(f32),
        "lmk_faces_idx": lmk_faces.astype(np.int64),
        "lmk_bary_coords": lmk_bary.astype(f32),
        "dynamic_lmk_faces_idx": dyn_faces.astype(np.int64),
        "dynamic_lmk_bary_coords": dyn_bary.astype(f32),
    }


def designed_joints(seed: int = 0) -> np.ndarray:
    """(55, 3) float64: the joint positions (m) the generator designs for `seed`; the written
    J_regressor @ v_template reproduces them."""
    return _design(seed).joints.copy()


def write_synthetic_smplx(path, seed: int = 0) -> pathlib.Path:
    """Generate the synthetic model for `seed` and write it to `path` as an SMPL-X-layout .npz.

    The file is written to a temporary file in the same directory and moved into place, so readers never
    see a partial file. Same seed, same arrays. Returns the path."""
    path = pathlib.Path(path)
    arrays = _build_arrays(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def default_model_path() -> pathlib.Path:
    """The embedded synthetic model (seed 0), generated on first use under $FMOCAP_CACHE (else
    ~/.cache/fmocap_jax/); the file name carries GENERATOR_VERSION. Safe when processes race: each
    writes its own temporary file and atomically replaces the target."""
    root = pathlib.Path(os.environ.get("FMOCAP_CACHE") or pathlib.Path.home() / ".cache" / "fmocap_jax")
    path = root / f"smplx_synthetic_v{GENERATOR_VERSION}.npz"
    if not path.exists():
        print(f"fmocap_jax: building the embedded synthetic SMPL-X model in {path}", file=sys.stderr)
        write_synthetic_smplx(path, seed=0)
    return path
