"""Blend shapes and the other per-model spaces: 10 shape and 10 expression directions (smooth displacement
fields of the rest mesh), the face landmarks (static iBUG points by ray casting, dynamic contour
placeholders), and the hand pose space (synergy rows completed to an orthonormal PCA basis, a relaxed mean).
"""

from __future__ import annotations

import numpy as np

from ._common import FINGERS, J, mirror_points, segment_offset, vertex_normals
from .design import Design
from .rigging import ray_hits


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 below lo, 1 above hi, a C1 cubic ramp in between."""
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def shape_directions(v: np.ndarray, f: np.ndarray, weights: np.ndarray, design: Design) -> np.ndarray:
    """(V, 3, 10) shape directions in metres per unit beta, each about one standard deviation of:
    0 height (4 % scale from the floor), 1 girth (along the normals, 12 % of the distance to the bones on
    the trunk, 9 % on the limbs, more on the belly),
    2 leg length (4 cm), 3 arm length (3 cm), 4 shoulder width (2 cm per side), 5 hip width (1.5 cm per
    side), 6 torso length (3 cm), 7 hand size (7 %), 8 finger length (10 %), 9 head size (5 %)."""
    j, pts = design.joints, design.points
    x, y = v[:, 0], v[:, 1]
    side = np.sign(x)
    ex, ey, _ = np.eye(3)
    floor = pts["floor"][1]
    dirs = np.zeros((len(v), 3, 10))
    dirs[:, :, 0] = 0.04 * (v - np.array([0.0, floor, 0.0]))

    # Girth: the offset from each vertex's bones, blended by the skinning weights.
    radial = np.zeros_like(v)
    for b in np.flatnonzero(weights.any(0)):
        radial += weights[:, b, None] * segment_offset(v, j[b], design.bone_ends[b])
    trunk = weights[:, [0, 3, 6, 9, 13, 14]].sum(1)
    limbs = weights[:, [1, 2, 4, 5, 16, 17, 18, 19, 12]].sum(1)
    belly = np.exp(-((y - j[J["spine1"], 1] - 0.04) / 0.09) ** 2) * np.clip(v[:, 2] / 0.1, 0, 1) * trunk
    thickness = (0.12 * trunk + 0.09 * limbs + 0.03) * np.linalg.norm(radial, axis=1) + 0.02 * belly
    dirs[:, :, 1] = thickness[:, None] * vertex_normals(v, f)

    hip_y = j[J["left_hip"], 1]
    dirs[:, :, 2] = -0.04 * np.clip((hip_y - y) / (hip_y - floor), 0, 1)[:, None] * ey
    sh, wr = j[J["left_shoulder"], 0], j[J["left_wrist"], 0]
    dirs[:, :, 3] = 0.03 * (side * _smoothstep(np.abs(x), sh, wr))[:, None] * ex
    dirs[:, :, 4] = 0.02 * (side * _smoothstep(np.abs(x), 0.04, 0.17) * _smoothstep(y, 0.25, 0.38))[:, None] * ex
    hips = side * _smoothstep(np.abs(x), 0.0, 0.1) * (1 - _smoothstep(y, -0.05, 0.15))
    dirs[:, :, 5] = 0.015 * hips[:, None] * ex
    dirs[:, :, 6] = 0.03 * _smoothstep(y, 0.0, j[J["left_shoulder"], 1] - 0.1)[:, None] * ey
    for s in ("left", "right"):
        w = j[J[f"{s}_wrist"]]
        hand = _smoothstep(np.abs(x), abs(w[0]) - 0.03, abs(w[0]) + 0.01) * (np.sign(x) == np.sign(w[0]))
        dirs[:, :, 7] += 0.07 * hand[:, None] * (v - w)
        for name in FINGERS:
            j1 = J[f"{s}_{name}1"]
            d = (j[j1 + 1] - j[j1]) / np.linalg.norm(j[j1 + 1] - j[j1])
            member = weights[:, j1:j1 + 3].sum(1)
            dirs[:, :, 8] += 0.1 * (member * np.clip((v - j[j1]) @ d, 0, None))[:, None] * d
    head_c = pts["head_centre"]
    dirs[:, :, 9] = 0.05 * _smoothstep(y, j[J["neck"], 1] + 0.05, j[J["neck"], 1] + 0.11)[:, None] * (v - head_c)
    return dirs


def _head_scale(design: Design) -> float:
    """The head's design scale (~1): the eye joint's lateral offset over its nominal 32 mm."""
    return design.joints[J["left_eye_smplhf"], 0] / 0.032


def expression_directions(v: np.ndarray, f: np.ndarray, weights: np.ndarray, design: Design) -> np.ndarray:
    """(V, 3, 10) expression directions on the face (metres per unit coefficient, a few mm each):
    0 mouth open (jaw rotation), 1 smile, 2 lip pucker, 3 brow raise, 4 brow furrow, 5 eyes close,
    6 cheek puff, 7 jaw forward, 8 nose wrinkle, 9 mouth stretch (corners down and out). All are
    mirror-symmetric (so that they move the joints symmetrically)."""
    j, pts = design.joints, design.points
    s = _head_scale(design)
    e = j[J["left_eye_smplhf"]]
    mouth = pts["mouth"]
    face = _smoothstep(v[:, 2], pts["head_centre"][2] + 0.02 * s, pts["head_centre"][2] + 0.06 * s)
    face = face * weights[:, [15, 22, 23, 24]].sum(1)
    normals = vertex_normals(v, f)
    ex, ey, ez = np.eye(3)

    def bump(centre, radius, mirror=True):
        """Gaussian (V,) of the frontal (x, y) distance to centre (and to its mirror), on the face only."""
        g = np.exp(-(np.linalg.norm(v[:, :2] - centre[:2], axis=1) / (radius * s)) ** 2)
        if mirror:
            g = g + np.exp(-(np.linalg.norm(v[:, :2] - mirror_points(centre)[:2], axis=1) / (radius * s)) ** 2)
        return face * g

    side = np.sign(v[:, 0])[:, None]
    corner = mouth + s * np.array([0.024, 0.0, -0.008])
    brow = e + s * np.array([0.0, 0.026, 0.018])
    jaw = weights[:, 22] * face
    rel = v - j[J["jaw"]]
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


def _landmark_targets(design: Design) -> np.ndarray:
    """(51, 2): (x, y) in metres of the 51 static iBUG landmarks (points 18-68 of the 68-point scheme):
    eyebrows (subject's right, outer to inner, then left, inner to outer), nose bridge (top down) and base
    (right to left), right eye and left eye (6 each, clockwise in the image from the corner on the image's
    left), outer lip (12) and inner lip (8) contours, clockwise in the image from the right mouth corner."""
    j = design.joints
    s = _head_scale(design)
    ex, ey = j[J["left_eye_smplhf"], 0], j[J["left_eye_smplhf"], 1]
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
        hit, face, bary = ray_hits(v, f, o, d[None], 2.0)
        if not hit[0]:
            raise RuntimeError("a landmark ray missed the mesh")
        faces.append(face[0])
        barys.append(bary[0])
    return np.array(faces), np.array(barys)


def landmarks(v: np.ndarray, f: np.ndarray, design: Design) -> tuple:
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


def hand_pose_space(design: Design) -> tuple:
    """Right-hand PCA basis (45, 45) with orthonormal rows and relaxed mean pose (45,), axis-angle per hand
    joint (index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3), radians.

    Right-hand fingers point along -x with the palm down, so finger flexion is a rotation about +z and
    spreading about +y; the thumb flexes about the axis across its direction and the palm normal. The first
    rows are synergies (curl all, thumb opposition, spread, pointing, distal vs proximal curl), completed
    to an orthonormal basis by Gram-Schmidt over the unit vectors."""
    j = design.joints
    thumb = j[J["right_thumb2"]] - j[J["right_thumb1"]]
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


def mirror_hand_pose(p: np.ndarray) -> np.ndarray:
    """Mirror hand poses (..., 45) across x = 0: negate each joint's y and z axis-angle components."""
    return p * np.tile([1.0, -1.0, -1.0], 15)
