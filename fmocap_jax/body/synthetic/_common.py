"""Small helpers shared by the generator's modules: joint lookup and left-right mirroring, and triangle-mesh
geometry (half-edges, face areas, vertex normals, mean edge lengths, offsets from a segment)."""

from __future__ import annotations

import numpy as np

from fmocap_jax.body.skeleton import JOINT_NAMES, NUM_JOINTS

J = {name: i for i, name in enumerate(JOINT_NAMES)}
"""Joint index by name."""

FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # SMPL-X hand joint order


def mirror_joint(j: int) -> int:
    """Index of the joint mirrored across the sagittal plane (left <-> right); itself on the midline."""
    name = JOINT_NAMES[j]
    if name.startswith("left_"):
        return J["right_" + name[5:]]
    if name.startswith("right_"):
        return J["left_" + name[6:]]
    return j


MIRROR_JOINTS = np.array([mirror_joint(j) for j in range(NUM_JOINTS)])
"""(55,) mirror_joint of every joint."""


def mirror_points(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mirror points across the x = 0 plane: negate the x coordinate; `axis` is the length-3 coordinate axis
    of p (the last by default)."""
    return np.moveaxis(np.moveaxis(p, axis, -1) * np.array([-1.0, 1.0, 1.0]), -1, axis)


def half_edges(f: np.ndarray) -> np.ndarray:
    """(3F, 2) the directed edges of faces (F, 3): every face's 0->1, then every 1->2, then every 2->0."""
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) the cross product of each face's edges 0->1 and 0->2 (twice its area times its normal)."""
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F,) triangle areas (m^2)."""
    return np.linalg.norm(_face_cross(v, f), axis=1) / 2


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3)."""
    fn = _face_cross(v, f)
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def mean_edge_lengths(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V,) the mean length (m) of the edges at each vertex (of a closed mesh)."""
    edges = half_edges(f)
    edge_len = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    return np.bincount(edges[:, 0], edge_len, len(v)) / np.bincount(edges[:, 0], minlength=len(v))


def segment_offset(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) the offset of points p (N, 3) from their nearest points on the segment a-b."""
    ba = b - a
    t = np.clip((p - a) @ ba / max(ba @ ba, 1e-12), 0.0, 1.0)
    return p - a - t[:, None] * ba
