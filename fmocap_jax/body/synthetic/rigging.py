"""Rigging the mesh: the keypoint vertices of the 21 vertex joints and the vertex order that puts them at their
official ids; the joint regressor (convex combinations of ray hits around each joint); part labels (the
bone owning each vertex) and the skinning weights blended across the seams between parts."""

from __future__ import annotations

import numpy as np

from fmocap_jax.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, VERTEX_JOINT_IDS, VERTEX_JOINT_NAMES

from ._common import FINGERS, MIRROR_JOINTS, J, face_areas, half_edges, mean_edge_lengths, segment_offset
from .design import Design
from .implicit import leaf_sdf, leaves


def keypoint_vertices(v: np.ndarray, design: Design, mirror: np.ndarray) -> np.ndarray:
    """(21,) vertex indices of the vertex joints, in VERTEX_JOINT_NAMES order; right-side ones are the
    mirror images (`mirror` (V,)) of the left-side ones.

    nose: the most forward head vertex; eye: the front vertex nearest the eye's forward axis; ear: the most
    lateral head vertex; big/small toe: the most forward vertex of the medial / lateral part of the foot;
    heel: the vertex farthest back-and-down on the heel; fingertip: the vertex farthest along the distal
    segment's direction, among those within 11 mm of that segment."""
    j = design.joints
    head = v[:, 1] > j[J["neck"], 1] + 0.05

    def arg(mask, score):
        return int(np.flatnonzero(mask)[np.argmax(score[mask])])

    e = j[J["left_eye_smplhf"]]
    a = j[J["left_ankle"]]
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
    for name in FINGERS:
        dip, pip = j[J[f"left_{name}3"]], j[J[f"left_{name}2"]]
        d = (dip - pip) / np.linalg.norm(dip - pip)
        along = np.clip((v - dip) @ d, 0.0, None)
        near = np.linalg.norm(v - dip - along[:, None] * d, axis=1) < 0.011
        picks["l" + name] = arg(near & (np.linalg.norm(v - dip, axis=1) < 0.04), (v - dip) @ d)
    for name in list(picks):
        if name[0] in "lL" and name != "nose":
            picks[("r" if name[0] == "l" else "R") + name[1:]] = int(mirror[picks[name]])
    return np.array([picks[name] for name in VERTEX_JOINT_NAMES])


def order_vertices(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, keypoints: np.ndarray) -> tuple:
    """Permute vertices (V, 3) so that keypoints[i] lands at VERTEX_JOINT_IDS[i] (the other vertices keep
    their relative order), remapping faces (F, 3) and the mirror map (V,)."""
    order = np.full(len(v), -1)
    order[list(VERTEX_JOINT_IDS)] = keypoints
    order[order < 0] = np.setdiff1d(np.arange(len(v)), keypoints)
    new_index = np.empty(len(v), np.int64)
    new_index[order] = np.arange(len(v))
    return v[order], new_index[f], new_index[mirror[order]]


def ray_hits(v: np.ndarray, f: np.ndarray, origin: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple:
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


def joint_regressor(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, design: Design) -> np.ndarray:
    """(55, V) regressor: each row a convex combination of the mesh points hit by rays cast from the
    joint (24 rays in the plane across the bone; 48 rays all around for the jaw and eyes), within the
    smallest radius (30 mm, doubling) within which 3/4 of the rays hit and the hits surround the joint.
    Rows reproduce the joints exactly; right-side rows mirror the left ones (`mirror` (V,))."""
    reg = np.zeros((NUM_JOINTS, len(v)))
    for j in range(NUM_JOINTS):
        if JOINT_NAMES[j].startswith("right_"):
            continue
        p = design.joints[j]
        if j in (J["jaw"], J["left_eye_smplhf"], J["right_eye_smplhf"]):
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
            hit, face, bary = ray_hits(v, f, p, dirs, radius)
            pts = (v[f[face[hit]]] * bary[hit][:, :, None]).sum(1)
            lam = _convex_weights(pts, p) if hit.mean() >= 0.75 or radius > 0.5 else None
            if lam is not None:
                break
            if radius > 1.0:
                raise RuntimeError(f"joint {JOINT_NAMES[j]} is not inside the mesh")
            radius *= 2
        np.add.at(reg[j], f[face[hit]].ravel(), (lam[:, None] * bary[hit]).ravel())
    for j in range(NUM_JOINTS):  # right joints mirror the left ones; midline rows are made symmetric
        m = MIRROR_JOINTS[j]
        if JOINT_NAMES[j].startswith("left_"):
            reg[m] = reg[j][mirror]
        elif m == j:
            reg[j] = (reg[j] + reg[j][mirror]) / 2
    return reg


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
    legs = (J["left_hip"], J["right_hip"])
    return JOINT_NAMES[common].endswith("wrist") or (common == 0 and _chain(a)[1] in legs and _chain(b)[1] in legs)


_SEPARATE = np.array([[_separate(a, b) for b in range(NUM_JOINTS)] for a in range(NUM_JOINTS)])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (N,) from points p (N, 3) to the segment a-b."""
    return np.linalg.norm(segment_offset(p, a, b), axis=1)


def part_labels(v: np.ndarray, f: np.ndarray, design: Design) -> np.ndarray:
    """(V,) the joint whose bone owns each vertex: the nearest bone among those allowed for the primitive
    nearest the vertex; then seams between digits (and legs) go to the palm (pelvis), the lower face in
    front of the jaw joint and below the mouth to the jaw, and the eye fronts to the eyes."""
    primitives = leaves(design.tree)
    owner = np.argmin(np.stack([leaf_sdf(leaf, v) for leaf in primitives]), axis=0)
    labels = np.zeros(len(v), np.int64)
    for li in np.unique(owner):
        idx = np.flatnonzero(owner == li)
        bones = primitives[li].bones
        dist = np.stack([_segment_distance(v[idx], design.joints[b], design.bone_ends[b]) for b in bones])
        labels[idx] = np.asarray(bones)[np.argmin(dist, axis=0)]
    # Where two parts that must not share weights touch (finger webs, the crotch), the vertices on both
    # sides of the seam go to their common ancestor (the palm, the pelvis).
    edges = half_edges(f)
    for x, y in edges[_SEPARATE[labels[edges[:, 0]], labels[edges[:, 1]]]]:
        labels[[x, y]] = _common_ancestor(labels[x], labels[y])
    j = design.joints
    head = np.isin(labels, (J["head"], J["jaw"], J["left_eye_smplhf"], J["right_eye_smplhf"]))
    jaw = (v[:, 1] < design.points["mouth"][1]) & (v[:, 1] > j[J["head"], 1]) & (v[:, 2] > j[J["jaw"], 2] + 0.015)
    labels[head] = np.where(jaw[head], J["jaw"], J["head"])
    for name in ("left_eye_smplhf", "right_eye_smplhf"):
        front = j[J[name]] + np.array([0.0, 0.0, 0.025])
        labels[head & (np.linalg.norm(v - front, axis=1) < 0.016)] = J[name]
    return labels


def _vertex_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V,) a third of the area (m^2) of the faces around each vertex."""
    return np.bincount(f.ravel(), np.repeat(face_areas(v, f) / 3, 3), minlength=len(v))


def skinning_weights(v: np.ndarray, f: np.ndarray, mirror: np.ndarray, labels: np.ndarray,
                     max_influences: int = 4) -> np.ndarray:
    """(V, 55) skinning weights from part labels (V,).

    For every pair of parts (a, b) that meet on the mesh (and are not _separate), with width sigma (the
    blend width of the joint between them, at least 1.6 edge lengths), F_ab(x) is the area-weighted
    kernel average of "labelled b" over the vertices labelled a or b within sigma of x. Since
    F_ab = 1 - F_ba, giving a vertex of part a the weight F_ab to b (and the rest to a) is continuous across
    the seam. Rows keep their `max_influences` largest weights (exact zeros elsewhere), normalised."""
    from scipy.spatial import cKDTree

    area = _vertex_areas(v, f)
    mean_edge = mean_edge_lengths(v, f)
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
    weights = (weights + weights[mirror][:, MIRROR_JOINTS]) / 2  # exactly mirror-symmetric
    for i in np.flatnonzero((weights > 0).sum(1) > max_influences):
        row = weights[i]
        while (row > 0).sum() > max_influences:  # drop the smallest (on the midline: with its mirror)
            k = np.flatnonzero(row > 0)[np.argmin(row[row > 0])]
            row[[k, MIRROR_JOINTS[k]] if mirror[i] == i else k] = 0.0
    return weights / weights.sum(1, keepdims=True)
