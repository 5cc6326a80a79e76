"""Implicit surfaces: primitives with approximately 1-Lipschitz signed distances (tapered capsules, ellipsoids,
rounded boxes) combined by a tree of smooth-min ("lse") and hard-min nodes; the field evaluated on blocks of
points (skipping far primitives) or at a few points, and points projected onto the zero level set."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Leaf:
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
class Node:
    """Combines its children's fields: mode 'lse' is the smooth-min -k log sum exp(-f/k), 'min' the hard min."""

    mode: str
    k: float
    children: tuple


def cone(a, b, ra, rb, bones) -> Leaf:
    """A tapered capsule from a to b (3,) with radii ra at a and rb at b (m)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = max(ra, rb)
    return Leaf("cone", (a, b, float(ra), float(rb)), tuple(bones), np.minimum(a, b) - r, np.maximum(a, b) + r)


def ellipsoid(c, radii, bones) -> Leaf:
    """An axis-aligned ellipsoid: centre c (3,), semi-axes radii (3,) (m)."""
    c, radii = np.asarray(c, float), np.asarray(radii, float)
    return Leaf("ellipsoid", (c, radii), tuple(bones), c - radii, c + radii)


def box(c, half, rounding, bones) -> Leaf:
    """An axis-aligned box: centre c (3,), half extents half (3,), edges rounded with radius `rounding` (m)."""
    c, half = np.asarray(c, float), np.asarray(half, float)
    return Leaf("box", (c, half, float(rounding)), tuple(bones), c - half, c + half)


def _norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def leaf_sdf(leaf: Leaf, p: np.ndarray) -> np.ndarray:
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


def leaves(node) -> list:
    """All leaves of a tree, depth first."""
    if isinstance(node, Leaf):
        return [node]
    return [leaf for child in node.children for leaf in leaves(child)]


def eval_blocks(node, pts: np.ndarray, blo: np.ndarray, bhi: np.ndarray, margin: float = 0.0):
    """Evaluate a tree on blocks of points, skipping primitives far from a block.

    pts (B, m, 3): B blocks of m points; blo, bhi (B, 3): each block's bounding box. A primitive is evaluated
    on a block only if the block lies within `margin` (grown by 10 k per smooth-min level above it) of the
    primitive's box, where it could still change the combined field. Returns (sel, vals): sorted block
    indices where the node is defined and their values (len(sel), m); elsewhere the field is large.
    """
    if isinstance(node, Leaf):
        near = np.all(bhi >= node.lo - margin, axis=1) & np.all(blo <= node.hi + margin, axis=1)
        sel = np.nonzero(near)[0]
        return sel, leaf_sdf(node, pts[sel])
    child_margin = margin + (10.0 * node.k if node.mode == "lse" else 0.0)
    results = [eval_blocks(c, pts, blo, bhi, child_margin) for c in node.children]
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


def field(node, p: np.ndarray) -> np.ndarray:
    """The combined signed field (N,) at points p (N, 3), evaluating every primitive (for small N)."""
    if isinstance(node, Leaf):
        return leaf_sdf(node, p)
    vals = np.stack([field(c, p) for c in node.children])
    low = vals.min(0)
    if node.mode == "min":
        return low
    return low - node.k * np.log(np.exp((low - vals) / node.k).sum(0))


def _field_and_gradient(tree, p: np.ndarray, h: float = 1e-5) -> tuple:
    """The field (N,) and its forward-difference gradient (N, 3) at points p (N, 3) (float64)."""
    offsets = np.concatenate([np.zeros((1, 3)), np.eye(3) * h])
    vals = field(tree, (p[:, None, :] + offsets).reshape(-1, 3)).reshape(len(p), 4)
    return vals[:, 0], (vals[:, 1:] - vals[:, :1]) / h


def project(tree, p: np.ndarray, steps: int = 2) -> np.ndarray:
    """Points (N, 3) moved onto the zero level set by Newton steps along the field gradient."""
    for _ in range(steps):
        val, g = _field_and_gradient(tree, p)
        p = p - (val / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
    return p
